"""Benchmark: the worst case found and replayed, and the default study's replays.

Run: ``python benchmarks/bench_worst_case.py [--runs 1000] [--formations]``.

On the paper's scenario, in a fresh process: :func:`lfexplorer.worst_case` with its analysis
(the wall time includes the analysis), the replayed nonlinear deviation at T against the
member search's best (nonlinear and linearized) and against the bound; the replay of one run
of a worst-case and of a search study (and those studies' lower bounds, with the check
against the bound). With ``--formations`` the same for a chain of three and a star of three.
Targets (issue 26, 2 cores): replay >= 0.99 x the member search's and >= 0.98 x the bound;
``lf.worst_case`` in <= 20 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import lfexplorer as lf

TARGET_SECONDS = 20.0


def worst(scenario, name: str) -> None:
    began = time.perf_counter()
    found = lf.worst_case(scenario)
    seconds = time.perf_counter() - began
    search = found.search
    of_search = found.nonlinear / search.lower_bound
    of_linear = found.nonlinear / search.linear_lower_bound
    print(
        f"{name}: lf.worst_case {seconds:.1f} s (analysis {found.analysis.elapsed:.1f} s) "
        f"{'ok' if seconds <= TARGET_SECONDS else 'MISSED'}; bound {found.bound:.4f} m; "
        f"replay {found.nonlinear:.4f} m nonlinear, {found.linear:.4f} m linearized"
    )
    print(
        f"  replay / member search's nonlinear best {of_search:.4f}, / its linearized best "
        f"{of_linear:.4f} ({'ok' if min(of_search, of_linear) >= 0.99 else 'MISSED'}); "
        f"replay / bound {found.of_bound:.4f} ({'ok' if found.of_bound >= 0.98 else 'MISSED'}); "
        f"linearized / bound {found.linear / found.bound:.4f}; check {found.check.status}"
    )
    print(f"  {search.evaluations} members scored; delays {np.round(found.member.delays, 4)}")


def studies(scenario, analysis, runs: int) -> None:
    for mode in ("worst-case", "search"):
        study = lf.monte_carlo(
            scenario, runs=runs, seed=0, n_jobs=2, disturbance=mode, analysis=analysis
        )
        began = time.perf_counter()
        shown = study.replay(study.worst_run, bound=analysis.gamma)
        replayed = time.perf_counter() - began
        at = int(np.flatnonzero(study.run_index == study.worst_run)[0])
        difference = abs(shown.final - np.linalg.norm(study.deviation[at]))
        print(
            f"  {mode} study, {runs} runs in {study.elapsed:.1f} s: lower bound "
            f"{study.lower_bound:.4f} m (linearized {study.linear_lower_bound:.4f} m), gap "
            f"{100 * (1 - study.lower_bound / analysis.gamma):.2f} %, "
            f"{study.against(analysis.gamma).status}; replay of run {study.worst_run} in "
            f"{1000 * replayed:.0f} ms, |difference| {difference:.1e} m"
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--formations", action="store_true")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}; load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    cases = [("paper pair", lf.paper_scenario())]
    if args.formations:
        cases += [
            ("chain of 3", lf.Scenario(vehicles=3)),
            ("star of 3", lf.Scenario(vehicles=3, topology="star")),
        ]
    for name, scenario in cases:
        worst(scenario, name)
        studies(scenario, lf.analyze(scenario), args.runs)


if __name__ == "__main__":
    main()
