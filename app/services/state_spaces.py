"""A state space in each of its forms: a request's config, its stored JSON, as shown."""

from __future__ import annotations

from typing import Any

from app.errors import LimitExceededError
from app.schemas.common import ResolvedStateSpace, StateSpaceConfig
from app.services.field_errors import fields_under
from models import StateSpace, StateSpaceTooLargeError


def space_from_config(config: StateSpaceConfig, *, max_intervals: int) -> StateSpace:
    """The state space of a request's config, with errors under `config`; a D over
    `max_intervals` is refused (`LimitExceededError` naming the setting that made D large)
    before anything of size D is built."""
    try:
        with fields_under("config"):
            return StateSpace.from_config(**config.model_dump(), max_intervals=max_intervals)
    except StateSpaceTooLargeError as exc:
        raise LimitExceededError(f"config.{exc.field}", max_intervals, f"config.{exc}") from exc


def space_to_json(space: StateSpace) -> dict[str, Any]:
    """The stored form of a state space."""
    return {
        "frame_period_s": space.frame_period_s,
        "detect_s": space.detect_s,
        "deadline_s": space.deadline_s,
        "n_intervals": space.n_intervals,
        "conflict_state": space.conflict_state,
    }


def space_from_json(data: dict[str, Any]) -> StateSpace:
    """A stored state space."""
    return StateSpace(**data)


def space_of(config: ResolvedStateSpace) -> StateSpace:
    """The StateSpace of a stored config."""
    return space_from_json(config.model_dump(exclude={"sigma_s"}))


def resolved(space: StateSpace) -> ResolvedStateSpace:
    """The state space as responses show it."""
    return ResolvedStateSpace(sigma_s=space.sigma_s, **space_to_json(space))
