"""Checking backend options: defaults merged, unknown names rejected."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from aippms_opt.errors import CapabilityError

__all__ = ["merge_options"]


def merge_options(
    solver: str,
    options: Mapping[str, Any],
    defaults: Mapping[str, Any],
    also_allowed: Iterable[str] = (),
) -> dict[str, Any]:
    """``defaults`` updated with ``options``; any name outside both lists raises.

    Parameters
    ----------
    solver : str
        Backend name, for the message.
    options : mapping
        What the caller passed to ``solve_lq``.
    defaults : mapping
        Our documented defaults (always allowed).
    also_allowed : iterable of str
        Further names the backend passes through (e.g. every OSQP setting).

    Raises
    ------
    CapabilityError
        Naming the unknown options and the accepted ones.
    """
    allowed = set(defaults) | set(also_allowed)
    unknown = sorted(set(options) - allowed)
    if unknown:
        listed = ", ".join(sorted(allowed)) or "none"
        raise CapabilityError(
            f"solver {solver!r} does not accept option(s) {', '.join(unknown)}; "
            f"accepted options: {listed}"
        )
    merged = dict(defaults)
    merged.update(options)
    return merged
