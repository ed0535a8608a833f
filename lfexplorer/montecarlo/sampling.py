r"""Random members of the uncertainty set, drawn like MATLAB's ``ultidyn`` / ``usample``.

A sampled 4 x 4 uncertainty is ``Delta(s) = U diag(delta_1(s), ..., delta_4(s)) V^T`` with
random orthogonal ``U``, ``V`` and scalar channels; ``order`` of them (1 to 3) are first order,

.. math:: \delta_i(s) = \frac{\Delta_{\infty,i} s + a_i \Delta_{0,i}}{s + a_i},

whose gain traces a circle over the real diameter ``[Delta_0, Delta_inf]`` as omega runs from 0 to
infinity, so ``||delta_i||_inf = max(|Delta_0,i|, |Delta_inf,i|)`` exactly; the others are static.
With ``U``, ``V`` orthogonal, ``||Delta(j w)|| = max_i |delta_i(j w)|``, and every channel is put
at the bound: a dynamic one has one of its two gains at ``+-b`` and the other uniform in
``[-b, b]``, a static one is ``+-b``. Hence
``||Delta||_inf = b`` exactly, for every sample (the worst cases sit on the boundary).

Every run draws from its own stream ``SeedSequence(seed, spawn_key=(run,))``, so a study's
samples depend on neither the number of jobs nor the chunking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..formation import MAX_ORDER, grid_step, white_inputs

#: Size of each vehicle's uncertainty (its four rotor commands).
CHANNELS = 4
#: Range of the sampled pole magnitudes a_i [rad/s] (log-uniform).
POLE_RANGE = (0.1, 50.0)
#: Range of the sampled gust durations [s].
GUST_DURATION = (0.2, 5.0)


@dataclass(frozen=True, eq=False)
class DeltaSamples:
    """Sampled uncertainties of one vehicle for a batch of runs, as padded realizations.

    Attributes
    ----------
    A : (runs, 3, 3) ndarray
    B : (runs, 3, 4) ndarray
    C : (runs, 4, 3) ndarray
    D : (runs, 4, 4) ndarray
        ``xi' = A xi + B v``, ``w = C xi + D v``; unused states have ``A = -1`` and no
        coupling, so they stay at zero.
    order : (runs,) ndarray of int
        Number of states actually used (1 to 3).
    poles : (runs, 3) ndarray
        ``a_i`` [rad/s] of the dynamic channels (nan where unused).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    order: np.ndarray
    poles: np.ndarray

    @property
    def runs(self) -> int:
        return self.A.shape[0]

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """``Delta(j omega)`` for every run, shape (runs, len(omega), 4, 4)."""
        omega = np.asarray(omega, dtype=float)
        s = 1j * omega[None, :, None, None]
        eye = np.eye(MAX_ORDER)
        resolvent = np.linalg.inv(s * eye - self.A[:, None])  # (runs, freq, 3, 3)
        return self.C[:, None] @ resolvent @ self.B[:, None] + self.D[:, None]

    @classmethod
    def stack(cls, samples: list[DeltaSamples]) -> DeltaSamples:
        """Concatenate batches (an empty list gives zero runs)."""
        if not samples:
            return cls.from_draws([])
        return cls(*(np.concatenate([getattr(s, f) for s in samples]) for f in _FIELDS))

    @classmethod
    def from_draws(cls, draws: list[tuple]) -> DeltaSamples:
        """Batch of the per-run tuples returned by :func:`sample_delta`."""
        if not draws:
            m, c = MAX_ORDER, CHANNELS
            shapes = ((0, m, m), (0, m, c), (0, c, m), (0, c, c))
            return cls(*(np.zeros(s) for s in shapes), np.zeros(0, int), np.zeros((0, m)))
        return cls(*(np.array([draw[i] for draw in draws]) for i in range(len(_FIELDS))))

    def take(self, index) -> DeltaSamples:
        return DeltaSamples(*(getattr(self, f)[index] for f in _FIELDS))


_FIELDS = ("A", "B", "C", "D", "order", "poles")


