"""A real browser on the served app (``panel serve app.py --warm``, its own empty cache):
the page, a b step and a gain step, asserting on what is shown. Headless Debian Chromium
(/usr/bin/chromium, installed by .ci/run) through Playwright.

Screenshots and the measured timings are written to ``artifacts/`` (the timing targets are
measured by ``benchmarks/bench_dashboard.py``, not asserted here).
"""

from __future__ import annotations

import dataclasses
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from _browser import (
    CHROMIUM,
    IQC_STATE,
    UPPER,
    bound_for,
    finished,
    launch,
    log_text,
    open_offline,
    play_replay,
    screen_point,
    scrub_replay,
    start_server,
    watch_until,
)
from playwright.sync_api import sync_playwright

from lfexplorer.cache import ResultCache
from lfexplorer.formation.scenario import paper_scenario

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    cache_dir = tmp_path_factory.mktemp("server-cache")
    process, url = start_server(cache_dir)
    yield url, ResultCache(cache_dir)
    process.terminate()
    process.wait(timeout=60)
    # What the sessions did and when (restarts, bounds and studies shown), for the record.
    events = [line for line in log_text(cache_dir).splitlines() if "lfexplorer." in line]
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "dashboard-server-events.txt").write_text("\n".join(events) + "\n")
    print("\n".join(events))


def _never_cancelled(text: str):
    assert "cancelled" not in text, f"a running study must not read 'cancelled': {text!r}"


def test_dashboard_in_a_real_browser(server):
    url, cache = server
    assert os.path.exists(CHROMIUM), "Debian chromium is missing: .ci/run installs it"
    ARTIFACTS.mkdir(exist_ok=True)
    errors, timings = [], []
    with sync_playwright() as playwright:
        browser = launch(playwright)
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        opened = time.perf_counter()
        page.goto(url, timeout=60_000)
        page.locator(".lf-summary table").first.wait_for(timeout=60_000)
        first = watch_until(
            page, lambda t: bound_for(t, "b = 0.2,"), 300, "the first bound", check=_never_cancelled
        )
        watch_until(page, finished, 300, "bound and study", check=_never_cancelled)
        ready = time.perf_counter() - opened
        timings.append(f"page opened -> bound and study finished: {ready:.1f} s")
        # Both plots are drawn: one Bokeh canvas each (the screenshot shows their content).
        assert page.locator("canvas").count() >= 2
        page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True, timeout=120_000)

        # The b step, once the idle server has stored the neighbour b = 0.21.
        paper = paper_scenario()
        up = dataclasses.replace(paper, bound=0.21)
        deadline = time.monotonic() + 300
        while not cache.has_analysis(up) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert cache.has_analysis(up), "the idle server did not analyse the neighbour b = 0.21"
        handles = page.locator(".noUi-handle")
        moved = time.perf_counter()
        handles.nth(0).press("ArrowRight", timeout=120_000)
        stepped = watch_until(
            page,
            lambda t: bound_for(t, "b = 0.21,"),
            60,
            "a bound for b = 0.21",
            check=_never_cancelled,
        )
        answered = time.perf_counter() - moved
        timings.append(f"b 0.20 -> 0.21: a bound valid for b = 0.21 after {answered:.1f} s")
        assert stepped == pytest.approx(cache.cached_analysis(up).gamma, abs=6e-4)
        watch_until(page, finished, 300, "the b step's study", check=_never_cancelled)

        # A gain step: no nested set, the exact analysis runs (the page says so meanwhile).
        moved = time.perf_counter()
        handles.nth(3).press("ArrowRight", timeout=120_000)
        states = set()

        def record(text):
            _never_cancelled(text)
            if (m := IQC_STATE.search(text)) is not None and "K_v = 0.55" not in text:
                states.add(m.group(1))
            if "K_v = 0.55" not in text and UPPER.search(text) and "running" in text:
                raise AssertionError(f"a bound of other values is shown while running: {text!r}")

        gain = watch_until(
            page,
            lambda t: bound_for(t, "K_v = 0.55 1/s"),
            300,
            "a bound for K_v = 0.55",
            check=record,
        )
        waited = time.perf_counter() - moved
        timings.append(f"K_v 0.50 -> 0.55: a bound valid for K_v = 0.55 after {waited:.1f} s")
        watch_until(page, finished, 300, "the gain step's study", check=_never_cancelled)
        page.screenshot(
            path=str(ARTIFACTS / "dashboard-after-slider.png"), full_page=True, timeout=120_000
        )
        browser.close()
    (ARTIFACTS / "dashboard-timing.txt").write_text("\n".join(timings) + "\n")
    print("\n".join(timings))
    # Three digits cannot tell 0.4509 from 0.4514 m; the exact values are in the cache.
    assert stepped > 0 and gain > 0 and first > 0
    assert not errors, errors


