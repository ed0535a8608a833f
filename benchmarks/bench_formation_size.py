"""Benchmark: analysis and Monte-Carlo time against the number of vehicles N = 2 ... 10.

Run: ``python benchmarks/bench_formation_size.py [--max-vehicles 10] [--runs 200]
[--topology chain star V] [--horizon 20] [--max-analysed 10] [--no-members]``.

For each formation it prints the bound, its status and proven gap, the analysis time, the
analysed sub-formation's size (a star is analysed as a pair, see
:meth:`lfexplorer.Scenario.reduced`), the extended states, multiplier parameters, Riccati
solves and time per solve, the worst member found by :func:`lfexplorer.search_members` on the
linearized loop (started from :func:`lfexplorer.extremal_members` of the analysis: members
built from the bound's extremal signal) and the bound's ratio to it, and the Monte-Carlo
time of ``--runs`` random-gust runs of the whole formation (one process), then the growth
exponent ``p`` of ``time ~ N^p`` (least squares in log-log). Targets (issue 24, 2 cores):
every chain bounded within 1.15 x the worst member found, the chain of 8 in <= 60 s, the chain
of 10 in <= 120 s.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

import lfexplorer as lf


def parameters(result) -> int:
    return sum(m * (m + 1) // 2 for m in (X.shape[0] for X in result.multipliers.values()))


def exponent(sizes, times) -> float:
    """p of ``time ~ N^p`` by least squares on logarithms (nan with fewer than two points)."""
    pairs = [(n, t) for n, t in zip(sizes, times, strict=True) if math.isfinite(t) and t > 0]
    if len(pairs) < 2:
        return math.nan
    n, t = np.log(np.array(pairs)).T
    return float(np.polyfit(n, t, 1)[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-vehicles", type=int, default=10)
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--topology", nargs="+", default=["chain"], choices=["chain", "star", "V"])
    parser.add_argument("--horizon", type=float, default=20.0)
    parser.add_argument(
        "--max-analysed", type=int, default=10, help="skip the analysis above this N"
    )
    parser.add_argument(
        "--no-members", action="store_true", help="skip the member search (the ratio column)"
    )
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}; load average "
        f"{os.getloadavg()[0]:.2f} (other processes share the cores)"
    )
    header = (
        f"{'topology':8} {'N':>2} {'bound [m]':>10} {'status':>22} {'analysed':>8} "
        f"{'ext. states':>11} {'params':>6} {'solves':>6} {'ms/solve':>8} {'analysis [s]':>12} "
        f"{'gap':>6} {'member [m]':>10} {'ratio':>6} {'MC [s]':>7} {'MC lower [m]':>12}"
    )
    for topology in args.topology:
        print(f"\nT = {args.horizon:g} s, {args.runs} Monte-Carlo runs (one process)")
        print(header)
        sizes, analysis_times, mc_times = [], [], []
        for N in range(2, args.max_vehicles + 1):
            scenario = lf.Scenario(vehicles=N, topology=topology, horizon=args.horizon)
            load = os.getloadavg()[0]
            started = time.perf_counter()
            study = lf.monte_carlo(scenario, runs=args.runs, seed=0, n_jobs=1, disturbance="random")
            mc = time.perf_counter() - started
            if N <= args.max_analysed:
                analysis = lf.analyze(scenario)
                result = analysis.result
                member = math.nan
                if not args.no_members:
                    starts = lf.extremal_members(analysis)
                    found = lf.search_members(analysis.analysed, seed=0, starts=starts)
                    member = found.linear_lower_bound
                row = (
                    f"{analysis.gamma:10.4f} {analysis.status.value:>22} "
                    f"{analysis.analysed.vehicles:8d} {result.states:11d} "
                    f"{parameters(result):6d} {result.riccati_solves:6d} "
                    f"{1e3 * analysis.elapsed / max(result.riccati_solves, 1):8.0f} "
                    f"{analysis.elapsed:12.1f} {100 * analysis.optimality_gap:5.1f}% "
                    f"{member:10.4f} {analysis.gamma / member:6.3f}"
                )
                analysis_times.append(analysis.elapsed)
                note = "  no non-expansiveness IQC" if not analysis.analysed.nonexpansive else ""
            else:
                row = f"{'-':>10} {'not analysed':>22} {'':8} {'':11} {'':6} {'':6} {'':8} {'':12}"
                analysis_times.append(math.nan)
                note = ""
            sizes.append(N)
            mc_times.append(mc)
            print(
                f"{topology:8} {N:2d} {row} {mc:7.1f} {study.lower_bound:12.4f}  [load {load:.1f}]"
                + note,
                flush=True,
            )
        print(
            f"growth exponent (time ~ N^p): analysis p = {exponent(sizes, analysis_times):.2f}, "
            f"Monte-Carlo p = {exponent(sizes, mc_times):.2f}"
        )
        for n, target in ((8, 60.0), (10, 120.0)):
            if n in sizes and math.isfinite(analysis_times[sizes.index(n)]):
                t = analysis_times[sizes.index(n)]
                verdict = "ok" if t <= target else "MISSED"
                print(f"N = {n} analysed in {t:.1f} s (target {target:.0f} s: {verdict})")


if __name__ == "__main__":
    main()
