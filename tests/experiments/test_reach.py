"""The reach bound: which readings L rounds a step can bring a robot, and the filter on
exactly those."""

import numpy as np
import pytest

from safetrack.config import Scenario, load_scenario
from safetrack.experiments.reach import Replay, reach_beliefs, reach_bound, reachable
from safetrack.sim.loop import run_scenario


@pytest.mark.parametrize("rounds", [1, 2])
def test_readings_spread_rounds_hops_a_step_along_a_chain(rounds):
    """Five robots 8 m apart in a line (radio range 10 m), standing still: robot j's
    readings of step s reach robot i by step t exactly when |i - j| <= rounds (t - s + 1)."""
    positions = np.stack([np.arange(5) * 8.0, np.zeros(5)], axis=1)
    known = reachable(np.broadcast_to(positions, (6, 5, 2)), 10.0, rounds)
    t, s, i, j = np.indices(known.shape)
    np.testing.assert_array_equal(known, (s <= t) & (np.abs(i - j) <= rounds * (t - s + 1)))


@pytest.fixture(scope="module")
def paper_run():
    """paper-n4m5: the four robots are in each other's radio range for the first 11 steps
    only, then spread."""
    return run_scenario(load_scenario("paper-n4m5", steps=24))


def test_robots_re_filter_each_step_as_if_from_scratch(paper_run):
    """A robot's belief, re-filtered from the oldest step whose readings just reached it,
    is the filter run from the prior on every reading it holds by then."""
    everyone, beliefs = reach_beliefs(paper_run, 1)
    known = reachable(paper_run.true_robots, paper_run.scenario.safety.comm_range, 1)
    replay = Replay(paper_run)
    late_news = 0
    for t in (14, 18, 24):
        for i in range(4):
            heard = known[t, : t + 1, i]
            late_news += int(np.any(heard[:t] != known[t - 1, :t, i]))
            expected = replay.filter(heard)[-1]
            np.testing.assert_allclose(beliefs[t][i].robot_cov, expected.robot_cov, atol=1e-12)
            np.testing.assert_allclose(beliefs[t][i].target_mean, expected.target_mean, atol=1e-12)
    assert late_news > 0  # some robot did hear old readings late, and re-filtered


def test_a_reach_of_the_whole_team_is_the_filter_on_every_reading(paper_run):
    """Rounds enough to cross the team each step: every robot's belief is the one on
    every reading, ratios 1; one round a step holds less, so target traces grow."""
    everyone, beliefs = reach_beliefs(paper_run, 4)
    for t, row in enumerate(beliefs):
        for belief in row:
            np.testing.assert_array_equal(belief.target_cov, everyone[t].target_cov)
    whole = reach_bound(paper_run, 4, slice(12, None))
    one = reach_bound(paper_run, 1, slice(12, None))
    assert whole["trace_targets_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert whole["sq_err_robots_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert one["trace_targets_ratio"] > 1.1


def test_a_reading_weighs_in_the_bound_what_it_weighs_in_the_filter_on_every_reading():
    """model.observer_correlation: bounded. A reading's observer term counts every robot
    that read its target in the step, also when the bound filters it without the others'
    readings: robot 0's readings alone update as they would with the step's reader count
    given, and not as the filter counting only robot 0 (which would trust them more)."""
    from safetrack.experiments.reach import _masked

    scenario = load_scenario("paper-n4m5", steps=2)
    update = {"observer_uncertainty": True, "observer_correlation": "bounded"}
    scenario = scenario.model_copy(update={"model": scenario.model.model_copy(update=update)})
    replay = Replay(run_scenario(scenario))
    alone = np.eye(4, dtype=bool)[0]
    z = replay.z[0]
    readers = z.targets_valid.sum(axis=0)
    assert readers.max() > 1  # the premise: targets read by several robots
    belief = replay.step(replay.prior, 0, alone)
    expected = replay.estimator.update(replay.prior, _masked(z, alone), readers)
    np.testing.assert_allclose(belief.target_cov, expected.target_cov, rtol=1e-12)
    trusting = replay.estimator.update(replay.prior, _masked(z, alone))
    assert np.trace(trusting.target_cov.sum(axis=0)) < 0.99 * np.trace(
        belief.target_cov.sum(axis=0)
    )


def test_the_bound_refuses_gps_events():
    data = load_scenario("paper-n4m5", steps=3).model_dump(mode="json")
    data["gps"]["outages"] = [{"robots": [0], "from": 1, "to": 2}]
    scenario = Scenario.model_validate(data)
    with pytest.raises(ValueError, match="GPS events"):
        reach_bound(run_scenario(scenario), 1, slice(0, None))
