"""Trip-log readers: chunks of chunk_rows whatever the format, reading ahead in a thread."""

from __future__ import annotations

import gzip
import io
import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq
import pytest

from app.config import Settings
from app.services import trip_logs
from app.services.batch_counting import _dictionary_codes
from app.services.trip_logs import _gather, read_ahead
from tests.app.conftest import ROOT

CHUNK_BYTES = Settings().batch_chunk_bytes


def test_chunks_gathered_from_blocks_keep_their_keys() -> None:
    """CSV blocks come with dictionaries of their own; gathering them unifies the codes."""
    blocks = [
        pa.record_batch(
            {"trip_id": pa.array(keys).dictionary_encode(), "t_s": pa.array(range(len(keys)))}
        )
        for keys in (["b", "a", "b"], ["c", "a"], ["a"])
    ]
    gathered = _gather(blocks)
    codes, values = _dictionary_codes(gathered.column("trip_id"))
    assert [values[code].as_py() for code in codes] == ["b", "a", "b", "c", "a", "a"]
    assert gathered.column("t_s").to_pylist() == [0, 1, 2, 0, 1, 0]


@pytest.mark.parametrize(
    ("file_format", "compressed"),
    [("csv", False), ("csv", True), ("ndjson", False), ("ndjson", True), ("parquet", False)],
)
def test_files_are_read_in_chunks_of_chunk_rows_whatever_the_readers_blocks(
    tmp_path: Path, file_format: str, compressed: bool
) -> None:
    n = 30_000  # several of the text readers' 1 MiB blocks
    table = pa.table(
        {
            "vehicle_id": [f"v{i % 3}" for i in range(n)],
            "trip_id": [f"t{i // 1000}" for i in range(n)],
            "t_s": np.arange(n, dtype=np.float64),
            "ttc_s": np.linspace(0.5, 9.0, n),
        }
    )
    path = tmp_path / f"log.{file_format}"
    if file_format == "parquet":
        pq.write_table(table, path, row_group_size=4096)
    else:
        sink = io.BytesIO()
        if file_format == "csv":
            pa_csv.write_csv(table, sink)
        else:
            sink.write("".join(json.dumps(row) + "\n" for row in table.to_pylist()).encode())
        path.write_bytes(gzip.compress(sink.getvalue()) if compressed else sink.getvalue())
    chunks = list(
        trip_logs.read_chunks(
            path, file_format, compressed, chunk_rows=2500, chunk_bytes=CHUNK_BYTES
        )
    )
    sizes = [batch.num_rows for batch, _ in chunks]
    if file_format == "parquet":  # chunks end with row groups too
        assert sum(sizes) == n
        assert max(sizes) == 2500
    else:
        assert sizes == [2500] * 12
    read = [position for _, position in chunks]
    assert read == sorted(read)
    assert read[-1] == path.stat().st_size
    got = pa.Table.from_batches([batch for batch, _ in chunks]).select(["trip_id", "t_s"])
    assert got.column("t_s").to_pylist() == table.column("t_s").to_pylist()
    assert [str(key) for key in got.column("trip_id").to_pylist()] == table.column(
        "trip_id"
    ).to_pylist()


def test_reading_ahead_keeps_order_and_raises_the_producers_error() -> None:
    assert list(read_ahead(iter(range(50)), depth=2)) == list(range(50))

    def failing() -> Iterator[int]:
        yield 1
        raise ValueError("unreadable")

    reader = read_ahead(failing(), depth=2)
    assert next(reader) == 1
    with pytest.raises(ValueError, match="unreadable"):
        next(reader)


def test_stopping_early_stops_the_reader_thread() -> None:
    def endless() -> Iterator[int]:
        n = 0
        while True:
            yield n
            n += 1

    before = threading.active_count()
    reader = read_ahead(endless(), depth=2)
    assert [next(reader) for _ in range(5)] == list(range(5))
    reader.close()
    assert threading.active_count() == before


