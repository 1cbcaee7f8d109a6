"""A quote's frequency basis, chosen once: its model family times its source, the MLE or a prior's
posterior (docs/model.md, sections 8, 10 and 14).

A family (paper, per_state) says where its point is, on either source, and what chain that point
makes; a source says how the frequency follows from the point: h0 at the MLE, or E[h0] under
the posterior with its variance and band. Each source also gives the quote's credibility and
the reference frequency calibrations fit h0 by, so a new kind of prior is one more source.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from app.errors import FieldIssue, InvalidInputError, NotPriceableError
from app.schemas.common import ModelFamily
from app.schemas.priors import PriorOut
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import Overrides, QuoteCredibility, QuoteRequest, RowParameters
from app.services.chain_figures import exit_figures, mle_p0, space_for, stored_space
from app.services.field_errors import fields_under
from app.services.memo import memoised
from app.services.per_state_pricing import per_state_point, refuse_overrides
from app.services.posteriors import Figures, posterior_figures, profile_credibility
from app.services.priors import serves
from models import StateSpace, h0_elasticities_over_p0

Basis = Literal["posterior_mean", "mle"]


class Point(Protocol):
    """A point of a family's parameters (`PaperPoint`, `per_state_pricing.PerStatePoint`)."""

    @property
    def p0(self) -> tuple[float, ...]:
        """p0 per traffic item."""
        ...

    def chain(self, space: StateSpace, p0: float) -> tuple[float, float]:
        """h(0) and the expected trip length (s) of the point's chain at this p0."""
        ...

    def elasticities(self, space: StateSpace) -> tuple[tuple[float, ...], ...] | None:
        """Per traffic item the (alpha, beta, p0, p3) elasticities of h0, where the family has
        them."""
        ...

    def row_parameters(self) -> RowParameters | None:
        """The rows a quote shows, where the family has its own."""
        ...


@dataclass(frozen=True, slots=True)
class PaperPoint:
    """A point of the paper chain: the MLE, or the posterior's means."""

    alpha: float
    beta: float
    p3: float
    p0: tuple[float, ...]

    def chain(self, space: StateSpace, p0: float) -> tuple[float, float]:
        return exit_figures(space, self.alpha, self.beta, p0, self.p3)

    def elasticities(self, space: StateSpace) -> tuple[tuple[float, ...], ...]:
        return _paper_elasticities(space, self.alpha, self.beta, self.p3, self.p0)

    def row_parameters(self) -> RowParameters | None:
        return None


@memoised
def _paper_elasticities(
    space: StateSpace, alpha: float, beta: float, p3: float, p0: tuple[float, ...]
) -> tuple[tuple[float, ...], ...]:
    found = h0_elasticities_over_p0(space, np.array(p0), alpha=alpha, beta=beta, p3=p3)
    return tuple(
        tuple(float(value) for value in values)
        for values in zip(found.alpha, found.beta, found.p0, found.p3, strict=True)
    )


class Family(Protocol):
    """A model family: where its point is on either source, and its reference h0 at the MLE."""

    name: ModelFamily
    takes_overrides: bool
    """Whether a quote may fix alpha, beta or the conflict state (the per_state rows may not)."""

    def mle_point(
        self,
        profile: ProfileOut,
        space: StateSpace,
        densities: Sequence[float | None],
        *,
        alpha: float | None,
        beta: float | None,
        alpha_scale: float,
    ) -> Point: ...

    def posterior_point(
        self,
        profile: ProfileOut | None,
        prior: PriorOut,
        figures: Figures,
        space: StateSpace,
        densities: Sequence[float | None],
        *,
        alpha_scale: float,
    ) -> Point: ...

    def mle_reference(self, profile: ProfileOut) -> tuple[float | None, float]:
        """h0 at the MLE at the reference density and the trip length there (s); None where
        the data do not determine it."""
        ...


class _Paper:
    name: ModelFamily = "paper"
    takes_overrides = True

    def mle_point(
        self,
        profile: ProfileOut,
        space: StateSpace,
        densities: Sequence[float | None],
        *,
        alpha: float | None,
        beta: float | None,
        alpha_scale: float,
    ) -> PaperPoint:
        alpha = profile.alpha if alpha is None else alpha
        beta = profile.beta if beta is None else beta
        # determined, or overridden (`_missing_parameters`):
        assert alpha is not None
        assert beta is not None
        assert profile.p3 is not None
        return PaperPoint(alpha_scale * alpha, beta, profile.p3, mle_p0(profile, densities))

    def posterior_point(
        self,
        profile: ProfileOut | None,
        prior: PriorOut,
        figures: Figures,
        space: StateSpace,
        densities: Sequence[float | None],
        *,
        alpha_scale: float,
    ) -> PaperPoint:
        return PaperPoint(figures.alpha, figures.beta, figures.p3, figures.p0)

    def mle_reference(self, profile: ProfileOut) -> tuple[float | None, float]:
        stored = profile.expected_trip_s  # the fit's, stored with the profile
        return profile.h0, math.inf if stored is None else stored


