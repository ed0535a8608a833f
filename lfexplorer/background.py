"""Work in a separate process that can be stopped at once: :func:`start` and :class:`Job`.

An analysis cannot be interrupted from inside (it is a long chain of Riccati solves), and a
thread cannot be killed. So interfaces that must drop stale work (the dashboard, when a
slider moves on) run it in a child process, which :meth:`Job.cancel` terminates together
with the worker processes it started (its own process group on POSIX).

Children come from a *forkserver* that has imported lfexplorer once, so a job starts in tens
of milliseconds and the parent's threads (a web server's) are never forked.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import signal
import threading
import time
import traceback
import weakref

from ._validation import integer_in_range

#: Modules the fork server imports once for every child.
PRELOAD = ["lfexplorer.formation.analysis", "lfexplorer.cache", "lfexplorer.montecarlo.study"]

_context_lock = threading.Lock()
_context = None
#: Jobs not yet finished, stopped (with their workers) when this process exits.
_live: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _stop_live_jobs():
    for job in list(_live):
        job.cancel()


def _multiprocessing_context():
    global _context
    with _context_lock:
        if _context is None:
            methods = multiprocessing.get_all_start_methods()
            method = "forkserver" if "forkserver" in methods else "spawn"
            _context = multiprocessing.get_context(method)
            if method == "forkserver":
                _context.set_forkserver_preload(PRELOAD)
        return _context


def _child(connection, function, args, kwargs, niceness):
    if hasattr(os, "setsid"):
        os.setsid()  # its own process group: cancel() also stops the workers it starts
    if niceness and hasattr(os, "nice"):
        os.nice(niceness)  # inherited by the worker processes it starts
    try:
        outcome = ("ok", function(*args, **kwargs))
    except BaseException as error:  # noqa: BLE001 (sent to the parent, which reports it)
        outcome = ("error", f"{type(error).__name__}: {error}", traceback.format_exc())
    try:
        connection.send(outcome)
    finally:
        connection.close()


class JobFailed(RuntimeError):
    """The job raised (the message is its error) or its process died."""


class JobCancelled(RuntimeError):
    """The job was cancelled before it finished."""


class Job:
    """A function running in a child process (see :func:`start`)."""

    def __init__(
        self, function, args=(), kwargs=None, *, name: str = "lfexplorer job", niceness: int = 0
    ):
        context = _multiprocessing_context()
        self._receiver, sender = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_child,
            args=(sender, function, tuple(args), dict(kwargs or {}), niceness),
            name=name,
        )
        # Daemonic: a job starts no process pool of its own, so an analysis runs its two
        # problems one after the other. Measured on 2 busy cores (a test run beside): T = 4 s,
        # 8.4 s so against 26.9 s with a pool of two.
        self._process.daemon = True
        self._cancelled = threading.Event()
        self._outcome = None
        # Several threads may wait on one job (sessions sharing it): one of them receives the
        # outcome; without the lock another saw the closed pipe and took it for a dead process.
        self._receiving = threading.Lock()
        self.started = time.perf_counter()
        self._process.start()
        sender.close()
        _live.add(self)

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def done(self) -> bool:
        """Whether it has finished (result, error or cancelled)."""
        return self._outcome is not None or self._cancelled.is_set() or self._poll(0.0)

    def _poll(self, timeout: float) -> bool:
        if self._outcome is not None:
            return True
        if not self._receiving.acquire(timeout=timeout):
            return self._outcome is not None
        try:
            if self._outcome is None:
                self._outcome = self._receive(timeout)
            return self._outcome is not None
        finally:
            self._receiving.release()

    def _receive(self, timeout: float):
        """The child's outcome if it arrives within ``timeout``, or None (under the lock)."""
        died = ("error", "its process died (exit code {})", "")
        try:
            if self._receiver.poll(timeout):
                outcome = self._receiver.recv()
                self._process.join()
                return outcome
        except (EOFError, OSError):
            self._process.join(1.0)
            return (died[0], died[1].format(self._process.exitcode), "")
        if not self._process.is_alive() and not self._receiver.poll(0.0):
            return (died[0], died[1].format(self._process.exitcode), "")
        return None

    def result(self, timeout: float | None = None):
        """The function's return value; raises JobFailed, JobCancelled or TimeoutError."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._poll(0.1):
            if self._cancelled.is_set():
                raise JobCancelled("the job was cancelled")
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"the job did not finish within {timeout:g} s")
        if self._outcome[0] == "ok":
            return self._outcome[1]
        if self._cancelled.is_set():
            raise JobCancelled("the job was cancelled")
        raise JobFailed(self._outcome[1])

    def cancel(self):
        """Stop the process and the worker processes it started (no-op once finished)."""
        self._cancelled.set()
        if self._outcome is not None or not self._process.is_alive():
            return
        pid = self._process.pid
        try:
            if hasattr(os, "killpg"):
                os.killpg(pid, signal.SIGTERM)
            else:  # pragma: no cover (Windows)
                self._process.terminate()
        except (ProcessLookupError, PermissionError):
            self._process.terminate()
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(1.0)


def start(function, *args, name: str = "lfexplorer job", niceness: int = 0, **kwargs) -> Job:
    """Run ``function(*args, **kwargs)`` in a child process (picklable function and values).

    ``niceness`` (0 to 19, POSIX) lowers the priority of the child and of the worker processes
    it starts, so that an interactive parent (a web server) keeps its share of the CPU.
    """
    niceness = integer_in_range("niceness", niceness, low=0, high=19)
    return Job(function, args, kwargs, name=name, niceness=niceness)
