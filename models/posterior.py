"""What a quote needs from a vehicle's posterior (docs/model.md, section 10): the moments and
the band of its accidents per trip over a traffic profile.

A traffic profile is items j with shares s_j (summing to 1), each with its p0_j = p0(k_j). Per
trip a vehicle has

    X = sum_j s_j h_j,    h_j = h0(alpha, beta, p0_j, p3),

with gamma, theta and p3 from their posterior Betas, and p0 from its posterior Beta when p0
has no density model (the same p0 in every item), or else from the logistic's MLE and its
covariance, (a, b) ~ N, p0_j = expit(a + b k_j), not shrunk. E[X] is the frequency
basis of a quote (lambda = kappa trips X); Var(lambda) = (kappa trips)^2 Var(X) enters the
mixed Poisson Var(S) = E[lambda] mu^2 (1 + cv^2) + Var(lambda) mu^2
(`models.premium.compound_poisson_moments`).

The closed form in log-odds. By the gambler's ruin (`models.exit.exit_log_odds_from_zero`),

    log((1 - h0) / h0) = L + U + F,    L = log S(alpha, beta),  U = logit p3,
                                        F = -log(1 - p0) = log(1 + e^(logit p0)),

where S comes from rows 1..D alone and U + F = log(p3 / ((1 - p3)(1 - p0))) is row 0's ratio
down_0 / up_0. So h0 = expit(-(L + U + F)): L is computed once per (alpha, beta) node and the
parts are added on the tensor grid, with no solve and no Python loop over points.

The rule. E[X], each E[h_j] and Var(X) = E[(X - E[X])^2] come from one tensor rule:
Gauss-Jacobi in gamma and in theta (`beta_jacobi`; h0 is a ratio of polynomials in them);
Gauss in the log-odds of p3 and of a Beta p0 (`logit_beta_jacobi`), because h0 grows like
1 / p3 near p3 = 0, a pole at the end of p3's support that Gauss-Jacobi in p3 approaches only
algebraically, while in logit p3 h0 is a sigmoid; Gauss-Hermite in the two standard normals
of the logistic's (a, b). Default nodes 12 x 12 x 8 x 6 (x 4 x 4 for the logistic). The
relative error is estimated by the change from the rule with half the nodes in every
dimension (from the same Jacobi matrices); above `target_relative_error` (1%) the
nodes are doubled, at most `max_refinements` times. Against a rule with four times the nodes
the stated error is above the actual one on every posterior the tests try (docs/model.md,
section 10, gives both).

Why p0 and p3 are integrated rather than set at their posterior means: for small h0,
h0 ~ (1 - p0)(1 - p3) / (p3 S), and E[(1 - p3) / p3] = b / (a - 1) against b / a at the mean,
so the plug-in is low by about 1 / a, and a thin vehicle in a fleet whose trip lengths vary has
a of a few; a logistic p0 with a thin vehicle's standard errors is low at its MLE too
(docs/model.md, section 10; tests/models/test_posterior.py measures both).

Overrides. alpha given: alpha is fixed and beta keeps its posterior marginal, beta =
gamma (1 - theta) under the joint posterior; beta given: alpha = gamma theta; both: a point.
p3 and p0 keep their posteriors. Points with alpha + beta > 1 are infeasible, and the moments
are conditional on the feasible region, whose posterior mass is `feasible_share`. The rule
integrates only that region: gamma's rule is split at the kink K = 1 - (the given value),
below which every theta is feasible, each side with its own Gauss rule
(`truncated_beta_jacobi`), and above K each gamma node bounds theta, whose nodes are then those
of its Gauss rule on the feasible range, weighted by theta's Beta CDF there; so no rule
integrates an indicator (dropping the infeasible nodes of the plain rule and renormalising
does, and is far off where the posterior is cut: docs/model.md, section 10). The band's draws
there are rejected and counted. With no data the posterior is the prior, and all of this works
the same.

The band: seeded draws (numpy's PCG64 from a SeedSequence of the caller's integers), drawn in
a fixed order (gamma, theta, p3, then p0's Beta or the logistic's two standard normals, the
same with or without overrides), X for every draw at once, and its 5%, 50% and 95% quantiles
(numpy's default linear definition) over the accepted draws. The same seed material gives
bit-identical quantiles on the same numpy; a stored quote keeps its figures anyway.

Nothing is cached between quotes here (the service caches per profile version, prior version
and densities); what a quote costs is in docs/model.md, section 10
(benchmarks/bench_posterior.py).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import special

from models.chain import ROW_SUM_TOLERANCE, chain_log_ratios
from models.credibility import VehiclePosterior
from models.errors import InvalidParameterError
from models.exit import log_ruin_sum
from models.families import RowShrinkage, per_state_log_ratios
from models.fitting import P0Model
from models.normal_rule import standard_normal_rule_2d
from models.premium import SHARE_TOLERANCE
from models.quadrature import (
    JacobiMatrix,
    beta_jacobi,
    discretised_points,
    logit_beta_jacobi,
    truncated_beta_jacobi,
)
from models.states import StateSpace
from models.trip_effect import TripEffect

#: The relative numerical error of E[X] a quote aims at (docs/model.md, section 10).
TARGET_RELATIVE_ERROR = 0.01
#: The most work a refinement may take, in points of the rule's tensor
#: (`PricingPosterior.rule_points`; its time and memory are in docs/model.md, section 10). A
#: rule twice as fine in every dimension has 32 times the points (128 with a logistic p0), so
#: without a bound a quote of many traffic items refined twice ran to seconds and gigabytes;
#: with it, a posterior whose rule does not meet the target within the bound keeps the last
#: rule that fits and states its larger error.
MAX_RULE_POINTS = 2**21
#: A Lanczos step per node and discretisation point of a Jacobi matrix, in tensor points
#: (measured: about 3 ns against about 30 ns for a point of the tensor).
_LANCZOS_POINT = 1 / 10
#: Draws of the band by default.
BAND_DRAWS = 4000
#: The band's quantiles.
BAND_LEVELS = (0.05, 0.5, 0.95)
#: Posterior mass beyond an override's cut below which the cut is not integrated apart.
_NEGLIGIBLE_CUT = 1e-15


@dataclass(frozen=True, slots=True)
class LogisticP0:
    """logit p0(k) = a + b k with (a, b) normal about the logistic's MLE, with its covariance
    (p0 with densities is not shrunk; state-0 frames are plentiful)."""

    intercept: float
    slope_per_veh_per_km: float
    intercept_se: float
    slope_se: float
    intercept_slope_cov: float

    def __post_init__(self) -> None:
        for name in ("intercept", "slope_per_veh_per_km", "intercept_slope_cov"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise InvalidParameterError(name, value, "must be a finite number")
        for name in ("intercept_se", "slope_se"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidParameterError(name, value, "must be a finite number >= 0")
        bound = self.intercept_se * self.slope_se
        if abs(self.intercept_slope_cov) > bound * (1.0 + 1e-9):
            raise InvalidParameterError(
                "intercept_slope_cov",
                self.intercept_slope_cov,
                f"exceeds intercept_se * slope_se = {bound!r}: not a covariance",
            )

    @classmethod
    def of(cls, model: P0Model) -> LogisticP0:
        """The normal approximation of a fitted logistic p0(k); an intercept-only model has no
        density effect, and its posterior is the Beta of p0 instead."""
        if not model.slope_identifiable:
            raise InvalidParameterError(
                "p0_model", "intercept only", "has no density model: use the Beta of p0"
            )
        return cls(
            intercept=model.intercept,
            slope_per_veh_per_km=model.slope_per_veh_per_km,
            intercept_se=model.intercept_se,
            slope_se=model.slope_se,
            intercept_slope_cov=model.intercept_slope_cov,
        )

    def logits(
        self, standard_normals: NDArray[np.float64], densities: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """logit p0 at each density (last axis) for (a, b) = MLE + C z, C C^T the covariance,
        z the rows of `standard_normals` (shape (..., 2))."""
        sa = self.intercept_se
        # The 2 x 2 Cholesky factor by hand (a zero variance allowed: a PSD covariance).
        c21 = self.intercept_slope_cov / sa if sa > 0.0 else 0.0
        c22 = math.sqrt(max(self.slope_se**2 - c21 * c21, 0.0))
        z1, z2 = standard_normals[..., 0:1], standard_normals[..., 1:2]
        a = self.intercept + sa * z1
        b = self.slope_per_veh_per_km + c21 * z1 + c22 * z2
        logits: NDArray[np.float64] = a + b * densities
        return logits


@dataclass(frozen=True, slots=True)
class QuadratureNodes:
    """Nodes per dimension of the tensor rule. The error estimate uses half of each."""

    gamma_theta: int = 12
    """Gauss-Jacobi nodes in gamma and in theta (each)."""
    p3: int = 8
    """Gauss nodes in logit p3."""
    p0: int = 6
    """Gauss nodes in logit p0 when p0 is a Beta."""
    p0_logistic: int = 4
    """Gauss-Hermite nodes per normal of the logistic's (a, b)."""

    def __post_init__(self) -> None:
        for name in ("gamma_theta", "p3", "p0", "p0_logistic"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 1 <= value <= 256):
                raise InvalidParameterError(f"nodes.{name}", value, "must be an integer in 1..256")

    def halved(self) -> QuadratureNodes:
        return QuadratureNodes(
            gamma_theta=max(1, self.gamma_theta // 2),
            p3=max(1, self.p3 // 2),
            p0=max(1, self.p0 // 2),
            p0_logistic=max(1, self.p0_logistic // 2),
        )

    def doubled(self) -> QuadratureNodes:
        """Twice the nodes in each dimension, the logistic's at most 8 (its (a, b) is
        narrow: state-0 frames are plentiful), so that a refinement's tensor stays
        within a few million points."""
        return QuadratureNodes(
            gamma_theta=min(256, 2 * self.gamma_theta),
            p3=min(256, 2 * self.p3),
            p0=min(256, 2 * self.p0),
            p0_logistic=max(self.p0_logistic, min(8, 2 * self.p0_logistic)),
        )


@dataclass(frozen=True, slots=True)
class PosteriorFrequency:
    """Moments of the accidents per trip X = sum_j s_j h_j under the posterior."""

    item_means: NDArray[np.float64]
    """E[h_j] per traffic item, in the profile's order."""
    mean: float
    """E[X] = sum_j s_j E[h_j]: the frequency basis per trip (the Bayes premium's)."""
    variance: float
    """Var(X): the parameter uncertainty of the frequency (the mixed Poisson's Var(lambda)
    is (kappa trips)^2 times it)."""
    relative_error: float
    """|E_n[X] - E_{n/2}[X]| / E_n[X]: the change from the rule with half the nodes, meant
    as an upper bound on the numerical error of `mean` (Gauss rules converge fast, so the
    finer rule is far closer than the coarser); 0 when E[X] = 0."""
    variance_relative_error: float
    """The same for `variance`."""
    feasible_share: float
    """The posterior mass where alpha + beta <= 1 (theta's Beta CDF over gamma's rule): 1
    without an override, and with both; with one, the moments are conditional on it."""
    nodes: QuadratureNodes
    """The rule that gave these figures (after any refinement)."""
    capped: bool = False
    """A refinement the error asked for was not made: its rule was over the bound on points
    (`MAX_RULE_POINTS`); the figures are the last rule's, with its error."""

    @property
    def standard_deviation(self) -> float:
        """sd(X)."""
        return math.sqrt(self.variance)


@dataclass(frozen=True, slots=True)
class PosteriorBand:
    """The 5%, 50% and 95% posterior quantiles of the accidents per trip X from seeded draws;
    the service scales them by kappa trips (expected claims) and by the severity mean (pure
    premium)."""

    q05: float
    q50: float
    q95: float
    n_draws: int
    """Draws made, the rejected included."""
    n_rejected: int
    """Draws with alpha + beta > 1 under an override, left out of the quantiles."""

    @property
    def rejected_share(self) -> float:
        """n_rejected / n_draws."""
        return self.n_rejected / self.n_draws


@dataclass(frozen=True, slots=True)
class PricingPosterior:
    """A vehicle's posterior as a quote prices it: over a traffic profile (shares, and a
    density per item when p0 has a density model), with its p0 source and any override of
    alpha or beta. Validated here; `frequency` integrates it, `band` draws from it.

    p0 comes from `p0_model` (the logistic, at each item's density) when given, else from
    `posterior.p0` (its Beta, the same in every item). `alpha_scale` multiplies alpha
    wherever the posterior puts it (alpha = alpha_scale gamma theta): "what if the vehicle
    erred half as often?" keeps the posterior's spread, where fixing alpha at half its mean
    would drop it; in (0, 1], so that no point of the posterior becomes infeasible by it, and
    not with an alpha override, which fixes alpha instead."""

    space: StateSpace
    posterior: VehiclePosterior
    shares: Sequence[float]
    densities_veh_per_km: Sequence[float] | None = None
    p0_model: LogisticP0 | None = None
    alpha: float | None = None
    beta: float | None = None
    alpha_scale: float = 1.0
    rows: RowShrinkage | None = None
    """The per_state family's rows as a function of the shared (gamma, theta) (None: the
    paper family, every row at the shared alpha, beta)."""
    trips: TripEffect | None = None
    """How the vehicle's trips vary about its (gamma, theta) (`models.trip_effect`): X is then
    the mean over the trip law of each point's accidents per trip. Paper family only, without
    overrides of alpha or beta (which fix them for every trip)."""
    _shares: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _densities: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        shares = np.array(self.shares, dtype=np.float64)
        if shares.ndim != 1 or shares.size == 0:
            raise InvalidParameterError("shares", self.shares, "must be a non-empty list")
        bad = np.flatnonzero(~((shares >= 0.0) & (shares <= 1.0)))
        if bad.size:
            i = int(bad[0])
            raise InvalidParameterError(f"shares[{i}]", float(shares[i]), "must lie in [0, 1]")
        total = math.fsum(shares.tolist())
        if abs(total - 1.0) > SHARE_TOLERANCE:
            raise InvalidParameterError("shares", total, "must sum to 1")
        object.__setattr__(self, "shares", tuple(shares.tolist()))
        if (self.p0_model is None) != (self.densities_veh_per_km is None):
            raise InvalidParameterError(
                "densities_veh_per_km",
                self.densities_veh_per_km,
                "are needed with a logistic p0_model, and only with one (a Beta p0 has no "
                "density effect)",
            )
        densities = np.zeros(shares.size)
        if self.densities_veh_per_km is not None:
            densities = np.array(self.densities_veh_per_km, dtype=np.float64)
            if densities.shape != shares.shape:
                raise InvalidParameterError(
                    "densities_veh_per_km",
                    self.densities_veh_per_km,
                    f"must be one per share ({shares.size})",
                )
            bad = np.flatnonzero(~(np.isfinite(densities) & (densities >= 0.0)))
            if bad.size:
                i = int(bad[0])
                raise InvalidParameterError(
                    f"densities_veh_per_km[{i}]", float(densities[i]), "must be finite and >= 0"
                )
            object.__setattr__(self, "densities_veh_per_km", tuple(densities.tolist()))
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise InvalidParameterError(name, value, "must be a probability in [0, 1]")
        if (
            self.alpha is not None
            and self.beta is not None
            and self.alpha + self.beta > 1.0 + ROW_SUM_TOLERANCE
        ):
            raise InvalidParameterError(
                "beta", self.beta, f"alpha + beta = {self.alpha + self.beta!r} exceeds 1"
            )
        if not (math.isfinite(self.alpha_scale) and 0.0 < self.alpha_scale <= 1.0):
            raise InvalidParameterError("alpha_scale", self.alpha_scale, "must lie in (0, 1]")
        if self.alpha is not None and self.alpha_scale != 1.0:
            raise InvalidParameterError(
                "alpha_scale", self.alpha_scale, "scales the posterior's alpha: not with alpha"
            )
        if self.rows is not None:
            if self.alpha is not None or self.beta is not None:
                raise InvalidParameterError(
                    "alpha" if self.alpha is not None else "beta",
                    self.alpha if self.alpha is not None else self.beta,
                    "the per_state rows have one alpha and beta each: no shared override",
                )
            rows = self.rows.rows
            if (rows.n_rows, rows.conflict_state) != (
                self.space.n_intervals,
                self.space.conflict_state,
            ):
                raise InvalidParameterError(
                    "rows",
                    (rows.n_rows, rows.conflict_state),
                    f"are not of this state space's D = {self.space.n_intervals} and "
                    f"c = {self.space.conflict_state}",
                )
        fixed = self.rows is not None or self.alpha is not None or self.beta is not None
        if self.trips is not None and self.trips.varies and fixed:
            raise InvalidParameterError(
                "trips",
                self.trips,
                "a trip law varies the shared (gamma, theta): not with per_state rows or an "
                "override of alpha or beta",
            )
        shares.flags.writeable = False
        densities.flags.writeable = False
        object.__setattr__(self, "_shares", shares)
        object.__setattr__(self, "_densities", densities)

    def frequency(
        self,
        *,
        nodes: QuadratureNodes | None = None,
        target_relative_error: float = TARGET_RELATIVE_ERROR,
        max_refinements: int = 2,
        max_points: int = MAX_RULE_POINTS,
    ) -> PosteriorFrequency:
        """E[h_j], E[X] and Var(X) by the tensor rule, with its relative error; the nodes are
        doubled while that error is above `target_relative_error` (at most `max_refinements`
        times, and only to a rule of at most `max_points`: `rule_points`; the first rule is
        made whatever its points). An override no node of the posterior can meet is an
        InvalidParameterError."""
        nodes = QuadratureNodes() if nodes is None else nodes
        if not (math.isfinite(target_relative_error) and target_relative_error > 0.0):
            raise InvalidParameterError(
                "target_relative_error", target_relative_error, "must be a number > 0"
            )
        if not (isinstance(max_refinements, int) and max_refinements >= 0):
            raise InvalidParameterError("max_refinements", max_refinements, "must be >= 0")
        matrices = self._matrices(nodes)
        coarse = self._moments(matrices, nodes.halved())
        fine = self._moments(matrices, nodes)
        capped = False
        for _ in range(max_refinements):
            if _relative_change(fine.mean, coarse.mean) <= target_relative_error:
                break
            finer = nodes.doubled()
            if self.rule_points(finer) > max_points:
                capped = True
                break
            nodes = finer
            coarse, fine = fine, self._moments(self._matrices(nodes), nodes)
        return PosteriorFrequency(
            item_means=fine.item_means,
            mean=fine.mean,
            variance=fine.variance,
            relative_error=_relative_change(fine.mean, coarse.mean),
            variance_relative_error=_relative_change(fine.variance, coarse.variance),
            feasible_share=fine.feasible_share,
            nodes=nodes,
            capped=capped,
        )

    def rule_points(self, nodes: QuadratureNodes) -> int:
        """The work of the rule with `nodes`, in points of its tensor: (gamma, theta) nodes
        times p3's times p0's, the last per traffic item with a logistic p0 (a Beta p0's one
        column stands for every item); and the Jacobi matrices the rule is made from, a
        Lanczos step per node and discretisation point (`discretised_points`): p3's and a Beta
        p0's, and where an override cuts the posterior, gamma's on each side of the cut and
        one of theta's for each gamma node above it; with varying trips, times the trip law's
        points. (The rule with half the nodes, made with it for the error estimate, adds a
        few per cent.)"""
        post, n = self.posterior, nodes.gamma_theta
        both = self.alpha is not None and self.beta is not None
        p0 = nodes.p0 if self.p0_model is None else nodes.p0_logistic**2 * len(self.shares)
        lanczos = nodes.p3**2 * discretised_points(post.p3) // 8
        if self.p0_model is None:
            lanczos += nodes.p0**2 * discretised_points(post.p0) // 8
        if self._cut() is not None:
            lanczos += n**2 * (
                2 * discretised_points(post.gamma) + n * discretised_points(post.theta)
            )
        trips = 1 if self._varying_trips is None else self._varying_trips.nodes
        points = (1 if both else n * n) * nodes.p3 * p0 * trips
        return points + math.ceil(lanczos * _LANCZOS_POINT)

    def band(self, seed: int | Sequence[int], *, n_draws: int = BAND_DRAWS) -> PosteriorBand:
        """The 5%, 50% and 95% quantiles of X over `n_draws` seeded draws of the posterior
        (the seed material is SeedSequence's entropy: non-negative integers). Under an
        override, draws with alpha + beta > 1 are rejected and counted; all rejected is an
        InvalidParameterError."""
        entropy = _entropy(seed)
        if not (isinstance(n_draws, int) and n_draws >= 1):
            raise InvalidParameterError("n_draws", n_draws, "must be an integer >= 1")
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))
        post = self.posterior
        gamma = rng.beta(post.gamma.a, post.gamma.b, size=n_draws)
        theta = rng.beta(post.theta.a, post.theta.b, size=n_draws)
        p3 = rng.beta(post.p3.a, post.p3.b, size=n_draws)
        if self.p0_model is None:  # row 0's -log(1 - p0): one column for every item
            row0 = -np.log1p(-rng.beta(post.p0.a, post.p0.b, size=n_draws))[:, None]
        else:
            logits = self.p0_model.logits(rng.standard_normal((n_draws, 2)), self._densities)
            row0 = np.logaddexp(0.0, logits)
        alpha, beta = self._alpha_beta(gamma, theta)
        kept = n_draws
        if self.alpha is not None or self.beta is not None:
            feasible = alpha + beta <= 1.0 + ROW_SUM_TOLERANCE
            kept = int(np.count_nonzero(feasible))
            if kept == 0:
                raise self._infeasible()
            if kept < n_draws:
                alpha, beta = alpha[feasible], beta[feasible]
                p3, row0 = p3[feasible], row0[feasible]
        if self._varying_trips is None:
            log_odds = (self._log_s(alpha, beta) + special.logit(p3))[:, None] + row0
            per_trip = _accidents_per_trip(log_odds, self._shares)
        else:  # each draw's mean over its trip law (draws, trip points, items)
            log_s, trip_weights = self._trip_log_s(alpha, beta)
            log_odds = (log_s + special.logit(p3)[:, None])[:, :, None] + row0[:, None, :]
            per_trip = _accidents_per_trip(log_odds, self._shares) @ trip_weights
        q05, q50, q95 = _quantiles(per_trip, BAND_LEVELS)
        return PosteriorBand(q05=q05, q50=q50, q95=q95, n_draws=n_draws, n_rejected=n_draws - kept)

    def _alpha_beta(
        self, gamma: NDArray[np.float64], theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """alpha and beta at points (or draws) of (gamma, theta), overrides applied; with
        per_state rows, each row's (rows on a last axis)."""
        if self.rows is not None:
            row_gamma, row_theta = self.rows.rows_at(gamma, theta)
            return self.alpha_scale * row_gamma * row_theta, row_gamma * (1.0 - row_theta)
        alpha = (
            self.alpha_scale * gamma * theta
            if self.alpha is None
            else np.full_like(gamma, self.alpha)
        )
        beta = gamma * (1.0 - theta) if self.beta is None else np.full_like(gamma, self.beta)
        return alpha, beta

    def _log_s(self, alpha: NDArray[np.float64], beta: NDArray[np.float64]) -> NDArray[np.float64]:
        """log S of rows 1..D at points of `_alpha_beta` (with per_state rows: each row's)."""
        if self.rows is not None:
            return log_ruin_sum(per_state_log_ratios(self.space, alpha, beta))
        return _log_s(self.space, alpha, beta)

    @property
    def _varying_trips(self) -> TripEffect | None:
        return self.trips if self.trips is not None and self.trips.varies else None

    def _trip_log_s(
        self, alpha: NDArray[np.float64], beta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """log S at the trip law's points about each point (alpha, beta) of the paper family
        (a last axis of K points) and their K weights."""
        trips = self._varying_trips
        assert trips is not None
        scaled = alpha / self.alpha_scale
        gamma = scaled + beta
        gamma_t, theta_t, weights = trips.trip_points(gamma, scaled / gamma)
        log_s = _log_s(self.space, self.alpha_scale * gamma_t * theta_t, gamma_t * (1.0 - theta_t))
        return log_s, weights

    def _infeasible(self) -> InvalidParameterError:
        name = "alpha" if self.alpha is not None else "beta"
        return InvalidParameterError(
            name,
            getattr(self, name),
            "gives alpha + beta > 1 wherever the vehicle's posterior has mass",
        )

    def _cut(self) -> tuple[float, float] | None:
        """With one override, the gamma K below which every theta is feasible (alpha given:
        beta = gamma (1 - theta) <= 1 - alpha always holds for gamma <= 1 - alpha; beta
        given, likewise with 1 - beta) and the posterior mass of gamma above it; None without
        an override, with both, or where that mass is negligible (below 1e-15)."""
        if (self.alpha is None) == (self.beta is None):
            return None
        value = self.alpha if self.alpha is not None else self.beta
        assert value is not None
        # beta given: alpha_scale gamma theta <= 1 - beta for every theta up to this gamma.
        kink = 1.0 - value if self.alpha is not None else (1.0 - value) / self.alpha_scale
        if kink <= 0.0:  # alpha (or beta) = 1: the other must be 0, a point of no mass
            raise self._infeasible()
        if kink >= 1.0:  # a scaled alpha leaves every gamma feasible
            return None
        above = float(special.betaincc(self.posterior.gamma.a, self.posterior.gamma.b, kink))
        return (kink, above) if above > _NEGLIGIBLE_CUT else None

    def _matrices(self, nodes: QuadratureNodes) -> _Matrices:
        """The Jacobi matrices of the rule's dimensions, for `nodes` and any fewer."""
        post = self.posterior
        both = self.alpha is not None and self.beta is not None
        n = nodes.gamma_theta
        below = above = None
        cut = self._cut()
        if cut is not None:
            kink, mass_above = cut
            # A side beyond gamma's e^-40 tails holds no mass worth a rule: left out.
            with contextlib.suppress(InvalidParameterError):
                above = _Piece(truncated_beta_jacobi(post.gamma, n, kink, 1.0), mass_above)
            if above is not None and mass_above < 1.0 - _NEGLIGIBLE_CUT:
                with contextlib.suppress(InvalidParameterError):
                    matrix = truncated_beta_jacobi(post.gamma, n, 0.0, kink)
                    below = _Piece(matrix, 1.0 - mass_above)
        return _Matrices(
            gamma=None if both or above is not None else beta_jacobi(post.gamma, n),
            theta=None if both else beta_jacobi(post.theta, n),
            gamma_below=below,
            gamma_above=above,
            p3=logit_beta_jacobi(post.p3, nodes.p3),
            p0=logit_beta_jacobi(post.p0, nodes.p0) if self.p0_model is None else None,
        )

    def _alpha_beta_rule(
        self, matrices: _Matrices, nodes: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
        """(alpha, beta) at the nodes of the (gamma, theta) rule, overrides applied, with
        weights summing to 1 over the feasible region, and that region's posterior mass.

        Both overrides: a point. Otherwise the tensor Gauss-Jacobi rule, unless an override
        cuts the posterior (`_cut`): then gamma's rule is split at the kink K, each side
        with its own Gauss rule (`truncated_beta_jacobi`), so that none integrates across
        it. Below K every theta is feasible (theta's Gauss-Jacobi rule); above, each gamma
        node g bounds theta (alpha given: theta >= 1 - (1 - alpha) / g; beta given:
        theta <= (1 - beta) / g), the feasible mass S(g) is theta's Beta CDF at the bound,
        and theta's nodes are those of its Gauss rule on the feasible range (again
        `truncated_beta_jacobi`). Gauss-Jacobi nodes with the infeasible ones dropped would
        integrate an indicator: 1% off where 10% of the posterior is cut, against 0.005% this
        way. A negligible cut (below 1e-15 of the mass) is not split off."""
        theta = matrices.theta
        if theta is None:
            alpha, beta = np.array([self.alpha]), np.array([self.beta])
            return alpha, beta, np.ones(1), 1.0
        t, wt = theta.rule(nodes)
        if matrices.gamma is not None:
            g, wg = matrices.gamma.rule(nodes)
            alpha, beta = self._alpha_beta(np.repeat(g, t.size), np.tile(t, g.size))
            weights = np.multiply.outer(wg, wt).ravel()
            feasible = alpha + beta <= 1.0 + ROW_SUM_TOLERANCE
            if feasible.all():
                return alpha, beta, weights, 1.0
            share = float(weights[feasible].sum())
            return alpha[feasible], beta[feasible], weights[feasible] / share, share
        above = matrices.gamma_above
        assert above is not None  # a cut has its upper side
        gamma_parts: list[NDArray[np.float64]] = []
        theta_parts: list[NDArray[np.float64]] = []
        weight_parts: list[NDArray[np.float64]] = []
        if matrices.gamma_below is not None:
            g, wg = matrices.gamma_below.matrix.rule(nodes)
            gamma_parts.append(np.repeat(g, t.size))
            theta_parts.append(np.tile(t, g.size))
            weight_parts.append(matrices.gamma_below.mass * np.multiply.outer(wg, wt).ravel())
        g, wg = above.matrix.rule(nodes)
        post_theta = self.posterior.theta
        if self.alpha is not None:
            low = np.clip(1.0 - (1.0 - self.alpha) / g, 0.0, 1.0)
            high = np.ones_like(g)
        else:
            assert self.beta is not None
            low = np.zeros_like(g)
            high = np.clip((1.0 - self.beta) / (self.alpha_scale * g), 0.0, 1.0)
        kept = special.betainc(post_theta.a, post_theta.b, high) - special.betainc(
            post_theta.a, post_theta.b, low
        )
        kept = np.maximum(kept, 0.0)  # S(g)
        for i in np.flatnonzero(kept > 0.0):
            ti, wti = t, wt
            if kept[i] < 1.0 - _NEGLIGIBLE_CUT:
                try:
                    ti, wti = truncated_beta_jacobi(post_theta, nodes, low[i], high[i]).rule()
                except InvalidParameterError:  # the range lies beyond theta's e^-40 tails
                    kept[i] = 0.0
                    continue
            gamma_parts.append(np.full(ti.size, g[i]))
            theta_parts.append(ti)
            weight_parts.append(above.mass * wg[i] * kept[i] * wti)
        share = (matrices.gamma_below.mass if matrices.gamma_below else 0.0) + above.mass * float(
            np.sum(wg * kept)
        )
        if share <= 0.0:
            raise self._infeasible()
        alpha, beta = self._alpha_beta(np.concatenate(gamma_parts), np.concatenate(theta_parts))
        return alpha, beta, np.concatenate(weight_parts) / share, min(share, 1.0)

    def _moments(self, matrices: _Matrices, nodes: QuadratureNodes) -> _Moments:
        """The moments by the tensor rule with these nodes (no error estimate)."""
        alpha, beta, weights, feasible_share = self._alpha_beta_rule(matrices, nodes.gamma_theta)
        u3, w3 = matrices.p3.rule(nodes.p3)
        # Row 0's log(1 / (1 - p0)) per item and p0 node; a Beta p0 is the same in every item,
        # and its one row stands for all of them.
        if self.p0_model is None:
            assert matrices.p0 is not None
            logit0, w0 = matrices.p0.rule(nodes.p0)
            row0 = np.logaddexp(0.0, logit0)[None, :]
            shares = np.array([self._shares.sum()])
        else:
            z, w0 = standard_normal_rule_2d(nodes.p0_logistic)
            row0 = np.logaddexp(0.0, self.p0_model.logits(z, self._densities)).T
            shares = self._shares
        # h on the grid (item, p0 node, gamma-theta node x p3 node), items first so that the
        # sums over them are whole-array steps; einsum, not BLAS, which on arrays this size
        # wakes OpenBLAS's threads for more than the sum costs (about 1.5 ms on two cores).
        if self._varying_trips is None:
            inner = (self._log_s(alpha, beta)[:, None] + u3[None, :]).ravel()
            h = special.expit(-(row0[:, :, None] + inner[None, None, :]))
        else:  # each point's mean over its trip law, the law's K points a last axis
            log_s, trip_weights = self._trip_log_s(alpha, beta)
            inner_k = log_s[:, None, :] + u3[None, :, None]
            h = np.einsum(
                "jpnk,k->jpn",
                special.expit(
                    -(row0[:, :, None, None] + inner_k.reshape(1, 1, -1, log_s.shape[-1]))
                ),
                trip_weights,
            )
        w = np.multiply.outer(w0, np.multiply.outer(weights, w3).ravel())
        items = np.einsum("jpk,pk->j", h, w)
        if self.p0_model is None:
            items = np.full(self._shares.size, items[0])
        per_trip = np.einsum("j,jpk->pk", shares, h)
        mean = float(np.einsum("pk,pk->", w, per_trip))
        variance = float(np.einsum("pk,pk->", w, (per_trip - mean) ** 2))
        items.flags.writeable = False
        return _Moments(items, mean, variance, feasible_share)


@dataclass(frozen=True, slots=True)
class _Piece:
    """Gamma's rule on one side of an override's cut, and that side's posterior mass."""

    matrix: JacobiMatrix
    mass: float


@dataclass(frozen=True, slots=True)
class _Matrices:
    """The rule's Jacobi matrices: gamma whole, or split at an override's cut; theta (None
    for a point: both overridden); p3; p0 (None with a logistic p0)."""

    gamma: JacobiMatrix | None
    theta: JacobiMatrix | None
    gamma_below: _Piece | None
    gamma_above: _Piece | None
    p3: JacobiMatrix
    p0: JacobiMatrix | None


@dataclass(frozen=True, slots=True)
class _Moments:
    item_means: NDArray[np.float64]
    mean: float
    variance: float
    feasible_share: float


def _relative_change(fine: float, coarse: float) -> float:
    return abs(fine - coarse) / abs(fine) if fine != 0.0 else 0.0


def _quantiles(values: NDArray[np.float64], levels: Sequence[float]) -> list[float]:
    """numpy's default (linear) quantiles: at position p (n - 1) of the sorted values,
    interpolated between its two neighbours. From one partition around those positions
    rather than np.quantile's general machinery (a tenth of a millisecond on 4000 draws)."""
    n = values.size
    positions = np.asarray(levels, dtype=np.float64) * (n - 1)
    below = np.floor(positions).astype(np.int64)
    above = np.minimum(below + 1, n - 1)
    ordered = np.partition(values, np.unique(np.concatenate((below, above))))
    low, high = ordered[below], ordered[above]
    result: list[float] = (low + (positions - below) * (high - low)).tolist()
    return result


def _log_s(
    space: StateSpace, alpha: NDArray[np.float64], beta: NDArray[np.float64]
) -> NDArray[np.float64]:
    """log S(alpha, beta) of rows 1..D (`models.exit.log_ruin_sum`); the chain's log-odds of
    a safe end add row 0's log(p3 / p2)."""
    return log_ruin_sum(chain_log_ratios(space, alpha, beta))


def _accidents_per_trip(
    log_odds: NDArray[np.float64], shares: NDArray[np.float64]
) -> NDArray[np.float64]:
    """sum_j s_j h_j with h_j = expit(-log-odds) (last axis: the items, or one column shared
    by all). inf + (-inf) arises only where the accident is unreachable (an override alpha =
    0) and p3 = 0 is drawn: h = 0 then, as in `exit_probabilities_from_zero`."""
    h = special.expit(-np.where(np.isnan(log_odds), np.inf, log_odds))
    return _weighted_items(h, shares)


def _weighted_items(h: NDArray[np.float64], shares: NDArray[np.float64]) -> NDArray[np.float64]:
    """sum_j s_j h_j over the last axis; one column stands for every item (a Beta p0)."""
    if h.shape[-1] == 1:
        per_trip: NDArray[np.float64] = h[..., 0] * shares.sum()
    else:
        per_trip = (h * shares).sum(axis=-1)
    return per_trip


def _entropy(seed: int | Sequence[int]) -> list[int]:
    """SeedSequence's entropy from an integer or a sequence of them, all >= 0."""
    if isinstance(seed, int | np.integer):
        values: list[object] = [seed]
    elif isinstance(seed, Sequence | np.ndarray) and not isinstance(seed, str):
        values = list(seed)
    else:
        raise InvalidParameterError("seed", seed, "must be an integer or a sequence of them")
    if not values or not all(
        isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 0
        for value in values
    ):
        raise InvalidParameterError("seed", seed, "must be one or more integers >= 0")
    return [int(value) for value in values]  # type: ignore[call-overload]
