"""Headless Debian Chromium for the browser tests (Playwright, no downloaded browser)."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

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


ROOT = Path(__file__).resolve().parents[1]
UPPER = re.compile(r"Upper bound \(guaranteed\)\s*([0-9.]+) m")
HOLDS = re.compile(r"the bound holds for\s*(b = [^\n]*)")
RUNS = re.compile(r"runs\s*(\d+) of (\d+)")
IQC_STATE = re.compile(r"IQC analysis\s*(\w+)")
MC_STATE = re.compile(r"Monte-Carlo\s*(\w+),")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start_server(cache_dir, *, timeout: float = 240.0):
    """``panel serve app.py --warm`` with its own cache folder; returns (process, url).

    The server logs to ``cache_dir/server.log`` (:func:`log_text`).
    """
    port = free_port()
    # The server's log goes to a file: a pipe nobody reads would stop the server once full.
    log = open(Path(cache_dir) / "server.log", "w")  # noqa: SIM115 (the server holds it)
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "panel",
            "serve",
            str(ROOT / "app.py"),
            "--warm",
            "--port",
            str(port),
            "--address",
            "127.0.0.1",
            "--allow-websocket-origin",
            f"127.0.0.1:{port}",
        ],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        env={**os.environ, "LFEXPLORER_CACHE": str(cache_dir)},
    )
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return process, f"http://127.0.0.1:{port}/app"
        except OSError:
            time.sleep(0.2)
    process.kill()
    log.close()
    raise RuntimeError("panel serve did not start: " + log_text(cache_dir))


def log_text(cache_dir) -> str:
    """What the server started by :func:`start_server` has logged so far."""
    return (Path(cache_dir) / "server.log").read_text(errors="replace")


def summary_text(page) -> str:
    """The summary table's text (Panel renders Markdown in a shadow root; locators pierce it)."""
    from playwright.sync_api import Error  # noqa: PLC0415

    table = page.locator(".lf-summary table")
    try:
        # The table is replaced on every update: a read that loses it is simply retried.
        return table.first.inner_text(timeout=5_000) if table.count() else ""
    except Error:
        return ""


def watch_until(page, done, timeout: float, what: str, *, check=None, every: float = 0.1):
    """Poll the summary until ``done(text)`` is truthy; ``check(text)`` asserts on each."""
    deadline = time.monotonic() + timeout
    text = ""
    while time.monotonic() < deadline:
        text = summary_text(page)
        if check is not None:
            check(text)
        value = done(text)
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out waiting for {what}; summary: {text!r}")


def bound_for(text: str, needle: str):
    """The bound shown if the summary says it holds for values containing ``needle``."""
    upper, holds = UPPER.search(text), HOLDS.search(text)
    if upper and holds and needle in holds.group(1):
        return float(upper.group(1))
    return None


def finished(text: str) -> bool:
    """Both the bound and the study of the values shown are finished."""
    iqc, mc = IQC_STATE.search(text), MC_STATE.search(text)
    return bool(iqc and mc and iqc.group(1) == "finished" and mc.group(1) == "finished")


#: The legend entry of Fig. 8's band: how many runs the plots draw.
DRAWN = re.compile(r"range of all (\d+) runs")


def legend_texts(page) -> list[str]:
    """The texts of the visible legend entries of every figure on the page (read from the
    Bokeh documents: the legends are drawn on canvases). The call waits while the browser is
    busy applying and painting an update."""
    return page.evaluate(
        """() => {
            const texts = [];
            for (const doc of Bokeh.documents)
                for (const model of doc.all_models)
                    if (model.type === "LegendItem" && model.visible && model.label
                        && model.label.value !== undefined)
                        texts.push(model.label.value);
            return texts;
        }"""
    )


def drawn_runs(page) -> int:
    """How many runs the plots draw (0 before a study has any)."""
    counts = [int(found.group(1)) for text in legend_texts(page) if (found := DRAWN.search(text))]
    return max(counts, default=0)


#: The drawn replay's models: its slider (the one whose view is on the page: a replaced
#: figure's models and views may stay in memory) and the vehicles' source sharing its tag.
_MODELS_JS = """() => {
  for (const doc of Bokeh.documents) {
    for (const slider of doc.all_models) {
      if (slider.name !== 'lf-replay-slider') continue;
      const view = Bokeh.index.find_one(slider);
      if (!view || !view.el.isConnected) continue;
      for (const now of doc.all_models) {
        if (now.name === 'lf-replay-now' && now.tags[0] === slider.tags[0]) return [slider, now];
      }
    }
  }
  return [null, null];
}"""

REPLAY_JS = (
    "() => { const [slider, now] = ("
    + _MODELS_JS
    + """)();
  if (!now || !slider) return null;
  return {x: Array.from(now.data.x), y: Array.from(now.data.y), frame: slider.value,
          last: slider.end};
}"""
)

SCREEN_POINT_JS = """([title, x, y]) => {
  for (const doc of Bokeh.documents) {
    for (const model of doc.all_models) {
      if (!model.title || model.title.text !== title || !model.x_range) continue;
      const view = Bokeh.index.find_one(model);
      if (!view) continue;
      view.canvas_view.el.scrollIntoView({block: 'center'});
      const rect = view.canvas_view.el.getBoundingClientRect();
      return {x: rect.left + view.frame.x_scale.compute(x),
              y: rect.top + view.frame.y_scale.compute(y)};
    }
  }
  return null;
}"""


def replay_state(page):
    """The animated replay's drawn vehicle positions and its slider: ``{"x", "y", "frame",
    "last"}`` (None if the page has no replay)."""
    return page.evaluate(REPLAY_JS)


def play_replay(page, *, seconds: float = 6.0) -> list:
    """Press the replay's Play button and record :func:`replay_state` twice a second for
    ``seconds`` (or until the last frame), then press Pause."""
    seen = [replay_state(page)]
    page.get_by_role("button", name="▶ Play").first.click()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and seen[-1]["frame"] < seen[-1]["last"]:
        time.sleep(0.5)
        seen.append(replay_state(page))
    if seen[-1]["frame"] < seen[-1]["last"]:
        page.get_by_role("button", name="❚❚ Pause").first.click()
    return seen


def scrub_replay(page, frame: int):
    """Move the replay's slider to ``frame`` (as a drag would) and return :func:`replay_state`."""
    page.evaluate(
        "(frame) => { const [slider] = (" + _MODELS_JS + ")(); slider.value = frame; }", frame
    )
    return replay_state(page)


def screen_point(page, title: str, x: float, y: float):
    """Where the data point ``(x, y)`` of the Bokeh figure titled ``title`` is on the page
    (scrolled into view first): ``{"x", "y"}`` in CSS pixels, or None."""
    return page.evaluate(SCREEN_POINT_JS, [title, x, y])
