"""Trip-log readers: CSV, NDJSON and Parquet files (gzip for the text formats) as chunks of
rows, decoded by pyarrow in a thread of their own while the caller counts the last chunk.

A log has the key columns `KEY_COLUMNS`, `t_s` and the telemetry of `FLOAT_COLUMNS` that its
TTC source needs; its rows are read in chunks of a fixed number of rows whatever the format,
with only a few MiB of pyarrow's buffers held (measured: docs/service.md, Batch uploads).
"""

from __future__ import annotations

import collections
import csv
import io
import queue
import sys
import threading
from collections.abc import Collection, Generator, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.json as pa_json
import pyarrow.parquet as pq

from models import TELEMETRY_COLUMNS

T = TypeVar("T")

#: A log's number columns: the telemetry and each frame's traffic density.
FLOAT_COLUMNS = (*TELEMETRY_COLUMNS, "density_veh_per_km")
KEY_COLUMNS = ("vehicle_id", "trip_id")


class BadFileError(Exception):
    """The file cannot be ingested: pyarrow cannot read it, it is not a trip log, it is over a
    limit, or (strict mode) it has a bad row. The job fails, as it would on every attempt."""


class FileLimitError(BadFileError):
    """The file is over one of the service's limits: `field` (rows, decompressed_bytes) and
    the `limit` in force are kept in the job's report."""

    def __init__(self, field: str, limit: int, setting: str, what: str) -> None:
        super().__init__(
            f"the file has more than {limit:,} {what}, the most a batch may have "
            f"(RISKPRICING_{setting}): nothing was applied; split it into smaller uploads"
        )
        self.field = field
        self.limit = limit


def too_many_rows(limit: int) -> FileLimitError:
    return FileLimitError("rows", limit, "BATCH_MAX_ROWS", "rows")


def too_many_bytes(limit: int) -> FileLimitError:
    return FileLimitError(
        "decompressed_bytes", limit, "BATCH_MAX_DECOMPRESSED_BYTES", "bytes once decompressed"
    )


#: The text readers' block, in bytes of the (decompressed) file. A line must fit in a block
#: and the next (pyarrow joins the two): a line of up to 1 MiB always does, one of 2 MiB
#: never, and fails the job. Small blocks keep the reader's memory small; they are gathered
#: into chunks.
BLOCK_BYTES = 1 << 20
TOO_LONG = "a line is longer than the reader's 1 MiB blocks allow (up to 2 MiB)"


def read_chunks(
    path: Path,
    file_format: str,
    compressed: bool,
    chunk_rows: int,
    *,
    chunk_bytes: int,
    max_rows: int | None = None,
    max_decompressed_bytes: int | None = None,
) -> Iterator[tuple[pa.RecordBatch, int]]:
    """The file's rows in record batches of `chunk_rows` (the last may be shorter; so may a
    batch that reached `chunk_bytes` of decoded columns first), each with how many of the
    file's bytes it took to reach its end (Parquet: in proportion to the rows). Only the
    known columns are read. pyarrow finding the file malformed (not the format, not gzip, bad
    values, a line too long for `BLOCK_BYTES`) is a `BadFileError`; the machine failing to
    read it (no memory, an I/O error, a missing file) is raised as it is.

    A file over `max_decompressed_bytes` (a text file as its stream inflates, a Parquet file
    by its columns' uncompressed size) or, Parquet, `max_rows` (by its metadata, before any
    row is read: the text formats' rows are counted by the caller) is a `FileLimitError`;
    None is no limit."""
    try:
        yield from _chunks(
            path,
            file_format,
            compressed,
            chunk_rows,
            chunk_bytes,
            sys.maxsize if max_rows is None else max_rows,
            sys.maxsize if max_decompressed_bytes is None else max_decompressed_bytes,
        )
    except MemoryError:
        raise  # the machine's, not the file's (pyarrow's ArrowMemoryError is one too)
    except (pa.ArrowException, ValueError) as exc:
        if "straddling object" in str(exc):  # pyarrow's words for a line over the block
            raise BadFileError(f"the file could not be read: {TOO_LONG}") from exc
        raise BadFileError(f"the file could not be read: {type(exc).__name__}: {exc}") from exc
    except OSError as exc:
        if exc.errno is not None:
            raise  # the system's: a missing file, an I/O error, no descriptors left
        # pyarrow's own OSError, without an errno: the gzip stream is corrupt, or not gzip
        raise BadFileError(f"the file could not be read: {exc}") from exc


