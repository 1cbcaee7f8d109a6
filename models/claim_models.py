"""The three Poisson models of claim counts against the chain's accidents (docs/model.md,
section 11): proportional, elastic and baseline, each with its deviance, likelihood and AIC.

The chain's accident is a surrogate (TTA past the deadline), not a claim. Claim rows i
(`models.claim_rows`) with exposure E_i in trips, claim count N_i and the per-trip accident
probability h_i = h0 the quotes used for that vehicle tie it to money through mu_i = E_i h_i,
the accidents the chain expects. All three models have offset log E_i:

* proportional (1 parameter):  E[N_i] = kappa mu_i. The MLE is closed form,

      kappa = sum N / sum mu,

  and since sum N ~ Poisson(kappa sum mu) its 95% interval is Garwood's (1936) exact interval
  for a Poisson total divided by sum mu:

      kappa_low = chi2_{0.025}(2 sum N) / (2 sum mu)   (0 when sum N = 0),
      kappa_high = chi2_{0.975}(2 sum N + 2) / (2 sum mu).

  It inverts the two one-sided Poisson tail tests, so it needs no large-sample argument: its
  coverage is at least 95% for every kappa, exactly so up to the discreteness of the count,
  where Wald's interval undercovers small totals. It holds h0 fixed (the calibration is
  conditional on the chain's estimates) and assumes Poisson claims: overdispersion between
  vehicles would make it too narrow.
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
"""

from __future__ import annotations

import math
import threading
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special

from models.claim_rows import claim_columns, count_column, float_column
from models.errors import InvalidParameterError
from models.fitting import Z95

#: statsmodels warns "Perfect separation or prediction detected" when the fitted means equal
#: the counts; the filter that lets an exact fit through (see `elastic_glm`) is process-wide,
#: so the fits that set it take turns.
_GLM_WARNINGS = threading.Lock()


def _chi2_ppf(p: float, df: int) -> float:
    """The chi-square distribution's p-quantile with df degrees of freedom (scipy.stats'
    `chi2.ppf`, the same function)."""
    return float(2.0 * special.gammaincinv(df / 2, p))


def poisson_deviance(claim_count: ArrayLike, expected_claims: ArrayLike) -> float:
    """2 sum [N log(N / m) - (N - m)] with 0 log 0 = 0: +inf where m = 0 < N."""
    counts = count_column("claim_count", claim_count, None)
    expected = float_column("expected_claims", expected_claims, counts.size)
    bad = np.flatnonzero(expected < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"expected_claims[{i}]", float(expected[i]), "must be >= 0")
    return deviance_sum(counts, expected)


def deviance_sum(counts: NDArray[np.int64], expected: NDArray[np.float64]) -> float:
    """`poisson_deviance` of columns already checked (`models.claim_rows.claim_columns`)."""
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
    exposure, counts, h = claim_columns(exposure_trips, claim_count, h0)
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
    deviance = deviance_sum(counts, expected)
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
    exposure = float_column("exposure_trips", exposure_trips)
    exposure, counts, _ = claim_columns(exposure, claim_count, np.ones_like(exposure))
    return _fit_baseline(exposure, counts)


def _fit_baseline(exposure: NDArray[np.float64], counts: NDArray[np.int64]) -> BaselineFit:
    rate = int(counts.sum()) / float(np.sum(exposure))
    expected = rate * exposure
    log_l = _log_likelihood(counts, expected)
    return BaselineFit(
        claims_per_trip=rate,
        deviance=deviance_sum(counts, expected),
        log_likelihood=log_l,
        aic=_aic(log_l, 1),
    )


def _baseline_deviance(exposure: NDArray[np.float64], counts: NDArray[np.int64]) -> float:
    return deviance_sum(counts, int(counts.sum()) / float(np.sum(exposure)) * exposure)


def fit_elastic(exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike) -> ElasticFit:
    """log E[N] = log trips + log kappa + b log h0 by statsmodels' Poisson GLM, with b's
    standard error and Wald interval and the likelihood-ratio test of b = 1 against the
    proportional fit. Data without a finite MLE (no claims, one h0 for all rows, or every claim
    at the smallest or the largest h0) are an InvalidParameterError saying which."""
    exposure, counts, h = claim_columns(exposure_trips, claim_count, h0)
    x = np.log(h)
    obstacle = elastic_obstacle(x, counts)
    if obstacle is not None:
        raise obstacle
    log_kappa, b, b_variance = elastic_glm(exposure, counts, x)
    kappa = math.exp(log_kappa)
    expected = exposure * np.exp(log_kappa + b * x)
    deviance = deviance_sum(counts, expected)
    proportional = deviance_sum(counts, _fit_proportional(exposure, counts, h).kappa * exposure * h)
    # The proportional model is nested (b = 1): a negative difference is rounding only.
    lr = max(proportional - deviance, 0.0)
    b_se = math.sqrt(b_variance)
    log_l = _log_likelihood(counts, expected)
    return ElasticFit(
        kappa=kappa,
        b=b,
        b_se=b_se,
        b_ci95_low=b - Z95 * b_se,
        b_ci95_high=b + Z95 * b_se,
        lr_statistic=lr,
        p_value_b_equals_1=float(special.chdtrc(1, lr)),
        deviance=deviance,
        log_likelihood=log_l,
        aic=_aic(log_l, 2),
        deviance_explained=_explained(deviance, _baseline_deviance(exposure, counts)),
    )


def elastic_obstacle(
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


def elastic_glm(
    exposure: NDArray[np.float64], counts: NDArray[np.int64], x: NDArray[np.float64]
) -> tuple[float, float, float]:
    """(log kappa, b, Var b) of the Poisson GLM with offset log trips, for data whose MLE
    exists (`elastic_obstacle`), by statsmodels' IRLS in x - mean(x).

    IRLS has no step control: from b = 1, or from statsmodels' own start, a count far above its
    mean sends the first step out to an overflowing exp. So it starts at the MLE of b found by
    `_profile_elasticity` (a bracketed root of a monotone score) and only confirms and polishes
    it, in two or three iterations, and gives the covariance there. statsmodels is imported
    here: it is heavy to import (docs/model.md, section 11) and only calibrations need it (a
    service imports it ahead of its first calibration)."""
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
    `elastic_obstacle` has checked. The root is bracketed by doubling steps out from b = 1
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
