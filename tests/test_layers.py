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
