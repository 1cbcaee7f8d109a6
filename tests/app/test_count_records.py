"""Count records (`count_records.pack_counts`, `unpack_counts`): every matrix of counts >= 0
comes back exactly, whatever its size and its counts (to 2^63 - 1), and a record of another
size, or one cut short or damaged, is refused rather than read as other counts."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.typing import NDArray

from app.services.count_records import pack_counts, unpack_counts

COUNTS = st.one_of(
    st.just(0), st.integers(1, 254), st.integers(255, 2**16), st.integers(0, 2**63 - 1)
)


@st.composite
def count_stacks(draw: st.DrawFn) -> NDArray[np.int64]:
    n = draw(st.integers(1, 40))
    m = draw(st.integers(1, 4))
    return draw(hnp.arrays(np.int64, (m, n, n), elements=COUNTS))


@given(count_stacks())
def test_every_matrix_comes_back_exactly(stack: NDArray[np.int64]) -> None:
    records = pack_counts(stack)
    assert len(records) == stack.shape[0]
    for record, matrix in zip(records, stack, strict=True):
        assert np.array_equal(unpack_counts(record, stack.shape[1]), matrix)


def test_a_trip_takes_a_byte_per_nonzero_count_and_the_wide_ones_more() -> None:
    matrix = np.zeros((11, 11), dtype=np.int64)
    matrix[0, 0], matrix[0, 1], matrix[1, 1], matrix[1, 2], matrix[2, 1] = 16_000, 40, 7, 3, 1
    (record,) = pack_counts(matrix[np.newaxis])
    # header 4, bitmap of 121 cells 16, five counts, the one of 255 or more in 2 bytes
    assert len(record) == 4 + 16 + 5 + 2


def test_a_record_of_another_size_or_damaged_is_refused() -> None:
    matrix = np.arange(121, dtype=np.int64).reshape(11, 11) * 9
    (record,) = pack_counts(matrix[np.newaxis])
    with pytest.raises(ValueError, match=re.escape("of 12 x 12 counts (its header says 11 x 11)")):
        unpack_counts(record, 12)
    with pytest.raises(ValueError, match="damaged"):
        unpack_counts(record[:-1], 11)
    with pytest.raises(ValueError, match="damaged"):
        unpack_counts(record + b"\0", 11)
    with pytest.raises(ValueError, match="not a count record"):
        unpack_counts(b"\x02" + record[1:], 11)


def test_negative_counts_are_not_packed() -> None:
    with pytest.raises(ValueError, match=">= 0"):
        pack_counts(-np.ones((1, 3, 3), dtype=np.int64))
