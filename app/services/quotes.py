"""Quotes: a premium priced from what the database holds for a vehicle and its tenant, issued
as a row to store, and read back (docs/model.md, sections 8, 10 and 11).

A quote keeps its inputs, the profile, prior and calibration it used and the model version;
recomputing it from those gives the same figures (`quote_pricing` computes them).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from operator import attrgetter
from typing import Any, cast

from sqlalchemy.orm import Session

from app.db import repositories, versioned
from app.db.base import utc_now
from app.db.engine import SerializedJSON, database_of
from app.db.versioned import Active
from app.errors import FieldIssue, InvalidInputError, NotFoundError, ServiceError
from app.schemas.common import ModelFamily, Page
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuoteOut, QuoteRequest
from app.services import calibrations, priors
from app.services.memo import Memo
from app.services.pagination import read_page
from app.services.posteriors import OffTheLoop
from app.services.quote_pricing import PricingContext, compute_quote
from app.services.resource_ids import id_pattern, new_id
from app.services.tenants import TenantRef

#: What a quote id is: "q_" and 32 lowercase hex digits, as `create_quote` issues them. A path
#: segment of another shape is a 422 naming it (an unknown one of this shape is a 404).
QUOTE_ID_PATTERN = id_pattern("q_")


#: Parsed profiles by (database, vehicle, version): a profile never changes once written, so
#: an entry is never stale.
_PROFILES: Memo[tuple[str, int, int], ProfileOut] = Memo("profiles")


def _profile(session: Session, vehicle_pk: int, version: int) -> ProfileOut | None:
    """The stored profile, read and parsed once per process (None: there is none)."""

    def read() -> ProfileOut | None:
        row = repositories.get_profile(session, vehicle_pk, version)
        return None if row is None else ProfileOut.model_validate(row.body)

    return _PROFILES.found((database_of(session), vehicle_pk, version), read)


@dataclass(frozen=True, slots=True)
class ReadAhead:
    """What a transaction's quotes will price, read for all of them with one query each: their
    (tenant id, vehicle id) vehicles' rows and latest profile versions, and what their tenants
    have active. Anything not in it is read when a quote needs it."""

    vehicles: dict[tuple[int, str], tuple[int, int]]
    active: dict[int, Active]

    @classmethod
    def of(cls, session: Session, keys: list[tuple[int, str]]) -> ReadAhead:
        if not keys:
            return NOTHING_READ
        connection = session.connection()
        return cls(
            repositories.get_vehicle_versions(connection, keys),
            versioned.active_for(connection, {tenant_id for tenant_id, _ in keys}),
        )


NOTHING_READ = ReadAhead({}, {})


def pricing_context(
    session: Session, tenant: TenantRef, ahead: ReadAhead = NOTHING_READ
) -> PricingContext:
    """The tenant's active prior and calibration and its model family, as this transaction
    sees them."""
    active = ahead.active.get(tenant.id)
    if active is None:
        active = versioned.active_for(session.connection(), {tenant.id})[tenant.id]
    prior = priors.prior_by_pk(session, active.prior_pk) if active.prior_pk is not None else None
    calibration = (
        calibrations.calibration_by_pk(session, active.calibration_pk, prior, active.model_family)
        if active.calibration_pk is not None
        else None
    )
    family = cast(ModelFamily, active.model_family)  # the column holds only these
    return PricingContext(tenant.id, prior, calibration, family)


@dataclass(frozen=True, slots=True)
class PricingInputs:
    """What a quote is priced from besides its request."""

    vehicle_pk: int | None
    """The vehicle's row (None: a `new_vehicle`, priced at the prior)."""
    profile: ProfileOut | None
    """Its latest profile (None for a new vehicle)."""
    context: PricingContext


