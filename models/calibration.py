"""Calibration of the chain's accident probability to claims experience
(docs/model.md, section 11).

The chain's accident is a surrogate (TTA past the deadline), not a claim. Claim rows i (one per
vehicle and period) with exposure E_i in trips, claim count N_i and the per-trip accident
probability h_i = h0 the quotes used for that vehicle tie it to money through
mu_i = E_i h_i, the accidents the chain expects. Three Poisson models, all with offset log E_i:

* proportional (1 parameter):  E[N_i] = kappa mu_i. The MLE is closed form,

      kappa = sum N / sum mu,

  and since sum N ~ Poisson(kappa sum mu) its 95% interval is Garwood's (1936) exact interval
  for a Poisson total divided by sum mu:

      kappa_low = chi2_{0.025}(2 sum N) / (2 sum mu)   (0 when sum N = 0),
      kappa_high = chi2_{0.975}(2 sum N + 2) / (2 sum mu).

  It inverts the two one-sided Poisson tail tests, so it needs no large-sample argument: its
  coverage is at least 95% for every kappa, exactly so up to the discreteness of the count
  (95.0 to 96.0% at an expected total of 100 claims, 95.0 to 95.6% at 360), where Wald's
  interval undercovers small totals. It holds h0 fixed (the calibration is conditional on the
  chain's estimates) and assumes Poisson claims: overdispersion between vehicles would make
  it too narrow.
* elastic (2 parameters):  log E[N_i] = log E_i + log kappa + b log h_i, by statsmodels' GLM
  (Poisson family, log link, offset log E_i), fitted in the centred regressor log h_i - mean
  (same MLE and same b_se; better conditioned). b_se is the square root of the (b, b) entry of
  the inverse Fisher information at the MLE (observed = expected information for the canonical
  link), the 95% interval Wald's b +- 1.96 b_se. The proportional model is its b = 1
  restriction, so

      LR = deviance_proportional - deviance_elastic ~ chi2(1) under b = 1

  tests whether risk is proportional to the chain's h0 (p_value_b_equals_1).
* baseline (1 parameter, no telemetry):  E[N_i] = r E_i, r = sum N / sum E; it is the elastic
  model's b = 0 restriction.

For each, the Poisson deviance 2 sum [N log(N / m) - (N - m)] (0 log 0 = 0), the log-likelihood
sum [N log m - m - log N!] and AIC = 2 k - 2 log L with k parameters (statsmodels' convention),
and the deviance explained against the baseline, 1 - D / D_baseline.

The elastic MLE exists unless the data push b to infinity. Its log-likelihood is concave; a
direction (da, db) along which it rises for ever must leave every claim row's linear predictor
unchanged and lower no other, so the MLE fails to exist exactly when there are no claims, when
every row has the same h0 (b is not identified), or when all claims sit at one value of h0 that
is the fleet's smallest or largest. That is decided from the data's structure before statsmodels
runs (as is the need for a third row: with two the fit is exact and nothing is left to test), so
the fit is never read off a diverging iteration. IRLS itself has no step control and can diverge
from a poor start, so it starts at the MLE of b from the profile likelihood, a bracketed root of
a monotone score (`_profile_elasticity`); statsmodels confirms it and gives the covariance.

Validation (`claims_validation`). Rows are summed per vehicle (exposure, actual claims,
expected claims under a model's predictions); vehicles are sorted by predicted claims per trip
and cut, by whole vehicles, at the cumulative exposure nearest to g/G of the total
(g = 1..G-1), G = 10, or 5 below 50 vehicles (or one group per vehicle below 5). When no
vehicle has more than 1/G of the exposure, each group is then within the largest vehicle's
exposure of 1/G of the total. A vehicle with more than that makes several cuts want the same
boundary; they are spread over the neighbouring boundaries, one vehicle apart, so that no
group is empty (the groups around such a vehicle are then small: whole vehicles allow no
better). The Gini index is that of the ordered Lorenz curve of Frees, Meyers and Cummings
(2011) with the exposure-only premium as the base: vehicles in ascending order of predicted
rate, x the cumulative share of exposure (the base premium's share), y the cumulative share of
actual claims, and

    Gini = 1 - 2 * (area under the curve, by the trapezoid rule),

twice the area between the diagonal and the curve. It is positive when the model's ordering
puts the claims in the vehicles it rates riskier, 0 for an ordering that carries no
information, negative for a reversed one. Vehicles with equal predicted rates form one step of
the curve (the average over their orderings).

Cross-validation (`cross_validation_folds`, `cross_validate`). Vehicles (never rows) are
dealt into K folds (default 5) by a seeded PCG64 permutation of the sorted vehicle ids, position
mod K, so the folds differ in size by at most one vehicle and do not depend on the order of the
rows. Each model is fitted on K - 1 folds and its Poisson deviance summed over the held-out
rows of the K-th; the figure reported is the sum over the K folds (on the scale of the in-sample
deviance of all rows). Fewer vehicles than folds is refused: the caller asks for fewer folds.

Severity (`fit_severity`). The Gamma MLE of n positive amounts: with
s = log(mean x) - mean(log x) >= 0, the shape k solves log k - digamma(k) = s (bracketed by
1/(2k) < log k - digamma(k) < 1/k), the scale is mean / k, the mean mean(x), cv = 1 / sqrt(k).
In the (mean, k) parametrisation the observed information at the MLE is diagonal and equal to
the expected, n k / mean^2 and n (trigamma(k) - 1/k), so the 95% intervals are Wald's on the
log scale: mean exp(+-1.96 / sqrt(n k)) and cv exp(+-1.96 / (2 k sqrt(n (trigamma k - 1/k)))).
s and trigamma(k) - 1/k are computed without cancellation (see `_gamma_shape`). Amounts that
are all equal have s = 0: the MLE is the boundary k = infinity (cv = 0), refused rather than
reported as a severity without spread.

Frequency (`calibrated_claim_frequency`). A quote's expected claims are
kappa x trips x sum_j share_j h_j^b, with b = 1 under the proportional model (section 8's
frequency with claims_per_crash = kappa) and the fitted b under the elastic one.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import threading
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special

from models.errors import InvalidParameterError
from models.premium import ClaimFrequency, TrafficExposure, claim_frequency

CalibrationModel = Literal["proportional", "elastic"]
"""Which fit quotes use (docs/model.md, section 11): E[N] = kappa mu, or kappa E h0^b."""

ExclusionReason = Literal["no_exposure", "h0_zero"]
"""Why a claim row is left out of a calibration: no trips (and no claims), or h0 = 0 (no error
ever observed and no prior: the chain expects no accident, so the row says nothing of kappa)."""

#: Folds of the cross-validation (docs/model.md, section 11).
DEFAULT_FOLDS = 5
#: The seed of the fold assignment when the caller gives none; a calibration records its seed.
DEFAULT_FOLD_SEED = 0
#: Validation groups, and the groups below `FEW_VEHICLES` vehicles (docs/model.md, section 11).
VALIDATION_GROUPS = 10
FEW_VEHICLES_GROUPS = 5
FEW_VEHICLES = 50

#: The two-sided 95% point of the standard normal.
_Z95 = float(special.ndtri(0.975))  # norm.ppf(0.975)
#: From here up, log k - digamma(k) and trigamma(k) - 1/k come from their asymptotic series
#: (truncated, accurate to 3e-15 relative or better); below it the direct difference loses at
#: most a few units in 1e-14 to cancellation.
_SERIES_FROM = 20.0
#: statsmodels warns "Perfect separation or prediction detected" when the fitted means equal
#: the counts; the filter that lets an exact fit through (see `_elastic_glm`) is process-wide,
#: so the fits that set it take turns.
_GLM_WARNINGS = threading.Lock()


# --- rows -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RowSplit:
    """Claim rows split into those a calibration fits and those it leaves out, with why."""

    kept: NDArray[np.int64]
    """Indices of the rows to fit, ascending."""
    excluded: NDArray[np.int64]
    """Indices of the rows left out, ascending."""
    reasons: tuple[ExclusionReason, ...]
    """Why each excluded row is left out, aligned with `excluded`; a row with neither trips nor
    h0 is `no_exposure`."""
    excluded_claims: int
    """Claims in the excluded rows (they sit in rows whose h0 is 0): claims the calibration
    cannot see, which an actuary wants to know about."""


def _chi2_ppf(p: float, df: int) -> float:
    """The chi-square distribution's p-quantile with df degrees of freedom (scipy.stats'
    `chi2.ppf`, the same function)."""
    return float(2.0 * special.gammaincinv(df / 2, p))


def split_claim_rows(exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike) -> RowSplit:
    """Which rows a calibration can fit (docs/model.md, section 11): rows with h0 = 0 are left out
    (`h0_zero`), and so are rows without trips and without claims (`no_exposure`), which carry no
    information. Everything else is checked as the fits check it; trips 0 with claims > 0 is an
    InvalidParameterError naming the row."""
    exposure, counts, h = _columns(exposure_trips, claim_count, h0, excludable=True)
    no_exposure = exposure == 0.0
    excluded_mask = no_exposure | (h == 0.0)
    excluded = np.flatnonzero(excluded_mask)
    reasons: tuple[ExclusionReason, ...] = tuple(
        "no_exposure" if no_exposure[i] else "h0_zero" for i in excluded
    )
    return RowSplit(
        kept=np.flatnonzero(~excluded_mask),
        excluded=excluded,
        reasons=reasons,
        excluded_claims=int(counts[excluded].sum()),
    )


def _columns(
    exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike, *, excludable: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """The three columns of claim rows as float64, int64, float64, each value in its domain:
    trips finite and > 0, counts whole and >= 0, h0 in (0, 1]. With `excludable`, trips 0
    (without claims) and h0 = 0 pass too, for `split_claim_rows` to sort out."""
    exposure = _float_column("exposure_trips", exposure_trips)
    n = exposure.size
    counts = _count_column("claim_count", claim_count, n)
    h = _float_column("h0", h0, n)
    bad = np.flatnonzero(exposure < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"exposure_trips[{i}]", float(exposure[i]), "must be >= 0")
    bad = np.flatnonzero((exposure == 0.0) & (counts > 0))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(
            f"exposure_trips[{i}]", 0.0, f"no trips cannot have {int(counts[i])} claims"
        )
    bad = np.flatnonzero(~((h >= 0.0) & (h <= 1.0)))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"h0[{i}]", float(h[i]), "must lie in [0, 1]")
    if not excludable:
        for name, column in (("exposure_trips", exposure), ("h0", h)):
            bad = np.flatnonzero(column == 0.0)
            if bad.size:
                i = int(bad[0])
                raise InvalidParameterError(
                    f"{name}[{i}]", 0.0, "must be > 0: leave the row out (split_claim_rows)"
                )
    return exposure, counts, h


def _float_column(name: str, values: ArrayLike, n: int | None = None) -> NDArray[np.float64]:
    try:
        column = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(name, reprlib.repr(values), "must be numbers") from exc
    _check_shape(name, column, n)
    bad = np.flatnonzero(~np.isfinite(column))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"{name}[{i}]", float(column[i]), "must be a finite number")
    return column


def _count_column(name: str, values: ArrayLike, n: int | None) -> NDArray[np.int64]:
    raw = np.asarray(values)
    if raw.dtype.kind not in "iuf":
        raise InvalidParameterError(name, raw.dtype.name, "must be whole numbers")
    _check_shape(name, raw, n)
    as_float = raw.astype(np.float64)
    bad = np.flatnonzero(
        ~(np.isfinite(as_float) & (as_float >= 0) & (as_float == np.floor(as_float)))
    )
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"{name}[{i}]", raw[i].item(), "must be a whole number >= 0")
    return raw.astype(np.int64)


def _check_shape(name: str, column: NDArray[np.generic], n: int | None) -> None:
    if column.ndim != 1:
        raise InvalidParameterError(name, column.shape, "must be one value per row (1-D)")
    if n is None:
        if column.size == 0:
            raise InvalidParameterError(name, column.shape, "needs at least one row")
    elif column.size != n:
        raise InvalidParameterError(
            name, column.size, f"must have one value per row: there are {n} rows"
        )


def _vehicle_index(
    vehicle: ArrayLike, n: int | None
) -> tuple[NDArray[np.generic], NDArray[np.int64]]:
    """The distinct vehicle ids, sorted, and each row's position among them."""
    ids = np.asarray(vehicle)
    _check_shape("vehicle", ids, n)
    if ids.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(ids))
        if bad.size:
            i = int(bad[0])
            raise InvalidParameterError(f"vehicle[{i}]", float(ids[i]), "must be an id, not NaN")
    try:
        unique, inverse = np.unique(ids, return_inverse=True)
    except TypeError as exc:
        raise InvalidParameterError("vehicle", ids.dtype.name, "ids must be comparable") from exc
    return unique, inverse.astype(np.int64)


