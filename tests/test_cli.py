"""The ``lfexplorer`` command line: in-process through ``main(argv)``, and once through the
installed console script. Results are compared with the library called directly."""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import shutil
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer import _files as files
from lfexplorer import cli
from lfexplorer.__main__ import main
from lfexplorer.cli import commands as cli_commands
from lfexplorer.cli.progress import elapsed, progress_bar
from lfexplorer.engine.certificate import load_certificate
from lfexplorer.engine.remedies import Remedy, advice
from lfexplorer.formation.fields import MEANINGS


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def cached_analysis(monkeypatch, paper_analysis):
    """The CLI's ``analyze`` answers with the session's analysis of the paper scenario."""
    calls = []

    def analyze(scenario, *, starts, **options):
        assert scenario == paper_analysis.scenario
        calls.append((scenario, starts, options))
        return paper_analysis

    monkeypatch.setattr(cli_commands, "analyze", analyze)
    return calls


class Terminal(io.StringIO):
    def isatty(self):
        return True


# analyze ------------------------------------------------------------------------------------
def test_analyze_json_is_the_paper_analysis(capsys, paper_analysis):
    code, out, err = run(capsys, "analyze", "--json")
    assert code == cli.EXIT_OK, err
    record = json.loads(out)
    assert record["command"] == "analyze"
    assert record["status"] == paper_analysis.status.value
    assert record["scenario"] == dataclasses.asdict(lf.paper_scenario())
    assert record["upper_bound_m"] == pytest.approx(paper_analysis.gamma, rel=1e-6)
    assert record["nominal_gain_m"] <= record["lower_gamma_m"] < record["upper_bound_m"]
    expected = record["upper_bound_m"] / record["lower_gamma_m"] - 1
    assert record["relative_accuracy"] == pytest.approx(expected)
    assert record["nominal_gain_m"] <= record["class_lower_bound_m"] <= record["upper_bound_m"]
    assert record["optimality_gap"] == pytest.approx(paper_analysis.optimality_gap)
    assert [m["label"] for m in record["multipliers"]] == list(paper_analysis.result.multipliers)
    for multiplier in record["multipliers"]:
        matrix = np.array(multiplier["matrix"])
        assert matrix.shape == tuple(multiplier["shape"])
        eigenvalues = np.linalg.eigvalsh(matrix)
        np.testing.assert_allclose(eigenvalues, multiplier["eigenvalues"], atol=1e-9)
        assert eigenvalues.min() >= -1e-9 * max(1.0, eigenvalues.max())  # PSD certificate
    assert record["riccati_solves"] > 0 and record["states"] > 0 and record["elapsed_s"] > 0


