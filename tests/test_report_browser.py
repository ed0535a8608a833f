"""The report written by ``lfexplorer report`` opens in headless Chromium with every network
request blocked, and both figures are drawn. Debian's /usr/bin/chromium (installed by .ci/run)
through Playwright; the screenshot is written to ``artifacts/``."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from _browser import CHROMIUM, launch, open_offline, play_replay, scrub_replay
from playwright.sync_api import sync_playwright

from lfexplorer import cli
from lfexplorer.__main__ import main
from lfexplorer.cli import commands as cli_commands
from lfexplorer.plots import RUN_COLOR, UPPER_COLOR

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"

#: Per canvas: size, painted pixels, and pixels of the given colours (within 30 per channel).
COLOURS_JS = """(canvas, colours) => {
  const context = canvas.getContext('2d');
  if (!context || !canvas.width || !canvas.height) return null;
  const data = context.getImageData(0, 0, canvas.width, canvas.height).data;
  const counts = colours.map(() => 0);
  let ink = 0;
  for (let i = 0; i < data.length; i += 4) {
    if (data[i + 3] === 0) continue;
    ink++;
    colours.forEach((c, k) => {
      if (Math.abs(data[i] - c[0]) < 30 && Math.abs(data[i + 1] - c[1]) < 30
          && Math.abs(data[i + 2] - c[2]) < 30) counts[k]++;
    });
  }
  return {width: canvas.width, height: canvas.height, ink: ink, counts: counts};
}"""


def _rgb(colour: str) -> list[int]:
    return [int(colour[i : i + 2], 16) for i in (1, 3, 5)]


@pytest.fixture
def cached_analysis(monkeypatch, paper_analysis):
    def analyze(scenario, *, starts):
        assert scenario == paper_analysis.scenario
        return paper_analysis

    monkeypatch.setattr(cli_commands, "analyze", analyze)


def test_cli_report_opens_offline_with_both_figures(tmp_path, capsys, cached_analysis):
    assert os.path.exists(CHROMIUM), "Debian chromium is missing: .ci/run installs it"
    path = tmp_path / "report.html"
    argv = ["report", "-o", str(path), "--runs", "40", "--disturbance", "both", "--jobs", "1"]
    assert main([*argv, "--json"]) == cli.EXIT_OK
    record = json.loads(capsys.readouterr().out)
    assert record["output"] == str(path)
    html = path.read_text(encoding="utf-8")
    assert not re.search(r"""<(script|link)[^>]+(src|href)=["']https?://""", html), (
        "the report must be standalone"
    )
    for study in record["monte_carlo"]:
        assert f"{study['lower_bound_m']:.4f} m" in html

    with sync_playwright() as playwright:
        browser = launch(playwright)
        page, requests, errors = open_offline(browser, path, console_errors=True)
        page.wait_for_timeout(500)  # let Bokeh paint
        colours = [_rgb(UPPER_COLOR), _rgb(RUN_COLOR)]
        found = page.locator("canvas")
        canvases = [found.nth(i).evaluate(COLOURS_JS, colours) for i in range(found.count())]
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "cli-report.png"), full_page=True, timeout=120_000)
        # The worst run's replay plays offline: frame after frame, the vehicles drawn elsewhere.
        seen = play_replay(page)
        end = scrub_replay(page, seen[0]["last"])
        browser.close()
    frames = [s["frame"] for s in seen]
    assert frames == sorted(frames) and len(set(frames)) >= 4, frames
    start = seen[0]
    assert end["frame"] == end["last"]
    assert np.abs(np.subtract(start["x"] + start["y"], end["x"] + end["y"])).max() > 0.02
    assert not requests, requests
    assert not errors, errors
    figures = [c for c in canvases if c and c["width"] > 200 and c["height"] > 200 and c["ink"]]
    # Four figures draw the upper bound in red beside grey: Fig. 7 (circle), Fig. 8 (line),
    # the bound against the delay (its cells) and the replay's plan view (its circle).
    drawn = [c for c in figures if c["counts"][0] > 100 and c["counts"][1] > 100]
    assert len(drawn) == 4, canvases
