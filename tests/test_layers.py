"""The core imports no presentation library."""

import subprocess
import sys


def test_core_imports_no_panel_or_plotting():
    code = (
        "import sys, lfexplorer, lfexplorer.analysis, lfexplorer.examples\n"
        "bad = [m for m in ('panel', 'bokeh', 'holoviews', 'matplotlib') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    output = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert output == ""


def test_the_lp_solver_writes_nothing_on_the_c_stdout():
    """HiGHS prints a banner on file descriptor 1 unless told not to before it gets a model
    (``--json`` output would be corrupted); no file descriptor is redirected for it."""
    code = (
        "from lfexplorer._cutting_plane import _IncrementalLP\n"
        "lp = _IncrementalLP(3)\n"
        "lp.highs.run()\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout == ""