def test_an_unbounded_case_exits_3_through_the_console_script():
    script = shutil.which("lfexplorer")
    assert script, "the lfexplorer console script is not installed (pip install -e .)"
    done = subprocess.run(
        [script, "analyze", "--bound", "0.59", "--horizon", "40", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == cli.EXIT_UNBOUNDED, done.stderr
    record = json.loads(done.stdout)
    assert record["status"] == "not robustly stable"
    assert record["upper_bound_m"] is None
    assert record["scenario"]["bound"] == 0.59 and record["scenario"]["horizon"] == 40.0
    assert done.stderr == ""  # --json: no progress


# montecarlo ---------------------------------------------------------------------------------
def test_montecarlo_json_is_the_library_result(capsys):
    code, out, err = run(
        capsys,
        *("montecarlo", "--runs", "40", "--seed", "3", "--jobs", "1", "--json"),
        *("--max-delay", "0.3", "--k-v", "0.6", "--no-nonexpansive", "--disturbance", "random"),
    )
    assert code == cli.EXIT_OK, err
    record = json.loads(out)
    scenario = lf.Scenario(max_delay=0.3, k_v=0.6, nonexpansive=False)
    assert record["scenario"] == dataclasses.asdict(scenario)
    reference = lf.monte_carlo(scenario, runs=40, seed=3, n_jobs=1, disturbance="random")
    study = record["monte_carlo"]
    assert (study["runs"], study["seed"], study["disturbance"]) == (40, 3, "random")
    assert study["lower_bound_m"] == pytest.approx(reference.lower_bound, rel=1e-12)
    assert study["worst_run"] == reference.worst_run
    assert record["analysis"] is None and record["gap"] is None
    assert err == ""


def test_montecarlo_worst_case_runs_the_analysis_first(capsys, cached_analysis, paper_analysis):
    code, out, err = run(
        capsys,
        "montecarlo",
        *("--runs", "40", "--jobs", "1", "--starts", "3"),  # worst-case gusts: the default
    )
    assert code == cli.EXIT_OK, err
    assert "gusts         worst-case gusts (each member's own" in out
    assert [starts for _, starts, _ in cached_analysis] == [3]
    assert f"upper bound   {paper_analysis.gamma:.4f} m" in out
    reference = lf.monte_carlo(
        lf.paper_scenario(), runs=40, n_jobs=1, disturbance="worst-case", analysis=paper_analysis
    )
    assert f"lower bound   {reference.lower_bound:.4f} m" in out
    assert "IQC worst case" in out
    gap = (paper_analysis.gamma - reference.lower_bound) / paper_analysis.gamma
    assert f"gap           {100 * gap:.1f} %" in out


def test_montecarlo_search_is_the_member_search_as_a_study(capsys, cached_analysis, paper_analysis):
    code, out, err = run(
        capsys, "montecarlo", *("--runs", "20", "--jobs", "1", "--disturbance", "search", "--json")
    )
    assert code == cli.EXIT_OK, err
    study = json.loads(out)["monte_carlo"]
    assert study["disturbance"] == "search" and study["runs"] == 20
    assert "searched worst members" in study["gusts"]
    assert study["linear_lower_bound_m"] <= paper_analysis.gamma


def test_progress_bar_on_a_terminal(capsys, monkeypatch):
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert main(["montecarlo", "--runs", "60", "--jobs", "1", "--disturbance", "random"]) == 0
    drawn = terminal.getvalue()
    assert "\rMonte-Carlo (random): 100%" in drawn and "60/60" in drawn
    assert drawn.endswith("\n")
    capsys.readouterr()
    quiet = Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    argv = ["montecarlo", "--runs", "10", "--jobs", "1", "--json", "--disturbance", "random"]
    assert main(argv) == cli.EXIT_OK
    assert quiet.getvalue() == ""


def test_progress_bar_draws_with_tqdm_and_not_when_hidden():
    stream = io.StringIO()
    with progress_bar("runs", stream=stream) as bar:
        for done in range(0, 101, 5):
            bar(done, 100)
    drawn = stream.getvalue()
    assert drawn.startswith("\rruns:") or drawn.startswith("runs:")
    assert "100/100" in drawn.rsplit("\r", 1)[-1]
    with progress_bar("runs", shown=False, stream=stream) as hidden:
        assert hidden is None
    shown = io.StringIO()
    with elapsed("analysis", stream=shown, interval=0.01):
        time.sleep(0.05)
    assert shown.getvalue().rstrip().rsplit("\r", 1)[-1].startswith("analysis ... 00:0")


def test_montecarlo_on_a_dask_scheduler(capsys):
    import distributed  # noqa: PLC0415 (in the test extras)

    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        code, out, err = run(
            capsys,
            *("montecarlo", "--runs", "30", "--seed", "5", "--json", "--disturbance", "random"),
            *("--scheduler", cluster.scheduler_address),
        )
    assert code == cli.EXIT_OK, err
    study = json.loads(out)["monte_carlo"]
    assert study["backend"] == "dask"
    reference = lf.monte_carlo(lf.paper_scenario(), runs=30, seed=5, n_jobs=1, disturbance="random")
    assert study["lower_bound_m"] == pytest.approx(reference.lower_bound, rel=1e-12)


# bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["analyze", "--bound", "1.5"], "argument --bound: bound must be in [0, 1); got 1.5"),
        (["analyze", "--horizon", "0"], "argument --horizon: horizon must be in (0, inf]; got 0"),
        (["analyze", "--delay-basis-pole", "0.5"], "argument --delay-basis-pole:"),
        (["analyze", "--bound", "abc"], "argument --bound: invalid float value: 'abc'"),
        (["analyze", "--basis-order", "1.5"], "argument --basis-order: invalid int value"),
        (["analyze", "--delay-cover", "third"], "argument --delay-cover: invalid choice"),
        (["montecarlo", "--runs", "0"], "argument --runs must be an integer in [1, inf]; got 0"),
        (["montecarlo", "--seed", "-1"], "argument --seed must be an integer in [0, inf]"),
        (["montecarlo", "--jobs", "0"], "argument --n-jobs must be a positive number of processes"),
        (["montecarlo", "--disturbance", "both"], "argument --disturbance: invalid choice"),
        (["report", "--disturbance", "gale"], "argument --disturbance: invalid choice"),
        (["simulate"], "invalid choice: 'simulate'"),
        (["analyze", "--starts", "5"], "argument --starts: must be an integer in [1, 4]; got '5'"),
        (["report", "--starts", "0"], "argument --starts: must be an integer in [1, 4]; got '0'"),
        (["analyze", "--max-evaluations", "-1"], "argument --max-evaluations: must be an integer"),
        (["analyze", "--optimality", "1"], "argument --optimality: must be a number in (0, 1)"),
        (["analyze", "--optimizer", "bfgs"], "argument --optimizer: invalid choice: 'bfgs'"),
        (["analyze", "--topology", "ring"], "argument --topology: invalid choice: 'ring'"),
        (
            ["analyze", "--max-delay", "5", "--strict"],
            "argument --max-delay: max_delay=5 is outside the range [0, 1.5]",
        ),
        (["report", "--vehicles", "11", "--strict"], "argument --vehicles: vehicles must be"),
    ],
)
def test_bad_input_exits_2_and_names_the_option(capsys, argv, expected):
    code, out, err = run(capsys, *argv)
    assert code == cli.EXIT_BAD_INPUT
    assert expected in err
    assert out == ""


