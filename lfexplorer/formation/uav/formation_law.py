r"""The separation-bearing formation law and the leader-follower interconnection.

Geometry (plan frame, x along the mission, y to the left, angles counter-clockwise): the
follower's formation point is ``F = p_1 - d_ref R(psi_1) [cos phi_ref, sin phi_ref]`` — at
distance ``d_ref`` from the leader, at bearing ``phi_ref`` behind it, turning with its heading.

Law (Consolini et al. 2008 feed-forward, its signs checked against this geometry, plus
proportional feedback on the formation error expressed in the follower's heading frame,
``[e_f, e_l] = R(psi_2)^T (F - p_2)``), with ``beta = psi_1 - psi_2``::

    v_2     = v_1 cos(beta - phi_ref) / cos(phi_ref) + K_v e_f            [m/s]
    omega_2 = v_1 sin(beta) / (d_ref cos(phi_ref)) + K_omega e_l          [rad/s]

``K_v`` [1/s] turns a forward error into speed, ``K_omega`` [rad/(s m)] a lateral error into
yaw rate. The follower holds the leader's altitude and commands no lateral velocity.

The link carries five leader signals (:data:`LINK_SIGNALS`): its position as the offset from
the shared, time-stamped mission plan (so a constant delay shifts the plan-relative signal and
straight flight stays an equilibrium), its heading, forward speed and altitude.
"""

from __future__ import annotations

import numpy as np

LINK_SIGNALS = ("X [m]", "Y [m]", "heading [rad]", "forward speed [m/s]", "altitude [m]")
#: Short names of the link signals, in the same order.
LINK_NAMES = ("X", "Y", "heading", "speed", "altitude")


def transmitted(x_leader: np.ndarray) -> np.ndarray:
    """The leader's link signals (..., 5) from its states (..., 18)."""
    psi = x_leader[..., 8]
    speed = np.cos(psi) * x_leader[..., 3] + np.sin(psi) * x_leader[..., 4]
    return np.stack([x_leader[..., 0], x_leader[..., 1], psi, speed, x_leader[..., 2]], axis=-1)


def formation_point(signals: np.ndarray, separation: float, bearing: float) -> np.ndarray:
    """``F`` (..., 2) [m] from leader signals (..., 5); ``bearing`` in radians."""
    psi = signals[..., 2]
    bx, by = separation * np.cos(bearing), separation * np.sin(bearing)
    fx = signals[..., 0] - (np.cos(psi) * bx - np.sin(psi) * by)
    fy = signals[..., 1] - (np.sin(psi) * bx + np.cos(psi) * by)
    return np.stack([fx, fy], axis=-1)


def formation_reference(
    received: np.ndarray,
    x_follower: np.ndarray,
    *,
    separation: float,
    bearing: float,
    k_v: float,
    k_omega: float,
) -> np.ndarray:
    """The follower's reference ``[v_x, v_y, omega, h]`` (..., 4) from received leader signals."""
    point = formation_point(received, separation, bearing)
    psi2 = x_follower[..., 8]
    dx = point[..., 0] - x_follower[..., 0]
    dy = point[..., 1] - x_follower[..., 1]
    e_forward = np.cos(psi2) * dx + np.sin(psi2) * dy
    e_lateral = -np.sin(psi2) * dx + np.cos(psi2) * dy
    beta = received[..., 2] - psi2
    v1 = received[..., 3]
    speed = v1 * np.cos(beta - bearing) / np.cos(bearing) + k_v * e_forward
    turn = v1 * np.sin(beta) / (separation * np.cos(bearing)) + k_omega * e_lateral
    return np.stack([speed, np.zeros_like(speed), turn, received[..., 4]], axis=-1)


def formation_deviation(
    x_leader: np.ndarray, x_follower: np.ndarray, *, separation: float, bearing: float
) -> np.ndarray:
    """``delta_E = p_2 - F`` (..., 2) [m] with the *true* (undelayed) leader state."""
    point = formation_point(transmitted(x_leader), separation, bearing)
    return x_follower[..., :2] - point
