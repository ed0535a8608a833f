"""Benchmark: the multiplier optimizer's proven optimality gap, its cost, and steady answers.

Run: ``python benchmarks/bench_optimality.py [--skip-cover] [--skip-sweep] [--verify]``.

Prints, on this machine:

* the fast-plant benchmark (LTVTools' LTI-uncertainty demo, induced L2, T = 20 s) with the
  automatic basis (default), pole -1 and pole -10 — target: the default reaches <= 1.22
  (published 1.2168), with the proven gap;
* the paper scenario with the time shift (default): the undelayed loop's gap (target <= 1 %),
  the formation's class lower bound, solves and wall time;
* with the delay cover IQC (``delay_model="cover"``): bound, gap, solves, time;
* the b sweep 0.18 ... 0.22 with the time shift: monotone?
* with ``--verify``: the time the ODE re-check of the paper bound's certificate takes.

Every figure is the analysis's own (``class_lower_bound``, ``optimality_gap``,
``riccati_solves``); times are wall times of the calls.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import lfexplorer as lf
from lfexplorer.engine.examples import FAST_PLANT_PUBLISHED_BOUND, fast_plant_benchmark
from lfexplorer.formation.certificate import verify_formation_certificate


def timed(function, *args, **options):
    start = time.perf_counter()
    value = function(*args, **options)
    return value, time.perf_counter() - start


def verdict(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def gap_text(result) -> str:
    return (
        f"class lower bound {result.class_lower_bound:.5g}, proven gap "
        f"{100 * result.optimality_gap:.2f} %"
    )


def fast_plant():
    print(f"fast plant (published bound {FAST_PLANT_PUBLISHED_BOUND}):")
    for label, pole in (("automatic (default)", None), ("pole -1", -1.0), ("pole -10", -10.0)):
        result, elapsed = timed(
            lf.worst_case_gain, fast_plant_benchmark(basis_pole=pole), 20.0, measure="energy"
        )
        used = sorted({b.basis_pole for b in result.system.blocks})
        print(
            f"  {label:20s} {result.gamma:.4f} ({result.status.value}), {gap_text(result)}, "
            f"poles used {used}, {result.riccati_solves} solves, {elapsed:.1f} s"
        )
        if pole is None:
            print(f"  target <= 1.22: {verdict(result.gamma <= 1.22)}")


def paper_shift(verify: bool):
    analysis, elapsed = timed(lf.analyze, lf.paper_scenario())
    undelayed_gap = 100 * analysis.undelayed.optimality_gap
    print(
        f"paper scenario, shift: {analysis.gamma:.4f} m ({analysis.status.value}) in "
        f"{elapsed:.1f} s, {analysis.result.riccati_solves} solves"
    )
    print(
        f"  undelayed loop: proven within {undelayed_gap:.2f} % of its class optimum (target "
        f"<= 1 %: {verdict(undelayed_gap <= 1.0)}); formation: no multiplier of the class "
        f"certifies less than {analysis.class_lower_bound:.4f} m (gap "
        f"{100 * analysis.optimality_gap:.2f} %: the optimizer on the worst fixed delay's "
        "piecewise system, the exact nominal deviations and the undelayed loop's; target "
        f"<= 1 %: {verdict(analysis.optimality_gap <= 0.01)})"
    )
    if verify:
        with tempfile.TemporaryDirectory() as folder:
            path = analysis.save_certificate(Path(folder) / "paper.json")
            verification, seconds = timed(verify_formation_certificate, path)
        print(
            f"  certificate ({path.stat().st_size // 1024} kB, kind delay-cells): "
            f"{verification.verdict.value} after {seconds:.0f} s of ODE re-checks"
        )


def paper_cover():
    analysis, elapsed = timed(lf.analyze, lf.Scenario(delay_model="cover"))
    print(
        f"paper scenario, delay cover IQC: {analysis.gamma:.4f} m ({analysis.status.value}), "
        f"{gap_text(analysis.result)}, {analysis.result.riccati_solves} solves, {elapsed:.1f} s"
    )


def sweep():
    values = []
    for bound in (0.18, 0.19, 0.20, 0.21, 0.22):
        analysis, elapsed = timed(lf.analyze, lf.Scenario(bound=bound))
        values.append(analysis.gamma)
        print(
            f"  b = {bound:.2f}: {analysis.gamma:.4f} m ({analysis.status.value}, class lower "
            f"bound {analysis.class_lower_bound:.4f} m) in {elapsed:.1f} s"
        )
    steady = bool(np.all(np.diff(values) >= 0))
    print(f"  b sweep monotone: {verdict(steady)}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-cover", action="store_true")
    parser.add_argument("--skip-sweep", action="store_true")
    parser.add_argument("--verify", action="store_true", help="re-check the paper certificate")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    fast_plant()
    paper_shift(args.verify)
    if not args.skip_cover:
        paper_cover()
    if not args.skip_sweep:
        print("b sweep, time shift:")
        sweep()


if __name__ == "__main__":
    main()
