"""The one small LRU cache of solver setups that every backend keeps.

Each backend builds something expensive once per problem structure (an OSQP or Clarabel solver
with its symbolic factorisation, a canonicalised cvxpy problem, a CasADi ``conic`` Function, the
Riccati gains of given ``A, B, Q, R``) and reuses it while only the data change. Entries are kept
per thread when the cached object is stateful (a solver holds its last iterate, so two threads must
not share one): :meth:`SetupCache.key` prefixes the thread id.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

__all__ = ["SetupCache", "settings_key"]

V = TypeVar("V")


def settings_key(settings: dict[str, Any]) -> tuple:
    """A hashable, order-independent key of a settings mapping (values by ``repr``)."""
    return tuple(sorted((k, repr(v)) for k, v in settings.items()))


class SetupCache(Generic[V]):
    """A thread-safe least-recently-used mapping of at most ``size`` entries.

    Parameters
    ----------
    size : int
        Entries kept; the least recently used one is dropped beyond that.
    """

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self._data: OrderedDict[Hashable, V] = OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def key(*parts: Hashable) -> tuple:
        """A per-thread key: the calling thread's id followed by ``parts``."""
        return (threading.get_ident(), *parts)

    def get(self, key: Hashable) -> V | None:
        """The entry under ``key`` (marked as most recently used), or None."""
        with self._lock:
            entry = self._data.get(key)
            if entry is not None:
                self._data.move_to_end(key)
            return entry

    def put(self, key: Hashable, entry: V) -> V:
        """Store ``entry`` under ``key``, dropping the oldest entries beyond ``size``."""
        with self._lock:
            self._data[key] = entry
            self._data.move_to_end(key)
            while len(self._data) > self.size:
                self._data.popitem(last=False)
        return entry

    def get_or_build(self, key: Hashable, build: Callable[[], V]) -> tuple[V, bool]:
        """The entry under ``key``, built by ``build()`` (outside the lock) when absent.

        Returns the entry and whether it was already cached.
        """
        entry = self.get(key)
        if entry is not None:
            return entry, True
        return self.put(key, build()), False

    def pop(self, key: Hashable) -> None:
        """Forget ``key`` (e.g. a solver left in a bad state by a native failure)."""
        with self._lock:
            self._data.pop(key, None)

    def clear(self) -> None:
        """Forget every entry."""
        with self._lock:
            self._data.clear()

    def __len__(self) -> int:
        return len(self._data)
