r"""Batched simulator: many runs of the formation advanced together with fixed-step RK4.

State per run: ``[x_0 (18), xi_0 (3), x_1 (18), xi_1 (3), ...]`` — every vehicle and its
sampled uncertainty. The batch is stored as one array of shape (21, N, runs), row-major: each
state of every vehicle and run is one contiguous row, and one numpy call on a row advances it
for the whole batch. The right-hand side (:class:`_Formation`) evaluates the dynamics of
:mod:`lfexplorer.uav.dynamics` in about ninety such calls whatever the batch and the
formation, into arrays made once (no allocation, no ``np.stack`` per evaluation). The cost of
a run is then set by numpy's per-call overhead for small batches and by the arithmetic for
large ones: chunks of a few hundred runs are close to the best per run.

**The delays.** Nothing flows back along a link, every follower's dynamics are time invariant,
and each follower sits exactly at its trim until its delayed link shows a change (a link
carries the trim values before ``t = tau_k``, and the leader is at trim at ``t = 0``). So the
follower of a pair with delay tau is the *undelayed* follower shifted in time,
``x_1(t) = x_1^0(t - tau)``, and by induction along the links follower k of a formation is its
undelayed trajectory shifted by its *cumulative* delay ``c_k = c_parent + tau_k`` (star:
``c_k = tau_k``; chain: ``tau_1 + ... + tau_k``), the undelayed trajectories being those of all
vehicles integrated together, each driven by its parent at the same time. The deviation of
follower k is ``delta_k(t) = p_k^0(t - c_k) - F_k(x_parent^0(t - c_parent))``. The simulator
integrates the undelayed formation and reads positions and headings at ``t - c`` by cubic
Hermite interpolation between steps (from the states and derivatives RK4 computes anyway).
This is the exact delay of the reference simulator, with no delay buffer and no interpolation
inside the integration; it holds because each run's followers start at rest at their trim.

**The step.** At most ``MAX_STEP = 0.025`` s (``horizon / ceil(horizon / MAX_STEP)``): the
fastest modes of the linearized loop closed with sampled members (motor lag 1/0.03 s with the
uncertainty's feedthrough, uncertainty poles up to 50 rad/s) have ``|lambda| <= 51.3`` rad/s
over 1000 members of the paper's set, so ``|h lambda| <= 1.3``, inside RK4's stability
interval (2.78 on the real axis). Measured against the reference solve_ivp simulator (rtol and
atol 1e-13, seed 1, delays from 0 to tau_max), as the largest error over the run relative to
the deviation's peak:

=====================  ==========  ==========  ==========
gust                   h = 0.0125  h = 0.025   h = 0.05
=====================  ==========  ==========  ==========
step (8 runs)          1.0e-7      1.7e-6      3.0e-5
member worst (4 runs)  5.2e-9      6.9e-8      1.2e-6
=====================  ==========  ==========  ==========

(fourth order: x16 per doubling of the step). Step gusts, which start and stop within 0.2 s,
are the hardest; the worst-case gusts of the default study are held over 0.05 s (whole steps
on both grids, so the same signal) and their runs are accurate to 1e-7. The tests check 5e-6
with step gusts. Doubling the step from the 0.0125 s of earlier versions halved the cost; the
lower bounds move by the integration error (see :mod:`lfexplorer.montecarlo`). Disturbances
are constant within each step (gust edges on the step grid, worst-case signals as a
zero-order hold), so RK4 keeps its fourth order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..sampling import MAX_ORDER
from .dynamics import STATES, _inverse_mixer, mixer, trim_pitch
from .formation import formation_point

#: Largest RK4 step [s] (see the module docstring).
MAX_STEP = 0.025
#: Rows of one vehicle and its uncertainty in the batch state.
WIDTH = STATES + MAX_ORDER
#: States read at delayed times: plan-frame position and heading (what F_k needs).
_READ = [0, 1, 8]
#: Steps whose delayed reads are buffered and interpolated together.
_BLOCK = 32


@dataclass(frozen=True, eq=False)
class BatchRun:
    """Output of :func:`simulate_batch`.

    Attributes
    ----------
    times : (M,) ndarray
        History times [s] (multiples of the step).
    deviations : (runs, N - 1, M, 2) ndarray
        ``delta_k(t)`` [m] of every follower k = 1 .. N-1 relative to the nominal run (trim),
        at ``times``.
    observed : int
        The scenario's observed follower.
    """

    times: np.ndarray
    deviations: np.ndarray
    observed: int = 1

    @property
    def deviation(self) -> np.ndarray:
        """``delta_E(t)`` (runs, M, 2) [m] of the observed follower."""
        return self.deviations[:, self.observed - 1]

    @property
    def final(self) -> np.ndarray:
        """``delta_E(T)`` (runs, 2) [m] of the observed follower."""
        return self.deviation[:, -1]


def grid_step(horizon: float, max_step: float = MAX_STEP) -> float:
    """The largest step <= ``max_step`` that divides ``horizon`` into whole steps [s]."""
    if not (isinstance(max_step, int | float) and math.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be a positive number of seconds; got {max_step!r}")
    return horizon / math.ceil(horizon / max_step - 1e-9)


def simulate_batch(
    scenario,
    forces: np.ndarray,
    *,
    delays: np.ndarray,
    deltas,
    step: float | None = None,
    history_stride: int = 10,
) -> BatchRun:
    """Simulate ``runs`` members of the nonlinear formation from trim over the horizon.

    Parameters
    ----------
    scenario : Scenario
    forces : (runs, S, 2) ndarray
        Wind force on the leader [N] during each of the ``S = horizon / step`` steps.
    delays : (runs, N - 1) ndarray
        Delay tau_k [s] of each link k = 1 .. N-1 (a pair also takes (runs,)).
    deltas : sequence of N DeltaSamples
        Each vehicle's uncertainty on its rotor command deviations, one per run; the leader's
        first.
    step : float, optional
        RK4 step [s]; the horizon must be a whole number of steps (default:
        :func:`grid_step` of the horizon).
    history_stride : int
        Record the deviations every this many steps (and at the end).
    """
    horizon = scenario.horizon
    step = grid_step(horizon) if step is None else step
    steps = round(horizon / step)
    if steps < 1 or abs(steps * step - horizon) > 1e-9 * horizon:
        raise ValueError(
            f"step must divide the horizon {horizon:g} s into whole steps; got {step:g} s"
        )
    runs = forces.shape[0]
    if forces.shape != (runs, steps, 2):
        raise ValueError(f"forces must have shape ({runs}, {steps}, 2); got {forces.shape}")
    N = scenario.vehicles
    delays = np.asarray(delays, dtype=float)
    if N == 2 and delays.shape == (runs,):
        delays = delays[:, None]
    if delays.shape != (runs, N - 1):
        raise ValueError(f"delays must have shape ({runs}, {N - 1}); got {delays.shape}")
    deltas = tuple(deltas)
    if len(deltas) != N or any(d.runs != runs for d in deltas):
        raise ValueError(
            f"deltas must be {N} DeltaSamples of {runs} runs each; got {[d.runs for d in deltas]}"
        )
    trim = scenario.trim()
    form = scenario.formation
    rhs = _Formation(scenario, deltas, runs)
    mass = scenario.vehicle.mass

    recorded = list(range(0, steps + 1, history_stride))
    if recorded[-1] != steps:
        recorded.append(steps)
    times = np.array(recorded) * step
    lags = form.cumulative_delays(delays)
    reader = _DelayedReads(times, lags[:, 1:], step, trim.vehicles[1:, _READ], steps)
    leader_read = np.empty((runs, len(recorded), len(_READ)))

    # State (WIDTH, N, runs): row-major, so that each state of every vehicle and run is one
    # contiguous row and one numpy call advances it for the whole batch. The states are the
    # first rows of the right-hand side's feature arrays.
    z, stage = (G[:WIDTH] for G in rhs.states)
    z[:STATES] = trim.vehicles.T[:, :, None]
    f, k2, k3, k4 = rhs.slopes
    half, sixth = 0.5 * step, step / 6.0
    rhs(0, forces[:, 0].T / mass, 0)
    reader.store(0, z, f)
    slot = 0
    for k in range(steps + 1):
        if k == recorded[slot]:
            leader_read[:, slot] = z[_READ, 0].T
            slot += 1
        if k == steps:
            break
        push = forces[:, k].T / mass
        np.multiply(f, half, out=stage)
        stage += z
        rhs(1, push, 1)
        np.multiply(k2, half, out=stage)
        stage += z
        rhs(1, push, 2)
        np.multiply(k3, step, out=stage)
        stage += z
        rhs(1, push, 3)
        # z + step / 6 (f + 2 (k2 + k3) + k4)
        k2 += k3
        k2 *= 2.0
        k2 += f
        k2 += k4
        k2 *= sixth
        z += k2
        rhs(0, forces[:, k + 1].T / mass if k + 1 < steps else push, 0)
        reader.store(k + 1, z, f)
    read = [leader_read, *reader.values]
    deviations = np.empty((runs, N - 1, len(recorded), 2))
    for k in range(1, N):
        separation, bearing = form.geometry(k)
        point = formation_point(read[form.parent(k)], separation, bearing)
        nominal = scenario.deviation(trim.vehicles[form.parent(k)], trim.vehicles[k], follower=k)
        deviations[:, k - 1] = read[k][..., :2] - point - nominal
    return BatchRun(times, deviations, scenario.observed_follower)


def _rows(indices: np.ndarray):
    """An index of rows ``indices`` of an (N, runs) array: a view where the rows are one
    slice (a chain: 0 .. N-2) or one row broadcast (a star: 0), a gather otherwise."""
    if np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[0]) + indices.size)
    if np.all(indices == indices[0]):
        return slice(int(indices[0]), int(indices[0]) + 1)
    return indices


# Rows of the feature arrays of _Formation: the batch state's rows, then these.
_FORWARD, _LATERAL, _SPEED_REF, _OMEGA_REF, _H_REF, _PITCH_FF, _ONE = range(WIDTH, WIDTH + 7)
_FEATURES = WIDTH + 7


class _Formation:
    """The right-hand side of the whole batch, every vehicle and its uncertainty at once.

    It computes what :func:`lfexplorer.uav.dynamics.rotor_commands` and
    :func:`~lfexplorer.uav.dynamics.vehicle_rhs` compute, with
    :func:`lfexplorer.uav.formation.formation_reference` for the followers fed by their
    undelayed parents (see the module docstring), in about ninety numpy calls on arrays of
    shape (N, runs) per quantity, whatever the formation: the sines and cosines once for the
    cascade and the dynamics; everything affine in the state, the heading-frame velocities and
    the references (the cascade's torques and altitude loop) as a matrix product per vehicle
    (so that a vehicle's numbers do not depend on how many others the batch holds, to the
    bit); the leader's reference set once. Its arrays and their views are made once: ``states`` (two
    feature arrays, a batch state in the first WIDTH rows of each) and ``slopes`` (four
    derivative arrays); ``rhs(i, push, j)`` writes the derivative of ``states[i]`` into
    ``slopes[j]``.
    """

    def __init__(self, scenario, deltas, runs):
        N = scenario.vehicles
        form, vehicle = scenario.formation, scenario.vehicle
        self.shape = shape = (N, runs)
        self.parent = _rows(np.array([form.parent(k) for k in range(1, N)]))
        separation = np.array([form.geometry(k)[0] for k in range(1, N)])[:, None]
        bearing = np.array([form.geometry(k)[1] for k in range(1, N)])[:, None]
        self.offset = np.stack([separation * np.cos(bearing), separation * np.sin(bearing)])
        self.tan_bearing = np.tan(bearing)
        self.turn_gain = 1.0 / (separation * np.cos(bearing))
        self.gains = np.array([scenario.k_v, scenario.k_omega])[:, None, None]
        constant = np.asarray  # 0-d arrays: cheaper in ufuncs than Python floats
        self.drag, self.weight = constant(vehicle.drag), constant(vehicle.mass * vehicle.gravity)
        self.friction = constant(vehicle.drag / vehicle.mass)
        self.gravity = constant(vehicle.gravity)
        self.inverse_lag = constant(1.0 / vehicle.motor_time_constant)
        Jx, Jy, Jz = vehicle.inertia_xx, vehicle.inertia_yy, vehicle.inertia_zz
        # -w x J w: (Jy - Jz) q r / Jx, (Jz - Jx) p r / Jy, (Jx - Jy) p q / Jz
        self.gyroscopic = np.array([(Jy - Jz) / Jx, (Jz - Jx) / Jy])[:, None, None]
        self.gyroscopic_z = constant((Jx - Jy) / Jz)
        trim_commands = scenario.trim().commands
        self.trim_commands = trim_commands[:, None, None]
        self.cascade = np.ascontiguousarray(_cascade_map(scenario, trim_commands)[:, 2:])
        self.thrust_column = np.ascontiguousarray(_inverse_mixer(vehicle)[:, :1, None])
        inertia = np.array([Jx, Jy, Jz])[:, None]
        self.torques = np.ascontiguousarray(mixer(vehicle)[1:] / inertia)
        self.plan_velocity = np.array([scenario.speed, 0.0, 0.0])[:, None, None]
        # [[A, B], [C, D]] of every run's uncertainty: (7, 7, N * runs).
        systems = np.stack(
            [
                np.block([[delta.A, delta.B], [delta.C, delta.D]]).transpose(1, 2, 0)
                for delta in deltas
            ],
            axis=2,
        )
        self.systems = np.ascontiguousarray(systems).reshape(7, 7, N * runs)

        reference = scenario.leader_reference()
        leader = [*reference[[0, 2, 3]], trim_pitch(reference[0], vehicle)]
        self.states = [np.zeros((_FEATURES, *shape)) for _ in range(2)]
        for G in self.states:
            G[[_SPEED_REF, _OMEGA_REF, _H_REF, _PITCH_FF], 0] = np.array(leader)[:, None]
            G[_ONE] = 1.0
        self.slopes = [np.zeros((WIDTH, *shape)) for _ in range(4)]
        self._state_views = [_state_views(G, self.parent) for G in self.states]
        self._slope_views = [_slope_views(out) for out in self.slopes]
        self._work = _work_arrays(N, runs)

    def __call__(self, i, push, j):
        """Write the derivative of ``states[i]`` into ``slopes[j]``; ``push`` (2, runs) is the
        wind force on the leader divided by its mass [m/s^2]."""
        S, D, W = self._state_views[i], self._slope_views[j], self._work
        # Sines and cosines from t = tan(angle / 2): sin = 2 t / (1 + t^2), cos = 2 / (1 + t^2)
        # - 1, to an absolute 1e-16 (numpy's tan is several times faster than sin and cos).
        np.multiply(S.angles, 0.5, out=W.sines)
        np.tan(W.sines, out=W.sines)
        np.multiply(W.sines, W.sines, out=W.cosines)
        W.cosines += 1.0
        np.divide(2.0, W.cosines, out=W.cosines)
        W.sines *= W.cosines
        W.cosines -= 1.0
        # Heading-frame velocity [forward, lateral] = R(psi)^T [vx, vy].
        np.multiply(W.cp, S.vxy, out=W.a)  # [cp vx, cp vy]
        np.multiply(W.sp, S.vxy, out=W.b)  # [sp vx, sp vy]
        np.add(W.a[0], W.b[1], out=S.forward)
        np.subtract(W.a[1], W.b[0], out=S.lateral)
        self._references(S, W)

        # The cascade's affine part: thrust / m of the rotors, m (g + climb) and the command
        # deviations v but for their part from the collective thrust command T.
        for features, extra in zip(S.cascade_in, W.extra_of, strict=True):  # a vehicle each:
            np.matmul(self.cascade, features, out=extra)  # the same sums whatever N
        np.einsum("inr,inr->nr", S.velocity, S.velocity, out=W.speed)
        np.sqrt(W.speed, out=W.speed)
        np.multiply(W.speed, S.velocity, out=W.speed_v)  # |v| v
        tilt = np.multiply(W.ct, W.cf, out=W.direction[2])  # cos(roll) cos(pitch)
        np.multiply(W.speed_v[2], self.drag, out=W.thrust)
        W.thrust += W.heave
        W.thrust /= tilt
        np.copyto(W.u_xi, S.xi)
        np.multiply(self.thrust_column, W.thrust, out=W.v)
        W.v += W.extra_v

        # The uncertainties: [xi'; w] = [[A, B], [C, D]] [xi; v].
        np.einsum("mnk,nk->mk", self.systems, W.u_flat, out=W.y_flat)
        np.copyto(D.xi, W.y_xi)

        # Kinematics; thrust along the body z axis, drag and the wind.
        np.subtract(S.velocity, self.plan_velocity, out=D.kinematics)
        np.multiply(W.st, W.cf, out=W.tilt_x)
        np.multiply(W.cp_sp, W.tilt_x, out=W.a)  # [cp st cf, sp st cf]
        np.multiply(W.cp_sp, W.sf, out=W.b)  # [cp sf, sp sf]
        np.add(W.a[0], W.b[1], out=W.direction[0])
        np.subtract(W.a[1], W.b[0], out=W.direction[1])
        W.direction *= W.lift
        W.speed_v *= self.friction
        np.subtract(W.direction, W.speed_v, out=D.acceleration)
        D.acceleration[2] -= self.gravity
        D.push += push
        # Euler angle rates of the body rates.
        np.multiply(S.q, W.sf_cf, out=W.a)  # [q sf, q cf]
        np.multiply(S.r, W.cf_sf, out=W.b)  # [r cf, r sf]
        np.add(W.a[0], W.b[0], out=W.turning)
        np.subtract(W.a[1], W.b[1], out=D.pitch_rate)
        np.divide(W.turning, W.ct, out=D.yaw_rate)
        np.divide(W.st, W.ct, out=W.tan)
        W.tan *= W.turning
        np.add(S.p, W.tan, out=D.roll_rate)
        # Body rates: J w' = tau - w x J w.
        for rotors, rates in zip(S.rotors_of, D.rates_of, strict=True):
            np.matmul(self.torques, rotors, out=rates)
        np.multiply(S.r, S.qp, out=W.a)  # [q r, p r]
        W.a *= self.gyroscopic
        D.rates_xy += W.a
        if self.gyroscopic_z:
            D.rates[2] += self.gyroscopic_z * (S.p * S.q)
        # Rotor lags: (commands + w - f) / lag, commands = v + trim; velocity-error integrals.
        np.add(W.v, W.y_w, out=W.lag)
        W.lag -= S.rotors
        W.lag += self.trim_commands
        np.multiply(W.lag, self.inverse_lag, out=D.lags)
        np.subtract(S.speed_ref, S.forward, out=D.integral_x)
        np.negative(S.lateral, out=D.integral_y)

    def _references(self, S, W):
        """The followers' rows v_ref, omega_ref, h_ref and pitch_ff: their formation law fed by
        their parents' link signals (:func:`lfexplorer.uav.formation.formation_reference`)."""
        P = self.parent
        cpp, spp = W.cp[P], W.sp[P]
        # Formation point F = p_parent - R(psi_parent) offset; d = F - p.
        a, b, d = W.pair_a, W.pair_b, W.d
        np.multiply(cpp, self.offset, out=a)  # [cpp bx, cpp by]
        np.multiply(spp, self.offset, out=b)  # [spp bx, spp by]
        np.subtract(S.position[:, P], S.position_f, out=d)
        d[0] -= np.subtract(a[0], b[1], out=W.f)
        d[1] -= np.add(b[0], a[1], out=W.f)
        # [K_v e_f, K_omega e_l], [e_f, e_l] = R(psi)^T d.
        np.multiply(W.c_f, d, out=a)  # [c dx, c dy]
        np.multiply(W.s_f, d, out=b)  # [s dx, s dy]
        np.add(a[0], b[1], out=W.e[0])
        np.subtract(a[1], b[0], out=W.e[1])
        W.e *= self.gains
        # v_1 [cos(beta - phi) / cos(phi), sin(beta) / (d cos(phi))], beta = psi_parent - psi.
        np.multiply(cpp, W.heading_f, out=a)  # [cpp s, cpp c]
        np.multiply(spp, W.heading_f, out=b)  # [spp s, spp c]
        cos_beta = np.add(a[1], b[0], out=W.f)
        sin_beta = np.subtract(b[1], a[0], out=W.law[1])
        np.multiply(sin_beta, self.tan_bearing, out=W.law[0])
        W.law[0] += cos_beta
        W.law[1] *= self.turn_gain
        W.law *= S.forward[P]
        np.add(W.law, W.e, out=S.references_f)
        np.copyto(S.h_ref_f, S.h[P])
        speed = S.speed_ref_f
        np.abs(speed, out=W.f)
        W.f *= speed
        W.f *= self.drag
        np.arctan2(W.f, self.weight, out=S.pitch_ff_f)