class _PerState:
    name: ModelFamily = "per_state"
    takes_overrides = False

    def mle_point(
        self,
        profile: ProfileOut,
        space: StateSpace,
        densities: Sequence[float | None],
        *,
        alpha: float | None,
        beta: float | None,
        alpha_scale: float,
    ) -> Point:
        return per_state_point(profile, None, space, densities, alpha_scale=alpha_scale)

    def posterior_point(
        self,
        profile: ProfileOut | None,
        prior: PriorOut,
        figures: Figures,
        space: StateSpace,
        densities: Sequence[float | None],
        *,
        alpha_scale: float,
    ) -> Point:
        return per_state_point(profile, prior, space, densities, alpha_scale=alpha_scale)

    def mle_reference(self, profile: ProfileOut) -> tuple[float | None, float]:
        if profile.unidentifiable_parameters:
            return None, math.inf
        space = stored_space(profile.config)
        point = per_state_point(profile, None, space, [None])
        return point.chain(space, point.p0[0])


FAMILIES: dict[ModelFamily, Family] = {"paper": _Paper(), "per_state": _PerState()}


@dataclass(frozen=True, slots=True)
class Frequency:
    """What a basis says per trip, per traffic item, before exposure and money."""

    h: tuple[float, ...]
    """h_j: h0 at the point (MLE), or E[h0] under the posterior."""
    trip_s: tuple[float, ...]
    """Expected trip length at the point, seconds."""
    point: Point
    posterior: Figures | None = None
    """The posterior's integrals and band (None on the MLE)."""


class Source(Protocol):
    """Where a frequency comes from: the MLE, or a prior's posterior."""

    @property
    def basis(self) -> Basis:
        """The basis a quote on this source states."""
        ...

    @property
    def prior(self) -> PriorOut | None:
        """The prior a quote on this source records."""
        ...

    def frequency(
        self,
        quote: FrequencyBasis,
        *,
        alpha: float | None,
        beta: float | None,
        alpha_scale: float,
        quoted: bool,
    ) -> Frequency:
        """The frequency with alpha or beta fixed where given, or alpha scaled; `quoted`: the
        quote's own (with its band, refused where it would be 0), not a what-if."""
        ...

    def credibility(
        self, quote: FrequencyBasis, frequency: Frequency
    ) -> QuoteCredibility | None: ...

    def reference_frequency(
        self, family: Family, profile: ProfileOut
    ) -> tuple[float | None, float]:
        """The h0 a calibration fits the profile's claims by, at its reference density, and
        the trip length there (s)."""
        ...


class _Mle:
    basis: Basis = "mle"
    prior: PriorOut | None = None

    def frequency(
        self,
        quote: FrequencyBasis,
        *,
        alpha: float | None,
        beta: float | None,
        alpha_scale: float,
        quoted: bool,
    ) -> Frequency:
        profile = quote.profile
        assert profile is not None  # a new vehicle has no MLE (`_source`)
        point = quote.family.mle_point(
            profile, quote.space, quote.densities, alpha=alpha, beta=beta, alpha_scale=alpha_scale
        )
        with fields_under(quote.overrides_field):
            figures = [point.chain(quote.space, p0) for p0 in point.p0]
        frequency = Frequency(
            h=tuple(h0 for h0, _ in figures), trip_s=tuple(trip for _, trip in figures), point=point
        )
        if quoted:
            _refuse_no_accident(quote, frequency)
        return frequency

    def credibility(self, quote: FrequencyBasis, frequency: Frequency) -> None:
        return None

    def reference_frequency(
        self, family: Family, profile: ProfileOut
    ) -> tuple[float | None, float]:
        return family.mle_reference(profile)


MLE = _Mle()


