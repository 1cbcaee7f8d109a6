"""The risk model: the TTA Markov chain of Yu, "Risk Measurement, Risk Entropy, and Autonomous
Driving Risk Modeling", with every open point decided as in SPEC.md.

Pure numpy/scipy (and numba for two inner loops); no web or database code. One concept per
module, re-exported here:

* `states`        the TTA state space (eq. 6-7)
* `telemetry`     frames and their time-to-collision (eq. 1)
* `counts`        transition counts, the sufficient statistic (SPEC 5)
* `trip_counter`  counting trips whose frames come in chunks, interleaved (SPEC 5)
* `trip_records`  the records of suspended trips (`TripCounter.suspend` and `resume`)
* `counting`      counting whole trips
* `chain`         the transition matrix (eq. 10-11)
* `exit`          exit distribution h and exit time g (eq. 12-15)
* `fitting`       MLE of alpha, beta, p0(k), p3
* `credibility`   Beta priors, conjugate posteriors, the empirical-Bayes fleet prior (SPEC 9)
* `posterior`     what a quote needs from a vehicle's posterior: E[X], Var(X) and the band of
                  its accidents per trip over a traffic profile, overrides applied (SPEC 9)
* `entropy`       risk entropy (eq. 5)
* `premium`       frequency, compound Poisson moments, premium principles
* `simulate`      Monte Carlo trips of the chain
* `warmup`        loading the compiled kernels ahead of use

The compiled inner loops they call live in `_kernels`.
"""

from models.chain import (
    ROW_SUM_TOLERANCE,
    RiskChain,
    chain_bands,
    chain_log_ratios,
    validate_transition_matrix,
)
from models.counting import count_trip, count_trips
from models.counts import (
    DENSITY_SCALE,
    MAX_DENSITY_VEH_PER_KM,
    StateZeroObservations,
    TransitionCounts,
    density_key,
)
from models.credibility import (
    MAX_CONCENTRATION,
    MIN_UNITS,
    PARTS,
    BetaBinomialFit,
    BetaPrior,
    FleetPrior,
    FleetPriorFit,
    JacobiMatrix,
    PartCounts,
    VehiclePosterior,
    beta_binomial_log_likelihood,
    beta_jacobi,
    beta_quadrature,
    fit_beta_binomial,
    fit_fleet_prior,
    logit_beta_jacobi,
    logit_beta_quadrature,
    truncated_beta_jacobi,
)
from models.entropy import (
    RiskEntropy,
    empirical_risk_entropy,
    model_risk_entropy,
    occupancy_entropy,
)
from models.errors import (
    ConfigMismatchError,
    InvalidParameterError,
    InvalidTelemetryError,
    ModelError,
)
from models.exit import (
    ExitAnalysis,
    birth_death_exit_analysis,
    exit_analysis,
    exit_log_odds_from_zero,
    exit_probabilities_from_zero,
    log_ruin_sum,
)
from models.fitting import (
    CHI2_95,
    AlphaBetaFit,
    DirectionCounts,
    P0Model,
    ParameterEstimate,
    RiskFit,
    classify_transitions,
    fit_alpha_beta,
    fit_p0,
    fit_p3,
    fit_risk_model,
)
from models.posterior import (
    BAND_DRAWS,
    BAND_LEVELS,
    TARGET_RELATIVE_ERROR,
    LogisticP0,
    PosteriorBand,
    PosteriorFrequency,
    PosteriorMeanH0,
    PricingPosterior,
    QuadratureNodes,
    posterior_mean_h0,
)
from models.premium import (
    ClaimFrequency,
    LossMoments,
    PremiumBreakdown,
    PremiumPrinciple,
    TrafficExposure,
    claim_frequency,
    compound_poisson_moments,
    price,
    risk_premium,
)
from models.simulate import SimulatedTrips, simulate_trips
from models.states import (
    DEFAULT_CONFLICT_THRESHOLD_S,
    DEFAULT_DEADLINE_S,
    DEFAULT_DETECT_S,
    DEFAULT_FRAME_PERIOD_S,
    DEFAULT_SIGMA_S,
    StateSpace,
)
from models.telemetry import Telemetry, TTCSource, time_to_accident, time_to_collision
from models.trip_counter import SEGMENT_GAP_PERIODS, TripCounter, TripSummary
from models.warmup import warm_up

#: Version of the model's mathematics; quotes record it. Bump when any number can change.
MODEL_VERSION = "1.0.0"

__all__ = [
    "BAND_DRAWS",
    "BAND_LEVELS",
    "CHI2_95",
    "DEFAULT_CONFLICT_THRESHOLD_S",
    "DEFAULT_DEADLINE_S",
    "DEFAULT_DETECT_S",
    "DEFAULT_FRAME_PERIOD_S",
    "DEFAULT_SIGMA_S",
    "DENSITY_SCALE",
    "MAX_CONCENTRATION",
    "MAX_DENSITY_VEH_PER_KM",
    "MIN_UNITS",
    "MODEL_VERSION",
    "PARTS",
    "ROW_SUM_TOLERANCE",
    "SEGMENT_GAP_PERIODS",
    "TARGET_RELATIVE_ERROR",
    "AlphaBetaFit",
    "BetaBinomialFit",
    "BetaPrior",
    "ClaimFrequency",
    "ConfigMismatchError",
    "DirectionCounts",
    "ExitAnalysis",
    "FleetPrior",
    "FleetPriorFit",
    "InvalidParameterError",
    "InvalidTelemetryError",
    "JacobiMatrix",
    "LogisticP0",
    "LossMoments",
    "ModelError",
    "P0Model",
    "ParameterEstimate",
    "PartCounts",
    "PosteriorBand",
    "PosteriorFrequency",
    "PosteriorMeanH0",
    "PremiumBreakdown",
    "PremiumPrinciple",
    "PricingPosterior",
    "QuadratureNodes",
    "RiskChain",
    "RiskEntropy",
    "RiskFit",
    "SimulatedTrips",
    "StateSpace",
    "StateZeroObservations",
    "TTCSource",
    "Telemetry",
    "TrafficExposure",
    "TransitionCounts",
    "TripCounter",
    "TripSummary",
    "VehiclePosterior",
    "beta_binomial_log_likelihood",
    "beta_jacobi",
    "beta_quadrature",
    "birth_death_exit_analysis",
    "chain_bands",
    "chain_log_ratios",
    "claim_frequency",
    "classify_transitions",
    "compound_poisson_moments",
    "count_trip",
    "count_trips",
    "density_key",
    "empirical_risk_entropy",
    "exit_analysis",
    "exit_log_odds_from_zero",
    "exit_probabilities_from_zero",
    "fit_alpha_beta",
    "fit_beta_binomial",
    "fit_fleet_prior",
    "fit_p0",
    "fit_p3",
    "fit_risk_model",
    "log_ruin_sum",
    "logit_beta_jacobi",
    "logit_beta_quadrature",
    "model_risk_entropy",
    "occupancy_entropy",
    "posterior_mean_h0",
    "price",
    "risk_premium",
    "simulate_trips",
    "time_to_accident",
    "time_to_collision",
    "truncated_beta_jacobi",
    "validate_transition_matrix",
    "warm_up",
]
