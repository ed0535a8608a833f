r"""Nonlinear quadcopter dynamics and control cascade, vectorized over a batch of vehicles.

Every function takes arrays whose *last* axis is the quantity (state, input) and broadcasts
over leading axes, so one call advances ``(runs, 18)`` states.

State of one vehicle (18), positions in the *plan frame* (the world frame moving with the
mission plan at ``v_plan`` along x, so that straight flight is an equilibrium)::

    0-2   X, Y, h        position: along-plan offset, lateral, altitude (z up) [m]
    3-5   vx, vy, vz     world velocity [m/s]
    6-8   roll, pitch, yaw   ZYX Euler angles [rad]; positive pitch tilts thrust to +x
    9-11  p, q, r        body rates [rad/s]
    12-15 f1..f4         rotor thrusts [N] (first-order lag behind the commands)
    16-17 integrals of the heading-frame velocity errors [m]

Rigid body: ``m v' = R [0, 0, sum f] - m g e_z - drag |v| v + F``, ``J w' = tau - w x J w``.
"""

from __future__ import annotations

import functools

import numpy as np

from .params import ControllerGains, QuadcopterParameters

STATES = 18
#: Largest number of states of a vehicle's sampled uncertainty: the simulators carry that
#: many after the vehicle's (smaller realizations are padded to it).
MAX_ORDER = 3
#: Rows of one vehicle and its uncertainty in a simulator's state.
WIDTH = STATES + MAX_ORDER
#: The states a follower's link reads at delayed times: plan-frame X, Y and the heading.
READ = np.array([0, 1, 8])
#: Short names of the 18 states, in order (see the module docstring).
STATE_NAMES = (
    *("X", "Y", "h", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r"),
    *("f1", "f2", "f3", "f4", "int_x", "int_y"),
)
POSITION, VELOCITY, ANGLES, RATES, ROTORS, INTEGRALS = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    slice(12, 16),
    slice(16, 18),
)


def mixer(params: QuadcopterParameters) -> np.ndarray:
    """(4, 4) map from rotor thrusts to ``[thrust, tau_x, tau_y, tau_z]``."""
    arm, k = params.arm, params.yaw_moment
    return np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [0.0, arm, 0.0, -arm],
            [-arm, 0.0, arm, 0.0],
            [k, -k, k, -k],
        ]
    )


def trim_pitch(speed, params: QuadcopterParameters):
    """Pitch [rad] that balances quadratic drag at forward ``speed`` [m/s] in level flight."""
    speed = np.asarray(speed, dtype=float)
    return np.arctan2(params.drag * speed * np.abs(speed), params.mass * params.gravity)


@functools.lru_cache(maxsize=16)
def _inverse_mixer(params: QuadcopterParameters) -> np.ndarray:
    inverse = np.linalg.inv(mixer(params))
    inverse.setflags(write=False)
    return inverse


def thrust_axis(angles: np.ndarray) -> np.ndarray:
    """The body z axis in world coordinates, (..., 3): the last column of the ZYX (roll
    phi, pitch theta, yaw psi) rotation body -> world."""
    phi, theta, psi = angles[..., 0], angles[..., 1], angles[..., 2]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf], axis=-1)


def rotor_commands(
    x: np.ndarray, reference: np.ndarray, params: QuadcopterParameters, gains: ControllerGains
) -> np.ndarray:
    """The control cascade: rotor thrust commands (..., 4) [N], saturated at the rotors'
    limits ``[params.min_rotor_thrust, params.max_rotor_thrust]``.

    Parameters
    ----------
    x : (..., 18) ndarray
        Vehicle states.
    reference : (..., 4) ndarray
        ``[v_x, v_y, omega, h]``: heading-frame velocity [m/s], yaw rate [rad/s], altitude [m].
    """
    vx, vy, vz = x[..., 3], x[..., 4], x[..., 5]
    phi, theta, psi = x[..., 6], x[..., 7], x[..., 8]
    p, q, r = x[..., 9], x[..., 10], x[..., 11]
    c, s = np.cos(psi), np.sin(psi)
    forward = c * vx + s * vy
    lateral = -s * vx + c * vy
    error_x = reference[..., 0] - forward
    error_y = reference[..., 1] - lateral
    theta_cmd = (
        trim_pitch(reference[..., 0], params)
        + gains.velocity * error_x
        + gains.velocity_integral * x[..., 16]
    )
    phi_cmd = -(gains.velocity * error_y + gains.velocity_integral * x[..., 17])
    wn, zeta = gains.attitude_bandwidth, gains.attitude_damping
    tau_x = params.inertia_xx * (wn**2 * (phi_cmd - phi) - 2 * zeta * wn * p)
    tau_y = params.inertia_yy * (wn**2 * (theta_cmd - theta) - 2 * zeta * wn * q)
    tau_z = params.inertia_zz * gains.yaw_rate * (reference[..., 2] - r)
    climb = gains.altitude * (reference[..., 3] - x[..., 2]) - gains.climb * vz
    thrust = params.mass * (params.gravity + climb) / (np.cos(phi) * np.cos(theta))
    # Drag along z is compensated too, so that the vertical loop sees a pure double integrator.
    speed = np.sqrt(vx**2 + vy**2 + vz**2)
    thrust = thrust + params.drag * speed * vz / (np.cos(phi) * np.cos(theta))
    virtual = np.stack([thrust, tau_x, tau_y, tau_z], axis=-1)
    commands = virtual @ _inverse_mixer(params).T
    return np.clip(commands, params.min_rotor_thrust, params.max_rotor_thrust)


