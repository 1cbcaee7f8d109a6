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

from app.services import trip_logs
from app.services.batch_counting import _dictionary_codes
from app.services.trip_logs import _gather, read_ahead
from tests.app.conftest import ROOT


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
    chunks = list(trip_logs.read_chunks(path, file_format, compressed, chunk_rows=2500))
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
        list(trip_logs.read_chunks(not_gzip, "csv", True, 100))
    not_parquet = tmp_path / "log.parquet"
    not_parquet.write_bytes(b"vehicle_id,trip_id,t_s\n")
    with pytest.raises(trip_logs.BadFileError, match="Parquet"):
        list(trip_logs.read_chunks(not_parquet, "parquet", False, 100))
    with pytest.raises(FileNotFoundError):
        list(trip_logs.read_chunks(tmp_path / "gone.csv", "csv", False, 100))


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
        "chunks = list(trip_logs.read_chunks(Path(sys.argv[1]), 'ndjson', False, 100))\n"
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
