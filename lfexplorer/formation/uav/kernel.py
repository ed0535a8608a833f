r"""The batched simulator's compiled core: RK4 over the horizon, one run at a time.

:func:`integrate` advances every run of a chunk from trim over the whole horizon and reads
each vehicle's plan-frame position and heading at its delayed times (see
:mod:`lfexplorer.formation.uav.batch` for why the delays are time shifts of the undelayed
formation). Its right-hand side, :func:`derivative`, computes for one run what
:func:`lfexplorer.formation.uav.dynamics.rotor_commands`,
:func:`~lfexplorer.formation.uav.dynamics.vehicle_rhs` and
:func:`lfexplorer.formation.uav.formation_law.formation_reference` compute, every vehicle fed by its
undelayed parent, with each vehicle's uncertainty ``[xi'; w] = [[A, B], [C, D]] [xi; v]``.

The functions are compiled by numba and cached on disk: the first use after an install
compiles them (about 6 s), later processes load them. Runs are independent and computed by
the same scalar code, so a run's numbers do not depend on the chunk that holds it, to the
bit. A run of the paper's pair costs about 1.1 ms whatever the chunk's size; the batched
numpy right-hand side it replaces (about ninety calls per RK4 stage) paid 0.2-0.6 s of
per-call overhead per chunk, then about 1 ms a run. It agrees with that one to 1e-14 m.

Layouts (float64, C order): a run's state is ``(N, WIDTH)``, each vehicle's 18 states
(:mod:`lfexplorer.formation.uav.dynamics`) then its uncertainty's ``MAX_ORDER`` states.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .dynamics import MAX_ORDER, READ, STATES, WIDTH, _inverse_mixer, mixer, trim_pitch

#: Entries of the ``constants`` vector of :func:`derivative`.
(
    K_V,
    K_OMEGA,
    MASS,
    DRAG,
    WEIGHT,
    FRICTION,
    GRAVITY,
    INVERSE_LAG,
    J_X,
    J_Y,
    J_Z,
    PLAN_SPEED,
    ATTITUDE_SQUARED,
    ATTITUDE_DAMPING,
    YAW_RATE,
    VELOCITY,
    VELOCITY_INTEGRAL,
    ALTITUDE,
    CLIMB,
    LOW_COMMAND,
    HIGH_COMMAND,
) = range(21)
CONSTANTS = 21
#: Per-follower geometry columns of ``geometry``: the offset's components along and across
#: the parent's heading [m], tan(bearing), 1 / (d_ref cos(bearing)) [1/m].
OFFSET_X, OFFSET_Y, TAN_BEARING, TURN_GAIN = range(4)

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
#: The parts of :func:`derivative`, inlined into it by numba: called, they would cost it 30 %
#: more. Its loops over the vehicles stay in it: a part looping over them itself costs 10 %
#: (the reference counts of its array arguments are then kept around the loop).
_inlined = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_inlined
def _follower_reference(z, trig, n, P, geometry, constants, reference):
    """Follower ``n``'s ``[speed [m/s], yaw rate [rad/s], altitude [m], pitch feed-forward
    [rad]]`` references into ``reference`` (4,), from its parent ``P``'s formation point
    ``F = p_parent - R(psi_parent) offset`` (``geometry`` its (4,) row) and its error
    ``R(psi)^T (F - p)``."""
    spp, cpp = trig[P, 2], trig[P, 5]
    s, c = trig[n, 2], trig[n, 5]
    bx, by = geometry[OFFSET_X], geometry[OFFSET_Y]
    dx = z[P, 0] - z[n, 0] - (cpp * bx - spp * by)
    dy = z[P, 1] - z[n, 1] - (spp * bx + cpp * by)
    e_forward = c * dx + s * dy
    e_lateral = c * dy - s * dx
    cos_beta = cpp * c + spp * s  # beta = psi_parent - psi
    sin_beta = spp * c - cpp * s
    v_parent = cpp * z[P, 3] + spp * z[P, 4]  # the parent's forward speed
    speed = v_parent * (cos_beta + sin_beta * geometry[TAN_BEARING])
    speed += constants[K_V] * e_forward
    turn = v_parent * sin_beta * geometry[TURN_GAIN] + constants[K_OMEGA] * e_lateral
    reference[0] = speed
    reference[1] = turn
    reference[2] = z[P, 2]
    reference[3] = math.atan2(constants[DRAG] * speed * abs(speed), constants[WEIGHT])


@_inlined
def _cascade(x, trig, reference, constants, o):
    """``(wrench, speed)``: the ``(thrust [N], tau_x, tau_y, tau_z [N m])`` the cascade asks
    for (:func:`lfexplorer.formation.uav.dynamics.rotor_commands`) and the airspeed [m/s] of
    one vehicle, from its state ``x`` (WIDTH,), its ``trig`` row (6,) and its ``reference``
    row (4,); its velocity-error integrals' derivatives into ``o`` (WIDTH,)."""
    sp, cf, ct, cp = trig[2], trig[3], trig[4], trig[5]
    vx, vy, vz = x[3], x[4], x[5]
    forward = cp * vx + sp * vy
    lateral = cp * vy - sp * vx
    speed_ref, omega_ref, h_ref, pitch_ff = reference
    wn2, damping = constants[ATTITUDE_SQUARED], constants[ATTITUDE_DAMPING]
    k, k_i = constants[VELOCITY], constants[VELOCITY_INTEGRAL]
    roll_cmd = k * lateral - k_i * x[17]
    pitch_cmd = pitch_ff + k * (speed_ref - forward) + k_i * x[16]
    tau_x = constants[J_X] * (wn2 * (roll_cmd - x[6]) - damping * x[9])
    tau_y = constants[J_Y] * (wn2 * (pitch_cmd - x[7]) - damping * x[10])
    tau_z = constants[J_Z] * constants[YAW_RATE] * (omega_ref - x[11])
    climb = constants[ALTITUDE] * (h_ref - x[2]) - constants[CLIMB] * vz
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    # Drag along z is compensated too: the vertical loop sees a double integrator.
    thrust = constants[MASS] * (constants[GRAVITY] + climb) + constants[DRAG] * speed * vz
    thrust /= ct * cf
    o[16] = speed_ref - forward
    o[17] = -lateral
    return (thrust, tau_x, tau_y, tau_z), speed


