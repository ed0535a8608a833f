"""Built-in example systems: a small robust-control loop, a published benchmark, and random
test systems."""

from __future__ import annotations

import numpy as np

from .system import UncertainSystem
from .uncertainty import DelayUncertainty, DynamicUncertainty


def actuator_delay_loop(
    *, bound: float = 0.2, max_delay: float = 0.3, kp: float = 1.0, kd: float = 0.8
) -> UncertainSystem:
    """A lightly damped mass-spring plant with PD control, an uncertain actuator and a delayed
    position measurement.

    Plant ``p'' + 0.4 p' + p = u_a + d``; controller ``u = -kp y - kd p'``; actuator
    ``u_a = u + w_1`` with ``w_1 = Delta v_1``, ``v_1 = u`` (relative, ||Delta|| <= bound);
    measurement ``y = p + w_2`` with ``w_2 = p(t - tau) - p(t)``, ``v_2 = p``.
    Disturbance d is a force [N]; performance e = p [m].
    """
    A = np.array([[0.0, 1.0], [-1.0 - kp, -0.4 - kd]])
    B = np.array([[0.0, 0.0, 0.0], [1.0, -kp, 1.0]])
    C = np.array([[-kp, -kd], [1.0, 0.0], [1.0, 0.0]])
    D = np.array([[0.0, -kp, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    return UncertainSystem(
        A, B, C, D, blocks=[DynamicUncertainty(bound), DelayUncertainty(max_delay)]
    )


#: Best finite-horizon bound published for :func:`fast_plant_benchmark` (LTVTools' LTI
#: uncertainty demo, T = 20 s, basis order 1, pole -10: "Robust gain = 1.2168").
FAST_PLANT_PUBLISHED_BOUND = 1.2168


def fast_plant_benchmark(
    *, bound: float = 1.0, basis_order: int = 1, basis_pole: float | None = None
) -> UncertainSystem:
    """A 4-state plant with fast, lightly damped modes and one SISO LTI uncertainty.

    The data of LTVTools' "Uncertain LTV example" (``LTIUncExData1``, system 7, entries rounded
    to 0.1 as there); analysed there with the induced L2 measure over T = 20 s. Its modes are
    near 12 rad/s, so the IQC basis pole -1 (this package's default) is far from the plant's
    time scale; the automatic basis (``basis_pole=None``, the default) also tries one there.
    Inputs ``[w; d]``, outputs ``[v; e]``.

    Parameters
    ----------
    bound : float
        ``||Delta||_inf <= bound`` (1 in the publication).
    basis_order, basis_pole : int, float or None
        The IQC basis of the block (:class:`lfexplorer.DynamicUncertainty`).
    """
    A = np.array(
        [
            [-0.8, -1.3, -2.1, -2.5],
            [2.0, -0.9, -8.4, 0.7],
            [2.0, 8.6, -0.5, 12.5],
            [2.1, -0.3, -12.6, -0.6],
        ]
    )
    B = np.array([[-0.6, 1.0], [0.0, 0.2], [0.0, 0.4], [-1.3, -0.2]])
    C = np.array([[-1.4, 0.0, 0.5, 0.0], [0.0, -0.1, 1.0, 0.0]])
    D = np.array([[-0.3, 0.0], [0.0, 0.0]])
    block = DynamicUncertainty(bound, basis_order=basis_order, basis_pole=basis_pole)
    return UncertainSystem(A, B, C, D, blocks=[block])


def random_stable_matrix(n: int, rng, *, slowest: float = 0.2, fastest: float = 3.0):
    """A random (n, n) Hurwitz matrix: eigenvalues with real parts in [-fastest, -slowest]."""
    rng = np.random.default_rng(rng)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    T = np.diag(-rng.uniform(slowest, fastest, n))
    # Some complex pairs: 2x2 rotation blocks on the diagonal.
    for i in range(0, n - 1, 4):
        omega = rng.uniform(0.5, 2.0)
        T[i, i + 1], T[i + 1, i] = omega, -omega
        T[i + 1, i + 1] = T[i, i]
    return Q @ T @ Q.T


def random_uncertain_system(
    states: int,
    rng,
    *,
    bounds=(0.2, 0.2),
    max_delays=(0.3,),
    disturbances: int = 2,
    outputs: int = 2,
    loop_gain: float = 0.4,
) -> UncertainSystem:
    """A random stable system with 1x1 dynamic blocks and 1-channel delay blocks.

    The uncertainty channels are scaled so that the peak over a frequency grid of
    ``||diag(sizes) G_vw(jw)||`` is ``loop_gain`` (size = bound, or 2 for a delay since
    ``|e^{-jw tau} - 1| <= 2``): robustly stable by the small-gain theorem when < 1.
    """
    rng = np.random.default_rng(rng)
    blocks = [DynamicUncertainty(b) for b in bounds] + [DelayUncertainty(t) for t in max_delays]
    k = len(blocks)
    A = random_stable_matrix(states, rng)
    B = rng.standard_normal((states, k + disturbances)) / np.sqrt(states)
    C = rng.standard_normal((k + outputs, states)) / np.sqrt(states)
    sizes = np.array([b.bound if isinstance(b, DynamicUncertainty) else 2.0 for b in blocks])
    omega = np.logspace(-2, 2, 200)
    peak = max(
        np.linalg.norm(
            sizes[:, None] * (C[:k] @ np.linalg.solve(1j * w * np.eye(states) - A, B[:, :k])), 2
        )
        for w in omega
    )
    C[:k] *= loop_gain / peak
    D = np.zeros((k + outputs, k + disturbances))
    return UncertainSystem(A, B, C, D, blocks=blocks)
