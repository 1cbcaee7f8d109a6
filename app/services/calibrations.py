"""Calibrations to claims experience (docs/model.md, section 11): store one fitted from claim rows
(`calibration_fit`), keep every version, activate at most one; quotes take kappa, b and
severity from the active one.

A calibration never changes once made, but for its `active` flag; whether it is stale (fitted
under another prior than the active one, or another model family than the tenant's) is decided
when it is read, so its parsed form is cached by primary key and `stale` set on each read.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from app.db import repositories, versioned
from app.db.base import utc_now
from app.db.engine import database_of
from app.db.tables import Calibration, Prior
from app.errors import NotFoundError
from app.schemas.calibrations import (
    CalibrationOut,
)
from app.schemas.common import Page
from app.schemas.priors import PriorOut
from app.services.calibration_fit import FittedCalibration
from app.services.memo import Memo
from app.services.pagination import decode_cursor
from app.services.resource_ids import id_pattern, new_id
from app.services.tenants import TenantRef

#: What a calibration id is: "cal_" and 32 lowercase hex digits.
CALIBRATION_ID_PATTERN = id_pattern("cal_")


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
_CALIBRATIONS: Memo[tuple[str, int], CalibrationOut] = Memo("calibrations")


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


def store_calibration(
    session: Session, tenant: TenantRef, fitted: FittedCalibration
) -> CalibrationOut:
    """Store a fitted calibration as the tenant's next version, active if it asked to be (the
    one active before is then no longer), and return it, `stale` as of now."""
    versioned.lock_tenant(session, tenant.id)
    version = versioned.next_version(session, Calibration, tenant.id)
    active = fitted.calibration.active
    if active:
        versioned.deactivate(session, Calibration, tenant.id)
    calibration = fitted.calibration.model_copy(
        update={"calibration_id": new_id("cal_"), "version": version, "created_at": utc_now()}
    )
    session.add(
        Calibration(
            calibration_id=calibration.calibration_id,
            tenant_id=tenant.id,
            version=version,
            active=active,
            prior_pk=fitted.prior_pk,
            created_at=calibration.created_at,
            body=calibration.model_dump(mode="json", exclude={"active", "stale"}),
        )
    )
    session.flush()
    return calibration.model_copy(
        update={"stale": _stale(calibration, _basis_now(session, tenant))}
    )
