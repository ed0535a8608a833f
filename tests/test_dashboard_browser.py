"""A real browser on the served app: both plots render, a slider moves the bound, no console
errors. Headless Debian Chromium (/usr/bin/chromium, installed by .ci/run) through Playwright.

The screenshot and the measured timings are written to ``artifacts/``.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _browser import CHROMIUM, launch, open_offline
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"
UPPER = re.compile(r"Upper bound \(guaranteed\)\s*(?:previous )?([0-9.]+) m")
RUNS = re.compile(r"runs\s*(\d+) of (\d+)")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    port = _free_port()
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "panel",
            "serve",
            str(ROOT / "app.py"),
            "--port",
            str(port),
            "--address",
            "127.0.0.1",
            "--allow-websocket-origin",
            f"127.0.0.1:{port}",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            time.sleep(0.2)
    else:
        process.kill()
        pytest.fail("panel serve did not start: " + (process.stdout.read() or ""))
    yield f"http://127.0.0.1:{port}/app"
    process.terminate()
    process.wait(timeout=20)


def _summary(page) -> str:
    # Panel renders the Markdown inside a shadow root; Playwright's CSS locators pierce it.
    table = page.locator(".lf-summary table")
    return table.first.inner_text() if table.count() else ""


def _wait_for(page, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = _summary(page)
        value = predicate(text)
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; summary: {_summary(page)!r}")


def test_dashboard_in_a_real_browser(server):
    assert os.path.exists(CHROMIUM), "Debian chromium is missing: .ci/run installs it"
    ARTIFACTS.mkdir(exist_ok=True)
    errors = []
    with sync_playwright() as playwright:
        browser = launch(playwright)
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server, timeout=60_000)
        page.locator(".lf-summary table").first.wait_for(timeout=60_000)

        first = float(
            _wait_for(page, lambda t: (m := UPPER.search(t)) and m.group(1), 240, "bound")
        )
        _wait_for(page, lambda t: (m := RUNS.search(t)) and m.group(1) == m.group(2), 240, "runs")
        # Both plots are drawn: one Bokeh canvas each (the screenshot shows their content).
        assert page.locator("canvas").count() >= 2
        page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True, timeout=120_000)

        # Move the delay-margin slider (the second) one step to the right with the keyboard:
        # tau_max 0.5 -> 0.55 s changes the bound by a few mm (b by one step changes it by
        # less than the three digits shown, since the delay dominates the bound).
        handle = page.locator(".noUi-handle").nth(1)
        handle.focus()
        moved = time.perf_counter()
        handle.press("ArrowRight")
        bound_seconds = study_seconds = second = None
        restarted = False
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and (bound_seconds is None or study_seconds is None):
            text = _summary(page)
            upper, runs = UPPER.search(text), RUNS.search(text)
            now = time.perf_counter() - moved
            changed = upper and abs(float(upper.group(1)) - first) > 5e-4
            if bound_seconds is None and changed and "computing" not in text:
                bound_seconds, second = now, float(upper.group(1))
            if runs and runs.group(1) != runs.group(2):
                restarted = True  # the new study has begun (its counter was reset)
            if study_seconds is None and restarted and runs and runs.group(1) == runs.group(2):
                study_seconds = now
            time.sleep(0.1)
        assert bound_seconds is not None, f"no new bound; summary: {_summary(page)!r}"
        assert study_seconds is not None, f"the study did not finish; summary: {_summary(page)!r}"
        page.screenshot(
            path=str(ARTIFACTS / "dashboard-after-slider.png"), full_page=True, timeout=120_000
        )
        browser.close()
    (ARTIFACTS / "dashboard-timing.txt").write_text(
        f"first bound {first:.4f} m; after the slider {second:.4f} m\n"
        f"new bound after {bound_seconds:.1f} s, all Monte-Carlo runs after {study_seconds:.1f} s\n"
    )
    print(f"bound {first:.4f} -> {second:.4f} m in {bound_seconds:.1f} s")
    print(f"all runs in {study_seconds:.1f} s")
    assert second != first
    assert not errors, errors


def test_downloaded_report_opens_offline():
    from lfexplorer.dashboard import DashboardState, report_html  # noqa: PLC0415

    state = DashboardState(horizon=10.0, runs=100)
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
