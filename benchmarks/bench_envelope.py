"""Benchmark: the guaranteed bound on random scenarios across the interfaces' ranges.

Run: ``python benchmarks/bench_envelope.py [--scenarios 10] [--seed 1] [--max-vehicles 4]
[--topology chain star]``.

Each scenario draws every slider field uniformly within the range the interfaces offer
(:data:`lfexplorer.formation.fields.FIELDS`: the gains and the geometry; b, tau_max and T in
the issue's campaign ranges :data:`CAMPAIGN_RANGES`), the
number of vehicles in 2 .. ``--max-vehicles`` and a topology. For each it prints the values,
the bound with its status and time (:func:`lfexplorer.analyze`, which explains a missing bound
by the member search), the worst member found by :func:`lfexplorer.search_members` on the
linearized loop of the analysed path (seed 0, started from :func:`lfexplorer.extremal_members`
of the analysis where it has a bound), the ratio of the two and the nominal loop's
largest eigenvalue real part (positive: unstable without uncertainty), then a summary
against the targets of issue 24: the bound within 1.25 x the worst member found wherever the
members stay finite, and a bound wherever the members stay below a few metres
(``--few-metres``, default 3 m).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

import lfexplorer as lf
from lfexplorer.engine.analysis import UNSTABLE_RATE, nominal_growth_rate
from lfexplorer.formation.fields import FIELDS

#: Target of the bound's ratio to the worst member found (issue 24).
RATIO_TARGET = 1.25
#: The ranges of issue 24's campaign where they are narrower than the sliders' (the others:
#: the sliders' ranges).
CAMPAIGN_RANGES = {"bound": (0.0, 0.45), "max_delay": (0.0, 1.2), "horizon": (5.0, 35.0)}


def random_scenario(rng: np.random.Generator, max_vehicles: int, topologies) -> lf.Scenario:
    """One scenario with every slider field uniform in its range."""
    values = {}
    for name, field in FIELDS.items():
        high = field.high - field.step if field.open_high else field.high
        low, high = CAMPAIGN_RANGES.get(name, (field.low, high))
        values[name] = round(float(rng.uniform(low, high)), 3)
    vehicles = int(rng.integers(2, max_vehicles + 1))
    topology = str(rng.choice(topologies)) if vehicles > 2 else "chain"
    return lf.Scenario(vehicles=vehicles, topology=topology, **values)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--max-vehicles", type=int, default=4)
    parser.add_argument("--topology", nargs="+", default=["chain", "star"])
    parser.add_argument("--few-metres", type=float, default=3.0)
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}; load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    rng = np.random.default_rng(args.seed)
    names = list(FIELDS)
    print(
        f"{'#':>2} {' '.join(f'{n:>11}' for n in names)} {'N':>2} {'topology':>8} "
        f"{'bound [m]':>10} {'status':>24} {'time [s]':>8} {'member [m]':>10} {'ratio':>6} "
        f"{'nominal rate [1/s]':>18}"
    )
    rows = []
    for k in range(args.scenarios):
        scenario = random_scenario(rng, args.max_vehicles, args.topology)
        started = time.perf_counter()
        analysis = lf.analyze(scenario)
        elapsed = time.perf_counter() - started
        starts = lf.extremal_members(analysis)
        member = lf.search_members(analysis.analysed, seed=0, starts=starts).linear_lower_bound
        ratio = analysis.gamma / member if member > 0 else math.nan
        rate, _ = nominal_growth_rate(analysis.analysed.uncertain_system())
        rows.append((analysis.gamma, member, ratio, rate))
        numbers = " ".join(f"{getattr(scenario, n):>11g}" for n in names)
        print(
            f"{k:>2} {numbers} {scenario.vehicles:>2} {scenario.topology:>8} "
            f"{analysis.gamma:>10.4g} {analysis.status.value:>24} {elapsed:>8.1f} "
            f"{member:>10.4g} {ratio:>6.3f} {rate:>18.3g}",
            flush=True,
        )
        if not math.isfinite(analysis.gamma):
            print(f"   {analysis.message}")
    bounded = [r for r in rows if math.isfinite(r[0])]
    tight = [r for r in bounded if r[2] <= RATIO_TARGET]
    missing = [r for r in rows if not math.isfinite(r[0]) and r[1] < args.few_metres]
    unstable = [r for r in rows if not math.isfinite(r[0]) and r[3] > UNSTABLE_RATE]
    print(
        f"\n{len(bounded)} of {len(rows)} scenarios bounded; {len(tight)} of those within "
        f"{RATIO_TARGET} x the worst member found (ratios "
        f"{', '.join(f'{r[2]:.3f}' for r in sorted(bounded, key=lambda r: r[2]))}); "
        f"{len(missing)} without a bound although every member found stays below "
        f"{args.few_metres:g} m; {len(unstable)} without a bound have an unstable nominal loop "
        "(no bound can exist there)"
    )


if __name__ == "__main__":
    main()
