"""Benchmark: exact link delays by time shifts (``delay_model="shift"``) against the targets.

Run: ``python benchmarks/bench_time_shift.py [--skip-chains] [--skip-sweeps] [--cover]``, or
``python benchmarks/bench_time_shift.py --phases [--before REV] [--repeat N]`` for the phase
times alone.

Prints, on this machine:

* with ``--phases``: the paper scenario's phase times (the time before the delay cells: the
  undelayed and the curvature analysis, side by side in two processes or one after the other
  in a daemonic one; the delay cells) and total, cold and warm-started like the dashboard
  after a slider move (``initial_multipliers`` of the scenario before,
  ``max_evaluations=150``, ``starts=1``, in this process and in a daemonic one as the
  dashboard's jobs are), with the cells' Riccati solves and the optimizer at the worst fixed
  delay (the formation's proven gap); with ``--before REV`` the same for
  git revision REV (a temporary worktree), run alternately with this tree's so that both see
  the same load (the machine may be shared: compare only numbers from one run);
* the paper scenario: bound, status, wall time, cells, and the worst member found by the
  member search (linearized loop and nonlinear simulator) — targets: bound <= 0.46 m,
  within 2 % of the worst member, <= 15 s;
* the tau_max sweep 0.1 / 0.25 / 0.4 / 0.5 s and the b sweep 0.18 ... 0.22: monotone?
* chains of 3, 4 and 5: bound, time, worst member, ratio — targets: <= 1.3 x the worst member,
  the chain of five in <= 120 s;
* with ``--cover``: the first release's delay-cover analysis of the paper scenario beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import lfexplorer as lf
from lfexplorer.montecarlo.member_search import search_members


def timed(scenario, **options):
    start = time.perf_counter()
    analysis = lf.analyze(scenario, **options)
    return analysis, time.perf_counter() - start


def verdict(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def monotone(values) -> bool:
    return all(b >= a for a, b in zip(values[:-1], values[1:], strict=True))


def paper(args):
    scenario = lf.paper_scenario()
    analysis, elapsed = timed(scenario)
    cover = analysis.cover
    print(
        f"paper scenario, shift: {analysis.gamma:.4f} m ({analysis.status.value}) in "
        f"{elapsed:.1f} s"
    )
    undelayed, curvature = analysis.undelayed.elapsed, analysis.curvature.elapsed
    print(
        f"  phases: undelayed + curvature {max(undelayed, curvature):.1f} s "
        f"(side by side: {undelayed:.1f} / {curvature:.1f} s), "
        f"cells {cover.elapsed:.1f} s ({cover.solves} piecewise Riccati solves), total "
        f"{elapsed:.1f} s"
    )
    print(
        f"  cells {len(cover.cells)}, worst [{cover.worst_cell.low:.4g}, "
        f"{cover.worst_cell.high:.4g}] s, fixed-delay worst {cover.worst_point.bound:.4f} m at "
        f"{cover.worst_point.delay:.3g} s, cells add {100 * cover.split_cost:.2f} %, curvature "
        f"{cover.curvature:.3f} m/s^2, {analysis.result.riccati_solves} Riccati solves"
    )
    found = search_members(scenario, seed=0)
    linear, nonlinear = found.linear_lower_bound, found.lower_bound
    ratio = analysis.gamma / linear
    print(
        f"  worst member found: {linear:.4f} m linearized, {nonlinear:.4f} m nonlinear "
        f"({found.evaluations} members scored in {found.elapsed:.0f} s)"
    )
    print(
        f"  targets: bound <= 0.46 m {verdict(analysis.gamma <= 0.46)}; bound / worst member "
        f"{ratio:.4f} (aim <= 1.02: {verdict(ratio <= 1.02)}); time <= 15 s "
        f"{verdict(elapsed <= 15)}"
    )
    if args.cover:
        old, old_time = timed(dataclasses.replace(scenario, delay_model="cover"))
        print(
            f"  the delay cover IQC (first release): {old.gamma:.4f} m ({old.status.value}) in "
            f"{old_time:.1f} s; the shift is {100 * (1 - analysis.gamma / old.gamma):.1f} % "
            f"tighter and {old_time / elapsed:.1f}x faster"
        )


def sweeps():
    base = lf.paper_scenario()
    for name, values in (
        ("max_delay", (0.1, 0.25, 0.4, 0.5)),
        ("bound", (0.18, 0.19, 0.2, 0.21, 0.22)),
    ):
        bounds, times = [], []
        for value in values:
            analysis, elapsed = timed(dataclasses.replace(base, **{name: value}))
            bounds.append(analysis.gamma)
            times.append(elapsed)
        rows = ", ".join(
            f"{v:g}: {b:.4f} m ({t:.0f} s)" for v, b, t in zip(values, bounds, times, strict=True)
        )
        print(f"sweep {name}: {rows}; monotone {verdict(monotone(bounds))}")


def chains():
    for vehicles in (3, 4, 5):
        scenario = lf.Scenario(vehicles=vehicles, topology="chain")
        analysis, elapsed = timed(scenario)
        found = search_members(scenario, seed=0, candidates=300, generations=4)
        linear = found.linear_lower_bound
        ratio = analysis.gamma / linear
        limit = 120 if vehicles == 5 else None
        time_note = f", time <= 120 s {verdict(elapsed <= limit)}" if limit else ""
        print(
            f"chain of {vehicles}: {analysis.gamma:.4f} m ({analysis.status.value}) in "
            f"{elapsed:.1f} s, {len(analysis.cells)} cells; worst member {linear:.4f} m "
            f"linearized, {found.lower_bound:.4f} m nonlinear ({found.elapsed:.0f} s); ratio "
            f"{ratio:.3f} (<= 1.3 {verdict(ratio <= 1.3)}){time_note}"
        )


#: The phase measurement, run in a child process against one source tree (public API only,
#: so that an older revision runs it too). Prints one JSON line.
PHASES = r"""
import dataclasses, json, multiprocessing, os, time
import lfexplorer as lf