def vehicle_rhs(
    x: np.ndarray,
    reference: np.ndarray,
    actuator: np.ndarray,
    force: np.ndarray,
    params: QuadcopterParameters,
    gains: ControllerGains,
    v_plan: float,
    *,
    commands: np.ndarray | None = None,
):
    """Time derivative of the vehicle states and the rotor commands.

    Parameters
    ----------
    x : (..., 18) ndarray
    reference : (..., 4) ndarray
        See :func:`rotor_commands`.
    actuator : (..., 4) ndarray
        Added to the rotor thrust commands [N] (the uncertainty channel w).
    force : (..., 2) ndarray
        External horizontal force in world x, y [N] (the wind disturbance).
    v_plan : float
        Speed of the plan frame along world x [m/s].
    commands : (..., 4) ndarray, optional
        The cascade's rotor commands if the caller already computed them for this state and
        reference (e.g. to feed an uncertainty with feedthrough); computed here otherwise.

    Returns
    -------
    (xdot, commands) : ((..., 18) ndarray, (..., 4) ndarray)
        ``commands`` are the nominal rotor commands, the uncertainty channel's input v.
    """
    if commands is None:
        commands = rotor_commands(x, reference, params, gains)
    shape = np.broadcast_shapes(x.shape, commands.shape[:-1] + (STATES,))
    # A batch stored column-wise (Fortran order) gets its derivative stored the same way.
    xdot = np.empty(shape, order="F" if x.ndim == 2 and x.flags.f_contiguous else "C")
    v = x[..., VELOCITY]
    angles = x[..., ANGLES]
    rates = x[..., RATES]
    rotors = x[..., ROTORS]
    virtual = rotors @ mixer(params).T
    speed = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    acceleration = thrust_axis(angles) * (virtual[..., :1] / params.mass) - (
        params.drag / params.mass
    ) * (speed * v)
    acceleration[..., 2] -= params.gravity
    acceleration[..., :2] += force / params.mass
    xdot[..., 0] = v[..., 0] - v_plan
    xdot[..., 1] = v[..., 1]
    xdot[..., 2] = v[..., 2]
    xdot[..., VELOCITY] = acceleration
    phi, theta = angles[..., 0], angles[..., 1]
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    sf, cf, tt, ct = np.sin(phi), np.cos(phi), np.tan(theta), np.cos(theta)
    xdot[..., 6] = p + (q * sf + r * cf) * tt
    xdot[..., 7] = q * cf - r * sf
    xdot[..., 8] = (q * sf + r * cf) / ct
    Jx, Jy, Jz = params.inertia_xx, params.inertia_yy, params.inertia_zz
    xdot[..., 9] = (virtual[..., 1] - (Jz - Jy) * q * r) / Jx
    xdot[..., 10] = (virtual[..., 2] - (Jx - Jz) * p * r) / Jy
    xdot[..., 11] = (virtual[..., 3] - (Jy - Jx) * p * q) / Jz
    xdot[..., ROTORS] = (commands + actuator - rotors) / params.motor_time_constant
    psi = angles[..., 2]
    c, s = np.cos(psi), np.sin(psi)
    xdot[..., 16] = reference[..., 0] - (c * v[..., 0] + s * v[..., 1])
    xdot[..., 17] = reference[..., 1] - (-s * v[..., 0] + c * v[..., 1])
    return xdot, commands


def level_thrust(speed: float, params: QuadcopterParameters) -> float:
    """Total rotor thrust [N] of straight level flight at ``speed`` [m/s]: weight and drag."""
    return float(np.hypot(params.mass * params.gravity, params.drag * speed**2))


def trim_state(
    speed: float, altitude: float, params: QuadcopterParameters, position=(0.0, 0.0)
) -> np.ndarray:
    """The (18,) state of straight level flight at ``speed`` along x at ``altitude``."""
    theta = float(trim_pitch(speed, params))
    thrust = level_thrust(speed, params)
    x = np.zeros(STATES)
    x[0], x[1], x[2] = position[0], position[1], altitude
    x[3] = speed
    x[7] = theta
    x[ROTORS] = thrust / 4.0
    return x