class _Views:
    """Named views of an array, made once."""

    def __init__(self, **views):
        self.__dict__.update(views)


def _state_views(G, parent) -> _Views:
    return _Views(
        angles=G[6:9],
        vxy=G[3:5],
        velocity=G[3:6],
        p=G[9],
        q=G[10],
        r=G[11],
        qp=G[10:8:-1],  # [q, p]
        rotors=G[12:16],
        rotors_of=[G[12:16, i] for i in range(G.shape[1])],
        xi=G[STATES:WIDTH],
        forward=G[_FORWARD],
        lateral=G[_LATERAL],
        cascade_in=[G[2:, i] for i in range(G.shape[1])],
        position=G[0:2],
        position_f=G[0:2, 1:],
        h=G[2],
        speed_ref=G[_SPEED_REF],
        speed_ref_f=G[_SPEED_REF, 1:],
        references_f=G[_SPEED_REF : _OMEGA_REF + 1, 1:],
        h_ref_f=G[_H_REF, 1:],
        pitch_ff_f=G[_PITCH_FF, 1:],
    )


def _slope_views(out) -> _Views:
    return _Views(
        kinematics=out[0:3],
        acceleration=out[3:6],
        push=out[3:5, 0],
        roll_rate=out[6],
        pitch_rate=out[7],
        yaw_rate=out[8],
        rates=out[9:12],
        rates_of=[out[9:12, i] for i in range(out.shape[1])],
        rates_xy=out[9:11],
        lags=out[12:16],
        integral_x=out[16],
        integral_y=out[17],
        xi=out[STATES:WIDTH],
    )


