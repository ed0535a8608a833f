"""Random members of the paper's uncertainty set run on the reference simulator.

The same members serve the paper-scenario test and its benchmark: a member drawn from a seed
is a pair of random LTI uncertainties at the bound, a link delay and one late gust, simulated
by :func:`lfexplorer.formation.uav.simulate.simulate` (``solve_ivp``, exact delay), independently
of the batched Monte-Carlo simulator.
"""

from __future__ import annotations

import math

import numpy as np

from ...engine import Realization
from .simulate import Gust, simulate


def random_delta(rng: np.random.Generator, bound: float, order: int = 2, size: int = 4):
    """A random stable ``size x size`` LTI uncertainty with ``||Delta||_inf`` just below
    ``bound`` (peak gain on 2000 log-spaced frequencies in [1e-3, 1e3] rad/s, less 0.1 %).

    Returns
    -------
    Realization
        Poles uniform in [-5, -0.5] rad/s, ``order`` states.
    """
    A = -np.diag(rng.uniform(0.5, 5.0, order))
    B = rng.standard_normal((order, size))
    C = rng.standard_normal((size, order))
    D = rng.standard_normal((size, size)) * 0.3
    omega = np.logspace(-3, 3, 2000)
    responses = C @ np.linalg.solve(1j * omega[:, None, None] * np.eye(order) - A, B) + D
    peak = np.linalg.norm(responses, 2, axis=(1, 2)).max()
    factor = bound / (peak * 1.001)
    return Realization(A, B * factor, C, D * factor)


def late_gust_member(scenario, seed: int, *, window: float = 4.0) -> float:
    """``||delta_E(T)||`` [m] of one random member of ``scenario``'s set.

    Both vehicles get a :func:`random_delta` of order 1 or 2 at the bound, the link a delay
    uniform in ``[0, max_delay]``, the leader a unit-energy gust of random direction, 0.2 to
    1.5 s long, inside the last ``window`` seconds (earlier gusts have mostly died out by T:
    on the paper's scenario, 0.006-0.06 m for gusts anywhere against 0.02-0.13 m for late
    ones, measured on a few seeds). A pair only; about 3 s a member.
    """
    rng = np.random.default_rng(seed)
    deltas = [random_delta(rng, scenario.bound, order=int(rng.integers(1, 3))) for _ in range(2)]
    duration = rng.uniform(0.2, 1.5)
    start = rng.uniform(scenario.horizon - window, scenario.horizon - duration)
    gust = Gust.unit(start, duration, rng.uniform(0.0, 2 * math.pi))
    run = simulate(
        scenario,
        gust,
        delay=rng.uniform(0.0, scenario.max_delay),
        leader_delta=deltas[0],
        follower_delta=deltas[1],
        t_eval=[0.0, scenario.horizon],
        rtol=1e-7,
        atol=1e-9,
    )
    return float(np.linalg.norm(run.deviation[-1]))
