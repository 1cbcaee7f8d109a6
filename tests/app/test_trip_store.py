"""The batch job's scratch store of suspended and failed trips."""

from __future__ import annotations

from pathlib import Path

from app.services.trip_store import TripStore


def test_entries_are_found_by_key_and_replaced(tmp_path: Path) -> None:
    store = TripStore(tmp_path / "job.trips")
    assert store.get([("v", "t")]) == {}
    store.put([("v", "t1", b"one"), ("v", "t2", None), ("w", "t1", b"other")])
    store.put([("v", "t1", b"again")])
    assert store.get([("v", "t1"), ("v", "t2"), ("v", "t3"), ("x", "t1")]) == {
        ("v", "t1"): b"again",
        ("v", "t2"): None,
    }
    store.close()


def test_lookups_of_many_keys_span_several_statements(tmp_path: Path) -> None:
    store = TripStore(tmp_path / "job.trips")
    store.put([("v", f"t{i}", i.to_bytes(4, "big")) for i in range(1000)])
    keys = [("v", f"t{i}") for i in range(0, 2000, 3)]
    found = store.get(keys)
    assert found == {("v", f"t{i}"): i.to_bytes(4, "big") for i in range(0, 1000, 3)}
    store.close()


def test_suspended_trips_come_by_vehicle_then_trip_without_the_failed(tmp_path: Path) -> None:
    store = TripStore(tmp_path / "job.trips")
    store.put([("b", "2", b"b2"), ("a", "9", b"a9"), ("b", "1", None), ("a", "10", b"a10")])
    assert list(store.suspended()) == [("a", "10", b"a10"), ("a", "9", b"a9"), ("b", "2", b"b2")]
    store.close()


def test_a_new_store_replaces_a_leftover_file_and_close_deletes_it(tmp_path: Path) -> None:
    path = tmp_path / "job.trips"
    old = TripStore(path)
    old.put([("v", "t", b"stale")])
    new = TripStore(path)
    assert new.get([("v", "t")]) == {}
    assert list(new.suspended()) == []
    new.close()
    assert not path.exists()
    old.close()