def _work_arrays(N, runs) -> _Views:
    trig = np.empty((2, 3, N, runs))
    extra = np.empty((6, N, runs))
    u = np.empty((MAX_ORDER + 4, N, runs))
    y = np.empty((MAX_ORDER + 4, N, runs))
    law = np.empty((2, N - 1, runs))
    return _Views(
        sines=trig[0],
        cosines=trig[1],
        sf=trig[0, 0],
        st=trig[0, 1],
        sp=trig[0, 2],
        cf=trig[1, 0],
        ct=trig[1, 1],
        cp=trig[1, 2],
        sf_cf=trig[:, 0],  # [sin, cos] of roll
        cf_sf=trig[::-1, 0],
        cp_sp=trig[::-1, 2],  # [cos, sin] of yaw
        heading_f=trig[:, 2, 1:],  # [sin, cos] of the followers' yaw
        s_f=trig[0, 2, 1:],
        c_f=trig[1, 2, 1:],
        a=np.empty((2, N, runs)),
        b=np.empty((2, N, runs)),
        extra_of=[extra[:, i] for i in range(N)],
        lift=extra[0],
        heave=extra[1],
        extra_v=extra[2:],
        speed=np.empty((N, runs)),
        speed_v=np.empty((3, N, runs)),
        direction=np.empty((3, N, runs)),
        tilt_x=np.empty((N, runs)),
        thrust=np.empty((N, runs)),
        u_flat=u.reshape(7, -1),
        u_xi=u[:MAX_ORDER],
        v=u[MAX_ORDER:],
        y_flat=y.reshape(7, -1),
        y_xi=y[:MAX_ORDER],
        y_w=y[MAX_ORDER:],
        turning=np.empty((N, runs)),
        tan=np.empty((N, runs)),
        lag=np.empty((4, N, runs)),
        pair_a=np.empty((2, N - 1, runs)),
        pair_b=np.empty((2, N - 1, runs)),
        d=np.empty((2, N - 1, runs)),
        e=np.empty((2, N - 1, runs)),
        f=np.empty((N - 1, runs)),
        law=law,
    )


