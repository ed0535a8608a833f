"""The dashboard embedded in Jupyter: the notebook executes in a real kernel without error."""

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "dashboard.ipynb"


def test_dashboard_notebook_executes():
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(notebook, timeout=600, kernel_name="python3").execute()
    outputs = [cell.outputs for cell in notebook.cells if cell.cell_type == "code"]
    assert all(not any(o.output_type == "error" for o in out) for out in outputs)
    # The app rendered (a Panel/Bokeh bundle) and the state finished with both bounds.
    shown = outputs[0][-1]["data"]
    assert "application/vnd.holoviews_exec.v0+json" in shown or "text/html" in shown
    summary = outputs[1][-1]["data"]["text/plain"]
    assert "'upper': '" in summary and " m'" in summary and "'consistent': True" in summary
