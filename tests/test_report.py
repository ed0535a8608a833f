"""The HTML report's content: numbers from the results it is given, certificate, versions,
warnings for mismatched inputs; standalone (no remote script or stylesheet)."""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import warnings
from importlib import metadata

import panel as pn
import pytest

import lfexplorer as lf
from lfexplorer import _files as files
from lfexplorer import report
from lfexplorer.engine.remedies import Interface, Remedy, advice
from lfexplorer.formation.uav.params import QuadcopterParameters


@pytest.fixture(scope="module")
def study():
    return lf.monte_carlo(lf.paper_scenario(), runs=40, seed=2, n_jobs=1, disturbance="random")


def test_markdown_has_the_results_and_the_certificate(paper_analysis, study):
    text = report.report_markdown(lf.paper_scenario(), analysis=paper_analysis, studies=[study])
    gamma, lower = paper_analysis.gamma, study.lower_bound
    assert f"**{gamma:.4f} m**" in text
    assert f"| {lower:.4f} m |" in text
    assert f"{100 * (gamma - lower) / gamma:.1f} %" in text
    result = paper_analysis.result
    assert f"{result.lower_gamma:.4f} m" in text and f"{result.nominal_gamma:.4f} m" in text
    for name in result.multipliers:
        assert f"| {name} |" in text
    assert f"| {study.runs} of {study.requested_runs} | {study.seed} |" in text
    assert "| max_delay [s] | 0.5 |" in text and "| bearing_deg [deg] | 45 |" in text
    assert r"| bound | 0.2 | relative dynamic uncertainty \|\|Delta_i\|\|_inf of each" in text
    assert "Note:" not in text


def test_versions_timings_and_the_explanation(paper_analysis, study):
    layout = report.report_layout(lf.paper_scenario(), analysis=paper_analysis, studies=[study])
    text = "\n".join(p.object for p in layout.objects if isinstance(p, pn.pane.Markdown))
    for name in ("numpy", "scipy", "numba", "control", "panel", "holoviews", "bokeh"):
        assert f"| {name} | {metadata.version(name)} |" in text
    assert f"| IQC upper bound | {paper_analysis.elapsed:.1f} s | 1338 s |" in text
    assert "linearized" in text and "only a lower bound" in text and "IQC class" in text


def test_mismatched_or_missing_inputs_are_said(paper_analysis, study):
    other = dataclasses.replace(lf.paper_scenario(), bound=0.1)
    text = report.report_markdown(other, analysis=paper_analysis, studies=[study])
    assert text.count("**Note:**") == 2
    empty = report.report_markdown(lf.paper_scenario())
    assert "| **upper bound** (guaranteed, IQC) | **none** |" in empty
    assert "No analysis." in empty and "No Monte-Carlo study." in empty
    unbounded = dataclasses.replace(paper_analysis, gamma=math.inf)
    text = report.report_markdown(lf.paper_scenario(), analysis=unbounded)
    assert "**none**" in text and "no certificate" in text
    assert "positive semidefinite by construction" not in text


def test_html_is_standalone(tmp_path, paper_analysis, study):
    path = report.save_report(
        tmp_path / "r.html", lf.paper_scenario(), analysis=paper_analysis, studies=[study]
    )
    html = path.read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>")
    assert not re.search(r"""<(script|link)[^>]+(src|href)=["']https?://""", html)
    assert "cdn.holoviz.org" not in html and "cdn.bokeh.org" not in html
    assert f"{paper_analysis.gamma:.4f} m" in html


