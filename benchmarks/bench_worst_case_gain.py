"""Benchmark: worst_case_gain on a random stable 60-state system with two dynamic blocks and one
delay block, T = 20 s, against the ODE-path (scipy solve_ivp) bisection on the same problem.

Run: ``python benchmarks/bench_worst_case_gain.py [--seeds 0 1 2] [--skip-ode]``.
Target: worst_case_gain <= 3 s on a 2-core machine; Hamiltonian/ODE ratio >= 20x.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

import lfexplorer as lf
from lfexplorer.engine.examples import random_uncertain_system
from lfexplorer.engine.extended import ExtendedSystem
from lfexplorer.engine.gamma_search import GammaSearch

HORIZON = 20.0


def bisection_time(system, multipliers, nominal, riccati, tolerance=1e-3):
    extended = ExtendedSystem.build(system, "terminal")
    M = extended.iqc.multiplier(list(multipliers.values()))
    search = GammaSearch(extended, HORIZON, nominal, riccati=riccati)
    with threadpool_limits(limits=1, user_api="blas"):
        start = time.perf_counter()
        evaluation = search.gamma_star(M, None, tolerance=tolerance)
        elapsed = time.perf_counter() - start
    return elapsed, evaluation.upper, search.solves


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-ode", action="store_true")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, numpy {np.__version__}"
    )
    print(
        f"{'seed':>4} {'states':>6} {'nominal':>9} {'bound':>9} {'status':>9} {'time [s]':>9} "
        f"{'solves':>6} {'ms/solve':>8} {'target':>7}"
    )
    results = []
    for seed in args.seeds:
        system = random_uncertain_system(60, seed, bounds=(0.2, 0.2), max_delays=(0.3,))
        times = []
        for _ in range(args.repeats):
            result = lf.worst_case_gain(system, HORIZON)
            times.append(result.elapsed)
        median = statistics.median(times)
        results.append((seed, system, result, median))
        print(
            f"{seed:>4} {result.states:>6} {result.nominal_gamma:>9.5f} {result.gamma:>9.5f} "
            f"{result.status.value[:9]:>9} {median:>9.3f} {result.riccati_solves:>6} "
            f"{1e3 * median / result.riccati_solves:>8.2f} "
            f"{'ok' if median <= 3.0 else 'MISSED':>7}"
        )
    if args.skip_ode:
        return
    print("\nInner bisection on gamma for the final multipliers, same tolerance (1e-3):")
    print(
        f"{'seed':>4} {'hamiltonian [s]':>15} {'ode [s]':>9} {'ratio':>7} {'gamma H':>9} "
        f"{'gamma ODE':>9} {'full analysis, ODE path (est.) [s]':>36}"
    )
    for seed, system, result, median in results[:1]:
        t_h, g_h, _ = bisection_time(
            system, result.multipliers, result.nominal_gamma, "hamiltonian"
        )
        t_o, g_o, solves_o = bisection_time(system, result.multipliers, result.nominal_gamma, "ode")
        estimate = t_o / solves_o * result.riccati_solves
        print(
            f"{seed:>4} {t_h:>15.3f} {t_o:>9.2f} {t_o / t_h:>6.0f}x {g_h:>9.5f} {g_o:>9.5f} "
            f"{estimate:>36.0f}"
        )
        print(
            f"full analysis: {median:.2f} s measured vs ~{estimate:.0f} s estimated on the "
            f"ODE path: {estimate / median:.0f}x"
        )


if __name__ == "__main__":
    main()
