r"""A search for the worst members of the uncertainty set (the lower bound, from below).

Random sampling finds the members near the worst case slowly. Here the members
``(Delta_0 .. Delta_{N-1}, tau_1 .. tau_{N-1})`` are *searched*: each is scored by the exact
worst-gust gain of the linearized loop
(:func:`lfexplorer.montecarlo.linear_worst.member_worst_gusts`, batched over members), a random
population is drawn, and then an evolution strategy mutates the best members — rotations of ``U``,
``V``, the channel gains (kept on the boundary ``||Delta_i||_inf = b``, where worst cases sit), the
poles and the delays — with a shrinking step. The best members are finally run on the nonlinear
simulator with their own worst gusts: each result is a real member driven by a unit-energy gust, so
every number is a lower bound.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .._validation import ArgumentError, ArgumentTypeError, integer_in_range
from ..formation import grid_step, simulate_batch, stable_step
from .linear_worst import HOLD, member_worst_gusts
from .sampling import POLE_RANGE, DeltaSamples, draw_delta_parameters, run_generator

#: Members scored per call of the batched scorer (bounds the memory of one batch).
BATCH = 250


@dataclass(frozen=True, eq=False)
class Member:
    """One member of the set: per-vehicle uncertainties and per-link delays.

    Attributes
    ----------
    deltas : tuple of DeltaParameters
        One per vehicle, the leader's first.
    delays : (N - 1,) ndarray
        tau_k [s].
    """

    deltas: tuple
    delays: np.ndarray


@dataclass(frozen=True, eq=False)
class MemberSearch:
    """Outcome of :func:`search_members`.

    Attributes
    ----------
    members : tuple of Member
        The best members found, best first.
    gains : (k,) ndarray
        Their linearized loop's ``||delta_E(T)||`` [m] for their own worst gust, held constant
        over each simulator step (a lower bound of each member's worst case; the search itself
        scores with gusts held over :data:`~lfexplorer.montecarlo.linear_worst.HOLD`).
    nonlinear : (k,) ndarray
        ``||delta~_E(T)||`` [m] of the nonlinear simulator for the same members and gusts
        (nan if not simulated).
    forces : (k, S, 2) or (k, S, N, 2) ndarray
        Those gusts on the simulator's grid [N] (on every vehicle with ``wind="all"``; the
        Dryden filters' white inputs with ``gust_model="dryden"``).
    evaluations : int
        Members scored.
    history : (generations + 1,) ndarray
        The best gain after the random stage and after each generation [m].
    elapsed : float
        Wall time [s].
    step : float
        The simulator's step of ``forces`` and of the nonlinear runs [s]
        (:func:`~lfexplorer.formation.uav.batch.stable_step` of the kept members).
    """

    members: tuple
    gains: np.ndarray
    nonlinear: np.ndarray
    forces: np.ndarray
    evaluations: int
    history: np.ndarray
    elapsed: float
    step: float = math.nan

    @property
    def linear_lower_bound(self) -> float:
        """The largest gain found on the linearized loop [m]."""
        return float(self.gains.max()) if self.gains.size else math.nan

    @property
    def lower_bound(self) -> float:
        """The largest nonlinear ``||delta~_E(T)||`` of the best members [m]."""
        return float(np.nanmax(self.nonlinear)) if np.any(np.isfinite(self.nonlinear)) else math.nan


def search_members(
    scenario,
    *,
    candidates: int = 500,
    generations: int = 6,
    children: int = 100,
    elite: int = 4,
    keep: int = 8,
    seed: int = 0,
    simulate: bool = True,
    starts=(),
) -> MemberSearch:
    """Search the members of ``scenario``'s uncertainty set for the largest deviation.

    Parameters
    ----------
    scenario : Scenario
    candidates : int
        Random members of the first stage (half with every delay at tau_max).
    generations, children, elite : int
        The evolution strategy: each generation mutates the ``elite`` best members into
        ``children`` new ones (the step shrinks by 0.7 per generation).
    keep : int
        Members returned (and simulated), best first.
    seed : int
        Randomness (the search is reproducible).
    simulate : bool
        Run the kept members on the nonlinear simulator with their worst gusts.
    starts : sequence of Member
        Members scored with the random ones (and mutated like them when among the best), e.g.
        :func:`lfexplorer.extremal_members` of the scenario's analysis: the search's starts
        from the bound's own worst case.
    """
    begin = time.perf_counter()
    model = scenario.linearize()
    members, _, history, evaluations = ranked_members(
        scenario,
        candidates=candidates,
        generations=generations,
        children=children,
        elite=elite,
        keep=keep,
        seed=seed,
        starts=starts,
        model=model,
    )
    # The kept members' gusts on the simulator's own grid: closer to each one's true worst
    # (a fitted member's fast pole may need a shorter step than the studies').
    delays, deltas = member_samples(members, scenario)
    step = stable_step(scenario.horizon, deltas)
    forces, predicted = _gusts(scenario, model, members, step, hold=step)
    nonlinear = np.full(len(members), np.nan)
    if simulate:
        run = simulate_batch(scenario, forces, delays=delays, deltas=deltas, step=step)
        nonlinear = np.linalg.norm(run.final, axis=1)
    return MemberSearch(
        members=members,
        gains=predicted,
        nonlinear=nonlinear,
        forces=forces,
        evaluations=evaluations,
        history=history,
        elapsed=time.perf_counter() - begin,
        step=step,
    )


def ranked_members(
    scenario,
    *,
    candidates: int = 500,
    generations: int = 6,
    children: int = 100,
    elite: int = 4,
    keep: int = 8,
    seed: int = 0,
    starts=(),
    model=None,
) -> tuple[tuple, np.ndarray, np.ndarray, int]:
    """The search of :func:`search_members` without the final gusts and simulation.

    Returns
    -------
    members : tuple of Member
        The ``keep`` best members scored, best first.
    gains : (keep,) ndarray
        Their scores: the linearized loop's ``||delta_E(T)||`` [m] for their own worst gust held
        over :data:`~lfexplorer.montecarlo.linear_worst.HOLD`.
    history : (generations + 1,) ndarray
        The best score after the random stage and after each generation [m].
    evaluations : int
        Members scored.
    """
    candidates = integer_in_range("candidates", candidates, low=1)
    generations = integer_in_range("generations", generations, low=0)
    children = integer_in_range("children", children, low=1)
    elite = integer_in_range("elite", elite, low=1)
    keep = integer_in_range("keep", keep, low=1)
    model = scenario.linearize() if model is None else model
    step = grid_step(scenario.horizon)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2**31,)))
    population = _checked_starts(scenario, starts) + [
        _random_member(scenario, run_generator(seed, r), r % 2 == 0) for r in range(candidates)
    ]
    gains = _score(scenario, model, population, step)
    history = [float(gains.max())]
    sigma = 0.3
    for _ in range(generations):
        best = np.argsort(gains)[::-1][:elite]
        offspring = [
            _mutate(population[best[i % elite]], scenario, sigma, rng) for i in range(children)
        ]
        population += offspring
        gains = np.concatenate([gains, _score(scenario, model, offspring, step)])
        history.append(float(gains.max()))
        sigma *= 0.7
    order = np.argsort(gains)[::-1][:keep]
    members = tuple(population[i] for i in order)
    return members, gains[order], np.array(history), len(population)


def member_samples(members, scenario) -> tuple[np.ndarray, tuple]:
    """``(delays, deltas)`` of ``members`` as the simulators take them: (k, N - 1) link delays
    [s] and N :class:`~lfexplorer.montecarlo.sampling.DeltaSamples` of k runs."""
    return _delays(members), tuple(_deltas(members, scenario))


def _checked_starts(scenario, starts) -> list[Member]:
    """``starts`` as a list after checking each is a member of ``scenario``'s set."""
    members = list(starts)
    links = scenario.vehicles - 1
    for k, member in enumerate(members):
        if not isinstance(member, Member):
            raise ArgumentTypeError(
                "starts", f"starts[{k}] must be a Member; got {type(member).__name__}"
            )
        delays = np.asarray(member.delays, dtype=float)
        if len(member.deltas) != scenario.vehicles or delays.shape != (links,):
            raise ArgumentError(
                "starts",
                f"starts[{k}] must have {scenario.vehicles} uncertainties and {links} delays "
                f"(the scenario's vehicles and links); it has {len(member.deltas)} and "
                f"{delays.size}",
            )
        if np.any(delays < 0) or np.any(delays > scenario.max_delay):
            raise ArgumentError(
                "starts",
                f"starts[{k}]'s delays must lie in [0, {scenario.max_delay:g}] s (tau_max); "
                f"got {np.round(delays, 6).tolist()}",
            )
        norms = [p.norm() for p in member.deltas]
        if max(norms, default=0.0) > scenario.bound * (1 + 1e-9):
            raise ArgumentError(
                "starts",
                f"starts[{k}]'s uncertainties must have ||Delta||_inf <= {scenario.bound:g} "
                f"(b); the largest has {max(norms):g}",
            )
    return members