def test_options_reach_the_scenario():
    parser = cli.build_parser()
    args = parser.parse_args(
        ["analyze", "--delay-basis-pole", "auto", "--no-nonexpansive", "--delay-cover", "first"]
    )
    assert cli.scenario_from(args) == lf.Scenario(
        delay_basis_pole=None, nonexpansive=False, delay_cover="first"
    )
    args = parser.parse_args(["analyze", "--delay-basis-pole", "-2", "--basis-order", "2"])
    assert cli.scenario_from(args) == lf.Scenario(delay_basis_pole=-2.0, basis_order=2)
    assert cli.scenario_from(parser.parse_args(["analyze"])) == lf.paper_scenario()
    args = parser.parse_args(
        ["analyze", "--controller.velocity", "0.5", "--vehicle.motor-time-constant", "0.05"]
    )
    assert cli.scenario_from(args) == lf.paper_scenario().with_values(
        {"controller.velocity": 0.5, "vehicle.motor_time_constant": 0.05}
    )


def test_the_vehicles_and_the_controllers_parameters_are_options_with_their_units(capsys):
    code, out, _ = run(capsys, "analyze", "--help")
    help_text = " ".join(out.split())
    assert code == cli.EXIT_OK
    for name in (name for name in MEANINGS if "." in name):
        assert "--" + name.replace("_", "-") in help_text, name
    assert "--controller.velocity FLOAT inner velocity loop" in help_text
    assert "[rad/(m/s)] (default 0.25; offered [0.05, 1] rad/(m/s))" in help_text
    code, _, err = run(capsys, "analyze", "--controller.velocity", "-1")
    assert code == cli.EXIT_BAD_INPUT
    assert "argument --controller.velocity: controller.velocity must be in (0, inf]" in err
    code, _, err = run(capsys, "analyze", "--vehicle.mass", "9", "--strict")
    assert code == cli.EXIT_BAD_INPUT
    assert (
        "argument --vehicle.mass: vehicle.mass=9 is outside the range [0.3, 3] the dashboard" in err
    )


def test_every_plain_scenario_field_is_an_option_with_its_unit(capsys):
    code, out, _ = run(capsys, "analyze", "--help")
    assert code == cli.EXIT_OK
    help_text = " ".join(out.split())
    for field in dataclasses.fields(lf.Scenario):
        if field.name in ("vehicle", "controller"):
            continue
        assert "--" + field.name.replace("_", "-") in help_text, field.name
    for unit in ("[s]", "[m]", "[deg]", "[1/s]", "[rad/(s m)]", "[m/s]", "N s^0.5"):
        assert unit in help_text
    assert "exit codes: 0 ok" in help_text


