"""Random closed-loop episodes: the guarantee holds wherever its assumption does."""

import pytest

from safetrack.experiments.episodes import random_episode, safety_statistics


@pytest.mark.parametrize("kappa", [2.0, 0.0])
def test_no_covered_violation_no_nan_in_random_episodes(kappa):
    totals = safety_statistics(episodes=12, steps=10, kappa=kappa, first_seed=500)
    assert totals["steps"] == 120
    assert totals["safe_now"] > 0  # the assumption does hold in some steps
    assert totals["covered_violations"] == 0
    assert totals["nan"] == 0


def test_random_episodes_are_valid_and_seeded():
    a, b = random_episode(3, 5, 2.0), random_episode(3, 5, 2.0)
    assert a == b
    assert a.safety.margin_sigmas == 2.0 and a.steps == 5