@_inlined
def _uncertainty_input(x, wrench, inverse_mixer, trim_commands, constants, u, demanded):
    """The uncertainty's input ``u = [xi; v]`` (7,) of one vehicle: its states ``xi`` from
    ``x`` (WIDTH,) and the rotor command deviations ``v`` [N] of ``wrench = (thrust, tau_x,
    tau_y, tau_z)``, saturated; ``demanded`` (4,) gets ``v`` before the saturation."""
    thrust, tau_x, tau_y, tau_z = wrench
    for i in range(MAX_ORDER):
        u[i] = x[STATES + i]
    for j in range(4):
        v = (
            inverse_mixer[j, 0] * thrust
            + inverse_mixer[j, 1] * tau_x
            + inverse_mixer[j, 2] * tau_y
            + inverse_mixer[j, 3] * tau_z
            - trim_commands[j]
        )
        demanded[j] = v
        u[MAX_ORDER + j] = min(max(v, constants[LOW_COMMAND]), constants[HIGH_COMMAND])


@_inlined
def _uncertainty_and_rotor_lag(x, system, u, trim_commands, constants, o):
    """One vehicle's ``[xi'; w] = [[A, B], [C, D]] [xi; v]`` (``system`` (7, 7), ``u`` (7,)):
    ``xi'`` into ``o`` (WIDTH,), and its rotor thrusts' lag behind ``v + w + trim``."""
    for i in range(MAX_ORDER):
        y = 0.0
        for j in range(7):
            y += system[i, j] * u[j]
        o[STATES + i] = y
    for j in range(4):
        w = 0.0
        for i in range(7):
            w += system[MAX_ORDER + j, i] * u[i]
        command = u[MAX_ORDER + j] + w + trim_commands[j]
        o[12 + j] = (command - x[12 + j]) * constants[INVERSE_LAG]