@pytest.mark.slow
@pytest.mark.xdist_group("cover-analysis")  # one worker computes paper_cover_analysis
def test_certificates_from_analyze(capsys, tmp_path, monkeypatch, paper_cover_analysis):
    target = tmp_path / "cover.json"
    monkeypatch.setattr(cli_commands, "analyze", lambda scenario, *, starts: paper_cover_analysis)
    code, out, err = run(capsys, "analyze", "--delay-model", "cover", "--certificate", str(target))
    assert code == cli.EXIT_OK, err
    assert f"certificate   written to {target}" in out
    assert "optimality    no multiplier of this IQC class certifies less than" in out
    # What was written is the analysis's certificate, complete (structure and hashes are
    # checked on loading). The ODE re-check of this 72-state Riccati equation takes 18 s on
    # 2 cores at T = 8 s; `verify` itself is tested on a small loop in test_certificate.py, on
    # the chain of three in test_n_vehicles.py, and on the paper bound by
    # benchmarks/bench_optimality.py --verify.
    record = json.loads(target.read_text())
    assert record["gamma"] == paper_cover_analysis.gamma
    assert load_certificate(target).claims
    code, _, err = run(capsys, "analyze", "--certificate", str(tmp_path / "no" / "x.json"))
    assert code == cli.EXIT_FAILED and "does not exist" in err


def test_the_time_shift_bound_writes_a_delay_cells_certificate(capsys, tmp_path, cached_analysis):
    target = tmp_path / "shift.json"
    code, out, err = run(capsys, "analyze", "--certificate", str(target))
    assert code == cli.EXIT_OK, err
    assert json.loads(target.read_text())["kind"] == "delay-cells"
    assert f"certificate   written to {target}" in out


# report and example --------------------------------------------------------------------------
def test_report_into_a_missing_directory_fails_with_1(capsys, tmp_path, cached_analysis):
    target = tmp_path / "missing" / "report.html"
    code, _, err = run(capsys, "report", "-o", str(target), "--runs", "10", "--jobs", "1")
    assert code == cli.EXIT_FAILED
    assert "lfexplorer report: failed:" in err and "missing" in err
    assert len(cached_analysis) == 0  # checked before the analysis, not after it


def test_example_command_still_works(capsys):
    code, out, err = run(capsys, "example", "--json")
    assert code == cli.EXIT_OK, err
    record = json.loads(out)
    assert record["status"] == "bounded"
    assert record["bound"] >= record["nominal_gain"] > 0
    code, out, _ = run(capsys)  # no arguments: the example, as text
    assert code == cli.EXIT_OK
    assert f"upper bound   {record['bound']:.6g}" in out
    code, _, err = run(capsys, "example", "--bound", "-1")
    assert code == cli.EXIT_BAD_INPUT and "bound" in err