def _sum_by(index: NDArray[np.int64], values: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The sum of `values` over the rows of each index 0..n-1."""
    sums = np.bincount(index, weights=values, minlength=n)
    return sums.astype(np.float64, copy=False)


# --- Poisson deviance and likelihood ----------------------------------------------------------


def poisson_deviance(claim_count: ArrayLike, expected_claims: ArrayLike) -> float:
    """2 sum [N log(N / m) - (N - m)] with 0 log 0 = 0: +inf where m = 0 < N."""
    counts = _count_column("claim_count", claim_count, None)
    expected = _float_column("expected_claims", expected_claims, counts.size)
    bad = np.flatnonzero(expected < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"expected_claims[{i}]", float(expected[i]), "must be >= 0")
    return _deviance(counts, expected)


def _deviance(counts: NDArray[np.int64], expected: NDArray[np.float64]) -> float:
    n = counts.astype(np.float64)
    with np.errstate(divide="ignore"):
        terms = special.xlogy(n, n) - special.xlogy(n, expected) - (n - expected)
    # Each unit deviance N log(N / m) - (N - m) is >= 0; where the fit is exact (m = N) its
    # rounding may fall a few ulps below 0, which would make a sum of them negative.
    return float(2.0 * np.sum(np.maximum(terms, 0.0)))


def _log_likelihood(counts: NDArray[np.int64], expected: NDArray[np.float64]) -> float:
    """sum [N log m - m - log N!], the full Poisson log-likelihood (AIC's)."""
    return float(np.sum(special.xlogy(counts, expected) - expected - special.gammaln(counts + 1.0)))


def _aic(log_likelihood: float, parameters: int) -> float:
    return 2.0 * parameters - 2.0 * log_likelihood


def _explained(deviance: float, baseline_deviance: float) -> float:
    return 1.0 - deviance / baseline_deviance if baseline_deviance > 0.0 else math.nan


# --- the three fits ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ProportionalFit:
    """E[N] = kappa mu, mu = trips x h0 (the closed-form Poisson MLE)."""

    kappa: float
    """Claims per accident of the chain: sum N / sum mu."""
    kappa_ci95_low: float
    """Garwood's exact 95% lower bound (0 without claims)."""
    kappa_ci95_high: float
    """Garwood's exact 95% upper bound."""
    n_claims: int
    """sum N."""
    expected_accidents: float
    """sum mu: the accidents the chain expects over the exposure."""
    deviance: float
    """Poisson deviance against the saturated model."""
    log_likelihood: float
    """Full Poisson log-likelihood at the MLE (log N! included)."""
    aic: float
    """2 x 1 - 2 log L."""
    deviance_explained: float
    """1 - deviance / the baseline's deviance; NaN when the baseline fits exactly."""


@dataclass(frozen=True, slots=True)
class ElasticFit:
    """log E[N] = log trips + log kappa + b log h0 (Poisson GLM, statsmodels)."""

    kappa: float
    """exp(intercept): claims per trip of a vehicle with h0 = 1; E[N] = kappa trips h0^b."""
    b: float
    """Elasticity of claims to h0 (1: proportional, 0: h0 carries no information)."""
    b_se: float
    """Standard error of b from the inverse Fisher information at the MLE."""
    b_ci95_low: float
    """Wald's b - 1.96 b_se."""
    b_ci95_high: float
    """Wald's b + 1.96 b_se."""
    lr_statistic: float
    """deviance_proportional - deviance_elastic, chi-square(1) under b = 1."""
    p_value_b_equals_1: float
    """P(chi-square(1) >= lr_statistic)."""
    deviance: float
    """Poisson deviance against the saturated model."""
    log_likelihood: float
    """Full Poisson log-likelihood at the MLE (log N! included)."""
    aic: float
    """2 x 2 - 2 log L."""
    deviance_explained: float
    """1 - deviance / the baseline's deviance; NaN when the baseline fits exactly."""


@dataclass(frozen=True, slots=True)
class BaselineFit:
    """E[N] = r trips: exposure only, no telemetry."""

    claims_per_trip: float
    """r = sum N / sum trips."""
    deviance: float
    """Poisson deviance against the saturated model."""
    log_likelihood: float
    """Full Poisson log-likelihood at the MLE (log N! included)."""
    aic: float
    """2 x 1 - 2 log L."""


def fit_proportional(
    exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike
) -> ProportionalFit:
    """kappa = sum N / sum (trips x h0) with Garwood's exact 95% interval (module docstring).
    Rows must have trips > 0 and h0 > 0 (`split_claim_rows` sorts out the others)."""
    exposure, counts, h = _columns(exposure_trips, claim_count, h0)
    return _fit_proportional(exposure, counts, h)


def _fit_proportional(
    exposure: NDArray[np.float64], counts: NDArray[np.int64], h: NDArray[np.float64]
) -> ProportionalFit:
    mu = exposure * h
    total_mu = float(np.sum(mu))
    n_claims = int(counts.sum())
    kappa = n_claims / total_mu
    low = 0.5 * float(_chi2_ppf(0.025, 2 * n_claims)) / total_mu if n_claims else 0.0
    high = 0.5 * float(_chi2_ppf(0.975, 2 * n_claims + 2)) / total_mu
    expected = kappa * mu
    deviance = _deviance(counts, expected)
    log_l = _log_likelihood(counts, expected)
    return ProportionalFit(
        kappa=kappa,
        kappa_ci95_low=low,
        kappa_ci95_high=high,
        n_claims=n_claims,
        expected_accidents=total_mu,
        deviance=deviance,
        log_likelihood=log_l,
        aic=_aic(log_l, 1),
        deviance_explained=_explained(deviance, _baseline_deviance(exposure, counts)),
    )


def fit_baseline(exposure_trips: ArrayLike, claim_count: ArrayLike) -> BaselineFit:
    """r = sum N / sum trips: the exposure-only model the telemetry must beat."""
    exposure = _float_column("exposure_trips", exposure_trips)
    exposure, counts, _ = _columns(exposure, claim_count, np.ones_like(exposure))
    return _fit_baseline(exposure, counts)


def _fit_baseline(exposure: NDArray[np.float64], counts: NDArray[np.int64]) -> BaselineFit:
    rate = int(counts.sum()) / float(np.sum(exposure))
    expected = rate * exposure
    log_l = _log_likelihood(counts, expected)
    return BaselineFit(
        claims_per_trip=rate,
        deviance=_deviance(counts, expected),
        log_likelihood=log_l,
        aic=_aic(log_l, 1),
    )


def _baseline_deviance(exposure: NDArray[np.float64], counts: NDArray[np.int64]) -> float:
    return _deviance(counts, int(counts.sum()) / float(np.sum(exposure)) * exposure)


def fit_elastic(exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike) -> ElasticFit:
    """log E[N] = log trips + log kappa + b log h0 by statsmodels' Poisson GLM, with b's
    standard error and Wald interval and the likelihood-ratio test of b = 1 against the
    proportional fit. Data without a finite MLE (no claims, one h0 for all rows, or every claim
    at the smallest or the largest h0) are an InvalidParameterError saying which."""
    exposure, counts, h = _columns(exposure_trips, claim_count, h0)
    x = np.log(h)
    obstacle = _elastic_obstacle(x, counts)
    if obstacle is not None:
        raise obstacle
    log_kappa, b, b_variance = _elastic_glm(exposure, counts, x)
    kappa = math.exp(log_kappa)
    expected = exposure * np.exp(log_kappa + b * x)
    deviance = _deviance(counts, expected)
    proportional = _deviance(counts, _fit_proportional(exposure, counts, h).kappa * exposure * h)
    # The proportional model is nested (b = 1): a negative difference is rounding only.
    lr = max(proportional - deviance, 0.0)
    b_se = math.sqrt(b_variance)
    log_l = _log_likelihood(counts, expected)
    return ElasticFit(
        kappa=kappa,
        b=b,
        b_se=b_se,
        b_ci95_low=b - _Z95 * b_se,
        b_ci95_high=b + _Z95 * b_se,
        lr_statistic=lr,
        p_value_b_equals_1=float(special.chdtrc(1, lr)),
        deviance=deviance,
        log_likelihood=log_l,
        aic=_aic(log_l, 2),
        deviance_explained=_explained(deviance, _baseline_deviance(exposure, counts)),
    )


def _elastic_obstacle(
    x: NDArray[np.float64], counts: NDArray[np.int64]
) -> InvalidParameterError | None:
    """The error saying why the elastic MLE does not exist, or None when it does (the argument
    is in the module docstring); with 2 rows the fit is exact and leaves nothing to test."""
    if x.size < 3:
        return InvalidParameterError(
            "exposure_trips", x.size, "the elastic fit needs at least 3 rows (2 parameters)"
        )
    n_claims = int(counts.sum())
    claimed = x[counts > 0]
    if claimed.size == 0:
        return InvalidParameterError(
            "claim_count", n_claims, "no claims: the elastic model has no MLE (kappa runs to 0)"
        )
    low, high = float(np.min(x)), float(np.max(x))
    if low == high:
        return InvalidParameterError(
            "h0", math.exp(low), "every row has the same h0: b is not identified"
        )
    if float(np.min(claimed)) == float(np.max(claimed)) and claimed[0] in (low, high):
        side, sign = ("largest", "+") if claimed[0] == high else ("smallest", "-")
        return InvalidParameterError(
            "claim_count",
            n_claims,
            f"every claim is in rows with the {side} h0: b's MLE is {sign}inf",
        )
    return None


def _elastic_glm(
    exposure: NDArray[np.float64], counts: NDArray[np.int64], x: NDArray[np.float64]
) -> tuple[float, float, float]:
    """(log kappa, b, Var b) of the Poisson GLM with offset log trips, for data whose MLE
    exists (`_elastic_obstacle`), by statsmodels' IRLS in x - mean(x).

    IRLS has no step control: from b = 1, or from statsmodels' own start, a count far above its
    mean sends the first step out to an overflowing exp. So it starts at the MLE of b found by
    `_profile_elasticity` (a bracketed root of a monotone score) and only confirms and polishes
    it, in two or three iterations, and gives the covariance there. statsmodels is imported
    here: it costs a second or more and 100 MB (with pandas) at import, and only calibrations
    need it (a service imports it ahead of its first calibration)."""
    from statsmodels.genmod.families import Poisson
    from statsmodels.genmod.generalized_linear_model import GLM
    from statsmodels.tools.sm_exceptions import PerfectSeparationWarning

    centre = float(np.mean(x))
    centred = x - centre
    log_exposure = np.log(exposure)
    b_start = _profile_elasticity(log_exposure, counts, centred)
    eta = log_exposure + b_start * centred
    top = float(np.max(eta))
    intercept_start = math.log(int(counts.sum())) - top - math.log(float(np.sum(np.exp(eta - top))))
    design = np.column_stack((np.ones_like(x), centred))
    model = GLM(counts, design, family=Poisson(), offset=log_exposure)
    with _GLM_WARNINGS, warnings.catch_warnings():
        # statsmodels says "perfect separation or prediction" whenever every fitted mean
        # equals its count to 1e-8. Separation (an infinite b) was excluded above from the
        # data's structure, so here the warning can only mean an exact fit, whose MLE is
        # finite and is the answer: that one warning is let through, nothing else.
        warnings.filterwarnings(
            "ignore",
            message="Perfect separation or prediction detected",
            category=PerfectSeparationWarning,
        )
        # Converged when an iteration moves the parameters by < 1e-10: the covariance comes
        # from the weights of the iteration before the last, so the default (a deviance
        # change < 1e-8) would leave b_se up to ~1e-7 off the MLE's on a flat likelihood.
        result = model.fit(
            start_params=np.array([intercept_start, b_start]), tol=1e-10, tol_criterion="params"
        )
    params = np.asarray(result.params, dtype=np.float64)
    covariance = np.asarray(result.cov_params(), dtype=np.float64)
    if not (result.converged and np.all(np.isfinite(params)) and np.all(np.isfinite(covariance))):
        raise InvalidParameterError(
            "claim_count",
            int(counts.sum()),
            f"the elastic fit did not converge in {result.fit_history['iteration']} iterations",
        )
    intercept, b = float(params[0]), float(params[1])
    return intercept - b * centre, b, float(covariance[1, 1])


def _profile_elasticity(
    log_exposure: NDArray[np.float64], counts: NDArray[np.int64], centred: NDArray[np.float64]
) -> float:
    """The elastic MLE of b, from its profile likelihood. For fixed b the MLE of kappa is
    sum N / sum E h^b, and the profile score is

        S(b) = sum N x / sum N  -  sum E e^(b x) x / sum E e^(b x),

    the claims' mean of x minus its mean under weights E h^b. The latter rises with b (its
    derivative is a weighted variance), from min x to max x, so S falls monotonically and has
    a root exactly when the claims' mean of x lies strictly between min x and max x, which
    `_elastic_obstacle` has checked. The root is bracketed by doubling steps out from b = 1
    and found by Brent's method."""
    claims_mean = float(counts @ centred) / float(counts.sum())

    def score(b: float) -> float:
        eta = log_exposure + b * centred
        weights = np.exp(eta - np.max(eta))
        return claims_mean - float(weights @ centred) / float(np.sum(weights))

    step = 1.0
    while score(1.0 - step) < 0.0 or score(1.0 + step) > 0.0:
        step *= 2.0
        if step > 2.0**40:
            raise InvalidParameterError(
                "claim_count", int(counts.sum()), "b's MLE lies beyond +-2^40: no elastic fit"
            )
    root: float = optimize.brentq(score, 1.0 - step, 1.0 + step, xtol=1e-14)
    return root


# --- cross-validation -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CrossValidation:
    """Out-of-sample Poisson deviance of each model, folds by vehicle (docs/model.md,
    section 11)."""

    folds: int
    """K: each model is fitted K times, each time without one fold."""
    seed: int
    """The seed of the fold assignment (PCG64)."""
    proportional: float
    """Sum over the folds of the held-out rows' deviance under the other folds' fit."""
    elastic: float
    """The same for the elastic model; NaN when some fold's training rows have no elastic MLE
    (see `fit_elastic`), which only a small fleet meets."""
    baseline: float
    """The same for the exposure-only model."""


def cross_validation_folds(
    vehicle: ArrayLike, *, folds: int = DEFAULT_FOLDS, seed: int = DEFAULT_FOLD_SEED
) -> NDArray[np.int64]:
    """Each row's fold, 0..folds-1: all rows of a vehicle in one fold. The sorted distinct
    vehicle ids are permuted by PCG64(seed) and dealt out in turn, so fold sizes differ by at
    most one vehicle and the assignment depends on the ids and the seed only, not on the order
    of the rows. At least 2 folds, and at least as many vehicles as folds."""
    ids, inverse = _vehicle_index(vehicle, None)
    fold_of_vehicle: NDArray[np.int64] = _vehicle_folds(ids.size, folds, seed)
    return fold_of_vehicle[inverse]


def _vehicle_folds(n_vehicles: int, folds: int, seed: int) -> NDArray[np.int64]:
    if isinstance(folds, bool) or not isinstance(folds, int | np.integer) or folds < 2:
        raise InvalidParameterError("folds", folds, "must be a whole number >= 2")
    if n_vehicles < folds:
        raise InvalidParameterError(
            "folds",
            folds,
            f"folds by vehicle need at least as many vehicles; there are {n_vehicles}: "
            "ask for fewer folds",
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameterError("seed", seed, "must be a whole number >= 0")
    order = np.random.Generator(np.random.PCG64(int(seed))).permutation(n_vehicles)
    fold = np.empty(n_vehicles, dtype=np.int64)
    fold[order] = np.arange(n_vehicles, dtype=np.int64) % folds
    return fold


def cross_validate(
    vehicle: ArrayLike,
    exposure_trips: ArrayLike,
    claim_count: ArrayLike,
    h0: ArrayLike,
    *,
    folds: int = DEFAULT_FOLDS,
    seed: int = DEFAULT_FOLD_SEED,
) -> CrossValidation:
    """K-fold cross-validated Poisson deviance of the three models, folds by vehicle
    (`cross_validation_folds`)."""
    exposure, counts, h = _columns(exposure_trips, claim_count, h0)
    ids, inverse = _vehicle_index(vehicle, exposure.size)
    fold = _vehicle_folds(ids.size, folds, seed)[inverse]
    return _cross_validate(fold, folds, seed, exposure, counts, h)


def _cross_validate(
    fold: NDArray[np.int64],
    folds: int,
    seed: int,
    exposure: NDArray[np.float64],
    counts: NDArray[np.int64],
    h: NDArray[np.float64],
) -> CrossValidation:
    """Each row is predicted by the fit without its fold, so one deviance over all rows is the
    sum of the folds' held-out deviances. The closed forms take one pass of per-fold sums."""
    mu = exposure * h

    def without_own_fold(values: NDArray[np.float64]) -> NDArray[np.float64]:
        return (float(np.sum(values)) - _sum_by(fold, values, folds))[fold]

    claims = counts.astype(np.float64)
    trained_claims = without_own_fold(claims)
    proportional = _deviance(counts, trained_claims / without_own_fold(mu) * mu)
    baseline = _deviance(counts, trained_claims / without_own_fold(exposure) * exposure)
    x = np.log(h)
    expected = np.empty_like(exposure)
    elastic = math.nan
    for k in range(folds):
        held_out = fold == k
        train = ~held_out
        if _elastic_obstacle(x[train], counts[train]) is not None:
            break
        log_kappa, b, _ = _elastic_glm(exposure[train], counts[train], x[train])
        expected[held_out] = exposure[held_out] * np.exp(log_kappa + b * x[held_out])
    else:
        elastic = _deviance(counts, expected)
    return CrossValidation(
        folds=folds, seed=int(seed), proportional=proportional, elastic=elastic, baseline=baseline
    )


# --- validation -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ValidationGroup:
    """Vehicles of adjacent predicted claims per trip, about 1/G of the exposure."""

    n_vehicles: int
    """Vehicles in the group (whole vehicles: a vehicle is never split)."""
    exposure: float
    """Trips of the group's vehicles."""
    actual: int
    """Claims observed."""
    expected: float
    """Claims the model predicts."""
    actual_over_expected: float
    """actual / expected; NaN when expected is 0."""


@dataclass(frozen=True, slots=True)
class Validation:
    """How well a model's predictions order and size the claims (docs/model.md, section 11)."""

    groups: tuple[ValidationGroup, ...]
    """From the lowest predicted claims per trip to the highest."""
    gini: float
    """Gini index of the ordered Lorenz curve (module docstring): > 0 when the ordering is
    right, about 0 when it carries no information; NaN without claims (no curve)."""


def claims_validation(
    vehicle: ArrayLike,
    exposure_trips: ArrayLike,
    claim_count: ArrayLike,
    expected_claims: ArrayLike,
    *,
    n_groups: int | None = None,
) -> Validation:
    """Actual against expected claims by groups of vehicles of about equal exposure, ordered by
    the predicted claims per trip of `expected_claims` (any model's prediction for each row),
    and the ordered-Lorenz Gini index. Rows are summed per vehicle first. `n_groups` defaults
    to 10, or 5 below 50 vehicles, and never exceeds the number of vehicles."""
    exposure = _float_column("exposure_trips", exposure_trips)
    exposure, counts, _ = _columns(exposure, claim_count, np.ones_like(exposure))
    expected = _float_column("expected_claims", expected_claims, exposure.size)
    bad = np.flatnonzero(expected < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"expected_claims[{i}]", float(expected[i]), "must be >= 0")
    ids, inverse = _vehicle_index(vehicle, exposure.size)
    return _validation(inverse, ids.size, exposure, counts, expected, n_groups)


def _validation(
    inverse: NDArray[np.int64],
    n_vehicles: int,
    exposure: NDArray[np.float64],
    counts: NDArray[np.int64],
    expected: NDArray[np.float64],
    n_groups: int | None,
) -> Validation:
    if n_groups is None:
        n_groups = min(
            VALIDATION_GROUPS if n_vehicles >= FEW_VEHICLES else FEW_VEHICLES_GROUPS, n_vehicles
        )
    elif isinstance(n_groups, bool) or not 1 <= n_groups <= n_vehicles:
        raise InvalidParameterError(
            "n_groups", n_groups, f"must lie in 1..{n_vehicles} (groups are of whole vehicles)"
        )
    vehicle_exposure = _sum_by(inverse, exposure, n_vehicles)
    vehicle_actual = _sum_by(inverse, counts.astype(np.float64), n_vehicles)
    vehicle_expected = _sum_by(inverse, expected, n_vehicles)
    rate = vehicle_expected / vehicle_exposure
    order = np.argsort(rate, kind="stable")
    cuts = _equal_exposure_cuts(vehicle_exposure[order], n_groups)
    starts = cuts[:-1]
    group_exposure = np.add.reduceat(vehicle_exposure[order], starts)
    group_actual = np.add.reduceat(vehicle_actual[order], starts)
    group_expected = np.add.reduceat(vehicle_expected[order], starts)
    groups = tuple(
        ValidationGroup(
            n_vehicles=int(cuts[g + 1] - cuts[g]),
            exposure=float(group_exposure[g]),
            actual=round(float(group_actual[g])),
            expected=float(group_expected[g]),
            actual_over_expected=(
                float(group_actual[g] / group_expected[g]) if group_expected[g] > 0 else math.nan
            ),
        )
        for g in range(n_groups)
    )
    gini = _gini(vehicle_exposure, vehicle_actual, rate) if group_actual.sum() > 0 else math.nan
    return Validation(groups=groups, gini=gini)


def _equal_exposure_cuts(ordered_exposure: NDArray[np.float64], n_groups: int) -> NDArray[np.int64]:
    """Cut points 0 = c_0 < c_1 < ... < c_G = n: group g holds vehicles c_g..c_{g+1}-1. c_g
    is the vehicle boundary whose cumulative exposure is nearest g/G of the total (the lower
    one on a tie). Cuts that fall on one boundary (a vehicle with more than 1/G of the
    exposure) are pushed apart, one vehicle at a time, so that every group has a vehicle."""
    n = ordered_exposure.size
    cumulative = np.concatenate(([0.0], np.cumsum(ordered_exposure)))
    targets = cumulative[-1] * np.arange(1, n_groups) / n_groups
    above = np.clip(np.searchsorted(cumulative, targets), 1, n)
    nearer_below = targets - cumulative[above - 1] <= cumulative[above] - targets
    cuts = np.empty(n_groups + 1, dtype=np.int64)
    cuts[0], cuts[-1] = 0, n
    cuts[1:-1] = np.where(nearer_below, above - 1, above)
    for g in range(1, n_groups):
        cuts[g] = max(cuts[g], cuts[g - 1] + 1)
    for g in range(n_groups - 1, 0, -1):
        cuts[g] = min(cuts[g], cuts[g + 1] - 1)
    return cuts


def ordered_lorenz_gini(exposure: ArrayLike, actual: ArrayLike, predicted_rate: ArrayLike) -> float:
    """Gini = 1 - 2 x the area under the ordered Lorenz curve (Frees, Meyers and Cummings
    2011, with exposure as the base premium): units in ascending order of `predicted_rate`,
    cumulative share of `exposure` against cumulative share of `actual` (claims, or losses),
    ties as one step. In [-1, 1]; > 0 when the ordering finds the claims."""
    weights = _float_column("exposure", exposure)
    n = weights.size
    losses = _float_column("actual", actual, n)
    rate = _float_column("predicted_rate", predicted_rate, n)
    bad = np.flatnonzero(weights <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"exposure[{i}]", float(weights[i]), "must be > 0")
    bad = np.flatnonzero(losses < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"actual[{i}]", float(losses[i]), "must be >= 0")
    if not np.any(losses > 0.0):
        raise InvalidParameterError("actual", 0.0, "no claims: the Lorenz curve is undefined")
    return _gini(weights, losses, rate)


def _gini(
    exposure: NDArray[np.float64], actual: NDArray[np.float64], rate: NDArray[np.float64]
) -> float:
    order = np.argsort(rate, kind="stable")
    ordered_rate = rate[order]
    block_ends = np.append(np.flatnonzero(np.diff(ordered_rate) != 0.0), ordered_rate.size - 1)
    x_cum = np.cumsum(exposure[order])
    y_cum = np.cumsum(actual[order])
    x = np.concatenate(([0.0], x_cum[block_ends] / x_cum[-1]))
    y = np.concatenate(([0.0], y_cum[block_ends] / y_cum[-1]))
    area = 0.5 * float(np.sum(np.diff(x) * (y[1:] + y[:-1])))
    return 1.0 - 2.0 * area


# --- severity ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SeverityFit:
    """Gamma maximum-likelihood fit of claim amounts (in the calibration's currency)."""

    n_amounts: int
    """Amounts fitted."""
    shape: float
    """k: solves log k - digamma(k) = log(mean x) - mean(log x)."""
    scale: float
    """mean / k."""
    mean: float
    """k x scale, which is the sample mean."""
    mean_ci95_low: float
    """mean exp(-1.96 / sqrt(n k)): Wald on the log scale, observed information."""
    mean_ci95_high: float
    """mean exp(+1.96 / sqrt(n k))."""
    cv: float
    """1 / sqrt(k)."""
    cv_ci95_low: float
    """cv exp(-1.96 se(log cv)), se(log cv) = 1 / (2 k sqrt(n (trigamma k - 1/k)))."""
    cv_ci95_high: float
    """cv exp(+1.96 se(log cv))."""


def fit_severity(claim_amounts: ArrayLike) -> SeverityFit:
    """The Gamma MLE of positive claim amounts with Wald intervals (on the log scale, from the
    observed information) for the mean and the cv. At least 2 amounts, not all equal: equal
    amounts put the MLE at the boundary (shape infinite, cv 0), which is refused."""
    amounts = _float_column("claim_amounts", claim_amounts)
    bad = np.flatnonzero(amounts <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"claim_amounts[{i}]", float(amounts[i]), "must be > 0")
    n = amounts.size
    if n < 2:
        raise InvalidParameterError("claim_amounts", n, "a Gamma fit needs at least 2 amounts")
    if np.all(amounts == amounts[0]):
        raise InvalidParameterError(
            "claim_amounts",
            float(amounts[0]),
            "all amounts are equal: the Gamma MLE is the boundary cv = 0 (shape infinite)",
        )
    mean = float(np.mean(amounts))
    k = _gamma_shape(amounts, mean)
    se_log_mean = 1.0 / math.sqrt(n * k)
    se_log_cv = 0.5 / (k * math.sqrt(n * _trigamma_minus_reciprocal(k)))
    cv = 1.0 / math.sqrt(k)
    return SeverityFit(
        n_amounts=n,
        shape=k,
        scale=mean / k,
        mean=mean,
        mean_ci95_low=mean * math.exp(-_Z95 * se_log_mean),
        mean_ci95_high=mean * math.exp(_Z95 * se_log_mean),
        cv=cv,
        cv_ci95_low=cv * math.exp(-_Z95 * se_log_cv),
        cv_ci95_high=cv * math.exp(_Z95 * se_log_cv),
    )


def _gamma_shape(amounts: NDArray[np.float64], mean: float) -> float:
    """The root of log k - digamma(k) = s, s = log(mean x) - mean(log x).

    With x = mean (1 + d), s = mean(d - log1p(d)) - (mean d - log1p(mean d)): a mean of
    non-negative terms and a correction at rounding level, free of the cancellation of the
    textbook difference when the amounts are close (s small, k large). The root lies in
    (1/(2s), 1/s), since 1/(2k) < log k - digamma(k) < 1/k; the bracket is widened by 1% for
    rounding at its ends."""
    d = amounts / mean - 1.0
    d_mean = float(np.mean(d))
    s = float(np.mean(d - np.log1p(d))) - (d_mean - math.log1p(d_mean))
    if not s > 0.0:
        raise InvalidParameterError(
            "claim_amounts", mean, "the amounts are equal to rounding: the Gamma MLE is cv = 0"
        )
    root: float = optimize.brentq(
        lambda k: _log_minus_digamma(k) - s,
        0.99 / (2.0 * s),
        1.01 / s,
        xtol=1e-300,
        rtol=4 * np.finfo(float).eps,
    )
    return root


def _log_minus_digamma(k: float) -> float:
    """log k - digamma(k); for large k the asymptotic series
    1/(2k) + 1/(12k^2) - 1/(120k^4) + 1/(252k^6) - 1/(240k^8) + 1/(132k^10)."""
    if k < _SERIES_FROM:
        return math.log(k) - float(special.digamma(k))
    r = 1.0 / (k * k)
    return 0.5 / k + r * (1 / 12 - r * (1 / 120 - r * (1 / 252 - r * (1 / 240 - r / 132))))


def _trigamma_minus_reciprocal(k: float) -> float:
    """trigamma(k) - 1/k; for large k the asymptotic series
    1/(2k^2) + 1/(6k^3) - 1/(30k^5) + 1/(42k^7) - 1/(30k^9) + 5/(66k^11)."""
    if k < _SERIES_FROM:
        return float(special.polygamma(1, k)) - 1.0 / k
    r = 1.0 / (k * k)
    return 0.5 * r + r / k * (1 / 6 - r * (1 / 30 - r * (1 / 42 - r * (1 / 30 - r * 5 / 66))))


# --- the frequency rule -----------------------------------------------------------------------


def calibrated_claim_frequency(
    traffic: Sequence[TrafficExposure],
    *,
    kappa: float,
    b: float = 1.0,
    trips_per_year: float | None = None,
    driving_hours_per_year: float | None = None,
) -> ClaimFrequency:
    """The expected claims of a quote under a calibration (docs/model.md, section 11):

        lambda = kappa x trips x sum_j s_j h_j^b,

    b = 1 under the proportional model (then exactly `models.premium.claim_frequency` with
    claims_per_crash = kappa), the elastic fit's b under the elastic one, with h_j the same
    point estimate the calibration regressed on. Inputs are checked as `claim_frequency` checks
    them. With b != 1 the result's `accidents_per_trip` is sum_j s_j h_j^b, the elastic
    model's exposure index rather than a probability. b < 0 would price the safer vehicles
    higher and is refused."""
    if not (math.isfinite(b) and b >= 0.0):
        raise InvalidParameterError("b", b, "must be a finite number >= 0")
    frequency = claim_frequency(
        traffic,
        trips_per_year=trips_per_year,
        driving_hours_per_year=driving_hours_per_year,
        claims_per_crash=kappa,
    )
    if b == 1.0:
        return frequency
    elastic = [
        dataclasses.replace(item, accident_probability=item.accident_probability**b)
        for item in traffic
    ]
    return claim_frequency(
        elastic,
        trips_per_year=trips_per_year,
        driving_hours_per_year=driving_hours_per_year,
        claims_per_crash=kappa,
    )


# --- the calibration --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Calibration:
    """The whole calibration (docs/model.md, section 11) for one set of claim rows: the three
    fits, their cross-validated deviance, the validation of the model quotes use, and the
    severity."""

    model: CalibrationModel
    """The fit quotes use."""
    proportional: ProportionalFit
    """E[N] = kappa mu."""
    elastic: ElasticFit
    """log E[N] = log trips + log kappa + b log h0."""
    baseline: BaselineFit
    """E[N] = r trips."""
    cross_validation: CrossValidation
    """Each model's cross-validated deviance, folds by vehicle."""
    validation: Validation
    """Groups and Gini under `model`'s predictions (the Gini is the same for both models
    when b > 0: both order the vehicles by their exposure-weighted h0)."""
    severity: SeverityFit | None
    """The Gamma fit of the claim amounts; None when no amounts were given."""
    n_rows: int
    """Claim rows fitted."""
    n_vehicles: int
    """Distinct vehicles among them."""

    @property
    def kappa(self) -> float:
        """The chosen model's kappa."""
        return self.proportional.kappa if self.model == "proportional" else self.elastic.kappa

    @property
    def b(self) -> float:
        """The chosen model's elasticity: 1 for the proportional model."""
        return 1.0 if self.model == "proportional" else self.elastic.b

    def claim_frequency(
        self,
        traffic: Sequence[TrafficExposure],
        *,
        trips_per_year: float | None = None,
        driving_hours_per_year: float | None = None,
    ) -> ClaimFrequency:
        """`calibrated_claim_frequency` with this calibration's kappa and b."""
        return calibrated_claim_frequency(
            traffic,
            kappa=self.kappa,
            b=self.b,
            trips_per_year=trips_per_year,
            driving_hours_per_year=driving_hours_per_year,
        )


def calibrate(
    vehicle: ArrayLike,
    exposure_trips: ArrayLike,
    claim_count: ArrayLike,
    h0: ArrayLike,
    *,
    model: CalibrationModel = "proportional",
    claim_amounts: ArrayLike | None = None,
    folds: int = DEFAULT_FOLDS,
    seed: int = DEFAULT_FOLD_SEED,
) -> Calibration:
    """Calibrate to claim rows (one per vehicle and period; docs/model.md, section 11): the
    proportional, elastic and baseline fits, their `folds`-fold cross-validated deviance (folds by
    vehicle, seeded), the validation under `model`'s predictions, and the Gamma severity of
    `claim_amounts` (a flat array of the claims' amounts; it need not match the counts).

    Rows with h0 = 0 or no trips must be left out first (`split_claim_rows`); any left in are
    an InvalidParameterError naming the row, as is every other value out of its domain. Data
    on which the elastic model has no MLE (no claims, one h0, every claim at the smallest or
    largest h0) and fewer vehicles than folds are refused too."""
    if model not in ("proportional", "elastic"):
        raise InvalidParameterError("model", model, "must be proportional or elastic")
    exposure, counts, h = _columns(exposure_trips, claim_count, h0)
    ids, inverse = _vehicle_index(vehicle, exposure.size)
    fold = _vehicle_folds(ids.size, folds, seed)[inverse]
    severity = None if claim_amounts is None else fit_severity(claim_amounts)
    proportional = _fit_proportional(exposure, counts, h)
    elastic = fit_elastic(exposure, counts, h)
    baseline = _fit_baseline(exposure, counts)
    if model == "proportional":
        expected = proportional.kappa * exposure * h
    else:
        expected = exposure * np.exp(math.log(elastic.kappa) + elastic.b * np.log(h))
    return Calibration(
        model=model,
        proportional=proportional,
        elastic=elastic,
        baseline=baseline,
        cross_validation=_cross_validate(fold, folds, seed, exposure, counts, h),
        validation=_validation(inverse, ids.size, exposure, counts, expected, None),
        severity=severity,
        n_rows=int(exposure.size),
        n_vehicles=int(ids.size),
    )