def phases(analysis, wall, cpu):
    u, c, cover = analysis.undelayed, analysis.curvature, analysis.cover
    optimum = getattr(analysis, "worst_delay_optimum", None)  # absent before it existed
    refine = optimum.elapsed if optimum is not None else 0.0
    return dict(gamma=analysis.gamma, total=wall, cpu=cpu,
                phase1=wall - cover.elapsed - refine, undelayed=u.elapsed,
                curvature=c.elapsed, cover=cover.elapsed, solves=cover.solves,
                points=len(cover.points), refine=refine, gap=analysis.optimality_gap,
                status=str(analysis.status))

def timed(scenario, queue=None, **options):
    wall, cpu = time.perf_counter(), time.process_time()
    analysis = lf.analyze(scenario, **options)
    found = phases(analysis, time.perf_counter() - wall, time.process_time() - cpu)
    if queue is not None:
        queue.put(found)
    return found, analysis

if __name__ == "__main__":
    paper = lf.paper_scenario()
    moved = dataclasses.replace(paper, k_v=0.55)
    cold, analysis = timed(paper)
    warm = dict(initial_multipliers=analysis.result.multipliers, max_evaluations=150, starts=1)
    hot, _ = timed(moved, **warm)
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    child = context.Process(target=timed, args=(moved, queue), kwargs=warm, daemon=True)
    child.start()
    daemon = queue.get()
    child.join()
    print(json.dumps(dict(source=os.path.dirname(os.path.dirname(lf.__file__)), cold=cold,
                          warm=hot, warm_daemon=daemon)))
"""


def run_phases(tree: Path) -> dict:
    """:data:`PHASES` in a child process that imports lfexplorer from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryDirectory() as scratch:
        script = Path(scratch) / "phases.py"
        script.write_text(PHASES)
        done = subprocess.run(
            [sys.executable, str(script)],
            cwd=tree,
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
    return json.loads(done.stdout.strip().splitlines()[-1])


def load() -> str:
    return " / ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"


def print_phases(label: str, found: dict):
    for case in ("cold", "warm", "warm_daemon"):
        p = found[case]
        print(
            f"  {label:>7s} {case:11s}: {p['gamma']:.5f} m ({p['status']}, proven gap "
            f"{100 * p['gap']:.2f} %), total {p['total']:5.1f} s (before the cells "
            f"{p['phase1']:4.1f} s: undelayed {p['undelayed']:.1f} s, curvature "
            f"{p['curvature']:.1f} s; cells {p['cover']:4.1f} s, {p['solves']} solves, "
            f"{p['points']} delays; optimum at the worst delay {p['refine']:.1f} s)"
        )


def phases_main(args):
    here = Path(__file__).resolve().parents[1]
    trees = [("after", here)]
    worktree = None
    if args.before:
        worktree = Path(tempfile.mkdtemp(prefix="lfexplorer-before-"))
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(worktree), args.before],
            cwd=here,
            check=True,
            capture_output=True,
        )
        trees.insert(0, ("before", worktree))
    try:
        for repeat in range(args.repeat):
            for label, tree in trees:
                print(f"run {repeat + 1}, {label} ({tree}), load average {load()}:")
                print_phases(label, run_phases(tree))
    finally:
        if worktree is not None:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(worktree)], cwd=here, check=False
            )


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--skip-chains", action="store_true")
    parser.add_argument("--skip-sweeps", action="store_true")
    parser.add_argument("--cover", action="store_true", help="also time the delay-cover analysis")
    parser.add_argument("--phases", action="store_true", help="only the phase times")
    parser.add_argument("--before", help="with --phases: also time this git revision")
    parser.add_argument("--repeat", type=int, default=1, help="with --phases: runs of each")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}"
    )
    if args.phases:
        phases_main(args)
        return
    paper(args)
    if not args.skip_sweeps:
        sweeps()
    if not args.skip_chains:
        chains()


if __name__ == "__main__":
    main()
