"""The notebooks execute in a real kernel without error: the dashboard embedded in Jupyter, and,
in quick mode (``LFEXPLORER_QUICK=1``: few runs, a short sweep), the paper's Section IV and the
design sweeps."""

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def _execute(name: str):
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(notebook, timeout=600, kernel_name="python3").execute()
    outputs = [cell.outputs for cell in notebook.cells if cell.cell_type == "code"]
    errors = [o for out in outputs for o in out if o.output_type == "error"]
    assert not errors, errors
    return outputs


def _text(outputs) -> str:
    """Everything the cells printed or showed as plain text."""
    parts = []
    for out in outputs:
        for o in out:
            parts.append(o.get("text", "") + o.get("data", {}).get("text/plain", ""))
    return "\n".join(parts)


def test_dashboard_notebook_executes():
    outputs = _execute("dashboard.ipynb")
    # The app rendered (a Panel/Bokeh bundle) and the state finished with both bounds.
    shown = outputs[0][-1]["data"]
    assert "application/vnd.holoviews_exec.v0+json" in shown or "text/html" in shown
    summary = outputs[1][-1]["data"]["text/plain"]
    assert "'upper': '" in summary and " m'" in summary and "'consistent': True" in summary


@pytest.fixture
def quick(monkeypatch):
    monkeypatch.setenv("LFEXPLORER_QUICK", "1")


def test_paper_notebook_executes_in_quick_mode(quick):
    outputs = _execute("paper_section4.ipynb")
    text = _text(outputs)
    assert "quick mode: True; Monte-Carlo runs: 200" in text
    # a finite bound: "bounded", or "optimizer stopped early" (valid, maybe loose)
    assert re.search(r"upper bound\s+\d+\.\d{4} m\s+\((bounded|optimizer stopped early)\)", text)
    assert "200 of 200 runs" in text
    assert "1338 s" in text and "5053 s for 8000 runs" in text  # the runtime table
    figures = [
        o
        for out in outputs
        for o in out
        if "application/vnd.holoviews_exec.v0+json" in o.get("data", {})
    ]
    assert figures, "Fig. 7 and Fig. 8 were not displayed"
    assert "gap (upper - lower) / upper" in text


def test_sweep_notebook_executes_in_quick_mode(quick):
    outputs = _execute("design_sweeps.ipynb")
    text = _text(outputs)
    assert "quick mode: True; sweep points: 7" in text  # 3 values of b, the paper's for 4 more
    assert "3 analyses in" in text  # ... which is one scenario: cached
    for name in ("bound", "max_delay", "horizon", "k_v", "k_omega"):
        assert name in text
