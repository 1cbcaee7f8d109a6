"""A bounded memo of values that never change once computed, shared by the threads of a process.

A `cachetools.LRUCache` under a lock: such a cache is not thread-safe, and even a read changes
it (the order of use). The value is computed outside the lock, so two threads that miss the
same key at once both compute it and the second stores the same value again; an exception is
never stored. Quotes are priced on the event loop's thread today, so the lock is never
contended there.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from cachetools import LRUCache

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class Memo(Generic[K, V]):
    """At most `maxsize` values by key; the least recently used goes first."""

    def __init__(self, maxsize: int) -> None:
        self._values: LRUCache[K, V] = LRUCache(maxsize=maxsize)
        self._lock = threading.Lock()

    def get(self, key: K, compute: Callable[[], V]) -> V:
        """The value of `key`, computed by `compute()` the first time."""
        with self._lock:
            try:
                return self._values[key]
            except KeyError:
                pass
        value = compute()
        with self._lock:
            self._values[key] = value
        return value
