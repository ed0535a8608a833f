"""Parallel execution in one place: the backends (joblib's loky and threading, Dask), the Dask
client, chunks of runs and their schedule, and worker deaths survived by running the
unfinished chunks again. Used by the Monte-Carlo study, the sweep, the sensitivities and the
design.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import threading
from concurrent.futures.process import BrokenProcessPool

import numpy as np
from joblib import Parallel, delayed, parallel_config
from threadpoolctl import threadpool_limits

BACKENDS = ("loky", "threading", "dask")
#: Workers a Dask cluster is planned for (the chunk schedule; the cluster may have others).
DASK_WORKERS = 8
#: Seconds to wait for a Dask scheduler before reporting it unreachable.
CONNECT_TIMEOUT = 10.0
#: Largest default chunk: about 70 MB of forces and states (larger ones gain nothing per run).
MAX_CHUNK = 2000
#: Largest first chunk of each worker: the first results come back after one small chunk's
#: time (0.15 s for 100 runs on the paper's pair); the later chunks are larger.
FIRST_CHUNK = 100
#: Attempts at the chunks of a study when worker processes die (killed, out of memory):
#: the unfinished chunks are run again, halved if large; after this many attempts the result
#: holds the finished chunks and says how many runs are missing.
ATTEMPTS = 3
#: What a dying worker process raises: joblib's loky backend raises TerminatedWorkerError,
#: a subclass of the standard library's BrokenProcessPool.
WORKER_DEATHS = (BrokenProcessPool,)


def niced(make_chunk, niceness: int):
    """``make_chunk`` whose chunk functions first lower their worker process's priority."""

    def make():
        chunk = make_chunk()
        return None if chunk is None else functools.partial(_nice_chunk, niceness, chunk)

    return make


def _nice_chunk(niceness: int, chunk, start, stop):
    """``chunk(start, stop)`` in a worker whose niceness is raised to ``niceness`` first."""
    if hasattr(os, "getpriority"):
        current = os.getpriority(os.PRIO_PROCESS, 0)
        if current < niceness:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
    return chunk(start, stop)


class Pending:
    """``function(*args)`` computed in a thread; :meth:`result` waits for it (or raises its
    error)."""

    def __init__(self, function, *args):
        self._outcome = None
        self._thread = threading.Thread(target=self._run, args=(function, args), daemon=True)
        self._thread.start()

    def _run(self, function, args):
        try:
            self._outcome = (True, function(*args))
        except Exception as error:  # noqa: BLE001 (re-raised by result())
            self._outcome = (False, error)

    def result(self, cancel: threading.Event | None = None):
        """The value (None if ``cancel`` is set first)."""
        while self._thread.is_alive():
            if cancel is not None and cancel.is_set():
                return None
            self._thread.join(timeout=0.05)
        ok, value = self._outcome
        if not ok:
            raise value
        return value


