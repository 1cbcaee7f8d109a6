"""A calibration fitted to claim rows (docs/model.md, section 11): the h0 of each row's vehicle
on the basis quotes use now, and the models fitted; nothing stored.

A million claim rows took 17 seconds on a worker's event loop: their decode and validation,
each vehicle's posterior, statsmodels' fits. So the route decodes the body and runs
`fit_calibration` in the CPU pool's process (`services.cpu_pool`), which reads the tenant's
active prior, model family and the vehicles' latest profiles in a read transaction of its own
and writes nothing; the worker stores the result (`calibrations.store_calibration`) in a short
writing transaction of its own. The prior read here is the basis the calibration records: one
activated between the fit and the store makes it `stale` at once, as if it had been stored
just before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from sqlalchemy.orm import Session

from app.db import repositories, versioned
from app.db.base import utc_now
from app.db.tables import Prior
from app.errors import FieldIssue, InvalidInputError
from app.schemas.calibrations import (
    MAX_EXCLUDED_VEHICLES_LISTED,
    MAX_UNKNOWN_VEHICLES_LISTED,
    BaselineOut,
    CalibrationBalance,
    CalibrationOut,
    CalibrationRequest,
    ClaimRow,
    ElasticOut,
    ExcludedVehicle,
    ProportionalOut,
    SeverityOut,
    ValidationGroup,
    ValidationOut,
)
from app.schemas.common import ModelFamily, finite_or_none
from app.schemas.priors import PriorOut
from app.schemas.profiles import Interval, ProfileOut
from app.services import priors
from app.services.field_errors import fields_under
from app.services.frequency_basis import new_vehicle_h0, reference_frequency
from app.services.tenants import TenantRef
from models import Calibration as ModelCalibration
from models import InvalidParameterError, calibrate, split_claim_rows, trips_from_hours


@dataclass(frozen=True, slots=True)
class FittedCalibration:
    """A calibration fitted (`created_at` is when), not yet stored: its id and version are
    placeholders that `calibrations.store_calibration` sets."""

    calibration: CalibrationOut
    prior_pk: int | None
    """The prior of its basis, as stored (None: the MLE)."""


def _rows_by_vehicle(rows: list[ClaimRow]) -> dict[str, list[int]]:
    found: dict[str, list[int]] = {}
    for index, row in enumerate(rows):
        found.setdefault(row.vehicle_id, []).append(index)
    return found


def fit_calibration(
    session: Session, tenant: TenantRef, request: CalibrationRequest
) -> FittedCalibration:
    """Fit the calibration's models (docs/model.md, section 11) to claim rows on the basis quotes
    use now (the active prior's posterior mean, else the MLE) at each vehicle's reference density.
    Unknown vehicles and vehicles without h0 are reported, not guessed (the first of each
    listed, all counted); nothing can be stored when the data cannot be fitted (a 422)."""
    prior_row = versioned.get_active(session, Prior, tenant.id)
    prior = priors.prior_by_pk(session, prior_row.id) if prior_row is not None else None
    family = cast(ModelFamily, repositories.model_family(session.connection(), tenant.id))
    by_vehicle = _rows_by_vehicle(request.rows)
    # Each known vehicle's h0 and trip length (or why it has none), its profile read and
    # dropped a chunk of vehicles at a time.
    basis: dict[str, tuple[float | None, float]] = {}
    for vehicle_id, stored in repositories.latest_profiles(session, tenant.id, list(by_vehicle)):
        basis[vehicle_id] = reference_frequency(ProfileOut.model_validate(stored), prior, family)
    excluded: list[ExcludedVehicle] = []
    kept: list[int] = []
    h0 = np.zeros(len(request.rows))
    trips = np.zeros(len(request.rows))
    for vehicle_id, indices in by_vehicle.items():
        if vehicle_id not in basis:
            continue
        h, trip_s = basis[vehicle_id]
        if h is None or not h > 0:
            reason = (
                "its data do not determine alpha and beta, and no prior serves it"
                if h is None
                else "h0 is 0: no error was ever observed and no prior serves it"
            )
            excluded.append(ExcludedVehicle(vehicle_id=vehicle_id, reason=reason))
            continue
        for index in indices:
            row = request.rows[index]
            if row.exposure_trips is not None:
                trips[index] = row.exposure_trips
            else:
                assert row.exposure_hours is not None  # the schema asks for one of them
                with fields_under(f"rows[{index}]"):
                    trips[index] = trips_from_hours(
                        row.exposure_hours, trip_s, field="exposure_hours"
                    )
            h0[index] = h
            kept.append(index)
    if not kept:
        raise InvalidInputError(
            "rows: no row is of a vehicle with an h0 to calibrate on",
            [FieldIssue("rows", "no known vehicle with h0 > 0")],
        )
    rows = np.array(kept)
    split = split_claim_rows(trips[rows], [request.rows[i].claim_count for i in rows], h0[rows])
    fitted_rows = rows[split.kept]
    amounts = [
        amount for index in fitted_rows for amount in (request.rows[index].claim_amounts or [])
    ]
    has_amounts = any(request.rows[index].claim_amounts is not None for index in fitted_rows)
    try:
        fitted = calibrate(
            [request.rows[i].vehicle_id for i in fitted_rows],
            trips[fitted_rows],
            [request.rows[i].claim_count for i in fitted_rows],
            h0[fitted_rows],
            model=request.model,
            claim_amounts=amounts if has_amounts else None,
        )
    except InvalidParameterError as exc:
        raise InvalidInputError(
            f"rows: the claims cannot be calibrated on: {exc.field}: {exc.reason}",
            [FieldIssue("rows", f"{exc.field}: {exc.reason}")],
        ) from exc
    if request.model == "elastic" and fitted.elastic.b < 0:
        raise InvalidInputError(
            f"model: the elastic fit gives b = {fitted.elastic.b:.4g} < 0, which would price "
            "the safer vehicles higher: use the proportional model",
            [FieldIssue("model", "the fitted b is negative")],
        )
    unknown = sorted(vehicle_id for vehicle_id in by_vehicle if vehicle_id not in basis)
    fitted_vehicles = {request.rows[index].vehicle_id for index in fitted_rows}
    balance = calibration_balance(
        fitted,
        new_h0=None if prior is None else new_vehicle_h0(prior, family),
        vehicle_h0=[h for vehicle_id, (h, _) in basis.items() if vehicle_id in fitted_vehicles],
    )
    calibration = _calibration_out(
        fitted,
        request,
        prior=prior,
        model_family=family,
        unknown=unknown,
        excluded=excluded,
    ).model_copy(update={"balance": balance})
    return FittedCalibration(calibration, prior_row.id if prior_row is not None else None)


def calibration_balance(
    fitted: ModelCalibration, *, new_h0: float | None, vehicle_h0: Sequence[float | None]
) -> CalibrationBalance:
    """The calibration's balance (`CalibrationBalance`): a new vehicle's claims per trip,
    kappa new_h0^b under the model quotes use (None: no prior, no new vehicle), against the
    mean of kappa h^b over the h0 of the vehicles fitted on, one each."""
    kappa, b = fitted.kappa, fitted.b
    per_vehicle = [kappa * h**b for h in vehicle_h0 if h is not None]
    average = math.fsum(per_vehicle) / len(per_vehicle)
    new = None if new_h0 is None else kappa * new_h0**b
    cv = fitted.cross_validation
    held_out = cv.proportional_balance if fitted.model == "proportional" else cv.elastic_balance
    return CalibrationBalance(
        new_vehicle_h0=new_h0,
        new_vehicle_claims_per_trip=new,
        average_vehicle_claims_per_trip=average,
        ratio=None if new is None or not average > 0 else finite_or_none(new / average),
        cv_actual_over_expected=finite_or_none(held_out),
        vehicles=len(per_vehicle),
    )


def _interval(low: float, high: float) -> Interval:
    return Interval(low=low, high=high)


def _calibration_out(
    fitted: ModelCalibration,
    request: CalibrationRequest,
    *,
    prior: PriorOut | None,
    model_family: ModelFamily,
    unknown: list[str],
    excluded: list[ExcludedVehicle],
) -> CalibrationOut:
    cv = fitted.cross_validation
    proportional, elastic, baseline = fitted.proportional, fitted.elastic, fitted.baseline
    severity = fitted.severity
    return CalibrationOut(
        calibration_id="",
        version=0,
        active=request.activate,
        stale=False,
        created_at=utc_now(),
        currency=request.currency,
        model=request.model,
        basis="posterior_mean" if prior is not None else "mle",
        prior_id=prior.prior_id if prior is not None else None,
        model_family=model_family,
        n_rows=fitted.n_rows,
        n_vehicles=fitted.n_vehicles,
        proportional=ProportionalOut(
            kappa=proportional.kappa,
            kappa_ci95=_interval(proportional.kappa_ci95_low, proportional.kappa_ci95_high),
            deviance=proportional.deviance,
            aic=proportional.aic,
            cv_deviance=finite_or_none(cv.proportional),
            cv_actual_over_expected=finite_or_none(cv.proportional_balance),
        ),
        elastic=ElasticOut(
            kappa=elastic.kappa,
            b=elastic.b,
            b_se=elastic.b_se,
            b_ci95=_interval(elastic.b_ci95_low, elastic.b_ci95_high),
            p_value_b_equals_1=elastic.p_value_b_equals_1,
            deviance=elastic.deviance,
            aic=elastic.aic,
            cv_deviance=finite_or_none(cv.elastic),
            cv_actual_over_expected=finite_or_none(cv.elastic_balance),
        ),
        baseline=BaselineOut(
            rate_per_trip=baseline.claims_per_trip,
            deviance=baseline.deviance,
            aic=baseline.aic,
            cv_deviance=finite_or_none(cv.baseline),
            cv_actual_over_expected=finite_or_none(cv.baseline_balance),
        ),
        validation=ValidationOut(
            groups=[
                ValidationGroup(
                    exposure=group.exposure,
                    actual=group.actual,
                    expected=group.expected,
                    actual_over_expected=finite_or_none(group.actual_over_expected),
                )
                for group in fitted.validation.groups
            ],
            gini=fitted.validation.gini,
        ),
        severity=(
            None
            if severity is None
            else SeverityOut(
                mean=severity.mean,
                mean_ci95=_interval(severity.mean_ci95_low, severity.mean_ci95_high),
                cv=severity.cv,
                cv_ci95=_interval(severity.cv_ci95_low, severity.cv_ci95_high),
                shape=severity.shape,
                scale=severity.scale,
                n_claims=severity.n_amounts,
            )
        ),
        unknown_vehicles=unknown[:MAX_UNKNOWN_VEHICLES_LISTED],
        unknown_vehicles_count=len(unknown),
        excluded_vehicles=excluded[:MAX_EXCLUDED_VEHICLES_LISTED],
        excluded_vehicles_count=len(excluded),
    )