@dataclass(frozen=True, slots=True)
class Posterior:
    """E[h0] under the vehicle's posterior given `prior`, with its band (seeded draws: the same
    versions give the same band) and the parameters' uncertainty in the loadings."""

    prior: PriorOut

    @property
    def basis(self) -> Basis:
        return "posterior_mean"

    def frequency(
        self,
        quote: FrequencyBasis,
        *,
        alpha: float | None,
        beta: float | None,
        alpha_scale: float,
        quoted: bool,
    ) -> Frequency:
        family, space = quote.family, quote.space
        with fields_under(quote.overrides_field):
            figures = posterior_figures(
                quote.profile,
                self.prior,
                space,
                quote.densities,
                quote.shares,
                alpha=alpha,
                beta=beta,
                alpha_scale=alpha_scale,
                seed=self._seed(quote) if quoted else None,
                family=family.name,
            )
            point = family.posterior_point(
                quote.profile, self.prior, figures, space, quote.densities, alpha_scale=alpha_scale
            )
            trip_s = tuple(point.chain(space, p0)[1] for p0 in point.p0)
        h = tuple(float(value) for value in figures.frequency.item_means)
        return Frequency(h=h, trip_s=trip_s, point=point, posterior=figures)

    def _seed(self, quote: FrequencyBasis) -> tuple[int, ...]:
        """The band's seed material (docs/model.md, section 10, The band): tenant, vehicle,
        profile version, prior version."""
        digest = hashlib.sha256(quote.vehicle_id.encode("utf-8")).digest()
        vehicle_words = tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))
        version = quote.profile.version if quote.profile is not None else 0
        return (quote.tenant_id, *vehicle_words, version, self.prior.version)

    def _at_reference(
        self, family: Family, profile: ProfileOut | None
    ) -> tuple[StateSpace, Figures]:
        """The posterior's figures at the profile's reference density, under its own state
        space (no profile: the prior's)."""
        space = stored_space(self.prior.config if profile is None else profile.config)
        return space, posterior_figures(
            profile, self.prior, space, [None], [1.0], family=family.name
        )

    def credibility(self, quote: FrequencyBasis, frequency: Frequency) -> QuoteCredibility:
        """Each part's Z, and h0 at the MLE, under the prior and under the posterior at the
        reference density, in the quote's family (the prior's is the same in both: without data
        every row is the shared point); the error is the largest of the figures'."""
        profile = quote.profile
        block = profile_credibility(profile, self.prior)
        _, reference = self._at_reference(quote.family, profile)
        assert frequency.posterior is not None  # this source's
        return QuoteCredibility(
            z_gamma=block.gamma.z,
            z_theta=block.theta.z,
            z_p3=block.p3.z,
            z_p0=block.p0.z,
            h0_mle=None if profile is None else quote.family.mle_reference(profile)[0],
            h0_prior=block.h0_prior,
            h0_posterior_mean=reference.frequency.mean,
            h0_numerical_error=max(
                block.h0_numerical_error,
                reference.frequency.relative_error,
                frequency.posterior.frequency.relative_error,
            ),
        )

    def reference_frequency(
        self, family: Family, profile: ProfileOut
    ) -> tuple[float | None, float]:
        space, figures = self._at_reference(family, profile)
        point = family.posterior_point(profile, self.prior, figures, space, [None], alpha_scale=1.0)
        return float(figures.frequency.mean), point.chain(space, point.p0[0])[1]


@dataclass(frozen=True, slots=True)
class FrequencyBasis:
    """A quote's basis bound to what it prices: the vehicle, its state space, the overrides and
    the traffic profile, so that a what-if names only what it changes."""

    family: Family
    source: Source
    tenant_id: int
    vehicle_id: str
    profile: ProfileOut | None
    """None: a new vehicle, priced at the prior."""
    space: StateSpace
    overrides: Overrides | None
    densities: tuple[float | None, ...]
    """Per traffic item (None: the profile's reference density)."""
    shares: tuple[float, ...]

    @property
    def alpha(self) -> float | None:
        """The quote's alpha override."""
        return None if self.overrides is None else self.overrides.alpha

    @property
    def overrides_field(self) -> str:
        """Where a model error of the point is reported: under the overrides, if there are any."""
        return "overrides" if self.overrides else ""

    def frequency(
        self, *, alpha: float | None = None, alpha_scale: float = 1.0, quoted: bool = False
    ) -> Frequency:
        """The frequency with the overrides, alpha at `alpha` instead where given, or scaled."""
        return self.source.frequency(
            self,
            alpha=self.alpha if alpha is None else alpha,
            beta=None if self.overrides is None else self.overrides.beta,
            alpha_scale=alpha_scale,
            quoted=quoted,
        )


def choose_basis(
    profile: ProfileOut | None,
    request: QuoteRequest,
    *,
    tenant_id: int,
    prior: PriorOut | None,
    family_name: ModelFamily,
) -> FrequencyBasis:
    """The basis the request is priced on (a 422 for one it cannot be)."""
    family = FAMILIES[family_name]
    if not family.takes_overrides:
        refuse_overrides(request)
    source = _source(profile, request, prior, family)
    config = profile.config if profile is not None else prior.config  # type: ignore[union-attr]
    items = request.traffic or []
    return FrequencyBasis(
        family=family,
        source=source,
        tenant_id=tenant_id,
        vehicle_id=request.vehicle_id,
        profile=profile,
        space=space_for(config, request),
        overrides=request.overrides,
        densities=tuple(item.density for item in items) or (None,),
        shares=tuple(item.share for item in items) or (1.0,),
    )


