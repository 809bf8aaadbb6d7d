"""The library's input validators, one set for every layer.

Every helper returns the normalised value (a Python ``int``/``float``, a tuple, a read-only array)
or raises ``error`` (default :class:`~aippms_opt.errors.ProblemError`; the planners pass
:class:`~aippms_opt.errors.PlannerError`) with a message that names the bad value and the allowed
range, optionally prefixed by ``what`` (the object being built, e.g. ``"GoalTerm"``). Like
:mod:`aippms_opt.errors` it imports only numpy, so that every layer (``problems``, ``optim``,
``planners``, ...) may use it.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, cast

import numpy as np

from aippms_opt.errors import AippmsError, ProblemError

__all__ = [
    "check_int",
    "check_float",
    "check_point",
    "check_cell",
    "frozen_array",
]


def _prefix(what: str | None) -> str:
    return f"{what}: " if what else ""


def check_int(
    name: str,
    value: object,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    error: type[AippmsError] = ProblemError,
    what: str | None = None,
) -> int:
    """Return ``value`` as an ``int``; it must be an integer (not a bool) in
    ``[minimum, maximum]``."""
    head = f"{_prefix(what)}{name} must be an integer"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise error(f"{head}, got {value!r} ({type(value).__name__}).")
    value = int(value)
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        bounds = [
            f">= {minimum}" if minimum is not None else "",
            f"<= {maximum}" if maximum is not None else "",
        ]
        raise error(f"{head} {' and '.join(b for b in bounds if b)}, got {value}.")
    return value


def _range_text(minimum: float | None, maximum: float | None, strict_min: bool) -> str:
    parts = []
    if minimum is not None:
        parts.append(f"{'>' if strict_min else '>='} {minimum:g}")
    if maximum is not None:
        parts.append(f"<= {maximum:g}")
    return "a finite number" + (" " + " and ".join(parts) if parts else "")


def check_float(
    name: str,
    value: object,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    strict_min: bool = False,
    error: type[AippmsError] = ProblemError,
    what: str | None = None,
) -> float:
    """Return ``value`` as a finite ``float`` inside ``[minimum, maximum]``.

    With ``strict_min`` the lower bound is exclusive (``value > minimum``). Booleans and strings
    are refused (a real number is expected, numpy scalars included).
    """
    head = f"{_prefix(what)}{name} must be {_range_text(minimum, maximum, strict_min)}"
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value.item()  # a 0-d array is a number
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{head}, got {value!r} ({type(value).__name__}).")
    value = float(value)
    if not math.isfinite(value):
        raise error(f"{head}, got {value!r}.")
    too_low = minimum is not None and (value <= minimum if strict_min else value < minimum)
    too_high = maximum is not None and value > maximum
    if too_low or too_high:
        raise error(f"{head}, got {value!r}.")
    return value


def check_point(
    name: str,
    value: object,
    bounds: tuple[float, float] | tuple[tuple[float, float], tuple[float, float]] = (0.0, 1.0),
) -> tuple[float, float]:
    """Return ``value`` as a tuple ``(x, y)`` of finite floats inside ``bounds``: ``(lo, hi)`` for
    the square ``[lo, hi]^2`` or ``((x_min, x_max), (y_min, y_max))`` for a rectangle."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{name} must be a point (x, y) of two numbers, got {value!r}.") from exc
    if arr.shape != (2,):
        raise ProblemError(
            f"{name} must be a point (x, y) of two numbers, got shape {arr.shape}: {value!r}."
        )
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} must have finite coordinates, got {value!r}.")
    if np.ndim(bounds) == 1:  # a square [lo, hi]^2
        lo, hi = bounds
        (x0, x1), (y0, y1) = (lo, hi), (lo, hi)
    else:
        (x0, x1), (y0, y1) = cast(Any, bounds)
    if not (x0 <= arr[0] <= x1 and y0 <= arr[1] <= y1):
        square = (x0, x1) == (y0, y1)
        where = f"[{x0:g}, {x1:g}]^2" if square else f"[{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]"
        raise ProblemError(
            f"{name} = ({arr[0]:g}, {arr[1]:g}) lies outside the domain {where}; "
            "give a point inside the domain (in the domain's units)."
        )
    return (float(arr[0]), float(arr[1]))


def check_cell(name: str, value: object, n: int | None = None) -> tuple[int, int]:
    """Return ``value`` as a cell ``(i, j)`` of ints; with ``n`` it must lie in ``[0, n-1]^2``."""
    try:
        i, j = cast(Any, value)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{name} must be a cell (i, j) of two integers, got {value!r}.") from exc
    for c in (i, j):
        if isinstance(c, bool) or not isinstance(c, numbers.Integral):
            raise ProblemError(f"{name} must be a cell (i, j) of two integers, got {value!r}.")
    cell = (int(i), int(j))
    if n is not None and not (0 <= cell[0] < n and 0 <= cell[1] < n):
        raise ProblemError(
            f"{name} = {cell} lies outside the {n} x {n} lattice; "
            f"both indices must be in [0, {n - 1}]."
        )
    return cell


def frozen_array(value: object, dtype: type = float) -> np.ndarray:
    """A read-only copy of ``value`` as a numpy array (so frozen dataclasses stay frozen)."""
    arr: np.ndarray = np.array(value, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr
