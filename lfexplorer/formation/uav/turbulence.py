r"""Turbulence shaped like the real thing: the Dryden filters in front of each gust input.

With ``gust_model="dryden"`` a vehicle's wind force is not any unit-energy signal but the
output of the Dryden shaping filters (MIL-F-8785C, the low-altitude model also used by
MIL-HDBK-1797) driven by a unit-energy white input ``w`` (two channels per vehicle): the gust
velocity along the flight path ``u_g`` and across it ``v_g`` [m/s],

.. math::

    H_u(s) = \sigma_u \sqrt{\frac{2 L_u}{\pi V}} \frac{1}{1 + \frac{L_u}{V} s}, \qquad
    H_v(s) = \sigma_v \sqrt{\frac{L_v}{\pi V}}
             \frac{1 + \sqrt{3} \frac{L_v}{V} s}{(1 + \frac{L_v}{V} s)^2},

with the airspeed V (the formation speed), the length scales ``L_u = L_v = h / (0.177 +
0.000823 h)^1.2`` and intensities ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``,
``sigma_w = 0.1 W_20`` (h the altitude and ``W_20`` the wind speed at 20 ft, both in feet and
knots in the standard: 15, 30 and 45 kt for light, moderate and severe turbulence; h clipped
to the model's [10, 1000] ft). The velocity becomes a force through the vehicle's quadratic
drag linearized at trim, ``F = -drag |v_rel| v_rel`` with ``v_rel = v - v_g``: ``F_x = 2 drag V
u_g`` and ``F_y = drag V v_g`` [N].

The filters start at rest at ``t = 0`` (no turbulence before the mission, as the flat model's
gusts), so the bound is over unit-energy white inputs through a filter that starts at zero,
and the Monte-Carlo's realizations (white noise through the same filters, scaled to unit
input energy) are members of that set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

#: Wind speed at 20 ft [kt] of each turbulence level (MIL-F-8785C).
TURBULENCE_W20 = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
TURBULENCE_LEVELS = tuple(TURBULENCE_W20)
#: States of one vehicle's filters: one for u_g, two for v_g.
FILTER_STATES = 3
FEET = 0.3048
KNOT = 0.514444
#: The low-altitude model's range of altitudes [ft].
ALTITUDE_RANGE_FT = (10.0, 1000.0)


@dataclass(frozen=True)
class DrydenFilter:
    """One vehicle's shaping filter from white input ``w`` (2) to wind force ``F`` (2) [N]:
    ``f' = A f + B w``, ``F = C f`` (no feedthrough).

    Attributes
    ----------
    length : float
        ``L_u = L_v`` [m].
    sigma : float
        ``sigma_u = sigma_v`` [m/s].
    A : (3, 3) ndarray
    B : (3, 2) ndarray
    C : (2, 3) ndarray
    """

    length: float
    sigma: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def force_gain(self) -> np.ndarray:
        """(2, 2) the force [N] per unit of a constant white input, ``-C A^-1 B``."""
        return -self.C @ np.linalg.solve(self.A, self.B)


def dryden_filter(*, altitude: float, airspeed: float, level: str, drag: float) -> DrydenFilter:
    """The Dryden filter of one vehicle (see the module docstring).

    Parameters
    ----------
    altitude : float
        Flight altitude [m] (clipped to the low-altitude model's 10 .. 1000 ft).
    airspeed : float
        V [m/s], > 0.
    level : {"light", "moderate", "severe"}
    drag : float
        The vehicle's quadratic drag coefficient [N / (m/s)^2].
    """
    h = min(max(altitude / FEET, ALTITUDE_RANGE_FT[0]), ALTITUDE_RANGE_FT[1])
    base = 0.177 + 0.000823 * h
    length = h / base**1.2 * FEET
    sigma = 0.1 * TURBULENCE_W20[level] * KNOT / base**0.4
    tau = length / airspeed
    # u_g: sigma sqrt(2 L / (pi V)) / (1 + tau s)
    gain_u = sigma * math.sqrt(2.0 * length / (math.pi * airspeed))
    # v_g: sigma sqrt(L / (pi V)) (1 + sqrt(3) tau s) / (1 + tau s)^2, as two lags in series:
    # f2' = (w - f2) / tau, f3' = (f2 - f3) / tau, v = k (f3 + sqrt(3) tau f3')
    gain_v = sigma * math.sqrt(length / (math.pi * airspeed))
    A = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 1.0, -1.0]]) / tau
    B = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]) / tau
    root3 = math.sqrt(3.0)
    C = np.array([[gain_u, 0.0, 0.0], [0.0, gain_v * root3, gain_v * (1.0 - root3)]])
    force = np.diag([2.0 * drag * airspeed, drag * airspeed])
    return DrydenFilter(length, sigma, A, B, force @ C)


def scenario_filter(scenario) -> DrydenFilter:
    """:func:`dryden_filter` of a scenario's altitude, speed, turbulence level and vehicle."""
    return dryden_filter(
        altitude=scenario.altitude,
        airspeed=scenario.speed,
        level=scenario.turbulence,
        drag=scenario.vehicle.drag,
    )


def filtered_forces(scenario, inputs: np.ndarray, step: float) -> np.ndarray:
    """The wind forces [N] the Dryden filters make of white inputs held over each step.

    ``inputs`` (runs, S, 2) or (runs, S, G, 2) is ``w`` on each step of ``step`` [s] (real
    time, each vehicle's filter from rest at 0); returns the force's average over each step,
    the same shape (the exact integral of the filter's output for a held input). With
    ``gust_model="flat"`` the inputs are the forces and are returned as they are.
    """
    if scenario.gust_model == "flat":
        return inputs
    f = scenario_filter(scenario)
    n = f.A.shape[0]
    # Exact zero-order hold: [f(t+h); int_0^h f] from [[A, B, 0], [0, 0, 0], [I, 0, 0]].
    big = np.zeros((2 * n + 2, 2 * n + 2))
    big[:n, :n], big[:n, n : n + 2] = f.A * step, f.B * step
    big[n + 2 :, :n] = np.eye(n) * step
    flow = sla.expm(big)
    Phi, Gamma = flow[:n, :n], flow[:n, n : n + 2]
    Int_Phi, Int_Gamma = flow[n + 2 :, :n], flow[n + 2 :, n : n + 2]
    shaped = np.moveaxis(np.asarray(inputs, dtype=float), 1, 0)  # (S, runs, [G,] 2)
    state = np.zeros(shaped.shape[1:-1] + (n,))
    out = np.empty_like(shaped)
    for i, w in enumerate(shaped):
        out[i] = (state @ Int_Phi.T + w @ Int_Gamma.T) @ f.C.T / step
        state = state @ Phi.T + w @ Gamma.T
    return np.ascontiguousarray(np.moveaxis(out, 0, 1))


def white_inputs(generator: np.random.Generator, steps: int, vehicles: int, step: float):
    """(steps, vehicles, 2) a white-noise input held over each step of ``step`` [s], scaled to
    unit energy ``sum |w|^2 step = 1``."""
    noise = generator.standard_normal((steps, vehicles, 2))
    return noise / math.sqrt(float(np.sum(noise**2)) * step)
