"""What a listing reads of a stored quote or profile without its body: the columns of migration
0009, taken from the body once, by the same function when a quote or profile is written and when
the migration fills the rows stored before it (docs/service.md, The portfolio).

A quote's `basis` is the exposure it states ("trips" or "hours"), its `frequency` the expected
claims it quotes per unit of that exposure (`expected_claims_per_year` over the trips or driving
hours a year it was given: claims per trip, or per driving hour), null where that exposure is 0
(the quote prices nothing and states no rate), and its `pricing_basis` the body's `basis`
("posterior_mean" or "mle"; a quote stored before the field existed reads back as "mle"). A
vehicle's `latest_*` are its latest profile's h0, trips, frames and fitting time.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from app.schemas.profiles import ProfileOut

#: The exposure bases a quote states, by the exposure field that states each.
EXPOSURE_FIELDS = {"trips": "trips_per_year", "hours": "driving_hours_per_year"}


def quote_columns(body: Mapping[str, Any]) -> dict[str, Any]:
    """The listing columns of a quote, from its body in its JSON form (a `QuotePreview`'s or
    a `QuoteOut`'s `model_dump(mode="json")`, or the stored JSON read back: the floats are
    the same)."""
    exposure = body["exposure"]
    basis = "trips" if exposure.get("trips_per_year") is not None else "hours"
    amount = float(exposure[EXPOSURE_FIELDS[basis]])
    claims = float(body["expected_claims_per_year"])
    return {
        "basis": basis,
        "frequency": claims / amount if amount > 0 else None,
        "pricing_basis": body.get("basis", "mle"),
    }


def profile_columns(profile: ProfileOut) -> dict[str, Any]:
    """A vehicle's listing columns from its latest profile."""
    return {
        "latest_h0": profile.h0,
        "latest_n_trips": profile.n_trips,
        "latest_n_frames": profile.n_frames,
        "latest_fitted_at": profile.fitted_at,
    }


def stored_profile_columns(body: Mapping[str, Any]) -> dict[str, Any]:
    """`profile_columns` of a stored profile's body (its `fitted_at` is its row's, the same
    instant, read by the caller)."""
    return {
        "latest_h0": body.get("h0"),
        "latest_n_trips": int(body["n_trips"]),
        "latest_n_frames": int(body["n_frames"]),
    }
