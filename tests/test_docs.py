"""The documentation builds with Sphinx without a single warning, and needs no network."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

pytest.importorskip("sphinx")
pytest.importorskip("numpydoc")
pytest.importorskip("myst_nb")


@pytest.mark.slow
def test_docs_build_without_warnings(tmp_path):
    html, warnings = tmp_path / "html", tmp_path / "warnings.txt"
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
    command += ["-d", str(tmp_path / "doctrees"), "-w", str(warnings), str(DOCS), str(html)]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    logged = warnings.read_text() if warnings.exists() else ""
    assert done.returncode == 0, (
        f"sphinx exited with {done.returncode}; its warnings:\n{logged}\n{done.stderr[-4000:]}"
    )
    assert not logged.strip(), f"sphinx warned:\n{logged}"

    pages = ["index", "getting-started", "concepts/time-shift", "benchmarks"]
    pages += ["_generated/api/lfexplorer", "_generated/notebooks/paper_section4"]
    for page in pages:
        assert (html / f"{page}.html").is_file(), f"{page}.html was not built"

    api = (html / "_generated/api/lfexplorer.html").read_text()
    assert 'id="lfexplorer.analyze"' in api and "Parameters" in api
    assert "<math" in (html / "concepts/iqcs.html").read_text(), "no MathML in the IQC page"

    remote = re.compile(r"""<(?:script|link|img)[^>]+(?:src|href)=["'](?:https?:)?//""")
    for page in html.rglob("*.html"):
        found = remote.search(page.read_text())
        assert found is None, f"{page.relative_to(html)} loads {found.group(0)} from the network"
