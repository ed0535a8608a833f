"""Benchmark: the Monte-Carlo engine on the paper scenario (issue 4).

Run: ``python benchmarks/bench_monte_carlo.py [--runs 8000]``.
Target: 8000 nonlinear runs (T = 20 s) in <= 30 s on this 2-core machine (the paper: 5053 s).
Prints runs per second, the ratio to the paper, the speed-up from n_jobs = 1 to 2, and the gap
(upper - lower) / upper of the random and the worst-case lower bounds.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import lfexplorer as lf

PAPER_SECONDS, PAPER_RUNS = 5053.0, 8000


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=8000)
    parser.add_argument("--single-runs", type=int, default=2000, help="runs for n_jobs=1")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}"
    )
    scenario = lf.paper_scenario()
    lf.monte_carlo(scenario, runs=50, n_jobs=2, chunk_size=25)  # start the worker processes

    two = lf.monte_carlo(scenario, runs=args.runs, seed=0, n_jobs=2)
    paper_rate = PAPER_RUNS / PAPER_SECONDS
    print(
        f"random gusts, n_jobs=2: {two.runs} runs in {two.elapsed:.1f} s, "
        f"{two.runs_per_second:.0f} runs/s (chunks of {two.chunk_size}); target 30 s for 8000: "
        f"{'ok' if two.elapsed * 8000 / two.runs <= 30 else 'MISSED'}; "
        f"paper {paper_rate:.2f} runs/s, ratio {two.runs_per_second / paper_rate:.0f}x"
    )
    one = lf.monte_carlo(
        scenario, runs=args.single_runs, seed=0, n_jobs=1, chunk_size=two.chunk_size
    )
    print(
        f"random gusts, n_jobs=1: {one.runs} runs in {one.elapsed:.1f} s, "
        f"{one.runs_per_second:.0f} runs/s; speed-up 1 -> 2 jobs: "
        f"{two.runs_per_second / one.runs_per_second:.2f}x"
    )

    start = time.perf_counter()
    analysis = lf.analyze(scenario)
    print(f"upper bound (IQC): {analysis.gamma:.4f} m in {time.perf_counter() - start:.1f} s")
    worst = lf.monte_carlo(
        scenario, runs=args.runs, seed=0, n_jobs=2, disturbance="worst-case", analysis=analysis
    )
    print(
        f"worst-case gusts, n_jobs=2: {worst.runs} runs in {worst.elapsed:.1f} s "
        f"({worst.runs_per_second:.0f} runs/s); by kind: "
        + ", ".join(f"{k} {v:.4f} m" for k, v in worst.lower_bound_by_kind.items())
    )
    for name, result in (("random", two), ("worst-case", worst)):
        gap = (analysis.gamma - result.lower_bound) / analysis.gamma
        ok = "ok" if result.lower_bound <= analysis.gamma else "UPPER BELOW LOWER: BUG"
        print(
            f"{name:>10} lower bound {result.lower_bound:.4f} m (run {result.worst_run}), "
            f"gap {100 * gap:.1f} % ({ok}; paper 4.9 %, aim <= 2 % with worst-case)"
        )


if __name__ == "__main__":
    main()
