"""A tenant's book (`GET /v1/portfolio`; docs/service.md, The portfolio): computed by the
database over the listing columns (`db.portfolio`), so that a book of a million vehicles costs
the service a handful of rows, never their quotes' bodies.

Each vehicle counts by its latest stored quote, as issued. The quantiles are exact: order
statistics of the stored frequencies found by one sort in the database (`ranked_frequencies`),
interpolated here as numpy's default (linear) definition does; the mean is the database's sum
over the count (to the rounding of a sum of doubles).
"""

from __future__ import annotations

import math
from typing import Literal, cast

from sqlalchemy.orm import Session

from app.db import portfolio as queries
from app.db import repositories, versioned
from app.db.tables import Calibration, Prior
from app.schemas.portfolio import (
    FrequencyDistribution,
    PortfolioCalibration,
    PortfolioFrequency,
    PortfolioOut,
    PortfolioPrior,
    PricedOn,
)
from app.services import calibrations, priors
from app.services.listing_columns import EXPOSURE_FIELDS
from app.services.tenants import TenantRef

#: The quantiles the portfolio reports, by field.
QUANTILES = {"q05": 0.05, "q25": 0.25, "q50": 0.5, "q75": 0.75, "q95": 0.95}


def quantile_ranks(n: int, p: float) -> tuple[int, int, float]:
    """The ranks (1: the smallest of n) between which numpy's linear quantile p of n sorted
    values lies, and the weight of the upper one: at (n - 1) p counted from 0."""
    position = (n - 1) * p
    below = math.floor(position)
    above = min(below + 1, n - 1)
    return below + 1, above + 1, position - below


def interpolated(low: float, high: float, weight: float) -> float:
    """numpy's linear interpolation between two neighbours (from the nearer end)."""
    difference = high - low
    if weight >= 0.5:
        return high - difference * (1 - weight)
    return low + difference * weight


def read_portfolio(session: Session, tenant: TenantRef) -> PortfolioOut:
    """The tenant's book, as its stored rows say now."""
    counts = queries.vehicle_counts(session, tenant.id)
    groups = queries.latest_groups(session, tenant.id)
    quoted = sum(group.vehicles for group in groups)
    by_basis = {basis: [g for g in groups if g.basis == basis] for basis in EXPOSURE_FIELDS}
    stating = {basis: sum(g.with_frequency for g in found) for basis, found in by_basis.items()}
    needed = {
        basis: [rank for p in QUANTILES.values() for rank in quantile_ranks(n, p)[:2]]
        for basis, n in stating.items()
        if n > 0
    }
    ranked = queries.ranked_frequencies(session, tenant.id, needed)

    def distribution(basis: str) -> FrequencyDistribution | None:
        found = by_basis[basis]
        if not found:
            return None
        n = stating[basis]
        figures: dict[str, float | None] = dict.fromkeys(QUANTILES)
        mean = None
        if n > 0:
            mean = math.fsum(g.frequency_sum or 0.0 for g in found) / n
            for name, p in QUANTILES.items():
                low, high, weight = quantile_ranks(n, p)
                figures[name] = interpolated(ranked[(basis, low)], ranked[(basis, high)], weight)
        return FrequencyDistribution(
            vehicles=sum(g.vehicles for g in found),
            vehicles_with_frequency=n,
            mean=mean,
            **figures,
        )

    posterior = sum(g.vehicles for g in groups if g.pricing_basis == "posterior_mean")
    mle = quoted - posterior
    stated = [basis for basis, found in by_basis.items() if found]
    exposure_basis = None if not stated else stated[0] if len(stated) == 1 else "mixed"
    return PortfolioOut(
        vehicles=counts.vehicles,
        vehicles_with_profile=counts.with_profile,
        vehicles_quoted=quoted,
        exposure_basis=cast(Literal["trips", "hours", "mixed"] | None, exposure_basis),
        frequency=PortfolioFrequency(trips=distribution("trips"), hours=distribution("hours")),
        priced_on=PricedOn(
            posterior_mean=posterior,
            mle=mle,
            posterior_mean_share=posterior / quoted if quoted else None,
            mle_share=mle / quoted if quoted else None,
        ),
        new_vehicle_quotes=queries.new_vehicle_quotes(session, tenant.id),
        **_active(session, tenant),
    )


def _active(
    session: Session, tenant: TenantRef
) -> dict[str, PortfolioPrior | PortfolioCalibration | None]:
    """The active prior and calibration, with their balances as they report them."""
    prior_row = versioned.get_active(session, Prior, tenant.id)
    prior = priors.prior_by_pk(session, prior_row.id) if prior_row is not None else None
    calibration_row = versioned.get_active(session, Calibration, tenant.id)
    calibration = None
    if calibration_row is not None:
        family = repositories.model_family(session.connection(), tenant.id)
        calibration = calibrations.calibration_by_pk(session, calibration_row.id, prior, family)
    return {
        "prior": None
        if prior is None
        else PortfolioPrior(prior_id=prior.prior_id, version=prior.version, balance=prior.balance),
        "calibration": None
        if calibration is None
        else PortfolioCalibration(
            calibration_id=calibration.calibration_id,
            version=calibration.version,
            stale=calibration.stale,
            balance=calibration.balance,
        ),
    }
