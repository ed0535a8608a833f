"""Benchmark: the design loop on the paper's scenario, and where the rotor limits bind.

Run: ``python benchmarks/bench_design.py [--budget 120] [--thrust-to-weight 2.0 1.3]
[--polish]``.

For each thrust-to-weight ratio (the rotor limits; 2.0 is the default vehicle), a fresh cache,
then :func:`lfexplorer.design` over the formation gains and the velocity loop from the paper's
values: prints every poll (certified drift, elapsed), the design, its guaranteed rotor-command
peak against the margin, its bound at 1.25 b and 1.25 tau_max, the worst-case Monte-Carlo's
check and the total wall time. With ``--polish`` the design is also analysed cold (its own
optimizer): the re-certified bound's excess over it is printed. Target (issue 25, 2 cores): a
certified drift >= 30 % below 0.4509 m within the constraints in <= 120 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np

import lfexplorer as lf

TARGET_SECONDS = 120.0
TARGET_IMPROVEMENT = 0.30


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=TARGET_SECONDS)
    parser.add_argument("--thrust-to-weight", type=float, nargs="+", default=[2.0])
    parser.add_argument("--runs", type=int, default=400)
    parser.add_argument("--n-jobs", type=int, default=None)
    parser.add_argument("--polish", action="store_true")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}; load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    for ratio in args.thrust_to_weight:
        scenario = lf.paper_scenario().with_values({"vehicle.thrust_to_weight": ratio})
        with tempfile.TemporaryDirectory() as folder:
            started = time.perf_counter()

            def progress(iteration, drift, message, started=started):
                print(f"  {time.perf_counter() - started:6.1f} s  {message}: {drift:.4f} m")

            print(f"thrust-to-weight {ratio:g}:")
            result = lf.design(
                scenario,
                time_budget=args.budget,
                runs=args.runs,
                n_jobs=args.n_jobs,
                cache=lf.ResultCache(folder),
                progress=progress,
                polish=args.polish,
            )
            total = time.perf_counter() - started
            print(f"  {result.message}")
            print(f"  design {result.values}; status {result.status}; feasible {result.feasible}")
            if result.peak is not None:
                print(f"  actuators: {result.peak.message}")
            met = result.improvement >= TARGET_IMPROVEMENT and total <= TARGET_SECONDS
            print(
                f"  {100 * result.improvement:.1f} % below {result.start_drift:.4f} m in "
                f"{total:.1f} s (target >= {100 * TARGET_IMPROVEMENT:g} % in "
                f"<= {TARGET_SECONDS:g} s: {'met' if met and result.feasible else 'MISSED'})"
            )


if __name__ == "__main__":
    main()
