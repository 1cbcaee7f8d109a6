"""The counting pass of a batch job: every trip of a log counted into a scratch `TripStore`.

Rows are grouped by (vehicle, trip) into a `models.TripCounter`, which counts every trip
exactly as if it had been posted alone however its rows are spread over chunks. A job holds
at most `trips_in_memory` trips open; the others are suspended to the store and resumed when
their rows come. A bad row fails its trip (its line goes to the error report) while the other
trips go on; in strict mode it fails the job.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from app.config import Settings
from app.schemas.common import IDENTIFIER_RULE, is_identifier
from app.services.job_queue import JobRun
from app.services.trip_logs import (
    FLOAT_COLUMNS,
    BadFileError,
    read_ahead,
    read_chunks,
    require_log_columns,
    too_many_rows,
)
from app.services.trip_store import Key, TripStore
from models import (
    SOURCE_COLUMN,
    SOURCE_COLUMNS,
    InvalidTelemetryError,
    StateSpace,
    Telemetry,
    TripCounter,
    TTCSource,
)

NOT_IDENTIFIERS = f"vehicle_id and trip_id must be identifiers: {IDENTIFIER_RULE}"


def trips_in_memory(space: StateSpace, settings: Settings) -> int:
    """How many trips a job holds open: its memory budget over a trip's footprint, the
    counter's (D+3)^2 counts twice over (its arrays grow by doubling) and the bookkeeping here
    (measured: docs/service.md, Batch uploads)."""
    footprint = 16 * space.n_states * (space.n_states + 2) + 2048
    return max(1, int(settings.batch_trip_memory_mb * 2**20) // footprint)


def count_file(
    path: Path,
    file_format: str,
    compressed: bool,
    strict: bool,
    space: StateSpace,
    settings: Settings,
    run: JobRun,
    store: TripStore,
    *,
    counted_rows: int = 0,
) -> Iterator[Callable[[], None]]:
    """Count every trip of the file into `store`; failed trips are reported and left out.

    At most `trips_in_memory` trips are held open, and as many more as a part of a chunk
    brings (a chunk with rows of more trips is counted in parts of at most that many): after
    each part, the trips that have gone longest without a row are suspended to the store,
    and resumed when a row of theirs comes. At the end every trip is in the store, counted
    to its last row (and not finished: `batch_apply.apply_trips` does that, a group at a time).

    It yields after each chunk, where the job may be saved and given back: what it yields,
    called, suspends every open trip, so that the store holds every row counted so far. The
    first `counted_rows` rows were counted into `store` by an attempt that gave the job back
    (`job_resume`): they are read, not counted. A file of more than `batch_max_rows` rows
    fails before its chunk over the limit is counted (`FileLimitError`; so does one over
    `batch_max_decompressed_bytes`)."""
    counter = TripCounter(space, density_bin_veh_per_km=settings.density_bin_veh_per_km)
    cap = trips_in_memory(space, settings)
    trips = _OpenTrips(counter, store, run)
    line_offset = 2 if file_format == "csv" else 1  # the CSV header is line 1
    rows_before = 0
    source: TTCSource | None = None
    chunks = read_chunks(
        path,
        file_format,
        compressed,
        settings.batch_chunk_rows,
        chunk_bytes=settings.batch_chunk_bytes,
        max_rows=settings.batch_max_rows,
        max_decompressed_bytes=settings.batch_max_decompressed_bytes,
    )
    for batch, bytes_read in read_ahead(chunks, depth=2):
        names = set(batch.schema.names)
        require_log_columns(names)
        if source is None:
            source = _ttc_source(names)
        if rows_before + batch.num_rows > settings.batch_max_rows:
            raise too_many_rows(settings.batch_max_rows)
        if rows_before + batch.num_rows <= counted_rows:
            rows_before += batch.num_rows
            yield trips.suspend_all
            continue
        if rows_before < counted_rows:
            batch = batch.slice(counted_rows - rows_before)
            rows_before = counted_rows
        vehicle_codes, vehicles = _dictionary_codes(batch.column("vehicle_id"))
        trip_codes, trip_ids = _dictionary_codes(batch.column("trip_id"))
        columns = {name: _floats(batch, name) for name in FLOAT_COLUMNS if name in names}
        pairs = _pair_codes(vehicle_codes, trip_codes)
        for begin, end in _slices(pairs, cap):
            first_line = rows_before + line_offset + begin
            rows = _trip_rows(
                pairs[begin:end],
                vehicle_codes[begin:end],
                trip_codes[begin:end],
                vehicles,
                trip_ids,
                functools.partial(trips.resolve, first_line=first_line),
            )
            missing_key = (vehicle_codes[begin:end] < 0) | (trip_codes[begin:end] < 0)
            for position in np.flatnonzero(missing_key):
                rows[position] = -1
                run.error(
                    line=int(first_line + position), reason="vehicle_id and trip_id are required"
                )
            part = (
                columns
                if (begin, end) == (0, pairs.size)
                else {name: values[begin:end] for name, values in columns.items()}
            )
            _add_chunk(trips, part, rows, rows >= 0, source, run, strict, first_line)
            trips.suspend_idle(keep=rows, above=cap)
        rows_before += batch.num_rows
        run.progress["rows_read"] = rows_before
        run.progress["bytes_read"] = bytes_read
        yield trips.suspend_all
    trips.suspend_all()


class _OpenTrips:
    """The job's trips open in its counter, by key, and the way to and from its store."""

    def __init__(self, counter: TripCounter, store: TripStore, run: JobRun) -> None:
        self.counter = counter
        self.store = store
        self.run = run
        self.index_of: dict[Key, int] = {}
        self.key_of: dict[int, Key] = {}
        self.last_used: dict[int, int] = {}  # trip index -> the chunk that last had its rows
        self.chunk = 0

    def resolve(self, keys: list[Key], rows: list[int], *, first_line: int) -> list[int]:
        """The counter's index of each key's trip (opened, or resumed from the store); -1 for
        a trip that failed. `rows` are the keys' first rows in the part of a chunk that starts
        at line `first_line`: a new trip whose ids are not identifiers fails there."""
        self.chunk += 1
        absent = list(dict.fromkeys(key for key in keys if key not in self.index_of))
        stored = self.store.get(absent)
        resumed = {key: state for key, state in stored.items() if state is not None}
        if resumed:
            opened = self.counter.resume(list(resumed.values()))
            for key, trip in zip(resumed, opened.tolist(), strict=True):
                self._enter(key, trip)
        new = [key for key in absent if key not in stored]
        malformed = {key for key in new if not all(map(is_identifier, key))}
        if malformed:
            line_of = dict(zip(keys, rows, strict=True))
            for vehicle_id, trip_id in malformed:
                self.run.error(
                    line=first_line + line_of[(vehicle_id, trip_id)],
                    vehicle_id=vehicle_id[:200],  # as much as a report needs
                    trip_id=trip_id[:200],
                    reason=NOT_IDENTIFIERS,
                )
            self.store.put([(*key, None) for key in malformed])
            self.run.progress["trips_seen"] += len(malformed)
            self.run.progress["trips_failed"] += len(malformed)
            new = [key for key in new if key not in malformed]
        if new:
            for key, trip in zip(new, self.counter.open_many(len(new)).tolist(), strict=True):
                self._enter(key, trip)
            self.run.progress["trips_seen"] += len(new)
        result = []
        for key in keys:
            trip = self.index_of.get(key, -1)
            if trip >= 0:
                self.last_used[trip] = self.chunk
            result.append(trip)
        return result

    def _enter(self, key: Key, trip: int) -> None:
        self.index_of[key] = trip
        self.key_of[trip] = key

    def fail(self, trip: int) -> Key:
        """Drop a trip that has a bad row (it is reported, not applied); its key."""
        key = self.key_of.pop(trip)
        del self.index_of[key]
        del self.last_used[trip]
        self.counter.finish(trip)  # frees its index
        self.store.put([(*key, None)])
        return key

    def suspend_all(self) -> None:
        self.suspend_idle(keep=np.empty(0, dtype=np.int64), above=0)

    def suspend_idle(self, *, keep: np.ndarray[Any, np.dtype[np.int64]], above: int) -> None:
        """With more than `above` trips open, suspend to the store those that went longest
        without a row, down to half of `above`, except the trips of `keep`."""
        if len(self.index_of) <= above:
            return
        kept = set(np.unique(keep[keep >= 0]).tolist())
        idle = sorted(
            (trip for trip in self.last_used if trip not in kept), key=self.last_used.__getitem__
        )
        leaving = idle[: len(self.index_of) - above // 2]
        records = self.counter.suspend(leaving)
        entries = []
        for trip, record in zip(leaving, records, strict=True):
            key = self.key_of.pop(trip)
            del self.index_of[key], self.last_used[trip]
            entries.append((*key, record))
        self.store.put(entries)


def _dictionary_codes(column: pa.Array) -> tuple[np.ndarray[Any, np.dtype[np.int64]], pa.Array]:
    """A key column as dictionary codes (-1 where null or empty) and the dictionary (strings).

    Parquet and CSV key columns arrive dictionary-encoded already; other columns are encoded
    here (one column at a time: cheaper than joining the two keys into strings). A Parquet
    dictionary covers its whole row group, so its values are converted only where used."""
    if not pa.types.is_dictionary(column.type):
        column = pc.dictionary_encode(column)
    indices = column.indices.fill_null(-1) if column.indices.null_count else column.indices
    codes = np.asarray(indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    values = column.dictionary
    if not pa.types.is_string(values.type):
        values = pc.cast(values, pa.string())
    lengths = pc.binary_length(values).fill_null(1)  # (a str operand would cost 150 µs)
    empty = np.flatnonzero(lengths.to_numpy(zero_copy_only=False) == 0)
    if empty.size:  # an empty id (as CSV gives a blank field) is a missing one
        codes = np.where(np.isin(codes, empty), -1, codes)
    return codes, values


def _pair_codes(
    vehicle_codes: np.ndarray[Any, np.dtype[np.int64]],
    trip_codes: np.ndarray[Any, np.dtype[np.int64]],
) -> np.ndarray[Any, np.dtype[np.int64]]:
    """One code per row for its (vehicle, trip) codes (a missing one, -1, included)."""
    return vehicle_codes * (int(trip_codes.max(initial=0)) + 2) + (trip_codes + 1)


def _run_starts(pairs: np.ndarray[Any, np.dtype[np.int64]]) -> np.ndarray[Any, np.dtype[np.int64]]:
    """The rows where a run of equal codes starts."""
    return np.flatnonzero(np.concatenate(([True], pairs[1:] != pairs[:-1])))


def _slices(pairs: np.ndarray[Any, np.dtype[np.int64]], cap: int) -> list[tuple[int, int]]:
    """A chunk's rows as consecutive ranges, each with the rows of at most `cap` trips: the
    whole chunk unless it has more (a time-sorted log of a large fleet), so that a job never
    holds many more trips open than its budget."""
    size = pairs.size
    if size == 0 or _run_starts(pairs).size <= cap:
        return [(0, size)]
    # previous[i]: the row before i with the same key (-1 if none); row i is the first of its
    # key in a range starting at `begin` when previous[i] < begin.
    order = np.argsort(pairs, kind="stable")
    same = pairs[order[1:]] == pairs[order[:-1]]
    previous = np.full(size, -1, dtype=np.int64)
    previous[order[1:][same]] = order[:-1][same]
    ranges = []
    begin = 0
    while begin < size:
        keys_so_far = np.cumsum(previous[begin:] < begin)
        end = begin + int(np.searchsorted(keys_so_far, cap, side="right"))
        ranges.append((begin, end))
        begin = end
    return ranges


#: Above this share of rows starting a new run of one trip, rows are looked up by sorting.
_RUN_LOOKUP_SHARE = 0.125


def _trip_rows(
    pairs: np.ndarray[Any, np.dtype[np.int64]],
    vehicle_codes: np.ndarray[Any, np.dtype[np.int64]],
    trip_codes: np.ndarray[Any, np.dtype[np.int64]],
    vehicles: pa.Array,
    trip_ids: pa.Array,
    resolve: Callable[[list[Key], list[int]], list[int]],
) -> np.ndarray[Any, np.dtype[np.int64]]:
    """Each row's trip index: `resolve` is asked once per chunk, with each distinct
    (vehicle_id, trip_id) of the chunk once and the row where it first comes; -1 where a key
    is missing. `pairs` are the rows' `_pair_codes`.

    Logs hold a trip's rows together, so the chunk is read as runs of equal keys (a few per
    chunk); rows of interleaved trips fall back to one sort of the chunk's keys."""
    size = vehicle_codes.size
    if size == 0:
        return np.empty(0, dtype=np.int64)
    starts = _run_starts(pairs)

    def lookup(rows: np.ndarray[Any, np.dtype[np.int64]]) -> np.ndarray[Any, np.dtype[np.int64]]:
        """The trips of these rows, whose keys are distinct."""
        vehicle, trip = vehicle_codes[rows], trip_codes[rows]
        known = (vehicle >= 0) & (trip >= 0)
        found = np.full(rows.size, -1, dtype=np.int64)
        if known.any():
            keys = zip(
                vehicles.take(pa.array(vehicle[known])).to_pylist(),
                trip_ids.take(pa.array(trip[known])).to_pylist(),
                strict=True,
            )
            found[known] = resolve(list(keys), rows[known].tolist())
        return found

    if starts.size <= _RUN_LOOKUP_SHARE * size:
        _, first_run, run_inverse = np.unique(pairs[starts], return_index=True, return_inverse=True)
        run_trips = lookup(starts[first_run])[run_inverse.reshape(-1)]
        return np.repeat(run_trips, np.diff(np.append(starts, size)))
    _, first, inverse = np.unique(pairs, return_index=True, return_inverse=True)
    trips: np.ndarray[Any, np.dtype[np.int64]] = lookup(first)[inverse.reshape(-1)]
    return trips


def _ttc_source(names: Collection[str]) -> TTCSource:
    """The TTC source of a log with these columns: its ttc_s, else its gap_m, else positions
    (a log may hold every column: a row is counted from its source's alone)."""
    return next(
        (source for source in ("ttc", "gap") if SOURCE_COLUMN[source] in names), "positions"
    )


def _floats(batch: pa.RecordBatch, name: str) -> np.ndarray[Any, np.dtype[np.float64]]:
    column = pc.cast(batch.column(name), pa.float64())
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)


def _add_chunk(
    trips: _OpenTrips,
    columns: dict[str, np.ndarray[Any, np.dtype[np.float64]]],
    rows: np.ndarray[Any, np.dtype[np.int64]],
    keep: np.ndarray[Any, np.dtype[np.bool_]],
    source: TTCSource,
    run: JobRun,
    strict: bool,
    first_line: int,
) -> None:
    """Add a chunk; a bad row fails its trip, whose rows are dropped before trying again."""
    lines = np.arange(rows.size) + first_line
    wanted = SOURCE_COLUMNS[source]
    while True:
        every = bool(keep.all())
        selected = columns if every else {name: values[keep] for name, values in columns.items()}
        present = {name: selected[name] for name in wanted if name in selected}
        try:
            telemetry = Telemetry.from_columns(selected["t_s"], **present)
            trips.counter.add(
                telemetry,
                rows if every else rows[keep],
                density_veh_per_km=selected.get("density_veh_per_km"),
            )
            return
        except InvalidTelemetryError as exc:
            if exc.index is None:
                raise BadFileError(f"{exc.field}: {exc.reason}") from exc
            position = int(np.flatnonzero(keep)[exc.index])
            trip = int(rows[position])
            vehicle_id, trip_id = trips.key_of[trip]
            run.error(
                line=int(lines[position]),
                vehicle_id=vehicle_id,
                trip_id=trip_id,
                field=exc.field,
                reason=exc.reason,
            )
            if strict:
                raise BadFileError(
                    f"line {int(lines[position])}: {exc.field}: {exc.reason}"
                ) from exc
            trips.fail(trip)
            run.progress["trips_failed"] += 1
            keep = keep & (rows != trip)
