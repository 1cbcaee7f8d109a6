"""The Gamma severity of claim amounts (docs/model.md, section 11): the MLE of shape and
scale, with Wald intervals for the mean and the cv.

The MLE of n positive amounts: with s = log(mean x) - mean(log x) >= 0, the shape k solves
log k - digamma(k) = s (bracketed by 1/(2k) < log k - digamma(k) < 1/k), the scale is mean / k,
the mean mean(x), cv = 1 / sqrt(k). In the (mean, k) parametrisation the observed information
at the MLE is diagonal and equal to the expected, n k / mean^2 and n (trigamma(k) - 1/k), so the
95% intervals are Wald's on the log scale: mean exp(+-1.96 / sqrt(n k)) and
cv exp(+-1.96 / (2 k sqrt(n (trigamma k - 1/k)))). s and trigamma(k) - 1/k are computed without
cancellation (see `_gamma_shape`). Amounts that are all equal have s = 0: the MLE is the
boundary k = infinity (cv = 0), refused rather than reported as a severity without spread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special

from models.claim_rows import float_column
from models.errors import InvalidParameterError
from models.fitting import Z95

#: From here up, log k - digamma(k) and trigamma(k) - 1/k come from their asymptotic series
#: (truncated, accurate to 3e-15 relative or better); below it the direct difference loses at
#: most a few units in 1e-14 to cancellation.
_SERIES_FROM = 20.0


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
    amounts = float_column("claim_amounts", claim_amounts)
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
        mean_ci95_low=mean * math.exp(-Z95 * se_log_mean),
        mean_ci95_high=mean * math.exp(Z95 * se_log_mean),
        cv=cv,
        cv_ci95_low=cv * math.exp(-Z95 * se_log_cv),
        cv_ci95_high=cv * math.exp(Z95 * se_log_cv),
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
