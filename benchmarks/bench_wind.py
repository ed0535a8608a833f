"""The wind on every vehicle against the leader-only wind: bound, worst member found, time.

For the pair, the chain of three and the star of three (its follower 2): the guarantee with
``wind="leader"`` and ``wind="all"``, the member search (started from the bound's extremal
members) with the same wind, and the ratios the issue asks for (bound / worst member found
within 1.05, the time of ``wind="all"`` within 2x that of ``wind="leader"``).

    python benchmarks/bench_wind.py [pair chain3 star3]
"""

from __future__ import annotations

import sys
import time

import lfexplorer as lf
from lfexplorer.montecarlo.extremal_member import search_starts
from lfexplorer.montecarlo.member_search import ranked_members

CASES = {
    "pair": {},
    "chain3": {"vehicles": 3},
    "star3": {"vehicles": 3, "topology": "star"},
}


def measure(name: str, wind: str) -> tuple[float, float, float]:
    scenario = lf.Scenario(wind=wind, **CASES[name])
    began = time.perf_counter()
    analysis = lf.analyze(scenario)
    seconds = time.perf_counter() - began
    _, gains, _, _ = ranked_members(scenario, starts=search_starts(analysis, scenario, seed=0))
    return analysis.gamma, float(gains[0]), seconds


def main(names) -> None:
    print("formation  wind    bound [m]  member [m]  bound/member  analysis [s]")
    for name in names:
        times = {}
        for wind in ("leader", "all"):
            bound, member, seconds = measure(name, wind)
            times[wind] = seconds
            print(
                f"{name:9s}  {wind:6s}  {bound:9.4f}  {member:10.4f}  {bound / member:12.4f}"
                f"  {seconds:12.1f}",
                flush=True,
            )
        print(f"{name:9s}  time all / leader: {times['all'] / times['leader']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:] or list(CASES))
