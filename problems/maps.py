"""True maps of the Rover Exploration world: the lattice, the paper's rule and a GP family.

Orientation (fixed once, ARCHITECTURE.md): a map ``M`` of an ``n x n`` world is indexed
``M[i, j]`` = value at the point ``(x = i/(n-1), y = j/(n-1))``; x is the first coordinate, origin
bottom-left. ``M.ravel()`` (C order) lines up with :func:`lattice_points` row by row.
"""

from __future__ import annotations

import numpy as np

from aippms_opt.errors import ProblemError

from ._checks import check_cell, check_float, check_int
from .seeding import as_generator

__all__ = [
    "MAP_FAMILIES",
    "lattice_points",
    "nearest_cells",
    "generate_map",
    "gp_sample",
    "generate_gp_map",
]

#: Map families a :class:`~aippms_opt.problems.RoverProblem` can draw from.
MAP_FAMILIES: tuple[str, ...] = ("paper", "gp", "jacksboro")

#: Levels per unit: level k has the value k / 10, the double nearest to k * 0.1 (so 0.3 == 0.3).
LEVELS_PER_UNIT = 10


def lattice_points(n: int, bounds: object = None) -> np.ndarray:
    """The ``n x n`` lattice of the unit square (or of the domain ``bounds``).

    Returns
    -------
    np.ndarray
        ``[n*n, 2]``; row ``k = i*n + j`` is the point ``(i/(n-1), j/(n-1))`` (on a domain
        ``((x0, x1), (y0, y1))``: ``(x0 + i/(n-1) (x1 - x0), y0 + j/(n-1) (y1 - y0))``).
    """
    n = check_int("n", n, minimum=2)
    if bounds is not None:
        from .fields import UNIT_BOUNDS, check_bounds, domain_points

        checked = check_bounds(bounds)
        if checked != UNIT_BOUNDS:
            return domain_points((n, n), checked)
    axis = np.arange(n) / (n - 1)
    xx, yy = np.meshgrid(axis, axis, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel()])


def nearest_cells(x: np.ndarray, n: int) -> np.ndarray:
    """Indices ``(i, j)`` of the lattice cells nearest to points ``x`` (``[..., 2]``).

    Points outside the unit square are clamped to it. Ties (a point exactly halfway between two
    lattice points) round up: ``i = floor(x * (n-1) + 0.5)``, with ``x * (n-1)`` first rounded to 9
    decimals so that float round-off never decides a tie (0.15 and 0.1 + 0.05 share a cell; the
    101 x 101 evaluation grid has many such half-way points).

    Returns
    -------
    np.ndarray
        Integer array of the same shape as ``x``.
    """
    x = np.asarray(x, dtype=float)
    scaled = np.round(np.clip(x, 0.0, 1.0) * (n - 1), 9)
    return np.clip(np.floor(scaled + 0.5), 0, n - 1).astype(np.intp)


