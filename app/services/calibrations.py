"""Calibrations to claims experience (docs/model.md, section 11), and whether each is stale.

They are versioned records (`services.versioned_records`), fitted by `calibration_fit`; quotes
take kappa, b and severity from the active one. Whether one is stale (fitted under another
prior than the active one, or another model family than the tenant's) is decided when it is
read, so the memo holds it as stored and `stale` is set on each read.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from app.db import repositories, versioned
from app.db.tables import Calibration, Prior
from app.schemas.calibrations import CalibrationOut
from app.schemas.common import Page
from app.schemas.priors import PriorOut
from app.services.calibration_fit import FittedCalibration
from app.services.tenants import TenantRef
from app.services.versioned_records import VersionedRecords


def _as_stored(row: Calibration) -> CalibrationOut:
    """A calibration as the memo holds it: the active one (the memo serves quotes), not stale."""
    return CalibrationOut.model_validate({**row.body, "active": True, "stale": False})


#: The tenant's calibrations; parsed by primary key once per process, as stored.
CALIBRATIONS = VersionedRecords(Calibration, "calibration", "cal_", _as_stored)
#: What a calibration id is: "cal_" and 32 lowercase hex digits.
CALIBRATION_ID_PATTERN = CALIBRATIONS.id_pattern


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


def read_calibration(session: Session, tenant: TenantRef, calibration_id: str) -> CalibrationOut:
    """A stored calibration, `stale` as of now."""
    return _out(CALIBRATIONS.found(session, tenant.id, calibration_id), _basis_now(session, tenant))


def list_calibrations(
    session: Session, tenant: TenantRef, *, limit: int, cursor: str | None
) -> Page[CalibrationOut]:
    """The tenant's calibrations, newest first."""
    rows, next_cursor = CALIBRATIONS.page(session, tenant.id, limit=limit, cursor=cursor)
    now = _basis_now(session, tenant)
    return Page[CalibrationOut](items=[_out(row, now) for row in rows], next_cursor=next_cursor)


def activate_calibration(
    session: Session, tenant: TenantRef, calibration_id: str
) -> CalibrationOut:
    """Make the calibration the one quotes use (the one active before is no longer)."""
    row = CALIBRATIONS.activate(session, tenant.id, calibration_id)
    return _out(row, _basis_now(session, tenant))


def calibration_by_pk(
    session: Session, calibration_pk: int, active_prior: PriorOut | None, model_family: str
) -> CalibrationOut:
    """The active calibration, read and parsed once per process; `stale` against the active
    prior and the tenant's model family."""
    found = CALIBRATIONS.by_pk(session, calibration_pk)
    stale = _stale(
        found, _Basis(active_prior.prior_id if active_prior is not None else None, model_family)
    )
    return found.model_copy(update={"stale": stale}) if stale else found


def store_calibration(
    session: Session, tenant: TenantRef, fitted: FittedCalibration
) -> CalibrationOut:
    """Store a fitted calibration as the tenant's next version, active if it asked to be (the
    one active before is then no longer), and return it, `stale` as of now."""
    active = fitted.calibration.active
    calibration_id, version = CALIBRATIONS.next_record(session, tenant.id, active=active)
    calibration = fitted.calibration.model_copy(
        update={"calibration_id": calibration_id, "version": version}
    )
    CALIBRATIONS.add(
        session,
        Calibration(
            calibration_id=calibration_id,
            tenant_id=tenant.id,
            version=version,
            active=active,
            prior_pk=fitted.prior_pk,
            created_at=calibration.created_at,
            body=calibration.model_dump(mode="json", exclude={"active", "stale"}),
        ),
    )
    return calibration.model_copy(
        update={"stale": _stale(calibration, _basis_now(session, tenant))}
    )
