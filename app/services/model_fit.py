"""How well the chain describes a vehicle (docs/model.md, sections 13 and 14): the goodness-of-fit
and family blocks a profile carries, and the fit route's full report with behaviour drift and
the between-trip dispersion.

The blocks are pure functions of a profile's counts, computed when the profile is fitted and
stored with it; the bootstrap behind a small-sample p-value is seeded from the counts
themselves, so the same counts always give the same p-value. Drift and the dispersion are
computed on demand, from the vehicle's trip totals, their moments and one drift checkpoint
(`services.trip_history`), never at a refit.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from sqlalchemy.orm import Session

from app.db import repositories
from app.schemas.common import finite_or_none
from app.schemas.fit import (
    BetweenTripsOut,
    DispersionOut,
    DriftOut,
    FamiliesOut,
    FamilyFitOut,
    FitReport,
    GoodnessOfFitOut,
    RowFitOut,
)
from app.schemas.profiles import ProfileOut
from app.services import trip_history
from app.services.memo import Memo
from app.services.stored_profiles import profile_counts
from models import (
    PARTS,
    AlphaBetaFit,
    FamilyComparison,
    FamilyFit,
    GoodnessOfFit,
    RowFit,
    TransitionCounts,
    compare_families,
    goodness_of_fit,
    homogeneity_test,
    vehicle_dispersion,
)

#: The rows a profile's block lists; the fit route lists them all.
WORST_ROWS = 3


def _seed(counts: TransitionCounts) -> np.random.SeedSequence:
    """The bootstrap's seed: a digest of the counts (and their state space's size), so that a
    p-value is a function of the data alone."""
    digest = hashlib.sha256(np.ascontiguousarray(counts.matrix, dtype=np.int64).tobytes())
    return np.random.SeedSequence(int.from_bytes(digest.digest()[:16], "little"))


def _row_out(row: RowFit) -> RowFitOut:
    return RowFitOut(
        row=row.row,
        kind=row.role,
        observed=list(row.observed),
        expected=list(row.expected),
        residuals=[
            finite_or_none(value) if expected > 0 else None
            for value, expected in zip(row.residuals, row.expected, strict=True)
        ],
    )


def _fit_out(fit: GoodnessOfFit) -> GoodnessOfFitOut:
    tested = fit.p_value_method != "none"
    return GoodnessOfFitOut(
        g_statistic=fit.g_statistic if fit.rows_with_data else None,
        df=fit.df,
        p_value=finite_or_none(fit.p_value) if tested else None,
        p_value_method=fit.p_value_method if fit.p_value_method != "none" else None,
        bootstrap_replicates=fit.n_bootstrap,
        pearson_x2=fit.pearson_x2 if fit.rows_with_data else None,
        small_expected_share=finite_or_none(fit.small_expected_share),
        worst_rows=[_row_out(row) for row in fit.worst_rows(WORST_ROWS)],
    )


def _family_out(fit: FamilyFit, n_transitions: int) -> FamilyFitOut:
    if n_transitions == 0:
        return FamilyFitOut(log_likelihood=None, n_parameters=0, bic=None)
    return FamilyFitOut(
        log_likelihood=fit.log_likelihood, n_parameters=fit.n_parameters, bic=fit.bic
    )


def _families_out(comparison: FamilyComparison) -> FamiliesOut:
    n = comparison.n_transitions
    return FamiliesOut(
        paper=_family_out(comparison.paper, n),
        per_state=_family_out(comparison.per_state, n),
        lr_statistic=comparison.lr_statistic if n else None,
        lr_df=comparison.lr_df,
        lr_p_value=finite_or_none(comparison.lr_p_value) if n else None,
        preferred=comparison.preferred if n else None,
    )


def fit_blocks(
    counts: TransitionCounts, alpha_beta: AlphaBetaFit | None = None
) -> tuple[GoodnessOfFitOut, FamiliesOut]:
    """The `fit` and `families` blocks of a profile of these counts (`alpha_beta`: their
    paper fit, where the caller has it)."""
    fit = goodness_of_fit(counts, seed=_seed(counts), fit=alpha_beta)
    return _fit_out(fit), _families_out(compare_families(counts))


#: The blocks of profiles stored without them, by (vehicle, version, fitting time): a profile
#: never changes, so an entry is never stale.
_LEGACY_BLOCKS: Memo[tuple[str, int, str], tuple[GoodnessOfFitOut, FamiliesOut]] = Memo(
    "legacy_fit_blocks"
)


def with_fit_blocks(profile: ProfileOut) -> ProfileOut:
    """The profile with its blocks: as stored, or, for a profile fitted before they were
    stored (model version 1.1 and older), computed from its counts as they would have been
    (once per process and profile)."""
    if profile.fit is not None and profile.families is not None:
        return profile
    key = (profile.vehicle_id, profile.version, profile.fitted_at.isoformat())
    fit, families = _LEGACY_BLOCKS.get(key, lambda: fit_blocks(profile_counts(profile)))
    return profile.model_copy(update={"fit": fit, "families": families})


def _drift(
    recorded: trip_history.RecordedTrips, uploads: int
) -> tuple[DriftOut | None, str | None]:
    if recorded.n_trips < 2:
        reason = (
            "the vehicle was fed by state counts only: aggregated counts have no trip order"
            if not recorded.n_trips and uploads
            else "drift compares two halves of the vehicle's trips: it needs at least two"
        )
        return None, reason
    halves = recorded.halves
    if halves is None or halves.n_newer_trips == 0:
        return None, "no trip has a transition out of states 1..D: there is nothing to compare"
    test = homogeneity_test(halves.older, halves.newer)
    return (
        DriftOut(
            g_statistic=test.g_statistic,
            df=test.df,
            p_value=None if math.isnan(test.p_value) else test.p_value,
            older_trips=halves.n_older_trips,
            newer_trips=halves.n_newer_trips,
            count_uploads_left_out=uploads,
        ),
        None,
    )


def _between_trips(recorded: trip_history.RecordedTrips) -> BetweenTripsOut | None:
    if recorded.moments is None or recorded.n_trips < 2:
        return None
    by_part = dict(zip(PARTS, recorded.moments, strict=True))

    def part(name: str) -> DispersionOut | None:
        found = vehicle_dispersion(by_part[name])
        return None if found is None else DispersionOut.of(found)

    return BetweenTripsOut(
        trips=recorded.n_trips, gamma=part("gamma"), theta=part("theta"), p0=part("p0")
    )


def fit_report(session: Session, vehicle_pk: int, profile: ProfileOut) -> FitReport:
    """The profile's full goodness of fit (every row), its families, and the vehicle's
    drift and between-trip dispersion."""
    counts = profile_counts(profile)
    fit = goodness_of_fit(counts, seed=_seed(counts))
    recorded = trip_history.recorded_trips(session, vehicle_pk, counts.space.n_states)
    drift, unavailable = _drift(recorded, repositories.count_uploads(session, vehicle_pk))
    return FitReport(
        vehicle_id=profile.vehicle_id,
        profile_version=profile.version,
        fit=_fit_out(fit),
        rows=[_row_out(row) for row in fit.rows],
        families=_families_out(compare_families(counts)),
        drift=drift,
        drift_unavailable=unavailable,
        between_trips=_between_trips(recorded),
    )