def _neighbour_sums(levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum and count of the in-bounds up/down/left/right neighbours of every cell."""
    n = levels.shape[0]
    sums = np.zeros((n, n), dtype=np.int64)
    counts = np.zeros((n, n), dtype=np.int64)
    sums[1:, :] += levels[:-1, :]
    counts[1:, :] += 1
    sums[:-1, :] += levels[1:, :]
    counts[:-1, :] += 1
    sums[:, 1:] += levels[:, :-1]
    counts[:, 1:] += 1
    sums[:, :-1] += levels[:, 1:]
    counts[:, :-1] += 1
    return sums, counts


def generate_map(
    n: int = 11,
    beta: int = 10,
    p_g: float = 0.95,
    rng: np.random.Generator | int = 0,
    start_cell: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """The paper's spatially correlated map (docs/method.md §1).

    Every cell is drawn i.i.d. uniformly from the ``beta`` levels ``{0.0, 0.1, ..., (beta-1)/10}``;
    then every cell except ``start_cell`` takes, with probability ``p_g``, the mean of its in-bounds
    up/down/left/right neighbours in the *drawn* map (itself excluded) rounded to one decimal, and
    otherwise the value 0.0. The start cell is 0.0.

    The mean is rounded exactly on the integer levels (sum / count, ties to even, as numpy's and
    Julia's ``round``), so no floating-point artefact decides a tie. Values therefore stay in the
    level set. Draw order, for reproducibility: ``rng.integers(0, beta, size=(n, n))`` (the drawn
    levels), then ``rng.random((n, n))`` (the coins; a cell is smoothed when its coin is < ``p_g``).

    Parameters
    ----------
    n
        Lattice size (>= 2); the map is ``n x n``.
    beta
        Number of measurement levels (>= 1).
    p_g
        Probability in [0, 1] that a cell takes its neighbours' mean.
    rng
        A ``Generator``, or an integer seed: then the "map" stream of that seed is used, which is
        exactly the map :meth:`RoverProblem.make_world` draws for ``seed``.
    start_cell
        The cell the rover starts in, set to 0.0.

    Returns
    -------
    np.ndarray
        ``[n, n]``, ``M[i, j]`` = value at ``(x = i/(n-1), y = j/(n-1))``.
    """
    n = check_int("n", n, minimum=2)
    beta = check_int("beta", beta, minimum=1)
    p_g = check_float("p_g", p_g, minimum=0.0, maximum=1.0)
    start_cell = check_cell("start_cell", start_cell, n)
    gen = as_generator(rng, "map")

    drawn = gen.integers(0, beta, size=(n, n))
    coin = gen.random((n, n))
    sums, counts = _neighbour_sums(drawn)
    # k/2 and k/4 are exact in binary and k/3 never ties, so rint rounds exactly (half to even).
    mean_level = np.rint(sums / counts)
    level = np.where(coin < p_g, mean_level, 0.0)
    level[start_cell] = 0.0
    return level / LEVELS_PER_UNIT


def _se_cholesky(axis: np.ndarray, length_scale: float) -> np.ndarray:
    """Cholesky factor of the 1-D unit-variance SE kernel on ``axis``, with the smallest jitter
    (1e-10 up to 1e-4) that factorises."""
    cov = np.exp(-0.5 * (axis[:, None] - axis[None, :]) ** 2 / length_scale**2)
    eye = np.eye(len(axis))
    for jitter in (1e-10, 1e-8, 1e-6, 1e-4):
        try:
            return np.linalg.cholesky(cov + jitter * eye)
        except np.linalg.LinAlgError:
            continue
    raise ProblemError(  # pragma: no cover - the SE kernel with 1e-4 jitter always factorises
        f"the GP prior on {len(axis)} lattice points could not be factorised; use a smaller n."
    )


def gp_sample(
    n: int,
    rng: np.random.Generator,
    length_scale: float = 0.1,
    signal_var: float = 1.0,
) -> np.ndarray:
    """One draw of a zero-mean GP with the squared-exponential kernel on the ``n x n`` lattice.

    ``k(a, b) = signal_var * exp(-|a - b|^2 / (2 length_scale^2))``, the belief's kernel (paper
    section 2). On a product lattice the kernel factorises, ``K = K_x (x) K_y``, so the draw is
    ``F = sqrt(signal_var) * L Z L^T`` with ``L`` the Cholesky factor of the 1-D kernel and ``Z`` an
    ``n x n`` matrix of ``rng.standard_normal`` draws: exact, and cheap also on large grids.

    Returns
    -------
    np.ndarray
        ``[n, n]`` in the map orientation (``F[i, j]`` at ``(i/(n-1), j/(n-1))``).
    """
    n = check_int("n", n, minimum=2)
    length_scale = check_float("length_scale", length_scale, minimum=0.0, strict_min=True)
    signal_var = check_float("signal_var", signal_var, minimum=0.0, strict_min=True)
    if not isinstance(rng, np.random.Generator):
        raise ProblemError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}.")
    chol = _se_cholesky(np.arange(n) / (n - 1), length_scale)
    z = rng.standard_normal((n, n))
    return np.sqrt(signal_var) * (chol @ z @ chol.T)


def generate_gp_map(
    n: int = 11,
    rng: np.random.Generator | int = 0,
    length_scale: float = 0.1,
    vmax: float = 0.9,
) -> np.ndarray:
    """A smooth map: one GP draw on the lattice (:func:`gp_sample`) rescaled to ``[0, vmax]``.

    The rescaling is affine per map (minimum to 0, maximum to ``vmax``). Values are continuous, not
    quantised to levels, and no start-cell rule applies. An integer ``rng`` uses the "map" stream of
    that seed.

    Returns
    -------
    np.ndarray
        ``[n, n]`` in the orientation of :func:`generate_map`.
    """
    n = check_int("n", n, minimum=2)
    vmax = check_float("vmax", vmax, minimum=0.0, strict_min=True)
    gen = as_generator(rng, "map")
    f = gp_sample(n, gen, length_scale=length_scale)
    span = float(f.max() - f.min())
    if span <= 0.0:  # pragma: no cover - a continuous draw is never constant
        return np.zeros((n, n))
    return (f - f.min()) / span * vmax