def chunk_bounds(
    runs: int, workers: int, chunk_size: int | None = None, *, first: int = FIRST_CHUNK
) -> list:
    """``[(start, stop), ...]``: the chunks of ``runs`` runs on ``workers`` workers.

    Each worker's first chunk holds at most ``first`` runs (the first results come quickly);
    the others at most ``chunk_size`` (default: the rest split into about two chunks per
    worker, between 50 and :data:`MAX_CHUNK` runs). Which runs a chunk holds does not change
    the result: each run draws from its own stream.
    """
    first = [first if chunk_size is None else min(chunk_size, first)] * workers
    bounds, at = [], 0
    for size in first:
        if at >= runs:
            break
        bounds.append((at, min(at + size, runs)))
        at = bounds[-1][1]
    rest = runs - at
    if chunk_size is None:
        chunk_size = int(np.clip(math.ceil(rest / (2 * workers)), 50, MAX_CHUNK))
    count = math.ceil(rest / chunk_size)
    for i in range(count):  # equal chunks, none larger than chunk_size
        bounds.append((at + rest * i // count, at + rest * (i + 1) // count))
    return bounds


def run_phases(phases, n_jobs, backend, scheduler, progress, cancel, total, report):
    """Run every chunk of each phase ``(bounds, make_chunk)``, the phases one after the other
    (``make_chunk()`` gives the phase's chunk function ``chunk(start, stop)`` when it starts,
    None if cancelled meanwhile); ``(parts, failure, rerun)``.

    Worker processes that die (killed, out of memory: :data:`WORKER_DEATHS`) cost only their
    chunks: those not finished are run again (chunks over 2 * :data:`FIRST_CHUNK` runs
    halved), up to :data:`ATTEMPTS` attempts in all; then ``failure`` says how many runs are
    missing and why, and the parts hold every chunk that finished (``rerun``: how many chunks
    were run again). Other errors propagate.
    """
    parts, done, failure, rerun = [], 0, None, 0
    with contextlib.ExitStack() as stack:
        if backend == "threading" or (backend != "dask" and n_jobs == 1):
            # In this process: BLAS threads would only compete with the chunks (loky workers
            # get one thread each from joblib).
            stack.enter_context(threadpool_limits(limits=1, user_api="blas"))
        stack.enter_context(backend_context(backend or "loky", scheduler=scheduler))
        for bounds, make_chunk in phases:
            pending = list(bounds)
            if cancel is not None and cancel.is_set():
                return parts, None, rerun
            chunk = make_chunk() if pending else None
            if pending and chunk is None:
                return parts, None, rerun
            for attempt in range(1, ATTEMPTS + 1):
                if not pending:
                    break
                finished = set()
                generator = Parallel(n_jobs=n_jobs, return_as="generator_unordered")(
                    delayed(_run_chunk)(chunk, a, b) for a, b in pending
                )
                try:
                    for part in generator:
                        parts.append(part)
                        finished.add(part["bounds"])
                        done += part["run_index"].size
                        if progress is not None:
                            progress(done, total)
                        report(parts)
                        if cancel is not None and cancel.is_set():
                            return parts, None, rerun
                    pending = []
                except WORKER_DEATHS as error:
                    failure = f"{type(error).__name__}: {error}".split("\n")[0]
                    pending = _split([c for c in pending if c not in finished])
                    rerun += len(pending) if attempt < ATTEMPTS else 0
                finally:
                    generator.close()
    if done == total:
        return parts, None, rerun
    return (
        parts,
        f"{total - done} of {total} runs are missing: worker processes died in each of "
        f"{ATTEMPTS} attempts at their chunks (last: {failure})",
        rerun,
    )


def _run_chunk(chunk, start, stop):
    part = chunk(start, stop)
    part["bounds"] = (start, stop)
    return part


def _split(bounds) -> list:
    """The chunks to run again: those over 2 * FIRST_CHUNK runs halved (less memory)."""
    out = []
    for a, b in bounds:
        if b - a > 2 * FIRST_CHUNK:
            middle = (a + b) // 2
            out += [(a, middle), (middle, b)]
        else:
            out.append((a, b))
    return out


def enter_dask_client(stack: contextlib.ExitStack, scheduler) -> None:
    """Make the Client for ``scheduler`` current within ``stack`` (closed with it if owned)."""
    client, owned = _dask_client(scheduler)
    if owned:
        stack.callback(client.close)
    stack.enter_context(client.as_current())


def _dask_client(scheduler):
    """``(client, owned)``: a Client for ``scheduler`` (address, Client or None)."""
    try:
        from distributed import Client, get_client  # noqa: PLC0415
    except ImportError as error:
        raise ImportError(
            "backend='dask' needs dask.distributed: pip install 'lfexplorer[dask]'"
        ) from error
    if isinstance(scheduler, Client):
        return scheduler, False
    if scheduler is None:
        try:
            return get_client(), False
        except ValueError as error:
            raise ValueError(
                "backend='dask' needs scheduler= (an address such as 'tcp://host:8786' or a "
                "distributed.Client), or a running default client"
            ) from error
    if not isinstance(scheduler, str):
        raise TypeError(
            "scheduler must be an address string or a distributed.Client; "
            f"got {type(scheduler).__name__}"
        )
    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT), True
    except (OSError, TimeoutError) as error:
        raise ConnectionError(
            f"could not reach the Dask scheduler at {scheduler!r} within {CONNECT_TIMEOUT:g} s "
            f"({error})"
        ) from error


@contextlib.contextmanager
def backend_context(backend: str, *, scheduler=None):
    """joblib's ``Parallel`` runs on ``backend`` within this context; for ``"dask"`` the
    Client of ``scheduler`` (an address, a Client, or None: a local cluster) is made current
    and closed after if it was opened here (the Monte-Carlo study's backends, shared by the
    sweep, the sensitivities and the design)."""
    with contextlib.ExitStack() as stack:
        if backend == "dask":
            enter_dask_client(stack, scheduler)
        stack.enter_context(parallel_config(backend=backend))
        yield