class _Log(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def test_html_has_no_bokeh_warnings(paper_analysis, study):
    log = _Log()
    logger = logging.getLogger("bokeh")  # Bokeh logs its validation (W-1005 ...) here
    logger.addHandler(log)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            html = report.report_html(lf.paper_scenario(), analysis=paper_analysis, studies=[study])
    finally:
        logger.removeHandler(log)
    assert log.messages == []
    assert "guaranteed bound at T" in html and "worst run" in html


def test_the_remedies_are_said_in_the_words_of_the_interface(paper_analysis, study):
    loose = dataclasses.replace(
        paper_analysis,
        message=f"loose: {advice(Remedy.MORE_EVALUATIONS, Remedy.SHORTER_HORIZON)}",
        remedies=(Remedy.MORE_EVALUATIONS, Remedy.SHORTER_HORIZON),
    )
    text = report.report_markdown(
        lf.paper_scenario(), analysis=loose, studies=[study], interface=Interface.CLI
    )
    assert "loose: raise --max-evaluations (default 600) or shorten the horizon (--horizon)" in (
        text
    )
    assert f"*random:* {study.message}" in text
    plain = report.report_markdown(lf.paper_scenario(), analysis=loose)
    assert f"**{loose.status.value}:** {loose.message}\n" in plain
    assert "raise max_evaluations= or shorten the horizon" in plain


def test_save_report_is_atomic(tmp_path, monkeypatch, paper_analysis):
    target = tmp_path / "r.html"
    target.write_text("old report")
    target.chmod(0o640)
    report.save_report(target, lf.paper_scenario(), analysis=paper_analysis)
    assert target.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert (target.stat().st_mode & 0o777) == 0o640  # the replaced file's permissions
    before = target.read_text(encoding="utf-8")

    def interrupted(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", interrupted)
    with pytest.raises(OSError, match="No space"):
        report.save_report(target, lf.paper_scenario())
    assert target.read_text(encoding="utf-8") == before  # neither truncated nor partial
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]  # no temporary file left


def test_follower_bounds_of_the_wrong_length_are_refused_naming_string():
    from lfexplorer._validation import ArgumentError
    from lfexplorer.report import report_markdown

    scenario = lf.Scenario(vehicles=3)
    with pytest.raises(ArgumentError, match=r"string must hold one bound per follower \(2\)"):
        report_markdown(scenario, string=(0.5,))
    assert "| 2 | 1 | 0.6000 m | 1.2 x |" in report_markdown(scenario, string=(0.5, 0.6))


def test_the_scenario_table_lists_every_vehicle_and_controller_parameter_with_its_meaning():
    scenario = lf.paper_scenario().with_values({"controller.velocity": 0.5})
    table = report._scenario_table(scenario)
    assert "| controller.velocity [rad/(m/s)] | 0.5 | inner velocity loop:" in table
    assert "| vehicle.mass [kg] | 1.023 | vehicle mass, > 0 |" in table
    assert "| vehicle.drag [N/(m/s)^2] | 0.0069 |" in table
    rows = [line for line in table.splitlines() if line.startswith("| vehicle.")]
    assert len(rows) == len(dataclasses.fields(QuadcopterParameters))


def test_the_report_ranks_the_certified_sensitivities():
    import types

    entries = (
        ("k_v", 0.5, 0.475, 0.525, 0.4506, 0.4512, 0.013, "bounded"),
        ("controller.velocity", 0.25, 0.2375, 0.2625, 0.4703, 0.4333, -0.82, "bounded"),
        ("bound", 0.99, 0.9405, None, 0.9, math.nan, math.nan, "bounded"),
    )
    fields = tuple(
        lf.FieldSensitivity(n, n, v, lo, hi, gl, gh, 0.0, e, st, "")
        for n, v, lo, hi, gl, gh, e, st in entries
    )
    result = lf.SensitivityResult(
        None, types.SimpleNamespace(gamma=0.45), fields, 0.05, 1.0, "complete", "3 fields"
    )
    text = report.report_markdown(lf.paper_scenario(), sensitivities=result)
    section = text[text.index("### Which field moves the guarantee") :]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[1].startswith("| controller.velocity [rad/(m/s)] | 0.25 | 0.2375: 0.4703 m |")
    assert "| -0.820 | bounded |" in rows[1]
    assert "outside the model's range" in rows[3]  # b = 0.99: no step above
    assert "a 5 % step either side" in section


@pytest.mark.parametrize(
    ("peak", "expected", "noted"),
    [(0.367, "0.367 N of the 2.5 N margin", False), (3.0, "beyond the margin", True)],
)
def test_the_report_says_where_the_rotor_commands_stand(peak, expected, noted):
    from lfexplorer.formation.actuators import ActuatorPeak  # noqa: PLC0415

    scenario = lf.paper_scenario()
    found = ActuatorPeak(
        peak,
        0.297,
        2.503,
        2.515,
        5.02,
        peak < 2.503,
        lf.Status.BOUNDED,
        "the message",
        1.0,
        None,
        scenario,
    )
    text = report.report_markdown(scenario, actuators=found)
    (row,) = [line for line in text.splitlines() if line.startswith("| rotor commands")]
    assert expected in row
    assert ("**Note:** Rotor commands: the message." in text) is noted
