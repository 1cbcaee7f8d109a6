"""Calibrations to claims experience (docs/model.md, section 11): fit one from claim rows, keep
every version, activate at most one; quotes take kappa, b and severity from the active one.

A calibration never changes once made, but for its `active` flag; whether it is stale (fitted
under another prior than the active one, or another model family than the tenant's) is decided
when it is read, so its parsed form is cached by primary key and `stale` set on each read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from sqlalchemy.orm import Session

from app.db import repositories, versioned
from app.db.base import utc_now
from app.db.engine import database_of
from app.db.tables import Calibration, Prior
from app.errors import FieldIssue, InvalidInputError, NotFoundError
from app.lazy_imports import freeze_new_modules
from app.schemas.calibrations import (
    MAX_UNKNOWN_VEHICLES_LISTED,
    BaselineOut,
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
from app.schemas.common import ModelFamily, Page
from app.schemas.priors import PriorOut
from app.schemas.profiles import Interval, ProfileOut
from app.services import per_state_pricing, priors
from app.services.codec import fields_under, finite_or_none
from app.services.memo import Memo
from app.services.pagination import decode_cursor
from app.services.posteriors import reference_frequency
from app.services.resource_ids import id_pattern, new_id
from app.services.tenants import TenantRef
from models import Calibration as ModelCalibration
from models import InvalidParameterError, calibrate, split_claim_rows, trips_from_hours

#: What a calibration id is: "cal_" and 32 lowercase hex digits.
CALIBRATION_ID_PATTERN = id_pattern("cal_")

#: What `models.calibrate` imports beyond what the service starts with: statsmodels' GLM (and
#: pandas), imported before a process's first calibration (`app.lazy_imports`).
GLM_MODULE = "statsmodels.genmod.generalized_linear_model"


@dataclass(frozen=True, slots=True)
class _Basis:
    """What quotes are priced on now, against which a calibration is stale or not."""

    prior_id: str | None
    model_family: str


def _stale(calibration: CalibrationOut, now: _Basis) -> bool:
    """Fitted under another basis than quotes use now (docs/service.md, Priors, calibrations
    and the quote's basis): another prior, or a prior where there is none now, or none where
    there is one; or another model family."""
    return calibration.prior_id != now.prior_id or calibration.model_family != now.model_family


def _out(row: Calibration, now: _Basis) -> CalibrationOut:
    stored = CalibrationOut.model_validate({**row.body, "active": row.active, "stale": False})
    return stored.model_copy(update={"stale": _stale(stored, now)})


def _basis_now(session: Session, tenant: TenantRef) -> _Basis:
    prior = versioned.get_active(session, Prior, tenant.id)
    return _Basis(
        prior.prior_id if prior is not None else None,
        repositories.model_family(session.connection(), tenant.id),
    )


def _found(session: Session, tenant: TenantRef, calibration_id: str) -> Calibration:
    row = versioned.get(session, Calibration, tenant.id, calibration_id)
    if row is None:
        raise NotFoundError(f"calibration {calibration_id!r} not found")
    return row


def read_calibration(session: Session, tenant: TenantRef, calibration_id: str) -> CalibrationOut:
    """A stored calibration, `stale` as of now."""
    return _out(_found(session, tenant, calibration_id), _basis_now(session, tenant))


def list_calibrations(
    session: Session, tenant: TenantRef, *, limit: int, cursor: str | None
) -> Page[CalibrationOut]:
    """The tenant's calibrations, newest first; the cursor is the last version seen."""
    rows = versioned.list_versions(
        session, Calibration, tenant.id, before_version=decode_cursor(cursor), limit=limit + 1
    )
    now = _basis_now(session, tenant)
    items = [_out(row, now) for row in rows[:limit]]
    next_cursor = str(items[-1].version) if len(rows) > limit else None
    return Page[CalibrationOut](items=items, next_cursor=next_cursor)


def activate_calibration(
    session: Session, tenant: TenantRef, calibration_id: str
) -> CalibrationOut:
    """Make the calibration the one quotes use (the one active before is no longer)."""
    versioned.lock_tenant(session, tenant.id)
    row = _found(session, tenant, calibration_id)
    versioned.activate(session, row)
    return _out(row, _basis_now(session, tenant))


#: Parsed calibrations by (database, primary key), as stored (stale is set per read).
_CALIBRATIONS: Memo[tuple[str, int], CalibrationOut] = Memo(maxsize=256)


def calibration_by_pk(
    session: Session, calibration_pk: int, active_prior: PriorOut | None, model_family: str
) -> CalibrationOut:
    """A calibration read and parsed once per process; `stale` against the active prior and
    the tenant's model family."""

    def read() -> CalibrationOut:
        row = versioned.get_by_pk(session, Calibration, calibration_pk)
        if row is None:  # the caller read the key in this transaction
            raise LookupError(f"no calibration with primary key {calibration_pk}")
        return CalibrationOut.model_validate({**row.body, "active": True, "stale": False})

    found = _CALIBRATIONS.get((database_of(session), calibration_pk), read)
    stale = _stale(
        found, _Basis(active_prior.prior_id if active_prior is not None else None, model_family)
    )
    return found.model_copy(update={"stale": stale}) if stale else found


def _rows_by_vehicle(rows: list[ClaimRow]) -> dict[str, list[int]]:
    found: dict[str, list[int]] = {}
    for index, row in enumerate(rows):
        found.setdefault(row.vehicle_id, []).append(index)
    return found


def create_calibration(
    session: Session, tenant: TenantRef, request: CalibrationRequest
) -> CalibrationOut:
    """Fit the calibration's models (docs/model.md, section 11) to claim rows on the basis quotes
    use now (the active prior's posterior mean, else the MLE) at each vehicle's reference density,
    store the result as the tenant's next version, and activate it if asked. Unknown vehicles and
    vehicles without h0 are reported, not guessed; nothing is stored when the data cannot be
    fitted."""
    versioned.lock_tenant(session, tenant.id)
    prior_row = versioned.get_active(session, Prior, tenant.id)
    prior = priors.prior_by_pk(session, prior_row.id) if prior_row is not None else None
    family = cast(ModelFamily, repositories.model_family(session.connection(), tenant.id))
    frequency_of = (
        per_state_pricing.reference_frequency if family == "per_state" else reference_frequency
    )
    by_vehicle = _rows_by_vehicle(request.rows)
    profiles = repositories.latest_profiles(session, tenant.id, list(by_vehicle))
    unknown = sorted(vehicle_id for vehicle_id in by_vehicle if vehicle_id not in profiles)
    excluded: list[ExcludedVehicle] = []
    kept: list[int] = []
    h0 = np.zeros(len(request.rows))
    trips = np.zeros(len(request.rows))
    for vehicle_id, indices in by_vehicle.items():
        stored = profiles.get(vehicle_id)
        if stored is None:
            continue
        profile = ProfileOut.model_validate(stored)
        h, trip_s = frequency_of(profile, prior)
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
    freeze_new_modules()  # what statsmodels imports at its first fit (app.lazy_imports)
    if request.model == "elastic" and fitted.elastic.b < 0:
        raise InvalidInputError(
            f"model: the elastic fit gives b = {fitted.elastic.b:.4g} < 0, which would price "
            "the safer vehicles higher: use the proportional model",
            [FieldIssue("model", "the fitted b is negative")],
        )
    version = versioned.next_version(session, Calibration, tenant.id)
    if request.activate:
        versioned.deactivate(session, Calibration, tenant.id)
    calibration = _calibration_out(
        fitted,
        request,
        version=version,
        prior=prior,
        model_family=family,
        unknown=unknown,
        excluded=excluded,
    )
    session.add(
        Calibration(
            calibration_id=calibration.calibration_id,
            tenant_id=tenant.id,
            version=version,
            active=request.activate,
            prior_pk=prior_row.id if prior_row is not None else None,
            created_at=calibration.created_at,
            body=calibration.model_dump(mode="json", exclude={"active", "stale"}),
        )
    )
    session.flush()
    return calibration


def _interval(low: float, high: float) -> Interval:
    return Interval(low=low, high=high)


def _calibration_out(
    fitted: ModelCalibration,
    request: CalibrationRequest,
    *,
    version: int,
    prior: PriorOut | None,
    model_family: ModelFamily,
    unknown: list[str],
    excluded: list[ExcludedVehicle],
) -> CalibrationOut:
    cv = fitted.cross_validation
    proportional, elastic, baseline = fitted.proportional, fitted.elastic, fitted.baseline
    severity = fitted.severity
    return CalibrationOut(
        calibration_id=new_id("cal_"),
        version=version,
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
        ),
        baseline=BaselineOut(
            rate_per_trip=baseline.claims_per_trip,
            deviance=baseline.deviance,
            aic=baseline.aic,
            cv_deviance=finite_or_none(cv.baseline),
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
        excluded_vehicles=excluded,
    )