@_inlined
def _rigid_body(x, trig, speed, mixer, constants, o):
    """One vehicle's kinematics into ``o`` (WIDTH,), at airspeed ``speed`` [m/s]: position,
    velocity (thrust along the body z axis and drag; without the wind), Euler angle and body
    rate derivatives."""
    sf, st, sp = trig[0], trig[1], trig[2]
    cf, ct, cp = trig[3], trig[4], trig[5]
    vx, vy, vz = x[3], x[4], x[5]
    p, q, r = x[9], x[10], x[11]
    lift = (x[12] + x[13] + x[14] + x[15]) / constants[MASS]
    drag = constants[FRICTION] * speed
    o[0] = vx - constants[PLAN_SPEED]
    o[1] = vy
    o[2] = vz
    o[3] = lift * (cp * st * cf + sp * sf) - drag * vx
    o[4] = lift * (sp * st * cf - cp * sf) - drag * vy
    o[5] = lift * (ct * cf) - drag * vz - constants[GRAVITY]
    # Euler angle rates of the body rates.
    turning = q * sf + r * cf
    o[6] = p + st / ct * turning
    o[7] = q * cf - r * sf
    o[8] = turning / ct
    # Body rates: J w' = tau - w x J w.
    Jx, Jy, Jz = constants[J_X], constants[J_Y], constants[J_Z]
    for i in range(3):
        torque = (
            mixer[1 + i, 0] * x[12]
            + mixer[1 + i, 1] * x[13]
            + mixer[1 + i, 2] * x[14]
            + mixer[1 + i, 3] * x[15]
        )
        o[9 + i] = torque
    o[9] = (o[9] - (Jz - Jy) * q * r) / Jx
    o[10] = (o[10] - (Jx - Jz) * p * r) / Jy
    o[11] = (o[11] - (Jy - Jx) * p * q) / Jz


@_jit
def derivative(z, push, systems, model, scratch, out):
    """Write the derivative of one run's state ``z`` (N, WIDTH) into ``out`` (N, WIDTH).

    ``push`` (G, 2) is the wind force over the mass [m/s^2] on vehicles 0 .. G - 1 (G = 1:
    the leader only); ``systems`` (N, 7, 7)
    each vehicle's ``[[A, B], [C, D]]``; ``model`` the tuple of :func:`model_arrays`:
    ``parent`` (N,) int each vehicle's parent (entry 0 unused), ``geometry`` (N, 4) the
    followers' columns (OFFSET_X .. TURN_GAIN), ``leader`` (4,) the leader's speed, yaw-rate,
    altitude and pitch feed-forward references, ``mixer`` (4, 4) rotor thrusts to
    ``[thrust, tau_x, tau_y, tau_z]`` and ``inverse_mixer``, ``trim_commands`` (4,) [N] and
    ``constants`` (CONSTANTS,); ``scratch`` the arrays ``(references (N, 4), trig (N, 6),
    u (7,), demanded (N, 4))``: ``demanded`` gets each rotor command deviation the cascade
    asks for, before the saturation at ``[LOW_COMMAND, HIGH_COMMAND]`` (deviations from
    trim [N]) that the rotors and the uncertainty receive.
    """
    parent, geometry, leader, mixer, inverse_mixer, trim_commands, constants = model
    references, trig, u, demanded = scratch
    N = z.shape[0]
    for n in range(N):
        for i in range(3):  # sines and cosines of roll, pitch, yaw
            trig[n, i] = math.sin(z[n, 6 + i])
            trig[n, 3 + i] = math.cos(z[n, 6 + i])
    references[0] = leader
    for n in range(1, N):
        _follower_reference(z, trig, n, parent[n], geometry[n], constants, references[n])
    for n in range(N):
        x, o, angles = z[n], out[n], trig[n]
        wrench, speed = _cascade(x, angles, references[n], constants, o)
        _uncertainty_input(x, wrench, inverse_mixer, trim_commands, constants, u, demanded[n])
        _uncertainty_and_rotor_lag(x, systems[n], u, trim_commands, constants, o)
        _rigid_body(x, angles, speed, mixer, constants, o)
        if n < push.shape[0]:  # the wind
            o[3] += push[n, 0]
            o[4] += push[n, 1]


