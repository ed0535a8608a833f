"""Benchmark: lf.analyze(lf.paper_scenario()) and a plain Monte-Carlo loop over the reference
simulator for comparison.

Run: ``python benchmarks/bench_paper_scenario.py [--runs 200]``.
Target: the analysis in <= 10 s on a 2-core machine (the paper: 1338 s in MATLAB).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np
from joblib import Parallel, delayed

import lfexplorer as lf
from lfexplorer.formation.uav.reference_members import late_gust_member  # the test's members


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}"
    )
    scenario = lf.paper_scenario()
    start = time.perf_counter()
    analysis = lf.analyze(scenario)
    elapsed = time.perf_counter() - start
    result = analysis.result
    parameters = sum(m * (m + 1) // 2 for m in (X.shape[0] for X in result.multipliers.values()))
    print(f"upper bound            {analysis.gamma:.4f} m ({analysis.status.value})")
    print(f"nominal gain           {result.nominal_gamma:.4f} m")
    starts = ", ".join(f"{g:.4f}" for g in result.start_gammas)
    print(f"optimizer starts       {len(result.start_gammas)} in parallel: {starts} m")
    print(
        f"analysis time          {elapsed:.1f} s  (target 10 s: "
        f"{'ok' if elapsed <= 10 else 'MISSED'}; paper 1338 s, ratio {1338 / elapsed:.0f}x)"
    )
    print(f"extended states        {result.states} (plant {scenario.uncertain_system().states})")
    print(f"multiplier parameters  {parameters} in {len(result.multipliers)} matrices")
    print(
        f"Riccati solves         {result.riccati_solves} over all starts, "
        f"{1e3 * elapsed / result.riccati_solves:.0f} ms wall per solve (all overheads included)"
    )
    start = time.perf_counter()
    deviations = np.array(
        Parallel(n_jobs=2)(delayed(late_gust_member)(scenario, s) for s in range(args.runs))
    )
    mc = time.perf_counter() - start
    worst = float(deviations.max())
    print(
        f"Monte-Carlo (reference solve_ivp simulator, {args.runs} runs, 2 processes): "
        f"largest ||delta_E(T)|| {worst:.4f} m in {mc:.0f} s"
    )
    gap = (analysis.gamma - worst) / analysis.gamma if math.isfinite(analysis.gamma) else math.nan
    print(f"upper >= lower: {analysis.gamma >= worst}; gap (upper - lower) / upper = {gap:.1%}")


if __name__ == "__main__":
    main()
