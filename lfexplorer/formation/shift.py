r"""Link delays as exact time shifts: the formation in each vehicle's own time frame.

Follower k is time invariant and at rest until its delayed input first changes (zero initial
state, the wind acts on the leader only). In its own frame ``t_k = t - c_k`` (``c_k`` the link
delays summed from the leader to k) it is driven by the *undelayed* signals of the vehicle it
follows in that vehicle's frame: in shifted frames the formation has no delay at all. Only
the read-out changes: the observed follower m and its parent p enter ``delta_E(T)`` through
``C_p x_p(T - c_p) + C_m x_m(T - c_p - tau_m)``.

* The parent's lag ``c_p`` (the upstream links of a chain) costs nothing: the map from the
  gust to ``delta_E`` at ``s = T - c_p`` is a time-invariant system read at horizon s, and
  such gains never decrease with the horizon (a gust delayed by ``T - s`` gives at T what the
  original gives at s). The worst case over the upstream delays is ``c_p = 0``.
* The observed link's delay ``tau_m`` is exact as a *piecewise-constant* system: every vehicle
  runs on ``[0, T - tau_m]``, then follower m is frozen (zero dynamics, its uncertainty's IQC
  window closed) while the others run on to T (:class:`lfexplorer.engine.PiecewiseSystem`).

Preconditions, checked on the linear model (:func:`shift_preconditions`): the disturbance
enters the leader only, nothing flows from a vehicle back to the one it follows (every delay
sits on a feed-forward link), and the observed follower's part of ``delta_E`` has no
feedthrough in its first two derivatives (needed by the delay cells of
:mod:`lfexplorer.formation.cells`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validation import real_in_range
from ..engine.piecewise import PiecewiseSystem
from ..engine.system import UncertainSystem
from ..engine.uncertainty import DynamicUncertainty
from .uav.dynamics import STATES

ROTORS = 4


class ShiftNotExact(ValueError):
    """The time-shift analysis does not apply; the message says which precondition failed."""


@dataclass(frozen=True, eq=False)
class ShiftedFormation:
    """The undelayed formation and how its observed follower is read out.

    Attributes
    ----------
    system : UncertainSystem
        The formation with every link delay removed: inputs ``[w_0 .. w_{N-1}, d]``, outputs
        ``[v_0 .. v_{N-1}, e]``, blocks ``Delta_0 .. Delta_{N-1}`` (4 x 4 each).
    observed : int
        The observed follower's vehicle index (its block index too).
    horizon : float
        T [s].
    """

    system: UncertainSystem
    observed: int
    horizon: float

    @property
    def follower_states(self) -> slice:
        return slice(STATES * self.observed, STATES * (self.observed + 1))

    @property
    def follower_output(self) -> np.ndarray:
        """(2, n) ``C_m``: the observed follower's part of ``e`` (zero elsewhere)."""
        part = np.zeros_like(self.system.C_e)
        states = self.follower_states
        part[:, states] = self.system.C_e[:, states]
        return part

    def at_delay(self, delay: float) -> UncertainSystem | PiecewiseSystem:
        """The formation with the observed link delayed by exactly ``delay`` [s] (in [0, T]).

        Returns the undelayed system for ``delay = 0``, else a two-segment
        :class:`PiecewiseSystem`: all vehicles on ``[0, T - delay]``, then the observed
        follower frozen.
        """
        delay = real_in_range("delay", delay, low=0.0, high=self.horizon)
        if delay == 0.0:
            return self.system
        frozen = self.frozen()
        active = tuple(k != self.observed for k in range(len(self.system.blocks)))
        if delay == self.horizon:
            return PiecewiseSystem([frozen], [delay], active=[active])
        every = (True,) * len(active)
        return PiecewiseSystem(
            [self.system, frozen], [self.horizon - delay, delay], active=[every, active]
        )

    def piecewise_at(self, delay: float) -> PiecewiseSystem:
        """:meth:`at_delay` as a :class:`PiecewiseSystem` always (one segment for delay 0)."""
        system = self.at_delay(delay)
        if isinstance(system, PiecewiseSystem):
            return system
        return PiecewiseSystem([system], [self.horizon])

    def frozen(self) -> UncertainSystem:
        """The formation with the observed follower's state held (and its Delta silent)."""
        system = self.system
        rows = self.follower_states
        A, B, D = system.A.copy(), system.B.copy(), system.D.copy()
        A[rows] = 0.0
        B[rows] = 0.0
        w = slice(ROTORS * self.observed, ROTORS * (self.observed + 1))
        D[:, w] = 0.0
        return UncertainSystem(A, B, system.C, D, blocks=system.blocks)

    def derivative_system(self, order: int) -> UncertainSystem:
        """The undelayed formation with output ``d^order/dt^order (C_m x)`` (order 1 or 2):
        the observed follower's velocity or acceleration part of ``delta_E``."""
        system = self.system
        output = self.follower_output
        for _ in range(order):
            output = output @ system.A
        C = np.vstack([system.C_v, output])
        D = system.D.copy()
        D[system.n_v :] = 0.0
        return UncertainSystem(system.A, system.B, C, D, blocks=system.blocks)


