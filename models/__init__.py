"""The risk model: the TTA Markov chain of Yu, "Risk Measurement, Risk Entropy, and Autonomous
Driving Risk Modeling", with every open point decided as docs/model.md records.

Pure numpy/scipy (numba for two inner loops, statsmodels for calibration's Poisson GLM); no
web or database code. Not scipy.stats, whose import costs a service 20 MB: its chi-square and
normal functions are scipy.special's (`chdtrc`, `gammaincinv`, `ndtri`), which it calls. One
concept per module, re-exported here:

* `states`        the TTA state space (eq. 6-7)
* `telemetry`     frames and their time-to-collision (eq. 1)
* `counts`        transition counts, the sufficient statistic (docs/model.md, section 3)
* `trip_counter`  counting trips whose frames come in chunks, interleaved
* `trip_records`  the records of suspended trips (`TripCounter.suspend` and `resume`)
* `counting`      counting whole trips
* `chain`         the transition matrix (eq. 10-11)
* `exit`          exit distribution h and exit time g (eq. 12-15)
* `sensitivity`   elasticities of h(0) in alpha, beta, p0, p3
* `fitting`       MLE of alpha, beta, p0(k), p3
* `families`      the `paper` and `per_state` families of rows 1..D: per-row fit, shrinkage,
                  its empirical-Bayes strength, LR test and BIC
* `goodness_of_fit` the G-test of the paper's chain against the saturated rows, and the
                  drift test between a vehicle's older and newer trips
* `trip_history`  a vehicle's trips in bounded space: totals, between-trip moments of each
                  part, and the drift test's checkpoints
* `credibility`   Beta priors, conjugate posteriors, the empirical-Bayes fleet prior
* `calibration`   kappa (and b) from claims, validation, cross-validation, severity
* `posterior`     what a quote needs from a vehicle's posterior: E[X], Var(X) and the band of
                  its accidents per trip over a traffic profile, overrides applied
* `entropy`       risk entropy (eq. 5)
* `premium`       frequency, compound Poisson moments, premium principles
* `simulate`      Monte Carlo trips of the chain
* `warmup`        loading the compiled kernels ahead of use

The compiled inner loops they call live in `_kernels`.
"""

from models.calibration import Calibration, CalibrationModel, calibrate
from models.chain import (
    ROW_SUM_TOLERANCE,
    RiskChain,
    chain_bands,
    chain_log_ratios,
    row0_probabilities,
    validate_transition_matrix,
)
from models.claim_models import (
    BaselineFit,
    ElasticFit,
    ProportionalFit,
    fit_baseline,
    fit_elastic,
    fit_proportional,
    poisson_deviance,
)
from models.claim_rows import ExclusionReason, RowSplit, split_claim_rows
from models.claims_validation import (
    Validation,
    ValidationGroup,
    claims_validation,
    ordered_lorenz_gini,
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
    PartCounts,
    VehiclePosterior,
    beta_binomial_log_likelihood,
    fit_beta_binomial,
    fit_fleet_prior,
    product_median,
    trip_part_counts,
)
from models.cross_validation import (
    DEFAULT_FOLD_SEED,
    DEFAULT_FOLDS,
    CrossValidation,
    cross_validate,
    cross_validation_folds,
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
    StateSpaceTooLargeError,
)
from models.exit import (
    ExitAnalysis,
    birth_death_exit_analysis,
    exit_analysis,
    exit_log_odds_from_zero,
    exit_probabilities_from_zero,
    log_ruin_sum,
)
from models.families import (
    Family,
    FamilyComparison,
    FamilyFit,
    PerStateEstimate,
    PerStateStrength,
    RowShrinkage,
    StrengthFit,
    compare_families,
    fit_per_state,
    fit_per_state_strength,
    per_state_bands,
    per_state_exit,
    per_state_log_ratios,
    row_counts,
    shrink_per_state,
)
from models.fitting import (
    CHI2_95,
    AlphaBetaFit,
    DirectionCounts,
    P0Model,
    ParameterEstimate,
    RiskFit,
    RowCounts,
    classify_rows,
    classify_transitions,
    classify_trips,
    fit_alpha_beta,
    fit_p0,
    fit_p3,
    fit_risk_model,
    gamma_share_mle,
)
from models.goodness_of_fit import (
    DEFAULT_BOOTSTRAP,
    GoodnessOfFit,
    Homogeneity,
    RowFit,
    TripHalves,
    bootstrap_g_statistics,
    direction_cells,
    goodness_of_fit,
    homogeneity_test,
    older_half_threshold,
    split_halves,
    transitions_out_of_rows,
)
from models.posterior import (
    BAND_DRAWS,
    BAND_LEVELS,
    MAX_RULE_POINTS,
    TARGET_RELATIVE_ERROR,
    LogisticP0,
    PosteriorBand,
    PosteriorFrequency,
    PricingPosterior,
    QuadratureNodes,
)
from models.premium import (
    SECONDS_PER_HOUR,
    SHARE_TOLERANCE,
    ClaimFrequency,
    LossMoments,
    PremiumBreakdown,
    PremiumPrinciple,
    TrafficExposure,
    calibrated_claim_frequency,
    claim_frequency,
    compound_poisson_moments,
    price,
    risk_premium,
    to_money,
    trips_from_hours,
)
from models.quadrature import (
    JacobiMatrix,
    beta_jacobi,
    beta_quadrature,
    logit_beta_jacobi,
    logit_beta_quadrature,
    truncated_beta_jacobi,
)
from models.sensitivity import (
    H0Elasticities,
    H0ElasticitiesOverP0,
    h0_elasticities,
    h0_elasticities_over_p0,
)
from models.severity import SeverityFit, fit_severity
from models.simulate import SimulatedTrips, simulate_band_trips, simulate_trips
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
from models.trip_history import Checkpoint, PartMoments, TripHistory, grid_index, halves_at
from models.warmup import warm_up