def test_the_cli_imports_no_panel_or_plotting_without_report():
    code = (
        "import sys\n"
        "from lfexplorer.cli import main\n"
        "assert main(['montecarlo', '--runs', '5', '--jobs', '1', '--json']) == 0\n"
        "assert main(['example', '--json']) == 0\n"
        "bad = [m for m in ('panel', 'bokeh', 'holoviews', 'matplotlib') if m in sys.modules]\n"
        "print('LOADED', ','.join(bad))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "LOADED"


# ranges, choices and analysis options --------------------------------------------------------
def test_values_outside_the_offered_ranges_warn(capsys, monkeypatch, paper_analysis):
    seen = []
    monkeypatch.setattr(cli_commands, "analyze", lambda s, **_: seen.append(s) or paper_analysis)
    code, out, err = run(capsys, "analyze", "--max-delay", "5", "--horizon", "50")
    assert code == cli.EXIT_OK
    assert [s.max_delay for s in seen] == [5.0]  # analysed all the same
    lines = err.splitlines()
    assert len(lines) == 2, err
    assert lines[0].startswith("lfexplorer analyze: warning: argument --max-delay: max_delay=5 ")
    assert "[0, 1.5]" in lines[0] and "--strict refuses it" in lines[0]
    assert "argument --horizon: horizon=50 is outside the range [2, 40]" in lines[1]
    assert "upper bound" in out
    code, _, err = run(capsys, "analyze", "--max-delay", "1.5", "--bound", "0.59", "--json")
    assert code == cli.EXIT_OK and err == ""  # the ends of the ranges are offered


def test_help_lists_choices_and_ranges(capsys):
    code, out, _ = run(capsys, "analyze", "--help")
    assert code == cli.EXIT_OK
    text = " ".join(out.split())
    for option in (
        "--topology {chain,star,V,tree}",
        "--delay-model {shift,cover}",
        "--delay-cover {first,second}",
        "--optimizer {cutting-plane,cobyla,cobyqa,nelder-mead}",
    ):
        assert option in text, option
    assert "(default 0.5; offered [0, 1.5] s)" in text  # --max-delay
    assert "(default 0.2; offered [0, 0.6))" in text  # --bound
    assert "offered [-80, 80] deg" in text and "offered [2, 10]" in text
    assert "--strict" in text and "--max-evaluations INT" in text and "(default 600)" in text
    _, out, _ = run(capsys, "report", "--help")
    assert "--disturbance {random,worst-case,search,both}" in " ".join(out.split())
    _, out, _ = run(capsys, "example", "--help")
    assert "--measure {terminal,energy}" in " ".join(out.split())


def test_analysis_options_reach_the_analysis(capsys, cached_analysis):
    code, _, err = run(capsys, "analyze", "--json")
    assert code == cli.EXIT_OK, err
    assert cached_analysis[-1][2] == {}  # nothing given: the library's defaults
    argv = ["--max-evaluations", "50", "--optimality", "0.05", "--optimizer", "cobyla"]
    code, _, err = run(capsys, "analyze", "--json", *argv)
    assert code == cli.EXIT_OK, err
    assert cached_analysis[-1][2] == {
        "max_evaluations": 50,
        "optimality": 0.05,
        "optimizer": "cobyla",
    }


# advice ---------------------------------------------------------------------------------------
def test_status_advice_in_the_cli_output(capsys, monkeypatch, paper_analysis):
    remedies = (
        Remedy.MORE_EVALUATIONS,
        Remedy.NEARBY_MULTIPLIERS,
        Remedy.LARGER_GAP,
        Remedy.OTHER_BASIS,
    )
    loose = dataclasses.replace(
        paper_analysis,
        status=lf.Status.STOPPED_EARLY,
        message=f"bound 0.45 m, valid but maybe loose: {advice(*remedies)}",
        remedies=remedies,
    )
    monkeypatch.setattr(cli_commands, "analyze", lambda scenario, **_: loose)
    _, out, _ = run(capsys, "analyze")
    (status,) = [line for line in out.splitlines() if line.startswith("status")]
    assert "raise --max-evaluations (default 600)" in status
    assert "another IQC basis (--basis-order, --basis-pole)" in status
    assert "(Python API only: lfexplorer.analyze(..., initial_multipliers=...))" in status
    assert "max_evaluations=" not in status and "optimality=" not in status
    _, out, _ = run(capsys, "analyze", "--json")
    assert "--optimality (default 0.01)" in json.loads(out)["message"]


def test_only_the_declared_remedies_are_reworded(paper_analysis):
    """A keyword the outcome does not declare as a remedy stays as the library wrote it."""
    named = dataclasses.replace(
        paper_analysis, message="try delay_model='cover'; shorten the horizon", remedies=()
    )
    assert cli.cli_message(named) == named.message
    declared = dataclasses.replace(named, remedies=(Remedy.COVER_DELAYS,))
    assert cli.cli_message(declared) == "try --delay-model cover; shorten the horizon"


# output files ---------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["analyze", "report"])
def test_unwritable_outputs_fail_before_the_analysis(capsys, tmp_path, cached_analysis, command):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    a_folder = tmp_path / "folder"
    a_folder.mkdir()
    option = "--certificate" if command == "analyze" else "--output"
    cases = {
        str(a_file / "out"): "is not a folder",
        str(a_folder): "is a folder",
        str(tmp_path / "missing" / "out"): "does not exist",
    }
    for path, reason in cases.items():
        extra = ["--runs", "1"] if command == "report" else []
        code, out, err = run(capsys, command, option, path, *extra)
        assert code == cli.EXIT_FAILED, err
        assert err.startswith(f"lfexplorer {command}: failed: {option} {path}: "), err
        assert reason in err and out == ""
    assert cached_analysis == []  # checked before the analysis


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into read-only folders")
def test_a_read_only_folder_fails_before_the_analysis(capsys, tmp_path, cached_analysis):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        code, _, err = run(capsys, "analyze", "--certificate", str(folder / "c.json"))
    finally:
        folder.chmod(0o700)
    assert code == cli.EXIT_FAILED and "is not writable" in err
    assert cached_analysis == []


def test_a_failed_write_keeps_the_results_and_the_old_file(
    capsys, tmp_path, monkeypatch, cached_analysis, paper_analysis
):
    target = tmp_path / "c.json"
    target.write_text("old")

    def full(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", full)
    code, out, err = run(capsys, "analyze", "--json", "--certificate", str(target))
    assert code == cli.EXIT_FAILED
    record = json.loads(out)  # the results all the same
    assert record["upper_bound_m"] == pytest.approx(paper_analysis.gamma)
    assert record["certificate"] is None
    assert f"lfexplorer analyze: failed: --certificate {target}:" in err and "No space" in err
    assert target.read_text() == "old"  # not truncated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]  # no temporary left


def test_write_atomically_replaces_in_one_step(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    target.chmod(0o640)
    seen = []

    def write(temporary):
        seen.append(temporary)
        assert temporary.parent == tmp_path and temporary != target
        assert target.read_text() == "old"  # untouched while writing
        temporary.write_text("new")

    assert cli.write_atomically(target, write) == target
    assert target.read_text() == "new" and (target.stat().st_mode & 0o777) == 0o640

    def fail(temporary):
        temporary.write_text("half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        cli.write_atomically(target, fail)
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


# report -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_study():
    return lf.monte_carlo(lf.paper_scenario(), runs=10, seed=0, n_jobs=1, disturbance="random")


@pytest.fixture
def cached_study(monkeypatch, small_study):
    def monte_carlo(scenario, *, runs, seed, n_jobs, disturbance, analysis, progress):
        # The report's study: worst-case gusts by default; any study stands in for it here.
        assert scenario == small_study.scenario and disturbance == "worst-case"
        return small_study

    monkeypatch.setattr(cli_commands, "monte_carlo", monte_carlo)
    return small_study


class BokehLog(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def test_report_writes_no_bokeh_warnings(capsys, tmp_path, cached_analysis, cached_study):
    log = BokehLog()
    logger = logging.getLogger("bokeh")  # Bokeh's own stderr handler, not propagated
    logger.addHandler(log)
    target = tmp_path / "report.html"
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            code, out, err = run(capsys, "report", "-o", str(target), "--runs", "10")
    finally:
        logger.removeHandler(log)
    assert code == cli.EXIT_OK, err
    assert "W-1005" not in err and "BokehUserWarning" not in err and "WARNING" not in err
    assert not [m for m in log.messages if "W-" in m or "E-" in m], log.messages
    assert not [w for w in caught if "bokeh" in type(w.message).__module__ + str(w.filename)]
    assert f"report        {target}" in out
    html = target.read_text(encoding="utf-8")
    assert "guaranteed bound at T" in html
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]


def test_a_failed_report_write_prints_the_results(
    capsys, tmp_path, monkeypatch, cached_analysis, cached_study, paper_analysis
):

    def full(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", full)
    target = tmp_path / "report.html"
    code, out, err = run(capsys, "report", "-o", str(target), "--runs", "10", "--json")
    assert code == cli.EXIT_FAILED
    record = json.loads(out)
    assert record["output"] is None
    assert record["analysis"]["upper_bound_m"] == pytest.approx(paper_analysis.gamma)
    assert record["monte_carlo"][0]["lower_bound_m"] == pytest.approx(cached_study.lower_bound)
    assert f"lfexplorer report: failed: --output {target}:" in err
    assert list(tmp_path.iterdir()) == []  # neither a partial report nor a temporary file


def test_sweep_analyses_along_a_parameter_and_reads_the_cache_the_second_time(tmp_path, capsys):
    argv = ["sweep", "--param", "b", "0.1,0.2", "--horizon", "3", "--cache", str(tmp_path)]
    assert main([*argv, "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["parameter"] == "bound" and first["status"] == "complete"
    bounds = [row["bound_m"] for row in first["rows"]]
    assert [row["bound"] for row in first["rows"]] == [0.1, 0.2]
    assert bounds[0] < bounds[1]  # a larger uncertainty set: a larger bound
    assert not any(row["cached"] for row in first["rows"])
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "2 from the cache, 0 computed" in text and f"{bounds[1]:.4f}" in text


def test_sweep_input_is_checked(capsys):
    assert main(["sweep", "--param", "b", "0.1:0.3"]) == 2
    assert "start:stop:count" in capsys.readouterr().err
    assert main(["sweep", "--param", "b", "0.7", "--strict"]) == 2
    assert "outside the range [0, 0.6)" in capsys.readouterr().err
    assert main(["sweep", "--param", "gust", "1"]) == 2
    assert "must be a Scenario field" in capsys.readouterr().err
    assert main(["sweep", "--param", "controller.speed", "1"]) == 2
    assert "is not a parameter of the scenario" in capsys.readouterr().err
    assert main(["sweep", "--param", "controller.velocity", "-1"]) == 2
    assert "controller.velocity must be in (0, inf]" in capsys.readouterr().err