def _cascade_map(scenario, trim_commands) -> np.ndarray:
    """The affine part of the control cascade as a (6, F) matrix on the features of
    :class:`_Formation` (a row of ones carries the constants): ``thrust / m`` of the rotors,
    ``m (g + climb)`` of the altitude loop, and the rotor command deviations ``v`` but for the
    part from the collective thrust command (which is divided by ``cos(roll) cos(pitch)``).
    Columns 0 and 1 (plan-frame X, Y) are zero."""
    vehicle, gains = scenario.vehicle, scenario.controller
    m, Jx, Jy, Jz = vehicle.mass, vehicle.inertia_xx, vehicle.inertia_yy, vehicle.inertia_zz
    wn2 = gains.attitude_bandwidth**2
    damping = 2 * gains.attitude_damping * gains.attitude_bandwidth
    k, k_i = gains.velocity, gains.velocity_integral
    cascade = np.zeros((6, _FEATURES))
    cascade[0, 12:16] = mixer(vehicle)[0] / m
    # m (g + k_h (h_ref - h) - k_climb v_z)
    cascade[1, _ONE], cascade[1, _H_REF] = m * vehicle.gravity, m * gains.altitude
    cascade[1, 2], cascade[1, 5] = -m * gains.altitude, -m * gains.climb
    torques = np.zeros((3, _FEATURES))
    # tau_x = Jx (wn^2 (phi_cmd - phi) - 2 zeta wn p), phi_cmd = k lateral - k_i int e_y.
    torques[0, _LATERAL], torques[0, 17] = Jx * wn2 * k, -Jx * wn2 * k_i
    torques[0, 6], torques[0, 9] = -Jx * wn2, -Jx * damping
    # tau_y likewise, theta_cmd = pitch_ff + k (v_ref - forward) + k_i int e_x.
    torques[1, _PITCH_FF], torques[1, 16] = Jy * wn2, Jy * wn2 * k_i
    torques[1, _SPEED_REF], torques[1, _FORWARD] = Jy * wn2 * k, -Jy * wn2 * k
    torques[1, 7], torques[1, 10] = -Jy * wn2, -Jy * damping
    # tau_z = Jz k_yaw (omega_ref - r).
    torques[2, _OMEGA_REF], torques[2, 11] = Jz * gains.yaw_rate, -Jz * gains.yaw_rate
    cascade[2:] = _inverse_mixer(vehicle)[:, 1:] @ torques
    cascade[2:, _ONE] -= trim_commands
    return cascade


