"""Independent random streams of one world, derived from its seed.

Trial ``i`` of a benchmark uses seed ``i``. From ``np.random.SeedSequence(seed)`` we derive one
child stream per purpose, exactly the children ``SeedSequence(seed).spawn(4)`` would give (child
``k`` has ``spawn_key=(k,)``), but without the statefulness of ``spawn``:

======  =========  ===============================================
index   name       used for
======  =========  ===============================================
0       "map"      the true map (``generate_map``, ``generate_gp_map``)
1       "start"    the start jitter
2       "noise"    the sensor readings (``RoverWorld.noise_rng``)
3       "planner"  the planner's own choices (``RoverProblem.planner_rng``)
======  =========  ===============================================

So the map of seed ``i`` depends only on ``i`` and the map parameters, and drawing more readings or
more planner samples never changes the map, the start or the other stream.
"""

from __future__ import annotations

import numpy as np

from aippms_opt.errors import ProblemError

from ._checks import check_int

__all__ = ["STREAMS", "stream_seed", "stream_rng", "as_generator"]

#: Names of the per-world random streams, in spawn order.
STREAMS: tuple[str, ...] = ("map", "start", "noise", "planner", "hyper")


def stream_seed(seed: int, stream: str) -> np.random.SeedSequence:
    """The ``SeedSequence`` of one named stream of a world seed.

    Parameters
    ----------
    seed
        The world seed (a non-negative integer; trial ``i`` uses seed ``i``).
    stream
        One of :data:`STREAMS`.
    """
    seed = check_int("seed", seed, minimum=0)
    if stream not in STREAMS:
        raise ProblemError(f"unknown random stream {stream!r}; known streams are {STREAMS}.")
    return np.random.SeedSequence(seed, spawn_key=(STREAMS.index(stream),))


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """A fresh ``Generator`` for one named stream of a world seed (same seed, same numbers)."""
    return np.random.default_rng(stream_seed(seed, stream))


def as_generator(rng: np.random.Generator | int, stream: str) -> np.random.Generator:
    """``rng`` itself if it is a ``Generator``; for an integer seed, that seed's named stream."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, bool) or not isinstance(rng, (int, np.integer)):
        raise ProblemError(
            f"rng must be a numpy.random.Generator or a non-negative integer seed, got {rng!r} "
            f"({type(rng).__name__})."
        )
    return stream_rng(int(rng), stream)
