"""Headless Debian Chromium for the browser tests (Playwright, no downloaded browser)."""

from __future__ import annotations

import re

CHROMIUM = "/usr/bin/chromium"


def launch(playwright):
    """Headless Debian Chromium (no background networking: this machine's network is closed)."""
    return playwright.chromium.launch(
        executable_path=CHROMIUM,
        args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
    )


def open_offline(browser, path, *, console_errors: bool = False):
    """Open the file ``path`` with every http(s) request aborted, until a canvas is drawn.

    Returns ``(page, requests, errors)``: the page, the URLs it tried to fetch, and its
    uncaught errors (and, with ``console_errors``, its console errors), both still growing.
    """
    page = browser.new_page(viewport={"width": 1300, "height": 900})
    requests, errors = [], []

    def block(route):
        requests.append(route.request.url)
        route.abort()

    page.route(re.compile(r"^https?://"), block)
    page.on("pageerror", lambda e: errors.append(str(e)))
    if console_errors:
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(path.as_uri())
    page.locator("canvas").first.wait_for(timeout=60_000)
    return page, requests, errors