@_jit
def _shifted(z, h, slope, out):
    """``out = z + h slope`` (an RK4 stage's state)."""
    for n in range(z.shape[0]):
        for i in range(z.shape[1]):
            out[n, i] = z[n, i] + h * slope[n, i]


@_jit
def integrate(
    start,
    pushes,
    step,
    systems,
    model,
    lags,
    recorded,
    rest,
    values,
    peaks,
    states,
    slopes,
    demands,
):
    """RK4 of every run from ``start`` (N, WIDTH) over ``pushes.shape[1]`` steps of ``step``
    [s], the delayed reads and the command peaks (and, for a replay, every state).

    ``pushes`` (runs, P + S, G, 2) is the wind force over the mass on vehicles 0 .. G - 1 during
    each step of the undelayed frame, which starts ``P = pushes.shape[1] - S`` steps before
    ``t = 0`` (a follower's own gust reaches it before its parent's signals do; P = 0 with the
    wind on the leader only); ``S = round(recorded[-1])``;
    ``systems`` (runs, N, 7, 7); ``lags`` (runs, N) each vehicle's cumulative delay [s]
    (the leader's 0); ``recorded`` (M,) int the steps of the history times
    ``recorded * step``; ``rest`` (N, 3) the read states at trim; ``model`` that of
    :func:`derivative`. ``values`` (runs, N, M, 3) gets
    X, Y and heading of vehicle n at ``recorded * step - lags[:, n]``: the leader's at the recorded
    steps, a follower's by cubic Hermite interpolation on the step holding the instant (from
    the states and derivatives at its ends), its trim before ``t = 0``. ``peaks`` (runs, N)
    gets each vehicle's largest demanded rotor command deviation ``max_t max_j |v_j|`` [N]
    over the step times (before the saturation: above the margin means it saturated).
    ``states`` and ``slopes`` (runs, S + 1, N, WIDTH) and ``demands`` (runs, S + 1, N, 4) get
    every undelayed state, its derivative and the demanded rotor command deviations at each
    step time, when they have ``runs`` rows (pass arrays of 0 rows to skip: a study needs only
    the reads).
    """
    runs, steps = pushes.shape[0], pushes.shape[1]
    prelude = steps - recorded[-1]
    N = start.shape[0]
    z = np.empty_like(start)
    stage = np.empty_like(start)
    f = np.empty_like(start)
    k2 = np.empty_like(start)
    k3 = np.empty_like(start)
    k4 = np.empty_like(start)
    demanded = np.empty((N, 4))
    scratch = (np.empty((N, 4)), np.empty((N, 6)), np.empty(MAX_ORDER + 4), demanded)
    read_x = np.empty((steps + 1, N, 3))
    read_f = np.empty((steps + 1, N, 3))
    half, sixth = 0.5 * step, step / 6.0
    record = states.shape[0] > 0
    for run in range(runs):
        z[:] = start
        system = systems[run]
        push = pushes[run]
        derivative(z, push[0], system, model, scratch, f)
        for n in range(N):
            peaks[run, n] = 0.0
        for k in range(steps + 1):
            for n in range(N):
                for c in range(3):
                    read_x[k, n, c] = z[n, READ[c]]
                    read_f[k, n, c] = f[n, READ[c]]
                for j in range(4):
                    peaks[run, n] = max(peaks[run, n], abs(demanded[n, j]))
            if record:
                states[run, k] = z
                slopes[run, k] = f
                demands[run, k] = demanded
            if k == steps:
                break
            now = push[k]
            _shifted(z, half, f, stage)
            derivative(stage, now, system, model, scratch, k2)
            _shifted(z, half, k2, stage)
            derivative(stage, now, system, model, scratch, k3)
            _shifted(z, step, k3, stage)
            derivative(stage, now, system, model, scratch, k4)
            for n in range(N):
                for i in range(WIDTH):
                    z[n, i] += sixth * (f[n, i] + 2.0 * (k2[n, i] + k3[n, i]) + k4[n, i])
            if k + 1 < steps:
                now = push[k + 1]
            derivative(z, now, system, model, scratch, f)
        for j in range(recorded.shape[0]):
            values[run, 0, j] = read_x[prelude + recorded[j], 0]
        for n in range(1, N):
            for j in range(recorded.shape[0]):
                moment = (recorded[j] * step - lags[run, n]) / step + prelude
                if moment <= 0.0:
                    values[run, n, j] = rest[n]
                    continue
                interval = min(int(math.floor(moment)), steps - 1)
                theta = moment - interval
                t2, t3 = theta * theta, theta * theta * theta
                for c in range(3):
                    values[run, n, j, c] = (
                        (2 * t3 - 3 * t2 + 1) * read_x[interval, n, c]
                        + (t3 - 2 * t2 + theta) * step * read_f[interval, n, c]
                        + (-2 * t3 + 3 * t2) * read_x[interval + 1, n, c]
                        + (t3 - t2) * step * read_f[interval + 1, n, c]
                    )