def _chunks(
    path: Path,
    file_format: str,
    compressed: bool,
    chunk_rows: int,
    chunk_bytes: int,
    max_rows: int,
    max_bytes: int,
) -> Iterator[tuple[pa.RecordBatch, int]]:
    if file_format == "parquet":
        if compressed:
            raise BadFileError(
                "gzip-compressed Parquet is not supported (Parquet compresses "
                "its own pages): upload the file as it is"
            )
        # Without pre-buffering, and with a small read buffer, a row group is not held whole.
        # Key columns stored as strings are read as the dictionaries Parquet keeps them in.
        names = known_columns(pq.read_schema(path).names)
        parquet = pq.ParquetFile(
            path,
            pre_buffer=False,
            buffer_size=1 << 20,
            read_dictionary=[name for name in KEY_COLUMNS if name in names],
        )
        if parquet.metadata.num_rows > max_rows:
            raise too_many_rows(max_rows)
        if _parquet_bytes(parquet, names) > max_bytes:
            raise too_many_bytes(max_bytes)
        size, total_rows, rows = path.stat().st_size, max(1, parquet.metadata.num_rows), 0
        batch_rows = min(chunk_rows, max(1, chunk_bytes // _parquet_row_bytes(parquet, names)))
        for batch in parquet.iter_batches(batch_size=batch_rows, columns=names):
            rows += batch.num_rows
            yield batch, min(size, size * rows // total_rows)
        return
    if file_format == "csv":
        with _open(path, compressed) as stream:
            header = _csv_header(stream)
    raw = pa.OSFile(str(path), "rb")
    positions = _Positions(
        raw, pa.CompressedInputStream(raw, "gzip") if compressed else raw, max_bytes
    )
    stream = pa.PythonFile(positions, mode="r")
    read_options = {"block_size": BLOCK_BYTES}
    if file_format == "csv":
        # Only the known columns are converted (a header of many unknown ones costs nothing).
        reader = pa_csv.open_csv(
            stream,
            read_options=pa_csv.ReadOptions(**read_options),
            convert_options=pa_csv.ConvertOptions(
                include_columns=known_columns(header),
                column_types={
                    **{name: pa.float64() for name in FLOAT_COLUMNS},
                    **{name: pa.dictionary(pa.int32(), pa.string()) for name in KEY_COLUMNS},
                },
                strings_can_be_null=False,
            ),
        )
    else:
        # Only the known fields are read: an unknown one is skipped unparsed (left to pyarrow's
        # inference, a deeply nested one overflowed its stack).
        reader = pa_json.open_json(
            stream,
            read_options=pa_json.ReadOptions(**read_options),
            parse_options=pa_json.ParseOptions(
                explicit_schema=pa.schema(
                    [(name, pa.string()) for name in KEY_COLUMNS]
                    + [(name, pa.float64()) for name in FLOAT_COLUMNS]
                ),
                unexpected_field_behavior="ignore",
            ),
        )
    # The reader's blocks are gathered into chunks of chunk_rows, cut to exactly that, or
    # shorter once the blocks gathered hold chunk_bytes.
    pending: list[pa.RecordBatch] = []
    gathered = held = 0
    for blocks, batch in enumerate(reader, start=1):  # the readers make a batch of a block
        size = batch.get_total_buffer_size()
        if pending and held + size > chunk_bytes:
            yield _gather(pending), positions.of((blocks - 1) * BLOCK_BYTES)
            pending, gathered, held = [], 0, 0
        pending.append(batch)
        gathered += batch.num_rows
        held += size
        if gathered >= chunk_rows:
            rows = _gather(pending)
            whole = rows.num_rows - rows.num_rows % chunk_rows
            for start in range(0, whole, chunk_rows):
                yield rows.slice(start, chunk_rows), positions.of(blocks * BLOCK_BYTES)
            rest = rows.slice(whole)
            pending, gathered = ([rest] if rest.num_rows else []), rest.num_rows
            held = rest.get_total_buffer_size() if rest.num_rows else 0
    if pending:
        yield _gather(pending), raw.tell()


class _Positions(io.RawIOBase):
    """The stream the text readers read (the file, or its gzip decompressor), noting where in
    the file each of its reads ended, so that a chunk is given the file's position of its
    rows' blocks (`of`), not the position of the file: pyarrow reads ahead, so that was
    the end of the file while a third of its rows were counted. A stream that goes on past
    `max_bytes` is a `FileLimitError` (pyarrow passes it on as it is)."""

    def __init__(self, raw: pa.NativeFile, stream: pa.NativeFile, max_bytes: int) -> None:
        super().__init__()
        self._raw, self._stream = raw, stream
        self._max_bytes = max_bytes
        self._produced = 0
        self._ends: collections.deque[tuple[int, int]] = collections.deque()

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        data = self._stream.read(min(len(buffer), self._max_bytes + 1 - self._produced))
        size = len(data)
        buffer[:size] = data
        self._produced += size
        if self._produced > self._max_bytes:
            raise too_many_bytes(self._max_bytes)
        self._ends.append((self._produced, self._raw.tell()))
        return size

    def of(self, consumed: int) -> int:
        """The file's position where the read that produced byte `consumed` of the stream
        ended (the reads before it are forgotten: positions only grow)."""
        while len(self._ends) > 1 and self._ends[0][0] < consumed:
            self._ends.popleft()
        return self._ends[0][1] if self._ends else 0


def require_log_columns(names: Collection[str]) -> None:
    """Without its key columns and t_s a file is not a trip log."""
    missing = [name for name in (*KEY_COLUMNS, "t_s") if name not in names]
    if missing:
        raise BadFileError(f"the file has no column {', '.join(missing)}")


def known_columns(names: list[str]) -> list[str]:
    """The columns of a log that are read: the known ones it has (a file without those of
    `require_log_columns` is refused: pyarrow, given no column to include, would read them
    all)."""
    require_log_columns(names)
    return [name for name in (*KEY_COLUMNS, *FLOAT_COLUMNS) if name in names]


def _open(path: Path, compressed: bool) -> pa.NativeFile:
    raw = pa.OSFile(str(path), "rb")
    return pa.CompressedInputStream(raw, "gzip") if compressed else raw


def _csv_header(stream: pa.NativeFile) -> list[str]:
    """The column names of a CSV file, from its first line (as long as the reader allows)."""
    head = stream.read(2 * BLOCK_BYTES)
    line, newline, _ = head.partition(b"\n")
    if not newline and len(head) == 2 * BLOCK_BYTES:
        raise BadFileError(f"the file could not be read: {TOO_LONG}")
    text = line.decode("utf-8-sig", errors="replace").rstrip("\r")
    return next(csv.reader([text]), [])


def _parquet_bytes(parquet: pq.ParquetFile, names: list[str]) -> int:
    """The uncompressed bytes of these columns, over the file's row groups."""
    metadata = parquet.metadata
    return sum(
        metadata.row_group(group).column(index).total_uncompressed_size
        for group in range(metadata.num_row_groups)
        for index in range(metadata.row_group(group).num_columns)
        if metadata.row_group(group).column(index).path_in_schema in names
    )


def _parquet_row_bytes(parquet: pq.ParquetFile, names: list[str]) -> int:
    """The most bytes a row of these columns takes, uncompressed, in any row group."""
    metadata, widest = parquet.metadata, 1
    for group in range(metadata.num_row_groups):
        row_group = metadata.row_group(group)
        size = sum(
            row_group.column(index).total_uncompressed_size
            for index in range(row_group.num_columns)
            if row_group.column(index).path_in_schema in names
        )
        widest = max(widest, -(-size // max(1, row_group.num_rows)))
    return widest


_END = object()


def read_ahead(items: Iterator[T], *, depth: int) -> Generator[T, None, None]:
    """`items`, produced by a thread up to `depth` ahead: pyarrow decodes (without the GIL)
    while this thread counts. An exception in the producer is raised here; stopping early
    stops the producer."""
    handoff: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def offer(item: Any) -> bool:
        """Hand one item over, unless the consumer has stopped."""
        while not stop.is_set():
            try:
                handoff.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not offer(item):
                    return
            offer(_END)
        except BaseException as exc:  # handed to the consumer, which raises it
            offer(exc)

    producer = threading.Thread(target=produce, name="batch-reader", daemon=True)
    producer.start()
    try:
        while (item := handoff.get()) is not _END:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        producer.join()


def _gather(batches: list[pa.RecordBatch]) -> pa.RecordBatch:
    """One record batch of several (columns made contiguous)."""
    if len(batches) == 1:
        return batches[0]
    return pa.Table.from_batches(batches).combine_chunks().to_batches()[0]