def pricing_inputs(
    session: Session, tenant: TenantRef, request: QuoteRequest, ahead: ReadAhead = NOTHING_READ
) -> PricingInputs:
    """The vehicle the request prices, its latest profile and the tenant's pricing context (a
    404 for an unknown vehicle or one without a profile, a 422 for a new vehicle without a
    prior)."""
    found = ahead.vehicles.get((tenant.id, request.vehicle_id))
    if found is None:  # not read ahead (or unknown: then this says so)
        found = repositories.get_vehicle_version(
            session.connection(), tenant.id, request.vehicle_id
        )
    context = pricing_context(session, tenant, ahead)
    if found is None:
        if not request.new_vehicle:
            raise NotFoundError(
                f"vehicle {request.vehicle_id!r} not found",
                [FieldIssue("vehicle_id", "no such vehicle (new_vehicle prices one at the prior)")],
            )
        if context.prior is None:
            raise InvalidInputError(
                "new_vehicle: a new vehicle is priced at the tenant's active prior, and it has "
                "none",
                [FieldIssue("new_vehicle", "the tenant has no active prior")],
            )
        return PricingInputs(None, None, context)
    vehicle_pk, version = found
    profile = _profile(session, vehicle_pk, version)
    if profile is None:
        raise NotFoundError(f"vehicle {request.vehicle_id!r} has no profile yet")
    return PricingInputs(vehicle_pk, profile, context)


class QuoteOffTheLoop(Exception):  # noqa: N818 - a signal to its caller, not an error
    """A quote whose figures would take more of the event loop than its share
    (`posteriors.loop_share`). `price()` computes them, or the refusal they come to, as the
    transaction saw the vehicle and the tenant: run it in a thread, then price the quote on
    the loop again, which finds them (`quote_pricing.compute_quote` memoises both)."""

    def __init__(self, inputs: PricingInputs, request: QuoteRequest) -> None:
        super().__init__("a quote to price off the event loop")
        self.inputs = inputs
        self.request = request

    def price(self) -> None:
        with contextlib.suppress(ServiceError):
            compute_quote(self.inputs.profile, self.request, self.inputs.context)


def price_quote(session: Session, tenant: TenantRef, request: QuoteRequest) -> bytes:
    """Price the vehicle's latest profile (or, for `new_vehicle`, an unknown vehicle at the
    prior), storing nothing: the JSON of its `QuotePreview`, priced now."""
    inputs = pricing_inputs(session, tenant, request)
    try:
        body = compute_quote(inputs.profile, request, inputs.context)
    except OffTheLoop:
        raise QuoteOffTheLoop(inputs, request) from None
    return body.preview(utc_now())


@dataclass(frozen=True, slots=True)
class IssuedQuote:
    """A quote issued, not yet stored: its id, its JSON (a `QuoteOut`) and its row."""

    quote_id: str
    body: bytes
    row: dict[str, Any]
    """Its row's values, for `repositories.insert_quotes`."""


def issue_quote(
    session: Session, tenant: TenantRef, request: QuoteRequest, ahead: ReadAhead = NOTHING_READ
) -> IssuedQuote:
    """Price the quote and issue it: an id, the time, and the row to store (nothing is
    written)."""
    inputs = pricing_inputs(session, tenant, request, ahead)
    profile, context = inputs.profile, inputs.context
    try:
        template = compute_quote(profile, request, context)
    except OffTheLoop:
        raise QuoteOffTheLoop(inputs, request) from None
    quote_id, created_at = new_id("q_"), utc_now()
    body = template.issue(quote_id, created_at)
    row = {
        "quote_id": quote_id,
        "tenant_id": tenant.id,
        "vehicle_pk": inputs.vehicle_pk,
        "profile_version": template.profile_version,
        "model_version": template.model_version,
        "created_at": created_at,
        "body": SerializedJSON(body.decode()),
        **template.listing,
        "run_id": None,
    }
    return IssuedQuote(quote_id, body, row)


def read_quote(session: Session, tenant: TenantRef, quote_id: str) -> QuoteOut:
    """A stored quote, as issued."""
    row = repositories.get_quote(session, tenant.id, quote_id)
    if row is None:
        raise NotFoundError(f"quote {quote_id!r} not found")
    return QuoteOut.model_validate(row.body)


def list_quotes(
    session: Session, tenant: TenantRef, vehicle_id: str, *, limit: int, cursor: str | None
) -> Page[QuoteOut]:
    """A vehicle's quotes, newest first."""
    vehicle = repositories.get_vehicle(session, tenant.id, vehicle_id)
    if vehicle is None:
        raise NotFoundError(f"vehicle {vehicle_id!r} not found")
    rows, next_cursor = read_page(
        lambda before, n: repositories.list_quotes(session, vehicle.id, before_id=before, limit=n),
        attrgetter("id"),
        limit=limit,
        cursor=cursor,
    )
    items = [QuoteOut.model_validate(row.body) for row in rows]
    return Page[QuoteOut](items=items, next_cursor=next_cursor)
