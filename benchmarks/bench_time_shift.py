"""Benchmark: exact link delays by time shifts (``delay_model="shift"``) against the targets.

Run: ``python benchmarks/bench_time_shift.py [--skip-chains] [--skip-sweeps] [--cover]``.

Prints, on this machine:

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
import os
import platform
import time

import numpy as np

import lfexplorer as lf
from lfexplorer.uav.member_search import search_members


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


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--skip-chains", action="store_true")
    parser.add_argument("--skip-sweeps", action="store_true")
    parser.add_argument("--cover", action="store_true", help="also time the delay-cover analysis")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}"
    )
    paper(args)
    if not args.skip_sweeps:
        sweeps()
    if not args.skip_chains:
        chains()


if __name__ == "__main__":
    main()