class _DelayedReads:
    """The followers' undelayed positions and headings read at ``times - lag`` for every run,
    by cubic Hermite interpolation on the step in which each of those instants falls, from
    the states and derivatives at the ends of the step. The steps' values are buffered and
    the reads falling into :data:`_BLOCK` steps are interpolated together."""

    def __init__(self, times, lags, step, rest, steps):
        runs, followers = lags.shape
        self.step, self.steps = step, steps
        target = times[None, None, :] - lags.T[:, :, None]  # (followers, runs, M)
        self.values = np.empty(target.shape + (len(_READ),))
        for k in range(followers):
            self.values[k][target[k] <= 0.0] = rest[k]  # the vehicle is still at trim
        vehicle, run, slot = np.nonzero(target > 0.0)
        moment = target[vehicle, run, slot]
        interval = np.minimum(np.floor(moment / step).astype(int), steps - 1)
        order = np.argsort(interval, kind="stable")
        self.vehicle, self.run, self.slot = vehicle[order], run[order], slot[order]
        self.interval = interval[order]
        self.fraction = (moment / step - interval)[order][:, None]
        self.bounds = np.searchsorted(self.interval, np.arange(steps + 1))
        size = min(_BLOCK, steps) + 1
        self.x = np.empty((size, len(_READ), followers, runs))
        self.f = np.empty_like(self.x)
        self.first = 0  # the step held in slot 0 of the buffers

    def store(self, k, z, f):
        """Keep the read states of step k (its start) and interpolate once a block is full."""
        at = k - self.first
        np.take(z[:, 1:], _READ, axis=0, out=self.x[at])
        np.take(f[:, 1:], _READ, axis=0, out=self.f[at])
        if at == self.x.shape[0] - 1 or k == self.steps:
            self._interpolate(self.first, k)
            self.x[0], self.f[0] = self.x[at], self.f[at]
            self.first = k

    def _interpolate(self, first, last):
        """Fill every target inside steps ``first .. last - 1`` from the buffers."""
        chosen = slice(self.bounds[first], self.bounds[last])
        vehicle, run = self.vehicle[chosen], self.run[chosen]
        if run.size == 0:
            return
        at = self.interval[chosen] - first
        theta, h = self.fraction[chosen], self.step
        t2, t3 = theta**2, theta**3
        x0, f0 = self.x[at, :, vehicle, run], self.f[at, :, vehicle, run]
        x1, f1 = self.x[at + 1, :, vehicle, run], self.f[at + 1, :, vehicle, run]
        self.values[vehicle, run, self.slot[chosen]] = (
            (2 * t3 - 3 * t2 + 1) * x0
            + (t3 - 2 * t2 + theta) * h * f0
            + (-2 * t3 + 3 * t2) * x1
            + (t3 - t2) * h * f1
        )
