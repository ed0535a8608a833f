"""The dashboard's response times in a real browser (headless Chromium), as a user sees them.

Starts ``panel serve app.py --warm`` with an empty cache (or ``--cache DIR``), opens the page
and measures what the page shows (the summary's text, and the runs the plots draw, read from
the legend of Fig. 8):

* page opened -> first bound, -> first 200 runs, -> all runs;
* one step of b (0.20 -> 0.21) and of tau_max (0.50 -> 0.55 s) once the idle server has
  stored those neighbours: seconds until a bound valid for the new values is shown
  (target 2 s), then until its study has its first 200 runs (target 2 s) and all (8 s);
* one step of the speed gain K_v (0.50 -> 0.55), of the separation d_ref (2 -> 2.1 m) and of
  the horizon T (20 -> 21 s): seconds until a bound valid for the new values (a warm start,
  then the exact one; target 10 s), and to 200 runs drawn and to all (targets 2 and 8 s).

Every time counts from the step, each from when the page first shows it.

Run: ``python benchmarks/bench_dashboard.py`` (about 4-6 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _browser import (  # noqa: E402
    HOLDS,
    RUNS,
    bound_for,
    drawn_runs,
    launch,
    start_server,
    watch_until,
)
from playwright.sync_api import sync_playwright  # noqa: E402

from lfexplorer.cache import ResultCache  # noqa: E402
from lfexplorer.dashboard.summary import values_text  # noqa: E402
from lfexplorer.formation.scenario import paper_scenario  # noqa: E402

HANDLES = {"bound": 0, "max_delay": 1, "horizon": 2, "k_v": 3, "separation": 5}


def _drawn(page, count: int | None = None):
    """Whether the summary counts ``count`` runs (None: all the study's) and the plots draw
    them."""

    def done(text):
        found = RUNS.search(text)
        if found is None:
            return False
        wanted = int(found.group(2)) if count is None else count
        return int(found.group(1)) >= wanted and drawn_runs(page) >= wanted

    return done


def _step(page, cache, name: str, value: float, needle: str, *, wait_stored: bool):
    target = dataclasses.replace(paper_scenario(), **{name: value})
    if wait_stored:
        deadline = time.monotonic() + 600
        while not cache.has_analysis(target) and time.monotonic() < deadline:
            time.sleep(0.5)
    handle = page.locator(".noUi-handle").nth(HANDLES[name])
    moved = time.perf_counter()
    handle.press("ArrowRight", timeout=120_000)
    # One polling loop for the three moments, so that runs drawn before the bound is shown
    # count from when they are drawn. Runs count once the cloud was seen reset (fewer than
    # 200 runs) or the new values' bound shown, never the previous cloud (a stored study can
    # replace it faster than the page is polled).
    seen: dict[str, float] = {}
    first_200, every = _drawn(page, 200), _drawn(page)

    def done(text):
        now = time.perf_counter() - moved
        if "bound" not in seen and (found := bound_for(text, needle)) is not None:
            seen["bound"], seen["value"] = now, found
        # The summary names the values of the bound only, so the runs of the new values are
        # those counted after the count was seen reset (or once their bound is shown).
        if "reset" not in seen and not first_200(text):
            seen["reset"] = now
        if ("reset" in seen or "bound" in seen) and "200" not in seen and first_200(text):
            seen["200"] = now
        if "200" in seen and "all" not in seen and every(text):
            seen["all"] = now
        return "bound" in seen and "all" in seen

    watch_until(page, done, 600, f"a bound and all runs for {needle}")
    handle.press("ArrowLeft")  # back to the paper's values (stored: answered at once)
    paper = values_text(paper_scenario())
    watch_until(page, lambda t: (found := HOLDS.search(t)) and found.group(1) == paper, 600, "back")
    return seen["value"], seen["bound"], seen["200"], seen["all"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, help="cache folder (default: a new empty one)")
    args = parser.parse_args()
    cache_dir = args.cache or Path(tempfile.mkdtemp(prefix="lfexplorer-bench-"))
    started = time.perf_counter()
    process, url = start_server(cache_dir, timeout=300)
    print(f"machine: {os.cpu_count()} CPUs; cache {cache_dir}")
    print(f"server listening after {time.perf_counter() - started:.1f} s (--warm)")
    cache = ResultCache(cache_dir)
    try:
        with sync_playwright() as playwright:
            browser = launch(playwright)
            page = browser.new_page(viewport={"width": 1500, "height": 1000})
            opened = time.perf_counter()
            page.goto(url, timeout=120_000)
            first = watch_until(page, lambda t: bound_for(t, "b = 0.2,"), 600, "first bound")
            print(f"first page: bound {first:.4f} m after {time.perf_counter() - opened:.1f} s")
            watch_until(page, _drawn(page, 200), 600, "200 runs drawn")
            print(f"first page: 200 runs after {time.perf_counter() - opened:.1f} s")
            watch_until(page, _drawn(page), 600, "all runs drawn")
            print(f"first page: all runs after {time.perf_counter() - opened:.1f} s")
            rows = []
            for name, value, needle, stored in (
                ("bound", 0.21, "b = 0.21,", True),
                ("max_delay", 0.55, "tau_max = 0.55 s", True),
                ("k_v", 0.55, "K_v = 0.55 1/s", False),
                ("separation", 2.1, "d_ref = 2.1 m", False),
                ("horizon", 21.0, "T = 21 s", False),
            ):
                bound, answered, runs200, total = _step(
                    page, cache, name, value, needle, wait_stored=stored
                )
                rows.append((name, value, bound, answered, runs200, total))
            browser.close()
    finally:
        process.terminate()
        process.wait(timeout=30)
    print()
    print(f"{'step':<18}{'bound [m]':>10}{'bound after':>13}{'200 runs':>10}{'all runs':>10}")
    targets = {"bound": 2.0, "max_delay": 2.0, "k_v": 10.0, "separation": 10.0, "horizon": 10.0}
    for name, value, bound, answered, runs200, total in rows:
        ratio = answered / targets[name]
        print(
            f"{name + ' -> ' + format(value, 'g'):<18}{bound:>10.4f}{answered:>11.1f} s"
            f"{runs200:>8.1f} s{total:>8.1f} s   (bound: {ratio:.2f} x the target "
            f"{targets[name]:g} s)"
        )


if __name__ == "__main__":
    main()