def reference_frequency(
    profile: ProfileOut, prior: PriorOut | None, family_name: ModelFamily
) -> tuple[float | None, float]:
    """The h0 quotes use by default at the profile's reference density, and the trip length
    there (s): what a calibration fits its claims by."""
    serving = _serving(profile, prior)
    source: Source = MLE if serving is None else Posterior(serving)
    return source.reference_frequency(FAMILIES[family_name], profile)


def new_vehicle_h0(prior: PriorOut, family_name: ModelFamily) -> float:
    """E[h0] of a vehicle with no data under `prior`, under its state space and at no given
    traffic: the accidents per trip a new-vehicle quote without traffic is priced at (the same
    figures, `Posterior` of no profile)."""
    _, figures = Posterior(prior)._at_reference(FAMILIES[family_name], None)
    return float(figures.frequency.mean)


def _serving(profile: ProfileOut | None, prior: PriorOut | None) -> PriorOut | None:
    """The prior, where it serves the vehicle (a new vehicle has only it)."""
    if prior is not None and (profile is None or serves(prior, profile)):
        return prior
    return None


def _source(
    profile: ProfileOut | None, request: QuoteRequest, prior: PriorOut | None, family: Family
) -> Source:
    """The source asked for, or the default: the posterior where the active prior serves the
    vehicle, else the MLE (whose parameters the data must determine)."""
    serving = _serving(profile, prior)
    asked = request.pricing.basis
    if asked == "posterior_mean" and serving is None:
        reason = (
            "the tenant has no active prior"
            if prior is None
            else "the active prior was made under another state space than the vehicle's"
        )
        raise InvalidInputError(
            f"pricing.basis: posterior_mean needs a prior: {reason}",
            [FieldIssue("pricing.basis", reason)],
        )
    if asked == "mle" and profile is None:
        raise InvalidInputError(
            "pricing.basis: a new vehicle has no data, hence no MLE: price it at the prior",
            [FieldIssue("pricing.basis", "a new vehicle has no MLE")],
        )
    if serving is not None and asked != "mle":
        return Posterior(serving)
    assert profile is not None  # a new vehicle is served (or its basis refused above)
    _missing_parameters(profile, request, overridable=family.takes_overrides)
    return MLE


def _missing_parameters(profile: ProfileOut, request: QuoteRequest, *, overridable: bool) -> None:
    """On the MLE, what the data do not determine is a 422 unless an override supplies it
    (the fit's list, `RiskFit.unidentifiable_parameters`, is stored with the profile)."""
    overrides = request.overrides
    missing = [
        name
        for name in profile.unidentifiable_parameters
        if not (name == "alpha" and overrides and overrides.alpha is not None)
        and not (name == "beta" and overrides and overrides.beta is not None)
    ]
    if missing:
        raise NotPriceableError(
            f"profile {profile.version} of {profile.vehicle_id!r} does not determine "
            f"{', '.join(missing)}: post more data, activate a fleet prior"
            + (
                " or give overrides.alpha and overrides.beta"
                if "alpha" in missing and overridable
                else ""
            ),
            [
                FieldIssue(
                    f"overrides.{name}"
                    if name in ("alpha", "beta") and overridable
                    else "vehicle_id",
                    f"{name} is not identifiable from the vehicle's data",
                )
                for name in missing
            ],
        )


def _refuse_no_accident(quote: FrequencyBasis, frequency: Frequency) -> None:
    """On the MLE, a vehicle whose chain reaches no accident (h0 = 0 in every traffic item
    driven: its data never moved toward the crash state) would be priced at 0, and no premium
    is 0: a 422 naming the vehicle. An active prior prices it (E[h0] > 0 on the posterior)."""
    if any(share > 0 and h > 0 for share, h in zip(quote.shares, frequency.h, strict=True)):
        return
    assert quote.profile is not None
    given = " with the overrides given" if quote.overrides is not None else ""
    raise NotPriceableError(
        f"profile {quote.profile.version} of {quote.profile.vehicle_id!r} has h0 = 0 on the mle "
        f"basis{given}: its data show no error leading toward a crash, so its MLE expects no "
        "accident and the premium would be 0; activate a fleet or manual prior to price it "
        "on posterior_mean, or post more data",
        [FieldIssue("vehicle_id", "h0 is 0 on the mle basis: the data show no error")],
    )
