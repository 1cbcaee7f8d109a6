"""`riskpricing simulate-fleet`: files the service reads as the simulation made them.

The trip log is counted back with the model's own counting from its TTC column and must give
exactly the simulated transitions; the claims file must pass the service's claims parser and
agree with each vehicle's true h0; one seed gives the same bytes.
"""

from __future__ import annotations

import csv
import gzip
import io
from pathlib import Path

import numpy as np
import pyarrow.csv as pa_csv
import pytest

from app.api.claims_csv import read_claim_rows
from app.cli import main
from app.schemas.calibrations import MAX_CLAIM_ROWS
from app.simulated_fleet import TripLogFormat, simulate_fleet
from models import RiskChain, StateSpace, Telemetry, count_trip, exit_analysis

SPACE = StateSpace.from_config()


def test_the_command_writes_the_three_files_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fleet"
    argv = ["simulate-fleet", "--out", str(out), "--vehicles", "3", "--trips", "4"]
    assert main([*argv, "--seed", "11"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"wrote {out / 'trips.csv.gz'}: 3 vehicles, 12 trips, ")
    assert lines[1].startswith(f"wrote {out / 'claims-2025.csv'}: 3 vehicle-years, ")
    assert lines[2].startswith(f"wrote {out / 'vehicles.csv'}: ")
    first = {path.name: path.read_bytes() for path in out.iterdir()}
    assert main([*argv, "--seed", "11"]) == 0
    assert {path.name: path.read_bytes() for path in out.iterdir()} == first  # same seed, bytes
    assert main([*argv, "--seed", "12"]) == 0
    assert (out / "trips.csv.gz").read_bytes() != first["trips.csv.gz"]


@pytest.mark.parametrize("argument", ["--vehicles=0", "--trips=-1", "--seed=-1"])
def test_the_command_refuses_counts_below_one_and_negative_seeds(
    tmp_path: Path, argument: str, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        status = main(["simulate-fleet", "--out", str(tmp_path / "fleet"), argument])
    except SystemExit as exit_:  # argparse's own refusal
        status = int(str(exit_.code))
    assert status == 2
    assert argument.split("=")[0] in capsys.readouterr().err
    assert not (tmp_path / "fleet").exists()


@pytest.mark.parametrize("file_format", ["csv.gz", "parquet"])
def test_the_trip_log_counts_back_to_the_simulated_transitions(
    tmp_path: Path, file_format: TripLogFormat
) -> None:
    fleet = simulate_fleet(
        tmp_path, n_vehicles=3, trips_per_vehicle=5, seed=3, trip_log_format=file_format
    )
    if file_format == "parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(fleet.trip_log)
    else:
        table = pa_csv.read_csv(io.BytesIO(gzip.decompress(fleet.trip_log.read_bytes())))
    assert table.column_names == ["vehicle_id", "trip_id", "t_s", "ttc_s", "density_veh_per_km"]
    assert table.num_rows == fleet.n_frames
    rows = table.to_pydict()
    trips: dict[str, list[int]] = {}
    for row, trip_id in enumerate(rows["trip_id"]):
        trips.setdefault(trip_id, []).append(row)
    assert len(trips) == fleet.n_trips == 15
    counted = {vehicle: np.zeros_like(c.matrix) for vehicle, c in fleet.counts.items()}
    for frames in trips.values():
        (vehicle,) = {rows["vehicle_id"][row] for row in frames}
        (density,) = {rows["density_veh_per_km"][row] for row in frames}
        assert 10 <= density <= 40
        ttc = [rows["ttc_s"][row] for row in frames]
        telemetry = Telemetry.from_columns(
            [rows["t_s"][row] for row in frames],
            ttc_s=[np.nan if value is None else value for value in ttc],
        )
        counted[vehicle] += count_trip(telemetry, SPACE, density_veh_per_km=density).counts.matrix
    for vehicle, counts in fleet.counts.items():
        np.testing.assert_array_equal(counted[vehicle], counts.matrix)
        assert counts.n_trips == 5


def test_the_claims_follow_each_vehicles_true_h0_and_the_service_reads_them(
    tmp_path: Path,
) -> None:
    fleet = simulate_fleet(tmp_path, n_vehicles=40, trips_per_vehicle=1, seed=5)
    claims = read_claim_rows(fleet.claims.read_bytes(), max_rows=MAX_CLAIM_ROWS)
    with fleet.vehicles.open(encoding="utf-8") as file:
        truth = {row["vehicle_id"]: row for row in csv.DictReader(file)}
    assert [row.vehicle_id for row in claims] == list(truth) == list(fleet.counts)
    expected_claims = 0.0
    for row in claims:
        vehicle = truth[row.vehicle_id]
        chain = RiskChain.from_parameters(
            SPACE,
            alpha=float(vehicle["alpha"]),
            beta=float(vehicle["beta"]),
            p0=float(vehicle["p0"]),
            p3=float(vehicle["p3"]),
        )
        # vehicles.csv keeps 6 significant digits of each parameter, so h0 agrees to about that
        assert float(vehicle["h0"]) == pytest.approx(exit_analysis(chain).h0, rel=1e-4)
        assert row.claim_count == len(row.claim_amounts or [])
        assert row.exposure_trips is not None
        assert 1000 <= row.exposure_trips < 2000
        expected_claims += 0.4 * row.exposure_trips * float(vehicle["h0"])
    total = sum(row.claim_count for row in claims)
    # Poisson: the total lies within 5 standard deviations of its mean (seeded, so fixed)
    assert abs(total - expected_claims) < 5 * expected_claims**0.5 + 1
    amounts = [a for row in claims for a in row.claim_amounts or []]
    assert amounts
    assert all(amount > 0 for amount in amounts)
