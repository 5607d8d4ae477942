"""The golden table, pseudo mode: the baselines' scores on mini may not move."""

from __future__ import annotations

import pytest

from tests.golden import AGENTS, check


@pytest.mark.parametrize("agent", AGENTS)
def test_scores_match_the_golden_table(agent):
    check(agent, "pseudo")
