"""The Gamma severity (docs/model.md, section 11) against scipy's Gamma fit and mpmath at 50
digits.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from scipy import stats

from models import (
    InvalidParameterError,
    fit_severity,
)

# --- severity ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("shape", "n"), [(0.4, 30), (2.0, 200), (35.0, 1000)])
def test_the_gamma_fit_is_scipys(shape: float, n: int) -> None:
    amounts = np.random.default_rng(41).gamma(shape, 1500.0, n)
    fit = fit_severity(amounts)
    ref_shape, ref_loc, ref_scale = stats.gamma.fit(amounts, floc=0)
    assert ref_loc == 0
    # scipy solves the same equation with brentq's default tolerance (2e-12 absolute).
    assert fit.shape == pytest.approx(ref_shape, rel=1e-9)
    assert fit.scale == pytest.approx(ref_scale, rel=1e-9)
    assert fit.mean == pytest.approx(amounts.mean(), rel=1e-14)
    assert fit.cv == pytest.approx(1 / math.sqrt(fit.shape), rel=1e-14)
    assert fit.n_amounts == n
    assert fit.mean_ci95_low < fit.mean < fit.mean_ci95_high
    assert fit.cv_ci95_low < fit.cv < fit.cv_ci95_high


def test_close_amounts_keep_their_shape_to_50_digits() -> None:
    """Amounts within 1e-6 of each other (shape ~ 1.7e12): the module's shape and intervals
    against mpmath at 50 digits. The textbook log(mean) - mean(log) in float64 is 0.2% off
    here; the module's is 5e-11 off."""
    amounts = 1000.0 * (1.0 + 1e-6 * np.random.default_rng(42).standard_normal(50))
    fit = fit_severity(amounts)
    mpmath.mp.dps = 50
    xs = [mpmath.mpf(float(x)) for x in amounts]
    mean = sum(xs) / len(xs)
    s = mpmath.log(mean) - sum(mpmath.log(x) for x in xs) / len(xs)
    start = 1 / (2 * s)
    shape = mpmath.findroot(lambda k: mpmath.log(k) - mpmath.digamma(k) - s, start)
    # 1e-9: the float64 mean and x / mean - 1 carry 1e-16 against deviations of 1e-6, which
    # is 1e-10 of s.
    assert fit.shape == pytest.approx(float(shape), rel=1e-9)
    information = len(xs) * (mpmath.psi(1, shape) - 1 / shape)
    se_log_cv = 1 / (2 * shape * mpmath.sqrt(information))
    assert fit.cv_ci95_high / fit.cv == pytest.approx(
        float(mpmath.exp(1.959963984540054 * se_log_cv)), rel=1e-9
    )


def test_the_mean_interval_covers_in_95_percent_of_samples() -> None:
    """2000 samples of 200 amounts from a Gamma of shape 1.5: the Wald interval on the log
    scale covers the mean within 4 binomial sd (0.0049) of 95% (it runs a little low in small
    samples: 0.94 at 50 amounts, which is why the test uses 200)."""
    rng = np.random.default_rng(43)
    reps, true_mean, true_cv = 2000, 1.5 * 2000.0, 1 / math.sqrt(1.5)
    covered_mean = covered_cv = 0
    for _ in range(reps):
        fit = fit_severity(rng.gamma(1.5, 2000.0, 200))
        covered_mean += fit.mean_ci95_low <= true_mean <= fit.mean_ci95_high
        covered_cv += fit.cv_ci95_low <= true_cv <= fit.cv_ci95_high
    band = 4 * math.sqrt(0.95 * 0.05 / reps)
    assert abs(covered_mean / reps - 0.95) <= band
    assert abs(covered_cv / reps - 0.95) <= band


@pytest.mark.parametrize(
    ("amounts", "field", "reason"),
    [
        ([1200.0], "claim_amounts", "at least 2"),
        ([500.0, 500.0, 500.0], "claim_amounts", "all amounts are equal"),
        ([500.0, 0.0, 700.0], "claim_amounts[1]", "> 0"),
        ([500.0, -3.0], "claim_amounts[1]", "> 0"),
        ([500.0, math.nan], "claim_amounts[1]", "finite"),
        ([], "claim_amounts", "at least one row"),
    ],
)
def test_amounts_the_gamma_cannot_fit_are_refused(
    amounts: list[float], field: str, reason: str
) -> None:
    with pytest.raises(InvalidParameterError, match=reason) as caught:
        fit_severity(amounts)
    assert caught.value.field == field
