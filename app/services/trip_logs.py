"""Trip-log readers: CSV, NDJSON and Parquet files (gzip for the text formats) as chunks of
rows, decoded by pyarrow in a thread of their own while the caller counts the last chunk.

A log has the key columns `KEY_COLUMNS`, `t_s` and the telemetry of `FLOAT_COLUMNS` that its
TTC source needs; its rows are read in chunks of a fixed number of rows whatever the format,
with only a few MiB of pyarrow's buffers held (measured in the comments below).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.json as pa_json
import pyarrow.parquet as pq

T = TypeVar("T")

FLOAT_COLUMNS = (
    "t_s",
    "x_follow_m",
    "v_follow_mps",
    "x_lead_m",
    "v_lead_mps",
    "length_m",
    "gap_m",
    "ttc_s",
    "density_veh_per_km",
)
KEY_COLUMNS = ("vehicle_id", "trip_id")


class BadFileError(Exception):
    """The file cannot be ingested: pyarrow cannot read it, it is not a trip log, or (strict
    mode) it has a bad row. The job fails, as it would on every attempt."""


def read_chunks(
    path: Path, file_format: str, compressed: bool, chunk_rows: int
) -> Iterator[tuple[pa.RecordBatch, int]]:
    """The file's rows in record batches of `chunk_rows` (the last may be shorter), each with
    how many of the file's bytes it took to reach its end (Parquet: in proportion to the
    rows). pyarrow finding the file malformed (not the format, not gzip, bad values) is a
    `BadFileError`; the machine failing to read it (no memory, an I/O error, a missing file)
    is raised as it is."""
    try:
        yield from _chunks(path, file_format, compressed, chunk_rows)
    except MemoryError:
        raise  # the machine's, not the file's (pyarrow's ArrowMemoryError is one too)
    except (pa.ArrowException, ValueError) as exc:
        raise BadFileError(f"the file could not be read: {type(exc).__name__}: {exc}") from exc
    except OSError as exc:
        if exc.errno is not None:
            raise  # the system's: a missing file, an I/O error, no descriptors left
        # pyarrow's own OSError, without an errno: the gzip stream is corrupt, or not gzip
        raise BadFileError(f"the file could not be read: {exc}") from exc


def _chunks(
    path: Path, file_format: str, compressed: bool, chunk_rows: int
) -> Iterator[tuple[pa.RecordBatch, int]]:
    if file_format == "parquet":
        if compressed:
            raise BadFileError(
                "gzip-compressed Parquet is not supported (Parquet compresses "
                "its own pages): upload the file as it is"
            )
        # Without pre-buffering, and with a small read buffer, a row group is not held whole:
        # measured 18 MB instead of 353 MB of Arrow memory on a 10M-row log, and faster. Key
        # columns stored as strings are read as the dictionaries Parquet keeps them in.
        names = pq.read_schema(path).names
        parquet = pq.ParquetFile(
            path,
            pre_buffer=False,
            buffer_size=1 << 20,
            read_dictionary=[name for name in KEY_COLUMNS if name in names],
        )
        size, total_rows, rows = path.stat().st_size, max(1, parquet.metadata.num_rows), 0
        for batch in parquet.iter_batches(batch_size=chunk_rows):
            rows += batch.num_rows
            yield batch, min(size, size * rows // total_rows)
        return
    raw = pa.OSFile(str(path), "rb")
    stream = pa.CompressedInputStream(raw, "gzip") if compressed else raw
    # Small blocks keep the reader's memory small (1 MiB blocks: 38 MB of Arrow memory on a
    # 10M-row CSV, 16 MiB blocks: 610 MB); they are gathered into chunks of chunk_rows.
    block = 1 << 20
    if file_format == "csv":
        reader = pa_csv.open_csv(
            stream,
            read_options=pa_csv.ReadOptions(block_size=block),
            convert_options=pa_csv.ConvertOptions(
                column_types={
                    **{name: pa.float64() for name in FLOAT_COLUMNS},
                    **{name: pa.dictionary(pa.int32(), pa.string()) for name in KEY_COLUMNS},
                },
                strings_can_be_null=False,
            ),
        )
    else:
        # Only the known fields are read: an unknown one is skipped unparsed. Left to pyarrow's
        # inference, a field nested 20,000 deep in a 40 KB line overflowed its stack (SIGSEGV).
        reader = pa_json.open_json(
            stream,
            read_options=pa_json.ReadOptions(block_size=block),
            parse_options=pa_json.ParseOptions(
                explicit_schema=pa.schema(
                    [(name, pa.string()) for name in KEY_COLUMNS]
                    + [(name, pa.float64()) for name in FLOAT_COLUMNS]
                ),
                unexpected_field_behavior="ignore",
            ),
        )
    # The reader's blocks are gathered, and cut, into chunks of chunk_rows.
    pending: list[pa.RecordBatch] = []
    gathered = 0
    for batch in reader:
        pending.append(batch)
        gathered += batch.num_rows
        if gathered >= chunk_rows:
            rows = _gather(pending)
            whole = rows.num_rows - rows.num_rows % chunk_rows
            for start in range(0, whole, chunk_rows):
                yield rows.slice(start, chunk_rows), raw.tell()
            rest = rows.slice(whole)
            pending, gathered = ([rest] if rest.num_rows else []), rest.num_rows
    if pending:
        yield _gather(pending), raw.tell()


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
