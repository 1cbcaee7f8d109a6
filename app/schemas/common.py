"""Shared pieces of the contract: the state-space config, problems, pages."""

from __future__ import annotations

import math
import re
from typing import Annotated, Generic, TypeVar, get_args

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from models import (
    DEFAULT_CONFLICT_THRESHOLD_S,
    DEFAULT_DEADLINE_S,
    DEFAULT_DETECT_S,
    DEFAULT_FRAME_PERIOD_S,
    MAX_DENSITY_VEH_PER_KM,
    Family,
)

#: What a client-chosen identifier (vehicle, trip, upload) is: 1 to 128 of A-Z a-z 0-9 . _ : -,
#: not only dots (a path segment "." or ".." is normalised away by clients and proxies, so such
#: a vehicle could not be reached). The one rule: the schemas, the paths and batch logs use it.
IDENTIFIER_MAX_LENGTH = 128
IDENTIFIER_PATTERN = r"^[A-Za-z0-9._:\-]*[A-Za-z0-9_:\-][A-Za-z0-9._:\-]*$"
IDENTIFIER_RULE = "1 to 128 of A-Z a-z 0-9 . _ : -, not only dots"
#: The rule before ids made only of dots were refused: a vehicle stored under such an id is
#: still read (its profile, profiles and quotes) under it, though nothing new is accepted.
STORED_IDENTIFIER_PATTERN = r"^[A-Za-z0-9._:\-]+$"
_IDENTIFIER = re.compile(IDENTIFIER_PATTERN)


def is_identifier(text: str) -> bool:
    """Whether `text` is an identifier (`IDENTIFIER_PATTERN`, at most 128 characters)."""
    return len(text) <= IDENTIFIER_MAX_LENGTH and _IDENTIFIER.match(text) is not None


Identifier = Annotated[
    str,
    StringConstraints(min_length=1, max_length=IDENTIFIER_MAX_LENGTH, pattern=IDENTIFIER_PATTERN),
]
"""Client-chosen identifiers (vehicle, trip, upload): `IDENTIFIER_RULE`."""

StoredIdentifier = Annotated[
    str,
    StringConstraints(
        min_length=1, max_length=IDENTIFIER_MAX_LENGTH, pattern=STORED_IDENTIFIER_PATTERN
    ),
]
"""An identifier that names something already stored: new ones are `Identifier`s, old ones
made only of dots are still found (`STORED_IDENTIFIER_PATTERN`)."""

Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]

#: Largest count accepted in one upload: exact in float64 and far from int64 overflow.
MAX_COUNT = 2**53

Count = Annotated[int, Field(ge=0, le=MAX_COUNT)]

Density = Annotated[float, Field(ge=0.0, le=MAX_DENSITY_VEH_PER_KM, allow_inf_nan=False)]
"""A traffic density, veh/km."""


ModelFamily = Family
"""A model family (`models.families`, docs/model.md, section 14): `paper`, alpha and beta shared by
all conflict rows, or `per_state`, alpha_i and beta_i per row shrunk toward the shared estimate."""
MODEL_FAMILIES: tuple[ModelFamily, ...] = get_args(Family)


def finite_or_none(value: float) -> float | None:
    """JSON has no inf or NaN: they become null (with a flag beside them in the contract)."""
    return float(value) if math.isfinite(value) else None


class Strict(BaseModel):
    """Unknown fields are errors: a misspelt option must not be silently ignored."""

    model_config = ConfigDict(extra="forbid")


class StateSpaceConfig(Strict):
    """The TTA state space (eq. 6-7 of the paper); every field has the paper's default."""

    frame_period_s: float = Field(
        DEFAULT_FRAME_PERIOD_S,
        gt=0,
        allow_inf_nan=False,
        description="Frame period delta, seconds (the paper: 1/15 s, 15 frames per second).",
    )
    detect_s: float = Field(
        DEFAULT_DETECT_S,
        gt=0,
        allow_inf_nan=False,
        description="Thrd_detect, seconds: TTA <= -detect_s is free driving (state 0).",
    )
    deadline_s: float = Field(
        DEFAULT_DEADLINE_S,
        gt=0,
        allow_inf_nan=False,
        description="Thrd_deadline, seconds: TTA > -deadline_s is the crash state D+1.",
    )
    n_intervals: int | None = Field(
        None,
        ge=1,
        description="D, the number of risk states between detect and deadline. "
        "Give this or sigma_s; with neither, sigma_s = 0.2 s.",
    )
    sigma_s: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="Interval width sigma, seconds; (detect_s - deadline_s) / sigma_s must be "
        "a whole number.",
    )
    conflict_state: int | None = Field(
        None,
        ge=1,
        description="The conflict state c (1..D). Give this or conflict_threshold_s.",
    )
    conflict_threshold_s: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="TTC threshold of the conflict state, seconds: c is the state whose "
        f"interval holds TTA = -threshold. Default {DEFAULT_CONFLICT_THRESHOLD_S} s.",
    )


class ResolvedStateSpace(BaseModel):
    """A state space with every derived setting filled in."""

    frame_period_s: float = Field(description="Frame period delta, seconds.")
    detect_s: float = Field(description="Thrd_detect, seconds.")
    deadline_s: float = Field(description="Thrd_deadline, seconds.")
    n_intervals: int = Field(description="D, the number of risk states 1..D.")
    sigma_s: float = Field(description="Interval width, seconds.")
    conflict_state: int = Field(description="The conflict state c.")


class FieldProblem(BaseModel):
    """One thing wrong with a request."""

    field: str = Field(description="Dotted path of the offending field, e.g. frames.x_lead_m.")
    pointer: str = Field(description="JSON pointer to it in the request body.")
    detail: str = Field(description="What is wrong.")
    index: int | None = Field(None, description="Frame index, for telemetry columns.")


class Problem(BaseModel):
    """An RFC 9457 problem document (media type application/problem+json)."""

    type: str = Field(description="URI identifying the kind of problem.")
    title: str = Field(description="Short summary of the kind of problem.")
    status: int = Field(description="HTTP status code.")
    detail: str = Field(description="What went wrong with this request.")
    instance: str = Field(description="The request path.")
    errors: list[FieldProblem] = Field(
        default_factory=list, description="The offending fields, when there are any."
    )


ItemT = TypeVar("ItemT")


class Page(BaseModel, Generic[ItemT]):
    """One page of a list, newest first."""

    items: list[ItemT] = Field(description="This page's items.")
    next_cursor: str | None = Field(
        description="Pass as `cursor` to get the next page; null on the last page."
    )
