"""Several optimizer starts on worker processes: the pool kept for them (its idle workers exit
after :data:`POOL_IDLE_SECONDS`), the resolved IQC basis of each start, and the best start."""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import threading
from concurrent.futures import BrokenExecutor

from joblib.externals.loky import ProcessPoolExecutor

from .._validation import worker_count
from .results import WorstCaseGainResult, judged
from .system import UncertainSystem
from .uncertainty import DEFAULT_BASIS_POLE, DynamicUncertainty, automatic_pole

#: Seconds an idle worker of the optimizer starts' pool lives on (the next call after that
#: starts a new one, about a second): no process outlives its use by more than this.
POOL_IDLE_SECONDS = 300


_POOL: dict = {}  # "executor" and its "workers", kept for later calls


_POOL_LOCK = threading.Lock()


def submit(workers: int, function, *args):
    """Run ``function(*args)`` in the processes kept for the extra optimizer starts.

    loky's executor: spawned processes (callers such as the dashboard run threads), no
    re-import of the caller's script, and not the pool that ``joblib.Parallel`` reuses (the
    Monte-Carlo may be using that one from another thread at the same time).
    """
    with _POOL_LOCK:
        if _POOL.get("workers", 0) < workers:
            renew_pool(workers)
        try:
            return _POOL["executor"].submit(function, *args)
        except BrokenExecutor:  # a worker died since the last call: start afresh
            return renew_pool(workers).submit(function, *args)


def renew_pool(workers: int):
    if "executor" in _POOL:
        _POOL["executor"].shutdown(wait=False)
    executor = ProcessPoolExecutor(max_workers=workers, timeout=POOL_IDLE_SECONDS)
    _POOL.update(executor=executor, workers=workers)
    return _POOL["executor"]


def worker_processes(tasks: int, n_jobs) -> int:
    """Processes for ``tasks`` independent problems: ``n_jobs`` as joblib counts it
    (:func:`~lfexplorer._validation.worker_count`), at most one per task."""
    limit = worker_count(n_jobs)
    if multiprocessing.current_process().daemon:
        return 1  # a daemonic worker (e.g. of a multiprocessing pool) cannot have children
    return max(1, min(tasks, limit))


def resolved_basis(system, index: int):
    """The system with its automatic basis poles chosen for start ``index``: -1 for the first,
    the plant's time scale (:func:`lfexplorer.engine.uncertainty.automatic_pole`) for the others
    unless it is within a factor 1.5 of 1 rad/s."""
    if not isinstance(system, UncertainSystem) or not any(
        isinstance(b, DynamicUncertainty) and b.basis_pole is None for b in system.blocks
    ):
        return system
    pole = DEFAULT_BASIS_POLE
    if index > 0:
        candidate = automatic_pole(system.A)
        if abs(math.log(candidate / DEFAULT_BASIS_POLE)) > math.log(1.5):
            pole = candidate
    return system.with_basis_pole(pole)


def _same_class(one, other) -> bool:
    return getattr(one, "blocks", None) == getattr(other, "blocks", None)


def best_start(
    results: list[WorstCaseGainResult], elapsed: float, system: UncertainSystem
) -> WorstCaseGainResult:
    """The start with the smallest bound (the first on ties), with the totals of all starts
    and the largest of their class lower bounds (each is valid for the same class)."""
    best = min(range(len(results)), key=lambda k: (results[k].gamma, k))
    chosen = results[best]
    gammas = tuple(r.gamma for r in results)
    # Starts with another automatic basis pole bound another IQC class: not combined.
    lowers = [
        r.class_lower_bound
        for r in results
        if math.isfinite(r.class_lower_bound) and _same_class(r.system, chosen.system)
    ]
    combined = dataclasses.replace(
        chosen,
        elapsed=elapsed,
        riccati_solves=sum(r.riccati_solves for r in results),
        evaluations=sum(r.evaluations for r in results),
        stiff_solves=sum(r.stiff_solves for r in results),
        start_gammas=gammas,
        class_lower_bound=min(chosen.gamma, max(lowers)) if lowers else chosen.class_lower_bound,
    )
    if len(results) > 1:
        combined = judged(combined, system.without_trivial_blocks())
        listed = ", ".join(f"{g:.6g}" for g in gammas)
        combined = dataclasses.replace(
            combined,
            message=f"{combined.message} [best of {len(results)} optimizer starts: {listed}]",
        )
    return combined
