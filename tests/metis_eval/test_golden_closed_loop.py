"""The golden table, closed-loop mode: the baselines' scores on mini may not move."""

from __future__ import annotations

import pytest

from tests.golden import AGENTS, check

pytestmark = pytest.mark.slow  # started first (tests/conftest.py): long, or late in the order


@pytest.mark.parametrize("agent", AGENTS)
def test_scores_match_the_golden_table(agent):
    check(agent, "closed-loop")
