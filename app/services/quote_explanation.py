"""How a quote explains itself: each traffic item's share of the claims, the elasticities at the
point, and two what-ifs on alpha (docs/service.md, Priors, calibrations and the quote's basis)."""

from __future__ import annotations

import math

from app.errors import InvalidInputError
from app.schemas.common import finite_or_none
from app.schemas.priors import PriorOut
from app.schemas.quotes import Elasticities, QuoteExplanation, QuoteRequest
from app.services.frequency_basis import Frequency, FrequencyBasis
from app.services.memo import memoised
from app.services.quote_terms import Terms, priced
from models import BetaPrior, product_median

_NO_ELASTICITIES = Elasticities(alpha=None, beta=None, p0=None, p3=None)


def explanation(
    basis: FrequencyBasis,
    frequency: Frequency,
    request: QuoteRequest,
    terms: Terms,
    prior: PriorOut | None,
) -> QuoteExplanation:
    """The quote's explanation; `prior` is the tenant's active one, whichever the basis."""

    def what_if(*, alpha: float | None = None, alpha_scale: float = 1.0) -> str | None:
        """The gross premium with alpha at `alpha`, or scaled, beta kept; None where that makes
        no chain (alpha + beta > 1 at the MLE's beta)."""
        try:
            changed = basis.frequency(alpha=alpha, alpha_scale=alpha_scale)
            return str(priced(changed, basis.shares, request, terms).money.gross_premium)
        except InvalidInputError:
            return None

    alpha = basis.alpha
    return QuoteExplanation(
        traffic_shares_of_claims=shares_of_claims(basis.shares, frequency.h, terms.b),
        elasticities=_elasticities(basis, frequency, terms.b),
        gross_premium_alpha_at_prior_median=(
            what_if(alpha=_prior_alpha_median(prior))
            if prior is not None and basis.family.takes_overrides
            else None
        ),
        gross_premium_alpha_halved=(
            what_if(alpha=alpha / 2) if alpha is not None else what_if(alpha_scale=0.5)
        ),
    )


def shares_of_claims(shares: tuple[float, ...], h: tuple[float, ...], b: float) -> list[float]:
    """s_j h_j^b / sum_k s_k h_k^b: each traffic item's share of the claims (all 0 when no
    claim is expected)."""
    parts = [share * value**b for share, value in zip(shares, h, strict=True)]
    total = math.fsum(parts)
    return [part / total if total > 0 else 0.0 for part in parts]


def _elasticities(basis: FrequencyBasis, frequency: Frequency, b: float) -> Elasticities:
    """d log(sum_j s_j h_j^b) / d log(parameter) at the point: the items' exact elasticities of
    h0 (models.sensitivity), weighted by their shares of the claims and times b. Null where no
    claim is expected, and in a family without them."""
    weights = shares_of_claims(basis.shares, frequency.h, b)
    if not any(weights):
        return _NO_ELASTICITIES
    per_item = frequency.point.elasticities(basis.space)
    if per_item is None:
        return _NO_ELASTICITIES
    combined = [
        b * math.fsum(weight * item[k] for weight, item in zip(weights, per_item, strict=True))
        for k in range(4)
    ]
    alpha, beta, p0, p3 = (finite_or_none(value) for value in combined)
    return Elasticities(alpha=alpha, beta=beta, p0=p0, p3=p3)


@memoised
def _alpha_median(gamma: tuple[float, float], theta: tuple[float, float]) -> float:
    return product_median(BetaPrior(*gamma), BetaPrior(*theta))


def _prior_alpha_median(prior: PriorOut) -> float:
    """The median of alpha = gamma theta under the prior (memoised per prior)."""
    return _alpha_median((prior.gamma.a, prior.gamma.b), (prior.theta.a, prior.theta.b))