def test_downloaded_report_opens_offline(tmp_path):
    from lfexplorer.dashboard import DashboardState, report_html  # noqa: PLC0415

    state = DashboardState(horizon=10.0, runs=100, cache=ResultCache(tmp_path), prefetch=False)
    try:
        assert state.wait(300)
        html = report_html(state)
    finally:
        state.close()
    assert "lfexplorer report" in html and "upper bound" in html
    assert not re.search(r"<script[^>]+src=\"https?://", html), "the report must be standalone"
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "report.html"
    path.write_text(html, encoding="utf-8")
    with sync_playwright() as playwright:
        browser = launch(playwright)
        page, requests, errors = open_offline(browser, path)
        assert page.locator("canvas").count() >= 2
        page.screenshot(path=str(ARTIFACTS / "report.png"), full_page=True, timeout=120_000)
        browser.close()
    assert not requests, requests
    assert not errors, errors


def test_the_worst_case_plays_and_a_click_in_fig_7_replays_that_run(server):
    """The worst-case view shows the worst member found, its animation plays (the drawn
    vehicles move, frame after frame), and a click on a run in Fig. 7 replays that run."""
    url, cache = server
    # Stored beforehand (the state's own search in its child process is tested without a
    # browser): the page shows it once the study has finished.
    paper = paper_scenario()
    cache.worst_case(paper, analysis=cache.analysis(paper))
    with sync_playwright() as playwright:
        browser = launch(playwright)
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url, timeout=60_000)
        page.locator(".lf-summary table").first.wait_for(timeout=60_000)
        watch_until(page, finished, 300, "bound and study", check=_never_cancelled)
        text = page.locator(".lf-replay-text p").first
        deadline = time.monotonic() + 240
        while "worst member found by" not in text.inner_text() and time.monotonic() < deadline:
            time.sleep(0.5)
        assert "worst member found by" in text.inner_text()
        seen = play_replay(page)
        frames = [s["frame"] for s in seen]
        assert frames == sorted(frames) and len(set(frames)) >= 4, frames  # frame by frame
        start, end = seen[0], scrub_replay(page, seen[0]["last"])
        assert end["frame"] == end["last"]
        moved = np.abs(np.subtract(start["x"] + start["y"], end["x"] + end["y"])).max()
        assert moved > 0.05, (start, end)  # metres: the vehicles were drawn elsewhere
        page.screenshot(path=str(ARTIFACTS / "dashboard-worst-case.png"), full_page=True)

        # A click on an isolated run of Fig. 7 replays that run.
        study = cache.cached_study(paper, runs=1000, seed=0)
        points = study.deviation
        gaps = np.linalg.norm(points[:, None] - points[None], axis=2)
        np.fill_diagonal(gaps, np.inf)
        pick = int(np.argmax(gaps.min(axis=1)))
        run = int(study.run_index[pick])
        where = screen_point(page, "Deviation from the formation point at T", *points[pick])
        assert where is not None
        page.mouse.click(where["x"], where["y"])
        deadline = time.monotonic() + 30
        while f"Run {run} of the study" not in text.inner_text() and time.monotonic() < deadline:
            time.sleep(0.3)
        assert f"Run {run} of the study" in text.inner_text(), text.inner_text()
        browser.close()
    assert not errors, errors
