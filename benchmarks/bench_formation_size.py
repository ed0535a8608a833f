"""Benchmark: analysis and Monte-Carlo time against the number of vehicles N = 2 ... 8.

Run: ``python benchmarks/bench_formation_size.py [--max-vehicles 8] [--runs 200]
[--topology chain star] [--horizon 20] [--max-analysed 8]``.

For each formation it prints the bound, the analysis time, the analysed sub-formation's size
(a star is analysed as a pair, see :meth:`lfexplorer.Scenario.reduced`), the extended states,
multiplier parameters, Riccati solves and time per solve, and the Monte-Carlo time of
``--runs`` random-gust runs of the whole formation (one process), then the growth exponent
``p`` of ``time ~ N^p`` (least squares in log-log). Target: N = 5 analysed in
<= 60 s on this 2-core machine.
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
    parser.add_argument("--max-vehicles", type=int, default=8)
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--topology", nargs="+", default=["chain"], choices=["chain", "star"])
    parser.add_argument("--horizon", type=float, default=20.0)
    parser.add_argument(
        "--max-analysed", type=int, default=8, help="skip the analysis above this N"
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
        f"{'MC [s]':>7} {'MC lower [m]':>12}"
    )
    for topology in args.topology:
        print(f"\nT = {args.horizon:g} s, {args.runs} Monte-Carlo runs (one process)")
        print(header)
        sizes, analysis_times, mc_times = [], [], []
        for N in range(2, args.max_vehicles + 1):
            scenario = lf.Scenario(vehicles=N, topology=topology, horizon=args.horizon)
            load = os.getloadavg()[0]
            started = time.perf_counter()
            study = lf.monte_carlo(scenario, runs=args.runs, seed=0, n_jobs=1)
            mc = time.perf_counter() - started
            if N <= args.max_analysed:
                analysis = lf.analyze(scenario)
                result = analysis.result
                row = (
                    f"{analysis.gamma:10.4f} {analysis.status.value:>22} "
                    f"{analysis.analysed.vehicles:8d} {result.states:11d} "
                    f"{parameters(result):6d} {result.riccati_solves:6d} "
                    f"{1e3 * analysis.elapsed / max(result.riccati_solves, 1):8.0f} "
                    f"{analysis.elapsed:12.1f}"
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
        if 5 in sizes and math.isfinite(analysis_times[sizes.index(5)]):
            t5 = analysis_times[sizes.index(5)]
            print(f"N = 5 analysed in {t5:.1f} s (target 60 s: {'ok' if t5 <= 60 else 'MISSED'})")


if __name__ == "__main__":
    main()