def model_arrays(scenario) -> tuple:
    """The ``model`` tuple :func:`derivative` takes, for ``scenario``'s vehicles and formation."""
    N, form = scenario.vehicles, scenario.formation
    vehicle, gains = scenario.vehicle, scenario.controller
    parent = np.array([0] + [form.parent(k) for k in range(1, N)], dtype=np.int64)
    geometry = np.zeros((N, 4))
    for k in range(1, N):
        separation, bearing = form.geometry(k)
        geometry[k, OFFSET_X] = separation * math.cos(bearing)
        geometry[k, OFFSET_Y] = separation * math.sin(bearing)
        geometry[k, TAN_BEARING] = math.tan(bearing)
        geometry[k, TURN_GAIN] = 1.0 / (separation * math.cos(bearing))
    reference = scenario.leader_reference()
    leader = np.array([*reference[[0, 2, 3]], trim_pitch(reference[0], vehicle)])
    constants = np.zeros(CONSTANTS)
    constants[K_V], constants[K_OMEGA] = scenario.k_v, scenario.k_omega
    constants[MASS], constants[DRAG] = vehicle.mass, vehicle.drag
    constants[WEIGHT] = vehicle.mass * vehicle.gravity
    constants[FRICTION], constants[GRAVITY] = vehicle.drag / vehicle.mass, vehicle.gravity
    constants[INVERSE_LAG] = 1.0 / vehicle.motor_time_constant
    constants[J_X], constants[J_Y] = vehicle.inertia_xx, vehicle.inertia_yy
    constants[J_Z], constants[PLAN_SPEED] = vehicle.inertia_zz, scenario.speed
    constants[ATTITUDE_SQUARED] = gains.attitude_bandwidth**2
    constants[ATTITUDE_DAMPING] = 2 * gains.attitude_damping * gains.attitude_bandwidth
    constants[YAW_RATE], constants[ALTITUDE] = gains.yaw_rate, gains.altitude
    constants[VELOCITY], constants[VELOCITY_INTEGRAL] = gains.velocity, gains.velocity_integral
    constants[CLIMB] = gains.climb
    trim_commands = scenario.trim().commands
    constants[LOW_COMMAND] = vehicle.min_rotor_thrust - trim_commands[0]
    constants[HIGH_COMMAND] = vehicle.max_rotor_thrust - trim_commands[0]
    arrays = (
        geometry,
        leader,
        mixer(vehicle),
        _inverse_mixer(vehicle),
        trim_commands,
        constants,
    )
    return (parent, *(np.ascontiguousarray(a, dtype=float) for a in arrays))
