r"""Members of the uncertainty set built from a bound's extremal signals (a start for the search).

Just below a certified bound the piecewise Riccati equation of the worst fixed delay escapes,
and its extremal signal (:mod:`lfexplorer.engine.worstcase`) is what the IQC class treats as
the worst case: each vehicle's rotor uncertainty sees ``v_i(t)`` and answers ``w_i(t)``. A real
member that answers like that at the signal's dominant frequency ``omega`` is built the way
MATLAB's ``wcgain`` builds its worst-case perturbation: a matrix ``b Q``, ``Q`` unitary with
``Q v_i(j omega) / |v_i| = w_i(j omega) / |w_i|``, realized as ``U diag(delta_k(j omega)) V^T``
with ``U``, ``V`` orthogonal and first-order all-pass (or static) channels of gain ``b``, which
the member search's family holds (:class:`~lfexplorer.montecarlo.sampling.DeltaParameters`):
``||Delta||_inf = b`` exactly. The member search then refines these members
(:func:`lfexplorer.search_members` with ``starts=``); each is scored by its own exact worst gust,
so whatever they reach is a lower bound.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import least_squares

from ..engine import PiecewiseExtended, PiecewiseSearch
from ..formation import MAX_ORDER, mixer, shifted_formation
from .member_search import Member
from .sampling import CHANNELS, DeltaParameters

#: Frequencies [rad/s] at which the extremal signals' spectra are compared (log-spaced).
FREQUENCIES = np.geomspace(0.05, 40.0, 240)
#: Candidate frequencies per member family: the strongest peaks of the signals' spectra.
PEAKS = 3
#: Range of the fitted channels' poles [rad/s] (wider than the random draws' POLE_RANGE: a
#: phase at a low frequency needs a slow pole).
FITTED_POLES = (1e-3, 1e3)
#: Parameters of one rotation (the strict upper triangle of a skew matrix).
_SKEW = CHANNELS * (CHANNELS - 1) // 2
#: Restarts of the unitary fit (each from a random rotation pair).
FIT_RESTARTS = 3


def extremal_members(analysis, *, seed: int = 0) -> tuple[Member, ...]:
    """Members of ``analysis.analysed``'s set built from the extremal signal of its bound.

    Parameters
    ----------
    analysis : FormationAnalysis
        A bounded analysis with the time shift (its worst fixed delay's multipliers are used).
    seed : int
        Randomness of the unitary fits' restarts.

    Returns
    -------
    tuple of Member
        Empty where the analysis has no bound or no extremal signal could be drawn. Otherwise
        members with the observed link at the worst fixed delay (the other links at 0 and at
        tau_max), for the strongest frequencies of the signals, one frequency for all vehicles
        and each vehicle at its own.
    """
    signals = extremal_signals(analysis)
    if signals is None:
        return ()
    t, v, w = signals
    scenario = analysis.analysed
    delay = analysis.cover.worst_point.delay if analysis.cover is not None else 0.0
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2**30,)))
    spectra_v = [_spectrum(t, vi) for vi in v]
    spectra_w = [_spectrum(t, wi) for wi in w]
    power = [np.sum(np.abs(W) ** 2, axis=1) for W in spectra_w]
    common = _peaks(np.sum(power, axis=0))
    choices = [[k] * len(v) for k in common]
    choices.append([_peaks(p)[0] for p in power])  # each vehicle at its own strongest
    links = scenario.vehicles - 1
    members, fitted = [], {}
    for chosen in choices:
        for i, k in enumerate(chosen):
            if (i, k) not in fitted:
                fitted[i, k] = phase_matched_delta(
                    spectra_v[i][k], spectra_w[i][k], FREQUENCIES[k], scenario.bound, rng
                )
        deltas = tuple(fitted[i, k] for i, k in enumerate(chosen))
        for upstream in (0.0, scenario.max_delay):
            delays = np.full(links, upstream)
            delays[-1] = delay
            members.append(Member(deltas, delays))
    return tuple(members)


def extremal_signals(analysis):
    """``(t, v, w)``: the extremal signal just below the bound of ``analysis`` at its worst
    fixed delay on a uniform grid ``t`` (K,) [s], and each rotor uncertainty's input ``v[i]``
    and output ``w[i]`` (K, 4) (zero where its IQC is not integrated); None without one."""
    if not math.isfinite(analysis.gamma) or analysis.delay_model != "shift":
        return None
    shifted = shifted_formation(analysis.analysed)
    cover, undelayed = analysis.cover, analysis.undelayed
    point = None if cover is None else cover.worst_point
    delay = 0.0 if point is None else point.delay
    bound = undelayed.gamma if point is None else point.bound
    system = shifted.piecewise_at(delay).without_trivial_blocks()
    extended = PiecewiseExtended.build(system, "terminal")
    if delay > 0 and cover.multipliers is not None:
        matrices = list(cover.multipliers)
    else:  # delay 0, or the cover kept the undelayed analysis's multipliers
        matrices = [undelayed.multipliers[label] for label in extended.iqc.labels]
    M = extended.iqc.multiplier(matrices)
    search = PiecewiseSearch(extended, system.horizon, 0.0)
    for factor in (1e-3, 1e-2, 5e-2):
        trial = search.solve(M, bound * (1.0 - factor), record=True)
        if trial.solution is not None and not trial.solution.exists:
            break
    else:
        return None
    pieces = search.extremal_pieces(M, bound * (1.0 - factor), trial.solution)
    if pieces is None:
        return None
    return _block_signals(system, pieces, system.horizon)


def _block_signals(system, pieces, horizon: float, points: int = 2001):
    """Each block's v and w from the extremal's pieces, resampled on a uniform grid."""
    grid = np.linspace(0.0, horizon, points)
    blocks = system.segments[0].blocks
    v = [np.zeros((points, b.inputs)) for b in blocks]
    w = [np.zeros((points, b.outputs)) for b in blocks]
    for j, t, xi, u in pieces:
        segment = system.segments[j]
        active = system.active[j]
        x = xi[:, : segment.states]
        n_w = sum(b.outputs for b, on in zip(blocks, active, strict=True) if on)
        full_w = np.zeros((t.size, segment.n_w))
        at, column = 0, 0
        for b, on in zip(blocks, active, strict=True):
            if on:
                full_w[:, column : column + b.outputs] = u[:, at : at + b.outputs]
                at += b.outputs
            column += b.outputs
        d = u[:, n_w:]
        values = x @ segment.C_v.T + full_w @ segment.D_vw.T + d @ segment.D_vd.T
        inside = (grid >= t[0]) & (grid <= t[-1])
        row, column = 0, 0
        for k, (b, on) in enumerate(zip(blocks, active, strict=True)):
            if on:
                for c in range(b.inputs):
                    v[k][inside, c] = np.interp(grid[inside], t, values[:, row + c])
                for c in range(b.outputs):
                    w[k][inside, c] = np.interp(grid[inside], t, full_w[:, column + c])
            row += b.inputs
            column += b.outputs
    return grid, v, w


def _spectrum(t: np.ndarray, signal: np.ndarray) -> np.ndarray:
    """``int signal(t) e^{-j omega t} dt`` at :data:`FREQUENCIES`, shape (F, channels)."""
    phases = np.exp(-1j * np.outer(FREQUENCIES, t))
    weights = np.gradient(t)
    return phases @ (signal * weights[:, None])


def _peaks(power: np.ndarray) -> list[int]:
    """Indices of the :data:`PEAKS` largest local maxima of ``power`` over the frequencies."""
    inner = [k for k in range(len(power)) if power[k] >= power[max(k - 1, 0)]]
    inner = [k for k in inner if power[k] >= power[min(k + 1, len(power) - 1)]]
    return sorted(inner, key=lambda k: -power[k])[:PEAKS] or [int(np.argmax(power))]


def phase_matched_delta(
    v: np.ndarray, w: np.ndarray, omega: float, bound: float, rng
) -> DeltaParameters:
    """A member ``Delta`` with ``||Delta||_inf = bound`` and ``Delta(j omega) v / |v|`` close to
    ``bound w / |w|`` (v, w complex (4,)): orthogonal ``U``, ``V`` and channel phases fitted by
    least squares, the first :data:`MAX_ORDER` channels first-order all-pass, the last static."""
    v_hat = v / max(np.linalg.norm(v), 1e-300)
    w_hat = w / max(np.linalg.norm(w), 1e-300)
    best = None
    for _ in range(FIT_RESTARTS):
        for sign in (1.0, -1.0):
            start = rng.normal(scale=1.0, size=2 * _SKEW + MAX_ORDER)

            def residual(p, sign=sign):
                U, V, phases = _unpack(p, sign)
                z = U @ (np.exp(1j * phases) * (V.T @ v_hat)) - w_hat
                return np.concatenate([z.real, z.imag])

            fit = least_squares(residual, start)
            if best is None or fit.cost < best[0]:
                best = (fit.cost, fit.x, sign)
        if best[0] < 1e-12:
            break
    _, p, sign = best
    U, V, phases = _unpack(p, sign)
    return _realized(U, V, phases, omega, bound)


def _rotation(parameters: np.ndarray) -> np.ndarray:
    """The Cayley transform ``(I - S)^{-1} (I + S)`` of the skew matrix S of ``parameters``."""
    skew = np.zeros((CHANNELS, CHANNELS))
    skew[np.triu_indices(CHANNELS, 1)] = parameters
    skew -= skew.T
    eye = np.eye(CHANNELS)
    return np.linalg.solve(eye - skew, eye + skew)


def _unpack(p: np.ndarray, sign: float):
    U = _rotation(p[:_SKEW])
    V = _rotation(p[_SKEW : 2 * _SKEW])
    phases = np.concatenate([p[2 * _SKEW :], [0.0 if sign > 0 else math.pi]])
    return U, V, phases


def _realized(U, V, phases, omega: float, bound: float) -> DeltaParameters:
    """The channels ``b (a - s) / (a + s)`` (times -1 for phases above 0) with the fitted
    phases at ``omega`` (poles clipped to the family's range), the last one static."""
    gain_zero = np.zeros(CHANNELS)
    gain_inf = np.zeros(CHANNELS)
    static = np.zeros(CHANNELS)
    poles = np.zeros(MAX_ORDER)
    for k in range(MAX_ORDER):
        phase = math.remainder(float(phases[k]), 2 * math.pi)  # in [-pi, pi]
        sign = 1.0
        if phase > 0:  # -(a - s)/(a + s) turns by pi - 2 atan(omega / a)
            sign, phase = -1.0, phase - math.pi
        # -2 atan(omega / a) = phase in [-pi, 0]
        half = math.tan(-phase / 2)
        pole = omega / half if half > 0 else FITTED_POLES[1]
        poles[k] = min(max(pole, FITTED_POLES[0]), FITTED_POLES[1])
        gain_zero[k], gain_inf[k] = sign * bound, -sign * bound
    static[MAX_ORDER:] = bound * np.cos(phases[MAX_ORDER:])
    return DeltaParameters(U, V, gain_zero, gain_inf, static, poles)


def path_reflection(scenario, analysed) -> int:
    """How the analysed path (:meth:`~lfexplorer.Scenario.reduced`) maps onto the path from
    the leader to ``scenario``'s observed follower: 1 the same geometry, -1 its mirror image
    (every bearing negated: the reflection y -> -y, e.g. a star's or a V's far-side follower),
    0 neither (or other vehicles)."""
    path = scenario.formation.path(scenario.observed_follower)
    if analysed is None or analysed.vehicles != len(path):
        return 0
    form, reduced = scenario.formation, analysed.formation
    pairs = [(form.geometry(k), reduced.geometry(i)) for i, k in enumerate(path[1:], start=1)]
    if not all(math.isclose(a[0], b[0]) for a, b in pairs):
        return 0
    if all(math.isclose(a[1], b[1], abs_tol=1e-12) for a, b in pairs):
        return 1
    if all(math.isclose(a[1], -b[1], abs_tol=1e-12) for a, b in pairs):
        return -1
    return 0


def search_starts(analysis, scenario, *, seed: int = 0) -> tuple[Member, ...]:
    """:func:`extremal_members` of ``analysis`` as members of ``scenario``'s whole set.

    The analysis is of the path from the leader to the observed follower
    (:meth:`~lfexplorer.Scenario.reduced`); its members are placed on that path's vehicles and
    links, the other vehicles without uncertainty and their links without delay (nothing they
    do reaches the observed follower). A path analysed as its mirror image (a star's follower
    on the other side) gets the members reflected: the reflection y -> -y acts on the rotors as
    the orthogonal ``P = M^-1 diag(1, -1, 1, -1) M`` (M the mixer), so ``Delta -> P Delta P^T``
    (``U -> P U``, ``V -> P V``, the same norm). Empty where the analysis has no bound or its
    path's geometry is neither the observed path's nor its mirror image.
    """
    analysed = getattr(analysis, "analysed", None)
    side = path_reflection(scenario, analysed)
    if side == 0:
        return ()
    path = scenario.formation.path(scenario.observed_follower)
    reflection = None
    if side == -1:
        M = mixer(scenario.vehicle)
        reflection = np.linalg.solve(M, np.diag([1.0, -1.0, 1.0, -1.0]) @ M)
    members = extremal_members(analysis, seed=seed)
    if reflection is not None:
        members = tuple(
            Member(
                tuple(
                    dataclasses.replace(p, U=reflection @ p.U, V=reflection @ p.V) for p in m.deltas
                ),
                m.delays,
            )
            for m in members
        )
    if analysed.vehicles == scenario.vehicles:
        return members
    still = DeltaParameters(
        np.eye(CHANNELS), np.eye(CHANNELS), *np.zeros((3, CHANNELS)), np.zeros(0)
    )
    placed = []
    for member in members:
        deltas = [still] * scenario.vehicles
        delays = np.zeros(scenario.vehicles - 1)
        for i, k in enumerate(path):
            deltas[k] = member.deltas[i]
            if i:
                delays[k - 1] = member.delays[i - 1]
        placed.append(Member(tuple(deltas), delays))
    return tuple(placed)
