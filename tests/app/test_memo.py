"""The memo of values that never change: computed once, errors never stored, least recent out."""

from __future__ import annotations

import pytest

from app.services.memo import Memo


def test_a_value_is_computed_once_and_an_error_is_not_stored() -> None:
    memo: Memo[str, int] = Memo(maxsize=2)
    calls: list[str] = []

    def compute(key: str) -> int:
        calls.append(key)
        return len(key)

    assert memo.get("abc", lambda: compute("abc")) == 3
    assert memo.get("abc", lambda: compute("abc")) == 3
    assert calls == ["abc"]

    def fail() -> int:
        raise LookupError("gone")

    with pytest.raises(LookupError):
        memo.get("x", fail)
    assert memo.get("x", lambda: compute("x")) == 1
    assert calls == ["abc", "x"]


def test_the_least_recently_used_value_goes_first() -> None:
    memo: Memo[int, int] = Memo(maxsize=2)
    memo.get(1, lambda: 10)
    memo.get(2, lambda: 20)
    memo.get(1, lambda: -1)  # 1 is used again: 2 is now the oldest
    memo.get(3, lambda: 30)
    assert memo.get(1, lambda: -1) == 10
    assert memo.get(2, lambda: 21) == 21  # evicted, so computed again