#: Version of the model's mathematics; quotes record it. Bump when any number can change.
MODEL_VERSION = "1.1.0"

__all__ = [
    "BAND_DRAWS",
    "BAND_LEVELS",
    "CHI2_95",
    "DEFAULT_BOOTSTRAP",
    "DEFAULT_CONFLICT_THRESHOLD_S",
    "DEFAULT_DEADLINE_S",
    "DEFAULT_DETECT_S",
    "DEFAULT_FOLDS",
    "DEFAULT_FOLD_SEED",
    "DEFAULT_FRAME_PERIOD_S",
    "DEFAULT_SIGMA_S",
    "DENSITY_SCALE",
    "MAX_CONCENTRATION",
    "MAX_DENSITY_VEH_PER_KM",
    "MAX_RULE_POINTS",
    "MIN_UNITS",
    "MODEL_VERSION",
    "PARTS",
    "ROW_SUM_TOLERANCE",
    "SECONDS_PER_HOUR",
    "SEGMENT_GAP_PERIODS",
    "SHARE_TOLERANCE",
    "TARGET_RELATIVE_ERROR",
    "AlphaBetaFit",
    "BaselineFit",
    "BetaBinomialFit",
    "BetaPrior",
    "Calibration",
    "CalibrationModel",
    "Checkpoint",
    "ClaimFrequency",
    "ConfigMismatchError",
    "CrossValidation",
    "DirectionCounts",
    "ElasticFit",
    "ExclusionReason",
    "ExitAnalysis",
    "Family",
    "FamilyComparison",
    "FamilyFit",
    "FleetPrior",
    "FleetPriorFit",
    "GoodnessOfFit",
    "H0Elasticities",
    "H0ElasticitiesOverP0",
    "Homogeneity",
    "InvalidParameterError",
    "InvalidTelemetryError",
    "JacobiMatrix",
    "LogisticP0",
    "LossMoments",
    "ModelError",
    "P0Model",
    "ParameterEstimate",
    "PartCounts",
    "PartMoments",
    "PerStateEstimate",
    "PerStateStrength",
    "PosteriorBand",
    "PosteriorFrequency",
    "PremiumBreakdown",
    "PremiumPrinciple",
    "PricingPosterior",
    "ProportionalFit",
    "QuadratureNodes",
    "RiskChain",
    "RiskEntropy",
    "RiskFit",
    "RowCounts",
    "RowFit",
    "RowShrinkage",
    "RowSplit",
    "SeverityFit",
    "SimulatedTrips",
    "StateSpace",
    "StateSpaceTooLargeError",
    "StateZeroObservations",
    "StrengthFit",
    "TTCSource",
    "Telemetry",
    "TrafficExposure",
    "TransitionCounts",
    "TripCounter",
    "TripHalves",
    "TripHistory",
    "TripSummary",
    "Validation",
    "ValidationGroup",
    "VehiclePosterior",
    "beta_binomial_log_likelihood",
    "beta_jacobi",
    "beta_quadrature",
    "birth_death_exit_analysis",
    "bootstrap_g_statistics",
    "calibrate",
    "calibrated_claim_frequency",
    "chain_bands",
    "chain_log_ratios",
    "claim_frequency",
    "claims_validation",
    "classify_rows",
    "classify_transitions",
    "classify_trips",
    "compare_families",
    "compound_poisson_moments",
    "count_trip",
    "count_trips",
    "cross_validate",
    "cross_validation_folds",
    "density_key",
    "direction_cells",
    "empirical_risk_entropy",
    "exit_analysis",
    "exit_log_odds_from_zero",
    "exit_probabilities_from_zero",
    "fit_alpha_beta",
    "fit_baseline",
    "fit_beta_binomial",
    "fit_elastic",
    "fit_fleet_prior",
    "fit_p0",
    "fit_p3",
    "fit_per_state",
    "fit_per_state_strength",
    "fit_proportional",
    "fit_risk_model",
    "fit_severity",
    "gamma_share_mle",
    "goodness_of_fit",
    "grid_index",
    "h0_elasticities",
    "h0_elasticities_over_p0",
    "halves_at",
    "homogeneity_test",
    "log_ruin_sum",
    "logit_beta_jacobi",
    "logit_beta_quadrature",
    "model_risk_entropy",
    "occupancy_entropy",
    "older_half_threshold",
    "ordered_lorenz_gini",
    "per_state_bands",
    "per_state_exit",
    "per_state_log_ratios",
    "poisson_deviance",
    "price",
    "product_median",
    "risk_premium",
    "row0_probabilities",
    "row_counts",
    "shrink_per_state",
    "simulate_band_trips",
    "simulate_trips",
    "split_claim_rows",
    "split_halves",
    "time_to_accident",
    "time_to_collision",
    "to_money",
    "transitions_out_of_rows",
    "trip_part_counts",
    "trips_from_hours",
    "truncated_beta_jacobi",
    "validate_transition_matrix",
    "warm_up",
]
