"""The ``lfexplorer`` command line: in-process through ``main(argv)``, and once through the
installed console script. Results are compared with the library called directly."""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer import cli
from lfexplorer.__main__ import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def cached_analysis(monkeypatch, paper_analysis):
    """The CLI's ``analyze`` answers with the session's analysis of the paper scenario."""
    calls = []

    def analyze(scenario, *, starts):
        assert scenario == paper_analysis.scenario
        calls.append((scenario, starts))
        return paper_analysis

    monkeypatch.setattr(cli, "analyze", analyze)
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
        *("--max-delay", "0.3", "--k-v", "0.6", "--no-nonexpansive"),
    )
    assert code == cli.EXIT_OK, err
    record = json.loads(out)
    scenario = lf.Scenario(max_delay=0.3, k_v=0.6, nonexpansive=False)
    assert record["scenario"] == dataclasses.asdict(scenario)
    reference = lf.monte_carlo(scenario, runs=40, seed=3, n_jobs=1)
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
        *("--runs", "40", "--jobs", "1", "--disturbance", "worst-case", "--starts", "3"),
    )
    assert code == cli.EXIT_OK, err
    assert [starts for _, starts in cached_analysis] == [3]
    assert f"upper bound   {paper_analysis.gamma:.4f} m" in out
    reference = lf.monte_carlo(
        lf.paper_scenario(), runs=40, n_jobs=1, disturbance="worst-case", analysis=paper_analysis
    )
    assert f"lower bound   {reference.lower_bound:.4f} m" in out
    assert "IQC worst case" in out
    gap = (paper_analysis.gamma - reference.lower_bound) / paper_analysis.gamma
    assert f"gap           {100 * gap:.1f} %" in out


def test_progress_bar_on_a_terminal(capsys, monkeypatch):
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert main(["montecarlo", "--runs", "60", "--jobs", "1"]) == cli.EXIT_OK
    drawn = terminal.getvalue()
    assert "\rMonte-Carlo (random) [" in drawn and "60/60 100 %" in drawn
    assert drawn.endswith("\n")
    capsys.readouterr()
    quiet = Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    assert main(["montecarlo", "--runs", "10", "--jobs", "1", "--json"]) == cli.EXIT_OK
    assert quiet.getvalue() == ""


def test_progress_bar_off_a_terminal_writes_a_line_per_tenth():
    stream = io.StringIO()
    bar = cli.ProgressBar(stream, "runs", width=10)
    for done in range(0, 101, 5):
        bar(done, 100)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 11
    assert lines[-1].startswith("runs [##########] 100/100 100 %")
    assert "\r" not in stream.getvalue()


def test_montecarlo_on_a_dask_scheduler(capsys):
    import distributed  # noqa: PLC0415 (in the test extras)

    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        code, out, err = run(
            capsys,
            *("montecarlo", "--runs", "30", "--seed", "5", "--json"),
            *("--scheduler", cluster.scheduler_address),
        )
    assert code == cli.EXIT_OK, err
    study = json.loads(out)["monte_carlo"]
    assert study["backend"] == "dask"
    reference = lf.monte_carlo(lf.paper_scenario(), runs=30, seed=5, n_jobs=1)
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
        (["montecarlo", "--jobs", "0"], "argument --jobs must be >= 1 or negative"),
        (["montecarlo", "--disturbance", "both"], "argument --disturbance: invalid choice"),
        (["report", "--disturbance", "gale"], "argument --disturbance: invalid choice"),
        (["simulate"], "invalid choice: 'simulate'"),
        (["analyze", "--starts", "5"], "argument --starts: must be an integer in [1, 4]; got '5'"),
        (["report", "--starts", "0"], "argument --starts: must be an integer in [1, 4]; got '0'"),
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


def test_certificates_from_analyze(capsys, tmp_path, monkeypatch, paper_cover_analysis):
    target = tmp_path / "cover.json"
    monkeypatch.setattr(cli, "analyze", lambda scenario, *, starts: paper_cover_analysis)
    code, out, err = run(capsys, "analyze", "--delay-model", "cover", "--certificate", str(target))
    assert code == cli.EXIT_OK, err
    assert f"certificate   written to {target}" in out
    assert "optimality    no multiplier of this IQC class certifies less than" in out
    code, out, _ = run(capsys, "verify", str(target))
    assert code == cli.EXIT_OK and "verdict       holds" in out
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
