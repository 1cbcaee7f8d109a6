"""A stored profile's counts and p0 model as the model takes them."""

from __future__ import annotations

import math

from app.schemas.profiles import P0ModelOut, ProfileOut
from app.services.state_spaces import space_of
from models import P0Model, TransitionCounts


def profile_counts(profile: ProfileOut) -> TransitionCounts:
    """A profile's counts: its matrix under its state space (state-0 observations at no
    density; the profile's own p0 model keeps the densities)."""
    return TransitionCounts.from_matrix(space_of(profile.config), profile.transition_counts)


def p0_model_from(stored: P0ModelOut) -> P0Model:
    """The model's P0Model back from a profile (an infinite intercept is stored as null)."""
    intercept = stored.intercept
    if intercept is None:
        intercept = math.inf if stored.p0_at_reference >= 0.5 else -math.inf
    return P0Model(
        intercept=intercept,
        slope_per_veh_per_km=stored.slope_per_veh_per_km,
        intercept_se=math.nan if stored.intercept_se is None else stored.intercept_se,
        slope_se=math.nan if stored.slope_se is None else stored.slope_se,
        # Profiles fitted before the covariance was recorded read it as 0 (independent
        # estimates), which is what their quotes' bands then assume.
        intercept_slope_cov=(
            (0.0 if stored.slope_identifiable else math.nan)
            if stored.intercept_slope_cov is None
            else stored.intercept_slope_cov
        ),
        slope_identifiable=stored.slope_identifiable,
        n_observations=stored.n_observations,
        reference_density_veh_per_km=(
            math.nan
            if stored.reference_density_veh_per_km is None
            else stored.reference_density_veh_per_km
        ),
    )