def run_generator(seed: int, run: int) -> np.random.Generator:
    """The random stream of run ``run`` of the study with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run,)))


@dataclass(frozen=True, eq=False)
class DeltaParameters:
    """What defines one sampled uncertainty (see the module docstring).

    Attributes
    ----------
    U, V : (4, 4) ndarray
        Orthogonal.
    gain_zero, gain_inf : (4,) ndarray
        ``Delta_0,i`` and ``Delta_inf,i`` of the first ``order`` channels (the rest unused).
    static : (4,) ndarray
        Gains of the static channels ``i >= order`` (the first ``order`` entries unused).
    poles : (order,) ndarray
        ``a_i`` [rad/s].
    """

    U: np.ndarray
    V: np.ndarray
    gain_zero: np.ndarray
    gain_inf: np.ndarray
    static: np.ndarray
    poles: np.ndarray

    @property
    def order(self) -> int:
        return int(self.poles.size)

    def norm(self) -> float:
        """``||Delta||_inf`` (exact: the largest channel gain)."""
        k = self.order
        gains = [np.abs(self.gain_zero[:k]), np.abs(self.gain_inf[:k]), np.abs(self.static[k:])]
        return float(np.concatenate(gains).max(initial=0.0))

    def realization(self) -> tuple:
        """The padded ``(A, B, C, D, order, poles)`` of :class:`DeltaSamples` for one run."""
        order = self.order
        A = -np.eye(MAX_ORDER)
        B = np.zeros((MAX_ORDER, CHANNELS))
        C = np.zeros((CHANNELS, MAX_ORDER))
        static = self.static.copy()
        static[:order] = self.gain_inf[:order]
        for i in range(order):
            # delta_i = Delta_inf + (Delta_0 - Delta_inf) a / (s + a) on channel i of V^T v.
            A[i, i] = -self.poles[i]
            B[i] = self.poles[i] * self.V[:, i]
            C[:, i] = (self.gain_zero[i] - self.gain_inf[i]) * self.U[:, i]
        D = (self.U * static) @ self.V.T
        padded = np.full(MAX_ORDER, np.nan)
        padded[:order] = self.poles
        return A, B, C, D, order, padded


def draw_delta_parameters(
    rng: np.random.Generator, bound: float, order: int | None = None
) -> DeltaParameters:
    """One 4 x 4 uncertainty with ``||Delta||_inf = bound`` (its defining parameters)."""
    draws = draw_delta(rng, bound, order)
    U, V = _haar_orthogonal(np.stack(draws[:2]))
    return DeltaParameters(U, V, *draws[2:])


def draw_delta(rng: np.random.Generator, bound: float, order: int | None = None) -> tuple:
    """What defines one uncertainty with ``||Delta||_inf = bound``, drawn from ``rng`` in a
    fixed order: the Gaussian matrices of U and V (:func:`_haar_orthogonal`), the gains
    ``Delta_0``, ``Delta_inf`` and static, the poles. :func:`realize_deltas` turns many draws
    into :class:`DeltaSamples` at once."""
    if order is None:
        order = int(rng.integers(1, MAX_ORDER + 1))
    gaussians = [rng.normal(size=(CHANNELS, CHANNELS)) for _ in range(2)]
    at_bound = rng.choice([-1.0, 1.0], size=CHANNELS)
    inside = rng.uniform(-1.0, 1.0, size=CHANNELS)
    which = rng.integers(0, 2, size=CHANNELS)  # which of the two gains sits at the bound
    gain_zero = bound * np.where(which == 0, at_bound, inside)
    gain_inf = bound * np.where(which == 0, inside, at_bound)
    poles = np.exp(rng.uniform(*np.log(POLE_RANGE), size=order))
    return (*gaussians, gain_zero, gain_inf, bound * at_bound, poles)


def _haar_orthogonal(gaussian: np.ndarray) -> np.ndarray:
    """Haar-distributed orthogonal matrices (..., n, n) from standard Gaussian ones: the Q of
    their QR factorization with the columns' signs fixed by R's diagonal (Mezzadri 2007; the
    matrices of ``scipy.stats.ortho_group`` for the same Gaussian draws)."""
    q, r = np.linalg.qr(gaussian)
    d = np.diagonal(r, axis1=-2, axis2=-1)
    return q * (d / np.abs(d))[..., None, :]


def realize_deltas(draws) -> DeltaSamples:
    """The padded realizations (those of :meth:`DeltaParameters.realization`, to the bit) of
    many :func:`draw_delta` draws, computed together."""
    runs = len(draws)
    if runs == 0:
        return DeltaSamples.from_draws([])
    U, V = _haar_orthogonal(np.array([d[:2] for d in draws])).transpose(1, 0, 2, 3)
    gain_zero, gain_inf, static = (np.array([d[i] for d in draws]) for i in (2, 3, 4))
    order = np.array([d[5].size for d in draws])
    used = np.arange(MAX_ORDER) < order[:, None]  # (runs, 3): the dynamic channels
    poles = np.full((runs, MAX_ORDER), np.nan)
    poles[used] = np.concatenate([d[5] for d in draws])
    diagonal = np.arange(MAX_ORDER)
    A = np.zeros((runs, MAX_ORDER, MAX_ORDER))
    A[:, diagonal, diagonal] = np.where(used, -poles, -1.0)
    B = np.where(used, poles, 0.0)[:, :, None] * V[:, :, :MAX_ORDER].transpose(0, 2, 1)
    step = np.where(used, (gain_zero - gain_inf)[:, :MAX_ORDER], 0.0)
    C = U[:, :, :MAX_ORDER] * step[:, None, :]
    static = static.copy()
    static[:, :MAX_ORDER] = np.where(used, gain_inf[:, :MAX_ORDER], static[:, :MAX_ORDER])
    D = (U * static[:, None, :]) @ V.transpose(0, 2, 1)
    return DeltaSamples(A, B, C, D, order, poles)


def sample_delta(rng: np.random.Generator, bound: float, order: int | None = None):
    """One 4 x 4 uncertainty with ``||Delta||_inf = bound``; returns the padded
    ``(A, B, C, D, order, poles)`` of :class:`DeltaSamples` for one run."""
    return draw_delta_parameters(rng, bound, order).realization()


def sample_deltas(rngs, bound: float) -> DeltaSamples:
    """One uncertainty per generator in ``rngs``."""
    return realize_deltas([draw_delta(rng, bound) for rng in rngs])


def sample_gust(rng: np.random.Generator, horizon: float, step: float):
    """A step gust on the simulation grid: ``(start, duration, direction)`` with start and
    duration whole multiples of ``step`` [s] (so the force never jumps inside a step), the
    duration uniform in :data:`GUST_DURATION` (capped at the horizon) and the direction
    uniform in [0, 2 pi). Its amplitude ``1 / sqrt(duration)`` makes ``||d||_2 = 1``."""
    steps = round(horizon / step)
    low = max(1, round(GUST_DURATION[0] / step))
    high = max(low, min(steps, round(GUST_DURATION[1] / step)))
    duration = int(rng.integers(low, high + 1))
    start = int(rng.integers(0, steps - duration + 1))
    return start * step, duration * step, float(rng.uniform(0.0, 2.0 * np.pi))


def draw_runs(scenario, seed: int, start: int, stop: int, *, step: float | None = None):
    """The samples of runs ``start .. stop - 1``: ``(delays, deltas, gusts)``.

    Returns
    -------
    delays : (runs, N - 1) ndarray
        Link delays [s].
    deltas : tuple of N DeltaSamples
        The vehicles' uncertainties, the leader's first.
    gusts : (runs, 3) ndarray
        Step-gust start [s], duration [s], direction [rad] on the grid of ``step`` (default:
        the simulator's step for this horizon).
    """
    if step is None:
        step = grid_step(scenario.horizon)
    N = scenario.vehicles
    delays, deltas, gusts = [], [[] for _ in range(N)], []
    for run in range(start, stop):
        rng = run_generator(seed, run)
        link = [rng.uniform(0.0, scenario.max_delay)]
        deltas[0].append(draw_delta(rng, scenario.bound))
        deltas[1].append(draw_delta(rng, scenario.bound))
        gusts.append(sample_gust(rng, scenario.horizon, step))
        for k in range(2, N):
            link.append(rng.uniform(0.0, scenario.max_delay))
            deltas[k].append(draw_delta(rng, scenario.bound))
        delays.append(link)
    samples = tuple(realize_deltas(draws) for draws in deltas)
    delays = np.array(delays, dtype=float).reshape(-1, N - 1)
    return delays, samples, np.array(gusts).reshape(-1, 3)


def step_forces(gusts: np.ndarray, horizon: float, step: float) -> np.ndarray:
    """(runs, N, 2) wind forces [N] of unit-energy step gusts ``(start, duration, direction)``."""
    steps = round(horizon / step)
    forces = np.zeros((len(gusts), steps, 2))
    for r, (start, duration, direction) in enumerate(gusts):
        first = round(start / step)
        count = round(duration / step)
        amplitude = 1.0 / math.sqrt(count * step)
        forces[r, first : first + count] = amplitude * np.array(
            [math.cos(direction), math.sin(direction)]
        )
    return forces


#: The spawn key's second entry of a run's turbulence stream (apart from its other draws, so
#: that the delays and the uncertainties of run r are the same whatever the gust model).
TURBULENCE_STREAM = 1


def random_forces(scenario, seed: int, start: int, gusts: np.ndarray, step: float):
    """The random study's gust inputs of runs ``start ..`` (one per row of ``gusts``): (runs,
    S, 2), or (runs, S, N, 2) with the wind on every vehicle.

    Flat gusts: the runs' step gusts (:func:`step_forces`); with the wind on every vehicle the
    same step blows on each, with 1/N of its energy. Dryden turbulence: a unit-energy white
    input for each vehicle the wind pushes (the simulators put it through the filters), from
    the run's own turbulence stream.
    """
    horizon, pushed = scenario.horizon, scenario.gusts
    if scenario.gust_model == "dryden":
        steps = round(horizon / step)
        inputs = []
        for run in range(start, start + len(gusts)):
            stream = np.random.SeedSequence(seed, spawn_key=(run, TURBULENCE_STREAM))
            inputs.append(white_inputs(np.random.default_rng(stream), steps, pushed, step))
        inputs = np.array(inputs)
        return inputs[:, :, 0] if pushed == 1 else inputs
    forces = step_forces(gusts, horizon, step)
    if pushed == 1:
        return forces
    return np.repeat(forces[:, :, None], pushed, axis=2) / math.sqrt(pushed)
