"""Progress of long commands on stderr, drawn by tqdm.

:func:`progress_bar` gives the ``progress(done, total)`` callback the library's long
functions take (the Monte-Carlo study, the sensitivities); :func:`elapsed` shows the seconds of
work that reports no progress of its own (an IQC analysis, a member search).
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator

from tqdm import tqdm


def show_progress(args) -> bool:
    """Whether a command draws progress: ``--progress`` / ``--no-progress`` if given, else
    when stderr is a terminal and the output is not JSON."""
    if args.progress is not None:
        return args.progress
    return not args.json and sys.stderr.isatty()


@contextlib.contextmanager
def progress_bar(
    what: str, *, shown: bool = True, stream=None
) -> Iterator[Callable[[int, int], None] | None]:
    """A ``progress(done, total)`` callback drawing a bar labelled ``what`` while the block
    runs (on ``stream``, default stderr); None when not ``shown``."""
    if not shown:
        yield None
        return
    with tqdm(desc=what, file=stream or sys.stderr, dynamic_ncols=True, unit="") as bar:
        lock = threading.Lock()

        def progress(done: int, total: int) -> None:
            with lock:  # studies report from their worker-collecting threads
                if bar.total != total:
                    bar.total = total
                bar.update(done - bar.n)

        yield progress


@contextlib.contextmanager
def elapsed(what: str, *, shown: bool = True, stream=None, interval: float = 0.5):
    """Seconds since the block started, redrawn every ``interval`` s on ``stream`` (default
    stderr) while it runs; nothing when not ``shown``."""
    if not shown:
        yield
        return
    stop = threading.Event()
    with tqdm(desc=what, file=stream or sys.stderr, bar_format="{desc} ... {elapsed}") as bar:

        def tick():
            while not stop.wait(interval):
                bar.refresh()

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        try:
            yield
        finally:
            stop.set()
            ticker.join()