def test_a_malformed_file_is_the_files_fault_and_a_missing_one_is_not(tmp_path: Path) -> None:
    """What fails a job (BadFileError) is pyarrow finding the file malformed; the machine
    failing to read it (here the file is gone) is raised as it is, and the job retried."""
    not_gzip = tmp_path / "log.csv.gz"
    not_gzip.write_bytes(b"vehicle_id,trip_id,t_s\nv,t,0\n")
    with pytest.raises(trip_logs.BadFileError, match="zlib"):
        list(trip_logs.read_chunks(not_gzip, "csv", True, 100, chunk_bytes=CHUNK_BYTES))
    not_parquet = tmp_path / "log.parquet"
    not_parquet.write_bytes(b"vehicle_id,trip_id,t_s\n")
    with pytest.raises(trip_logs.BadFileError, match="Parquet"):
        list(trip_logs.read_chunks(not_parquet, "parquet", False, 100, chunk_bytes=CHUNK_BYTES))
    with pytest.raises(FileNotFoundError):
        list(
            trip_logs.read_chunks(tmp_path / "gone.csv", "csv", False, 100, chunk_bytes=CHUNK_BYTES)
        )


def test_an_unknown_ndjson_field_nested_20000_deep_is_skipped_not_parsed(tmp_path: Path) -> None:
    """A 40 KB line whose unknown field is nested 20,000 deep: pyarrow inferring its type
    overflowed its stack and killed the process (SIGSEGV), so the read runs in a subprocess,
    where a crash fails this test instead of pytest. Only the known fields are read."""
    depth = 20_000
    line = '{"vehicle_id":"V","trip_id":"T","t_s":0,"ttc_s":2,"x":' + "[" * depth + "]" * depth
    path = tmp_path / "deep.ndjson"
    path.write_text(line + "}\n", encoding="ascii")
    script = (
        "import sys\n"
        "from pathlib import Path\n"
        "from app.services import trip_logs\n"
        "path = Path(sys.argv[1])\n"
        "chunks = list(trip_logs.read_chunks(path, 'ndjson', False, 100, chunk_bytes=1 << 26))\n"
        "print(sum(batch.num_rows for batch, _ in chunks), ','.join(chunks[0][0].schema.names))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    rows, names = done.stdout.split(" ", 1)
    assert rows == "1"
    assert "x" not in names.strip().split(",")


def _wide_csv(path: Path, rows: int, extra_columns: int) -> None:
    """A gzip CSV of the known columns and `extra_columns` empty unknown ones: small on disk
    (about 0.8 KB a row), 100 KB a row decompressed."""
    header = "vehicle_id,trip_id,t_s,ttc_s," + ",".join(f"c{i}" for i in range(extra_columns))
    empty = "," * extra_columns
    lines = [header, *(f"v,t,{row},2.5{empty}" for row in range(rows))]
    path.write_bytes(gzip.compress(("\n".join(lines) + "\n").encode(), compresslevel=1))


def test_only_the_known_columns_of_a_csv_are_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """pyarrow is asked for the log's known columns only, not the 100,000 unknown ones."""
    path = tmp_path / "wide.csv.gz"
    _wide_csv(path, rows=20, extra_columns=100_000)
    asked: list[list[str]] = []
    open_csv = pa_csv.open_csv

    def spy(stream: object, **options: pa_csv.ConvertOptions) -> object:
        asked.append(list(options["convert_options"].include_columns))
        return open_csv(stream, **options)

    monkeypatch.setattr(pa_csv, "open_csv", spy)
    chunks = list(trip_logs.read_chunks(path, "csv", True, 100, chunk_bytes=CHUNK_BYTES))
    assert asked == [["vehicle_id", "trip_id", "t_s", "ttc_s"]]
    assert [batch.schema.names for batch, _ in chunks] == [
        ["vehicle_id", "trip_id", "t_s", "ttc_s"]
    ]
    assert chunks[0][0].num_rows == 20


def test_a_csv_with_100000_empty_columns_is_read_in_little_memory(tmp_path: Path) -> None:
    """300 KB on disk, 30 MB decompressed: reading every column took over 1 GB (4.7 GB for
    the issue's 630 KB file). Measured in a subprocess (its peak RSS, pyarrow and numpy
    included: about 200 MB), against a generous bound."""
    path = tmp_path / "wide.csv.gz"
    _wide_csv(path, rows=300, extra_columns=100_000)
    assert path.stat().st_size < 1 << 20
    # VmHWM, the peak of this process's own memory: getrusage's ru_maxrss keeps the peak of
    # the process it was forked from (a pytest worker of a gigabyte) across the exec.
    script = (
        "import sys\n"
        "from pathlib import Path\n"
        "from app.services import trip_logs\n"
        "rows = sum(b.num_rows for b, _ in trip_logs.read_chunks(\n"
        "    Path(sys.argv[1]), 'csv', True, 65536, chunk_bytes=1 << 26))\n"
        "status = Path('/proc/self/status').read_text()\n"
        "peak_kb = next(int(l.split()[1]) for l in status.splitlines() if l.startswith('VmHWM'))\n"
        "print(rows, peak_kb // 1024)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    rows, peak_mb = map(int, done.stdout.split())
    assert rows == 300
    assert peak_mb < 500, peak_mb


def test_a_chunk_holds_at_most_chunk_bytes_and_a_longer_line_fails_the_file(
    tmp_path: Path,
) -> None:
    """Rows of 2 KB ids (20 MB): chunks end at chunk_bytes (4 MiB) of columns, well before
    chunk_rows; a 2 MiB line, longer than the reader's blocks allow, is the file's fault."""
    path = tmp_path / "long-ids.csv"
    lines = ["vehicle_id,trip_id,t_s,ttc_s"]
    lines += [f"{'v' * 2000}{row},t,{row},2.5" for row in range(10_000)]
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    chunks = list(trip_logs.read_chunks(path, "csv", False, 65_536, chunk_bytes=4 << 20))
    assert sum(batch.num_rows for batch, _ in chunks) == 10_000
    assert len(chunks) >= 5
    assert max(batch.nbytes for batch, _ in chunks) <= 4 << 20
    path.write_text(f"vehicle_id,trip_id,t_s\n{'v' * (2 << 20)},t,0\n", encoding="ascii")
    with pytest.raises(trip_logs.BadFileError, match="a line is longer than the reader's"):
        list(trip_logs.read_chunks(path, "csv", False, 100, chunk_bytes=1 << 20))


def test_only_the_known_columns_of_a_parquet_file_are_read(tmp_path: Path) -> None:
    path = tmp_path / "log.parquet"
    table = pa.table(
        {
            "vehicle_id": ["v"] * 10,
            "trip_id": ["t"] * 10,
            "t_s": np.arange(10, dtype=np.float64),
            "blob": ["x" * 100_000] * 10,
        }
    )
    pq.write_table(table, path)
    chunks = list(trip_logs.read_chunks(path, "parquet", False, 100, chunk_bytes=CHUNK_BYTES))
    assert [batch.schema.names for batch, _ in chunks] == [["vehicle_id", "trip_id", "t_s"]]


@pytest.mark.parametrize("compressed", [False, True])
def test_a_chunks_position_in_the_file_is_where_its_rows_are(
    tmp_path: Path, compressed: bool
) -> None:
    """The position given with a chunk (what a job reports as bytes_read) follows its rows,
    to within a block of 1 MiB: it was the reader's position, which pyarrow's reading ahead
    put at the end of the file while a third of its rows were counted (a client showed
    100% at 3.1 M of 3.78 M rows)."""
    n = 300_000
    table = pa.table(
        {
            "vehicle_id": ["v"] * n,
            "trip_id": [f"t{i // 1000}" for i in range(n)],
            "t_s": np.arange(n, dtype=np.float64),
            "ttc_s": np.linspace(0.5, 9.0, n),
        }
    )
    sink = io.BytesIO()
    pa_csv.write_csv(table, sink)
    text = sink.getvalue()
    path = tmp_path / "log.csv"
    path.write_bytes(gzip.compress(text, compresslevel=1) if compressed else text)
    size, rows, shares = path.stat().st_size, 0, []
    for batch, position in trip_logs.read_chunks(
        path, "csv", compressed, 20_000, chunk_bytes=CHUNK_BYTES
    ):
        rows += batch.num_rows
        shares.append((rows / n, position / size))
    block = (1 << 20) / len(text)  # a block's share of the rows
    assert all(abs(at - row) <= 2 * block for row, at in shares), shares
    assert shares[-1] == (1.0, 1.0)
