"""Benchmark: certified sensitivities of the paper's scenario over every numeric field.

Run: ``python benchmarks/bench_sensitivity.py [--step 0.05] [--n-jobs 2] [--check 3]``.

Prints the machine, the time of the base analysis and of the neighbours (a fresh cache each,
so nothing is read), every field's certified bounds a step below and above, its elasticity
``d ln gamma / d ln p`` and status, ranked. With ``--check K`` the K fields of largest
elasticity are analysed again cold at both neighbours (their own optimizer, their own
multipliers), and the warm bounds' excess over the cold ones and the elasticity's error are
printed: the warm start's price. Target (issue 25, 2 cores): all fields in <= 30 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np

import lfexplorer as lf
from lfexplorer.cache import ResultCache

TARGET_SECONDS = 30.0


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=float, default=0.05)
    parser.add_argument("--n-jobs", type=int, default=None)
    parser.add_argument("--check", type=int, default=0, help="fields re-analysed cold")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}; load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    scenario = lf.paper_scenario()
    with tempfile.TemporaryDirectory() as folder:
        cache = ResultCache(folder)
        started = time.perf_counter()
        base = cache.analysis(scenario)
        base_seconds = time.perf_counter() - started
        result = lf.sensitivity(scenario, step=args.step, n_jobs=args.n_jobs, cache=cache)
        total = time.perf_counter() - started
        print(f"base analysis {base.gamma:.4f} m ({base.status.value}) in {base_seconds:.1f} s")
        print(result.message)
        width = max(len(f.name) for f in result.fields)
        print(
            f"{'field':<{width}} {'value':>9} {'below [m]':>9} {'above [m]':>9} "
            f"{'elasticity':>10}  status"
        )
        for f in result.ranked():
            print(
                f"{f.name:<{width}} {f.value:>9.4g} {f.bound_below:>9.4f} {f.bound_above:>9.4f} "
                f"{f.elasticity:>+10.3f}  {f.status}"
            )
        print(
            f"all {len(result.fields)} fields with the base analysis: {total:.1f} s "
            f"(target {TARGET_SECONDS:g} s: {'met' if total <= TARGET_SECONDS else 'MISSED'}); "
            f"the neighbours (base read from the cache) {result.elapsed:.1f} s"
        )
        for f in [f for f in result.ranked() if f.status == "bounded"][: args.check]:
            cold = [
                cache.analysis(scenario.with_values({f.name: v})).gamma for v in (f.below, f.above)
            ]
            elasticity = (cold[1] - cold[0]) / (f.above - f.below) * f.value / base.gamma
            print(
                f"cold check {f.name}: warm/cold below {f.bound_below / cold[0]:.4f}, above "
                f"{f.bound_above / cold[1]:.4f}; elasticity warm {f.elasticity:+.4f} cold "
                f"{elasticity:+.4f}"
            )


if __name__ == "__main__":
    main()
