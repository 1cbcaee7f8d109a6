"""The seeded check fleets (models.check_fleets): reproducible, sized as asked, with each
vehicle's truth its exact h0."""

from __future__ import annotations

import numpy as np
import pytest

from models import RiskChain, exit_analysis
from models.check_fleets import FLEET_LAWS, P0, check_fleet
from models.errors import InvalidParameterError


@pytest.mark.parametrize("law", FLEET_LAWS)
def test_a_fleet_is_reproducible_and_its_truth_exact(law: str) -> None:
    first = check_fleet(law, 2, thin=10, thick=4)  # type: ignore[arg-type]
    again = check_fleet(law, 2, thin=10, thick=4)  # type: ignore[arg-type]
    assert np.array_equal(first.h0, again.h0)
    pairs = zip(first.counts, again.counts, strict=True)
    assert all(np.array_equal(a.matrix, b.matrix) for a, b in pairs)
    assert first.thin.sum() == 10
    assert np.all(first.trips[~first.thin] >= 20)
    assert [c.n_trips for c in first.counts] == first.trips.tolist()
    space = first.counts[0].space
    chain = RiskChain.from_parameters(
        space, alpha=first.alpha[0], beta=first.beta[0], p0=P0, p3=first.p3[0]
    )
    assert first.h0[0] == exit_analysis(chain).h0


def test_an_unknown_law_is_refused() -> None:
    with pytest.raises(InvalidParameterError, match="law"):
        check_fleet("gaussian", 1, thin=1, thick=1)  # type: ignore[arg-type]