def _random_member(scenario, rng, at_max: bool) -> Member:
    links = scenario.vehicles - 1
    delays = (
        np.full(links, scenario.max_delay)
        if at_max
        else rng.uniform(0.0, scenario.max_delay, size=links)
    )
    deltas = tuple(draw_delta_parameters(rng, scenario.bound) for _ in range(scenario.vehicles))
    return Member(deltas, delays)


def _rotation(rng, sigma: float) -> np.ndarray:
    skew = rng.normal(size=(4, 4))
    return sla.expm(sigma * (skew - skew.T) / 2)


def _mutate(member: Member, scenario, sigma: float, rng) -> Member:
    bound = scenario.bound
    deltas = []
    for p in member.deltas:
        gains = [
            g + sigma * bound * rng.normal(size=g.shape)
            for g in (p.gain_zero, p.gain_inf, p.static)
        ]
        gains = [np.clip(g, -bound, bound) for g in gains]
        new = dataclasses.replace(
            p,
            U=p.U @ _rotation(rng, sigma),
            V=p.V @ _rotation(rng, sigma),
            gain_zero=gains[0],
            gain_inf=gains[1],
            static=gains[2],
            # Within the draws' range, or as far beyond it as the member already was (a
            # start fitted to a slow phase).
            poles=np.clip(
                p.poles * np.exp(sigma * rng.normal(size=p.poles.shape)),
                np.minimum(POLE_RANGE[0], p.poles),
                np.maximum(POLE_RANGE[1], p.poles),
            ),
        )
        norm = new.norm()
        if norm > 0:  # back onto the boundary ||Delta||_inf = b
            factor = bound / norm
            new = dataclasses.replace(
                new,
                gain_zero=new.gain_zero * factor,
                gain_inf=new.gain_inf * factor,
                static=new.static * factor,
            )
        deltas.append(new)
    tau_max = scenario.max_delay
    delays = np.clip(
        member.delays + sigma * tau_max * rng.normal(size=member.delays.shape), 0, tau_max
    )
    return Member(tuple(deltas), delays)


def _deltas(members, scenario) -> list[DeltaSamples]:
    return [
        DeltaSamples.from_draws([m.deltas[k].realization() for m in members])
        for k in range(scenario.vehicles)
    ]


def _delays(members) -> np.ndarray:
    return np.array([m.delays for m in members], dtype=float)


def _gusts(scenario, model, members, step, hold=HOLD):
    return member_worst_gusts(
        model,
        _deltas(members, scenario),
        _delays(members),
        formation=scenario.formation,
        observed=scenario.observed_follower,
        horizon=scenario.horizon,
        step=step,
        hold=hold,
    )


def _score(scenario, model, members, step) -> np.ndarray:
    gains = []
    for at in range(0, len(members), BATCH):
        gains.append(_gusts(scenario, model, members[at : at + BATCH], step)[1])
    return np.concatenate(gains)
