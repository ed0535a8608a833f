"""How the views redraw: every refresh asked for within :data:`REDRAW_DELAY_MS` runs together on
the session's event loop (one message to the browser), from whichever thread asked.
"""

from __future__ import annotations

import logging
import threading
import time
import weakref

import panel as pn
from panel.io.document import hold
from panel.io.state import set_curdoc

from .names import LOG

#: The views draw what changed at most this long [ms] after the first change, all at once.
#: A new generation resets the display and a stored bound lands 10-40 ms later (measured on
#: the paper's scenario): one drawing for both instead of two.
REDRAW_DELAY_MS = 100


class Redraws:
    """The views' refreshes asked for (from any thread) within ``REDRAW_DELAY_MS``, run
    together on the session's event loop: one message to the browser and one recomputation of
    the document's model graph for all of them (Bokeh walks every model of the page after
    each change otherwise: measured, half the time of an update). A state change in a
    background thread only asks."""

    def __init__(self, doc):
        self._doc = doc
        self._lock = threading.Lock()
        self._due: dict = {}  # refresh functions, in the order asked, each once

    def ask(self, refresh):
        with self._lock:
            first = not self._due
            self._due[refresh] = None
        if first:
            try:
                # The only call that is safe from any thread (it wakes the event loop); the
                # delay is set on the loop's own thread (from another thread, a timeout
                # callback waited for the loop's next event: seconds, measured).
                self._doc.add_next_tick_callback(self._delay)
            except (RuntimeError, ValueError):  # the session has ended: nothing to draw
                with self._lock:
                    self._due.clear()

    def _delay(self):
        self._doc.add_timeout_callback(self._run, REDRAW_DELAY_MS)

    def _run(self):
        with self._lock:
            due, self._due = list(self._due), {}
        began = time.perf_counter()
        spent = []
        with set_curdoc(self._doc), hold(self._doc, freeze=True):
            for refresh in due:
                name, start = getattr(refresh, "__qualname__", repr(refresh)), time.perf_counter()
                try:
                    refresh()
                except Exception:  # noqa: BLE001 (one view failing must not stop the others)
                    LOG.exception("drawing %s failed", name)
                spent.append((name, time.perf_counter() - start))
            drawn = time.perf_counter()
        if LOG.isEnabledFor(logging.DEBUG):
            LOG.debug(
                "redrawn in %.3f s, sent in %.3f s: %s",
                drawn - began,
                time.perf_counter() - drawn,
                ", ".join(f"{name} {seconds:.3f} s" for name, seconds in spent),
            )


REDRAWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


#: Held while a notebook renders a dashboard: outside a server session the state's threads
#: redraw at once, and a redraw that replaced a model being rendered failed the cell ("A Bokeh
#: Model must be part of a Document", seen once in CI).
RENDERING = threading.RLock()


def at_once(refresh):
    def run(*_):
        with RENDERING:
            refresh()

    return run


def watcher(refresh):
    """``refresh`` as a param watcher: batched on the event loop of the session being built,
    at once outside a server session (a notebook, a test), never while one renders."""
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        return at_once(refresh)
    redraws = REDRAWS.setdefault(doc, Redraws(doc))
    return lambda *_: redraws.ask(refresh)
