"""Memos of values that never change once computed, in one byte budget per process.

Every memo of the service (parsed profiles, priors and calibrations, quote previews, chain
figures) keeps its entries in one least-recently-used store whose size is counted in bytes,
not entries: an entry costs what its key and its value hold (`deep_size`), and the store
evicts the least recently used entries, of any memo, until a new one fits in the budget
(`RISKPRICING_CACHE_MB`, set by `set_budget` when the app starts). A value larger than the
whole budget is computed and returned, never stored.

The store is a `cachetools.LRUCache` under a lock: such a cache is not thread-safe, and even a
read changes it (the order of use). A value is computed outside the lock, so two threads that
miss the same key at once both compute it and the second stores the same value again; an
exception is never stored.
"""

from __future__ import annotations

import enum
import functools
import sys
import threading
import types
from collections.abc import Callable, Hashable
from typing import Any, Generic, ParamSpec, TypeVar

import numpy as np
from cachetools import LRUCache

from app.config import Settings

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")
P = ParamSpec("P")
R = TypeVar("R")

MIB = 1024 * 1024
#: Until the app sets it: `RISKPRICING_CACHE_MB`'s default.
DEFAULT_BUDGET_BYTES = int(Settings.model_fields["cache_mb"].default * MIB)

#: Objects without references to follow: counted by `sys.getsizeof` alone (an array's own
#: buffer included).
_LEAVES = (str, bytes, bytearray, int, float, complex, bool, type(None), np.ndarray, np.generic)
_LEAF_TYPES = frozenset(_LEAVES)
_SEQUENCE_TYPES = frozenset((tuple, list, set, frozenset))
#: Objects shared by every value: not counted.
_SHARED = (
    type,
    types.FunctionType,
    types.BuiltinFunctionType,
    types.MethodType,
    types.ModuleType,
    enum.Enum,
)
#: Each class's slot names, its bases' included, found once.
_SLOTS: dict[type, tuple[str, ...]] = {}


def deep_size(value: object) -> int:
    """Bytes that `value` and what it refers to hold, each object counted once: containers,
    instances' `__dict__` and slots (pydantic models and dataclasses among them), arrays by
    their buffers. Classes, functions, modules and enum members are shared by every value
    and not counted. About a microsecond an object."""
    seen: set[int] = set()
    stack: list[Any] = [value]
    total = 0
    getsizeof = sys.getsizeof
    while stack:
        item = stack.pop()
        if id(item) in seen:
            continue
        seen.add(id(item))
        kind = type(item)
        # The common objects first, by their exact type; then any other by what it is.
        if kind in _LEAF_TYPES:
            total += getsizeof(item)
        elif kind is dict:
            total += getsizeof(item)
            stack.extend(item.keys())
            stack.extend(item.values())
        elif kind in _SEQUENCE_TYPES:
            total += getsizeof(item)
            stack.extend(item)
        elif not isinstance(item, _SHARED):
            total += getsizeof(item)
            stack.extend(_references(item))
    return total


def _references(item: object) -> list[object]:
    """What an object that is not one of the exact types `deep_size` knows refers to: a
    subclass of a leaf, none; of a container, its items; an instance, its `__dict__` (itself
    counted) and its slots."""
    if isinstance(item, _LEAVES):
        return []
    if isinstance(item, dict):
        return [*item.keys(), *item.values()]
    if isinstance(item, (tuple, list, set, frozenset)):
        return list(item)
    found: list[object] = []
    instance_dict = getattr(item, "__dict__", None)
    if isinstance(instance_dict, dict):
        found.append(instance_dict)
    kind = type(item)
    names = _SLOTS.get(kind)
    if names is None:
        names = _SLOTS[kind] = tuple(
            name
            for cls in kind.__mro__
            for name in cls.__dict__.get("__slots__", ())
            if name not in ("__dict__", "__weakref__")
        )
    for name in names:
        slot = getattr(item, name, None)
        if slot is not None:
            found.append(slot)
    return found


class _Store:
    """One process's entries of every memo, least recently used first out, within a budget
    of bytes."""

    def __init__(self, budget_bytes: int) -> None:
        self._lock = threading.Lock()
        self._entries: LRUCache[tuple[str, Hashable], tuple[Any, int]] = self._empty(budget_bytes)

    @staticmethod
    def _empty(budget_bytes: int) -> LRUCache[tuple[str, Hashable], tuple[Any, int]]:
        return LRUCache(maxsize=budget_bytes, getsizeof=lambda entry: entry[1])

    def set_budget(self, budget_bytes: int) -> None:
        """Start over, empty, within `budget_bytes`."""
        with self._lock:
            self._entries = self._empty(budget_bytes)

    def get(self, key: tuple[str, Hashable]) -> tuple[bool, Any]:
        with self._lock:
            try:
                return True, self._entries[key][0]
            except KeyError:
                return False, None

    def put(self, key: tuple[str, Hashable], value: Any) -> None:
        size = deep_size(key) + deep_size(value)
        with self._lock:
            if size <= self._entries.maxsize:
                self._entries[key] = (value, size)

    def usage(self) -> tuple[int, int, int]:
        """(entries, bytes held, budget in bytes)."""
        with self._lock:
            return len(self._entries), int(self._entries.currsize), int(self._entries.maxsize)


_STORE = _Store(DEFAULT_BUDGET_BYTES)


def set_budget(budget_bytes: int) -> None:
    """Every memo of this process holds at most `budget_bytes` together; emptied."""
    _STORE.set_budget(budget_bytes)


def usage() -> tuple[int, int, int]:
    """This process's memo entries, the bytes they hold and the budget."""
    return _STORE.usage()


class Memo(Generic[K, V]):
    """Values by key, under `name` in the process's store."""

    def __init__(self, name: str) -> None:
        self._name = name

    def get(self, key: K, compute: Callable[[], V]) -> V:
        """The value of `key`, computed by `compute()` the first time (and again once the
        store has evicted it)."""
        found, value = _STORE.get((self._name, key))
        if found:
            return value  # type: ignore[no-any-return]
        value = compute()
        _STORE.put((self._name, key), value)
        return value

    def found(self, key: K, read: Callable[[], V | None]) -> V | None:
        """The value of `key` as `get` gives it, for a value that may not exist: `read()`
        returns None for one that does not, and None is never kept (it may exist later)."""
        found, value = _STORE.get((self._name, key))
        if found:
            return value  # type: ignore[no-any-return]
        value = read()
        if value is not None:
            _STORE.put((self._name, key), value)
        return value


def memoised(function: Callable[P, R]) -> Callable[P, R]:
    """`function` of hashable positional arguments, memoised in the process's store under its
    qualified name (what `functools.lru_cache` does, counted in bytes)."""
    memo: Memo[tuple[Any, ...], R] = Memo(f"{function.__module__}.{function.__qualname__}")

    @functools.wraps(function)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        if kwargs:
            raise TypeError(f"{function.__qualname__} is memoised: positional arguments only")
        return memo.get(args, lambda: function(*args, **kwargs))

    return wrapper
