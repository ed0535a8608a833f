"""Argument checks whose error messages name the argument, its value and what is allowed.

The errors are :class:`ArgumentError` (a ``ValueError``) and :class:`ArgumentTypeError` (a
``TypeError``); both carry the argument's name as ``argument``, so that an interface can say
which of its options was wrong without reading the message.
"""

from __future__ import annotations

import math
import os
from numbers import Integral, Real

import numpy as np


class ArgumentError(ValueError):
    """A value outside what is allowed; ``argument`` names the argument."""

    def __init__(self, argument: str, message: str):
        super().__init__(message)
        self.argument = argument


class ArgumentTypeError(TypeError):
    """A value of the wrong type; ``argument`` names the argument."""

    def __init__(self, argument: str, message: str):
        super().__init__(message)
        self.argument = argument


def finite_matrix(name: str, value, *, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``value`` as a read-only 2-D float array after checking shape and finiteness.

    Parameters
    ----------
    name : str
        Argument name used in error messages.
    value : array_like
        The matrix. A scalar or 1-D input is not accepted: shapes must be explicit.
    shape : tuple of (int or None)
        Required (rows, columns); ``None`` leaves that dimension free.
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(
            name, f"{name} must be a real matrix; got {type(value).__name__}"
        ) from exc
    if array.ndim != 2:
        raise ArgumentError(name, f"{name} must be a 2-D matrix; its shape is {array.shape}")
    for axis, (required, actual) in enumerate(zip(shape, array.shape, strict=True)):
        if required is not None and required != actual:
            which = "rows" if axis == 0 else "columns"
            raise ArgumentError(
                name, f"{name} must have {required} {which}; its shape is {array.shape}"
            )
    if not np.all(np.isfinite(array)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise ArgumentError(
            name, f"{name} must contain only finite numbers; entry {bad} is {array[bad]}"
        )
    array.setflags(write=False)
    return array


def real_in_range(
    name: str,
    value,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a float after checking it lies in the given interval."""
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise ArgumentTypeError(name, f"{name} must be a real number; got {value!r}")
    number = float(value)
    allowed = f"{'(' if low_open else '['}{_fmt(low)}, {_fmt(high)}{')' if high_open else ']'}"
    if math.isnan(number):
        raise ArgumentError(name, f"{name} must be a number in {allowed}; got nan")
    too_low = number < low or (low_open and number == low)
    too_high = number > high or (high_open and number == high)
    if too_low or too_high or math.isinf(number):
        raise ArgumentError(name, f"{name} must be in {allowed}; got {number:g}")
    return number


def integer_in_range(name: str, value, *, low: int, high: int | None = None) -> int:
    """Return ``value`` as an int after checking ``low <= value <= high``."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ArgumentTypeError(name, f"{name} must be an integer; got {value!r}")
    number = int(value)
    if number < low or (high is not None and number > high):
        upper = "inf" if high is None else str(high)
        raise ArgumentError(name, f"{name} must be an integer in [{low}, {upper}]; got {number}")
    return number


def worker_count(n_jobs, *, name: str = "n_jobs", cores: int | None = None) -> int:
    """The number of worker processes ``n_jobs`` asks for, as joblib counts them.

    ``None`` or ``-1``: one per core; ``k >= 1``: ``k``; ``k <= -2``: all cores but
    ``-k - 1`` (at least one). 0 and non-integers are refused with ``name`` in the message.
    """
    cores = (os.cpu_count() or 1) if cores is None else cores
    if n_jobs is None:
        return cores
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, Integral) or n_jobs == 0:
        python = "" if name.startswith("--") else " or None"  # a command line has no None
        raise ArgumentError(
            name,
            f"{name} must be a positive number of processes or negative (-1: all cores, -2: all "
            f"but one, ...){python}; got {n_jobs!r}",
        )
    return int(n_jobs) if n_jobs > 0 else max(1, cores + 1 + int(n_jobs))


def choice(name: str, value, allowed: tuple[str, ...]) -> str:
    """Check that ``value`` is one of ``allowed`` strings."""
    if value not in allowed:
        raise ArgumentError(
            name, f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}"
        )
    return value


def _fmt(bound: float) -> str:
    if math.isinf(bound):
        return "inf" if bound > 0 else "-inf"
    return f"{bound:g}"
