"""Count matrices as compact binary records: a trip's stored counts and a drift checkpoint's."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: The first byte of a count record in the format below.
COUNT_RECORD_FORMAT = 1
_RECORD_HEADER = 4
_WIDTHS = (1, 2, 4, 8)
#: A nonzero count's byte when the count is this or more: its value is in the wide part.
_ESCAPE = 255


def pack_counts(matrices: NDArray[np.int64]) -> list[bytes]:
    """Count matrices (m x n x n, n = D + 3, counts >= 0) as compact records, one each: a trip's
    stored counts and a drift checkpoint's.

    A record is its header (the format, 1 byte, `COUNT_RECORD_FORMAT`; w, the width in bytes of
    its wide counts, the fewest of 1, 2, 4 or 8 that hold the largest; n, 2 bytes), a bitmap of
    its n^2 cells row by row (1 where the count is not 0; least significant bit first, padded to
    whole bytes), one byte per nonzero count (the count, or 255 for one of 255 or more), then
    the counts of 255 or more in the same order as unsigned little-endian integers of w bytes.
    A trip moves mostly between neighbouring states and its counts but those of free driving
    are small, so a record takes about a byte per nonzero cell where JSON takes two or more per
    cell. Many matrices are packed with array operations (one `np.packbits` for every bitmap),
    as a batch of trips needs."""
    stack = np.asarray(matrices, dtype=np.int64)
    m, n = stack.shape[0], stack.shape[-1]
    if stack.shape != (m, n, n) or n > 0xFFFF or (stack < 0).any():
        raise ValueError(f"counts to pack must be m x n x n, n < 65536, >= 0; got {stack.shape}")
    flat = stack.reshape(m, n * n)
    nonzero = flat != 0
    bitmaps = np.packbits(nonzero, axis=1, bitorder="little")
    narrow = np.minimum(flat, _ESCAPE).astype(np.uint8)
    largest = flat.max(axis=1, initial=0)
    records = []
    for index in range(m):
        width = next(w for w in _WIDTHS if int(largest[index]) < 1 << (8 * w))
        values = flat[index][nonzero[index]]
        records.append(
            bytes((COUNT_RECORD_FORMAT, width))
            + n.to_bytes(2, "little")
            + bitmaps[index].tobytes()
            + narrow[index][nonzero[index]].tobytes()
            + values[values >= _ESCAPE].astype(f"<u{width}").tobytes()
        )
    return records


def unpack_counts(record: bytes, n_states: int) -> NDArray[np.int64]:
    """The n_states x n_states matrix of a record of `pack_counts`; a ValueError if the record
    is not one of that size."""
    if len(record) < _RECORD_HEADER or record[0] != COUNT_RECORD_FORMAT:
        raise ValueError("not a count record")
    width, n = record[1], int.from_bytes(record[2:4], "little")
    narrow_at = _RECORD_HEADER + -(-n * n // 8)
    if width not in _WIDTHS or n != n_states or len(record) < narrow_at:
        raise ValueError(
            f"not a count record of {n_states} x {n_states} counts (its header says {n} x {n})"
        )
    bitmap = np.frombuffer(
        record, dtype=np.uint8, count=narrow_at - _RECORD_HEADER, offset=_RECORD_HEADER
    )
    nonzero = np.unpackbits(bitmap, count=n * n, bitorder="little").astype(np.bool_)
    n_nonzero = int(np.count_nonzero(nonzero))
    wide_at = narrow_at + n_nonzero
    if len(record) < wide_at or (len(record) - wide_at) % width:
        raise ValueError(f"a count record of {n_states} x {n_states} counts is damaged")
    values = np.frombuffer(record, dtype=np.uint8, count=n_nonzero, offset=narrow_at).astype(
        np.int64
    )
    wide = np.frombuffer(record, dtype=f"<u{width}", offset=wide_at)
    escaped = values == _ESCAPE
    if wide.size != np.count_nonzero(escaped) or (width == 8 and (wide >= 2**63).any()):
        raise ValueError(f"a count record of {n_states} x {n_states} counts is damaged")
    values[escaped] = wide
    matrix = np.zeros(n * n, dtype=np.int64)
    matrix[nonzero] = values
    return matrix.reshape(n, n)
