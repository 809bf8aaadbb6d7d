"""The obstacle penalty of the continuous planners (GP-PTO, Ergodic).

``ObstacleTerm``: ``c * sum_t sum_o max(0, margin - d_o(x_t))^2`` with ``d_o`` the signed distance
of state ``x_t`` to obstacle ``o`` (negative inside; :class:`~aippms_opt.problems.Disc`,
:class:`~aippms_opt.problems.Polygon`). The penalty starts ``margin`` away from the obstacle, so
that the straight steps between two penalty-free states (at most ``max_speed`` long) stay out of it
as well for discs of radius >= ``max_speed`` and convex corners no sharper than a right angle with
the default ``margin = max_speed / 2``. It is a penalty, not a constraint: the planners check
their plans and fall back to the shortest path round the obstacles where one still crosses
(:mod:`aippms_opt.planners.obstacle_support`); the simulator refuses any crossing step.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from aippms_opt.errors import ProblemError
from aippms_opt.optim.objectives import ObjectiveTerm

__all__ = ["ObstacleTerm"]


class ObstacleTerm(ObjectiveTerm):
    """Penalty ``c * sum_t sum_o max(0, margin - d_o(x_t))^2`` on the planar states.

    Parameters
    ----------
    obstacles
        Discs and polygons (anything with ``signed_distance(x [k, 2]) -> (d [k], grad [k, 2])``).
    c
        Weight (>= 0; the planners use their boundary weight, 1e5 on the unit square).
    margin
        Distance from the obstacle at which the penalty starts (>= 0).
    dims
        The state's two position coordinates.
    """

    name = "obstacles"
    lower_bound = 0.0

    def __init__(
        self,
        obstacles: Sequence[object],
        c: float = 1e5,
        margin: float = 0.05,
        dims: Sequence[int] = (0, 1),
    ) -> None:
        self.obstacles = tuple(obstacles)
        for ob in self.obstacles:
            if not callable(getattr(ob, "signed_distance", None)):
                raise ProblemError(
                    f"ObstacleTerm: every obstacle needs a signed_distance method, got {ob!r}."
                )
        self.c, self.margin = float(c), float(margin)
        if not (np.isfinite(self.c) and self.c >= 0 and np.isfinite(self.margin)):
            raise ProblemError(f"ObstacleTerm: c and margin must be finite, c >= 0, got {c}.")
        if self.margin < 0:
            raise ProblemError(f"ObstacleTerm: margin must be >= 0, got {margin!r}.")
        self._idx = [int(d) for d in dims]
        if len(self._idx) != 2:
            raise ProblemError(f"ObstacleTerm: dims must name 2 coordinates, got {dims!r}.")

    def _parts(self, x: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        p = x[:, self._idx]
        for ob in self.obstacles:
            d, g = ob.signed_distance(p)  # type: ignore[attr-defined]
            yield np.maximum(self.margin - d, 0.0), g

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(self.c * sum(float(np.sum(e * e)) for e, _ in self._parts(x)))

    def gradient(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gx = np.zeros_like(x)
        for e, g in self._parts(x):
            gx[:, self._idx] -= 2.0 * self.c * e[:, None] * g
        return gx, np.zeros_like(u)