def shift_preconditions(system: UncertainSystem, parents, observed: int) -> str | None:
    """Why the time shift is not exact for this linear formation, or None when it is.

    Parameters
    ----------
    system : UncertainSystem
        The undelayed formation (layout of :class:`ShiftedFormation`).
    parents : sequence of int
        ``parents[k - 1]`` is the vehicle follower k follows.
    observed : int
        The observed follower.
    """
    vehicles = len(parents) + 1

    def states(k):
        return slice(STATES * k, STATES * (k + 1))

    for k in range(1, vehicles):
        if np.any(system.B_d[states(k)]):
            return f"the disturbance enters follower {k}, downstream of a delayed link"
    for i in range(vehicles):
        for k in range(vehicles):
            if i == k or (i >= 1 and parents[i - 1] == k):
                continue
            if np.any(system.A[states(i), states(k)]):
                return (
                    f"vehicle {k}'s state reaches vehicle {i}, which does not follow it: a "
                    "delay would sit in a feedback loop"
                )
    part = np.zeros_like(system.C_e)
    part[:, states(observed)] = system.C_e[:, states(observed)]
    for order in range(2):
        if np.any(np.abs(part @ system.B) > 1e-12 * max(1.0, np.abs(part).max())):
            return (
                f"the observed follower's part of e has feedthrough in its derivative of "
                f"order {order + 1}"
            )
        part = part @ system.A
    return None


def shifted_formation(scenario) -> ShiftedFormation:
    """The undelayed formation of ``scenario`` (a :class:`lfexplorer.Scenario`).

    Raises
    ------
    ShiftNotExact
        When a precondition of the module docstring fails (the message says which).
    """
    model = scenario.linearize()
    io = model.channels
    vehicles = scenario.vehicles
    keep = list(range(ROTORS * vehicles)) + list(range(io.d.start, io.d.stop))
    blocks = [
        DynamicUncertainty(
            scenario.bound,
            ROTORS,
            ROTORS,
            basis_order=scenario.basis_order,
            basis_pole=scenario.basis_pole,
        )
        for _ in range(vehicles)
    ]
    system = UncertainSystem(
        model.A, model.B[:, keep], model.C[keep], model.D[np.ix_(keep, keep)], blocks=blocks
    )
    observed = scenario.observed_follower
    reason = shift_preconditions(system, scenario.formation.parents, observed)
    if reason is not None:
        raise ShiftNotExact(f"the link delays are not exact time shifts here: {reason}")
    if not math.isfinite(scenario.horizon):
        raise ShiftNotExact("the horizon must be finite")
    return ShiftedFormation(system, observed, scenario.horizon)
