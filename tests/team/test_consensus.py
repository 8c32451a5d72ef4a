"""Consensus on information (reference 7.4): no reading counted twice, within reach every
reading once, consistent beliefs against the centralized filter and the reach bound, the
horizon's marginals, and the safety rules under consensus; team-n20m20-range end to end."""

import dataclasses

import numpy as np
import pytest
from problems import n20, random_spd

from safetrack.config import Scenario, load_scenario
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.team import consensus
from safetrack.team.launch import run_team

NOVEL = ("novel_robots", "novel_robots_vector", "novel_targets", "novel_targets_vector")


def random_state(rng, robot, n=3, m=2):
    """A consistent-looking local state: SPD priors, PSD novel information."""

    def spd(k, scale=1.0):
        a = rng.standard_normal((k, k))
        return scale * (np.eye(k) + a @ a.T / k)

    def psd(k):
        a = rng.standard_normal((k, 1))
        return a @ a.T

    return consensus.InformationState(
        spd(2 * n),
        rng.standard_normal(2 * n),
        psd(2 * n),
        rng.standard_normal(2 * n),
        np.stack([spd(2, 0.1) for _ in range(m)]),
        rng.standard_normal((m, 2)),
        np.stack([psd(2) for _ in range(m)]),
        rng.standard_normal((m, 2)),
        np.zeros((n, 2, 2)),  # no GPS fix kept apart
        np.zeros((n, 2)),
        {robot: 1.0},
        tuple(range(n)),
        tuple(range(m)),
    )


def test_metropolis_weights_are_convex():
    for degree, others in ((0, []), (1, [1]), (3, [1, 5, 2]), (2, [0, 0])):
        own, weights = consensus.metropolis(degree, others)
        assert 0 < own <= 1 and all(w > 0 for w in weights)
        assert own + sum(weights) == pytest.approx(1.0)


@pytest.mark.parametrize("priors", ["information", "metropolis", "determinant"])
def test_one_round_on_a_complete_graph_counts_every_reading_once(priors):
    """Three robots that all hear each other, with the same prior: the first round sums
    the novel pairs (weights 1 each, omega = 1), and the fused information is the prior
    plus every robot's novel information exactly once: the centralized update."""
    rng = np.random.default_rng(1)
    states = [random_state(rng, r) for r in range(3)]
    same_prior = {name: getattr(states[0], name) for name in consensus.InformationState.ARRAYS}
    states = [
        consensus.InformationState(
            **{**same_prior, **{k: getattr(s, k) for k in NOVEL}},
            weights=s.weights,
            robots=s.robots,
            targets=s.targets,
        )
        for s in states
    ]
    fused = consensus.average(states[0], [(s, 2) for s in states[1:]], 2, priors)
    assert fused.weights == {0: 1.0, 1: 1.0, 2: 1.0}
    belief = consensus.fused_belief(fused)
    information = same_prior["prior_robots"] + sum(s.novel_robots for s in states)
    vector = same_prior["prior_robots_vector"] + sum(s.novel_robots_vector for s in states)
    np.testing.assert_allclose(np.linalg.inv(belief.robot_cov), information, rtol=1e-10)
    np.testing.assert_allclose(
        belief.robot_mean.ravel(), np.linalg.solve(information, vector), rtol=1e-10
    )
    targets = same_prior["prior_targets"] + sum(s.novel_targets for s in states)
    np.testing.assert_allclose(np.linalg.inv(belief.target_cov), targets, rtol=1e-10)


def test_determinant_weights_are_the_optimum_of_covariance_intersection():
    """Newton's weights against SciPy's SLSQP started from every vertex and the centre, on
    random stacks of information matrices (d = 2, 4, 8; up to 6 pairs, some missing):
    on the simplex, zero where a pair is missing, and no smaller log det than SLSQP's."""
    from scipy.optimize import minimize

    from safetrack.team.consensus import determinant_weights

    rng = np.random.default_rng(1)
    for _ in range(60):
        k, m, d = rng.integers(1, 7), rng.integers(1, 4), rng.choice([2, 4, 8])
        a = rng.normal(size=(k, m, d, d)) * rng.uniform(0.1, 3.0, size=(k, m, 1, 1))
        omegas = a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(d)
        held = rng.uniform(size=(k, m)) < 0.8
        held[0] = True
        w = determinant_weights(omegas, held * rng.uniform(0.1, 1.0, size=(k, m)))
        np.testing.assert_allclose(w.sum(axis=0), 1.0, rtol=1e-12)
        assert (w >= 0).all() and (w[~held] == 0).all()
        for col in range(m):
            rows = np.flatnonzero(held[:, col])

            def cost(x, stack=omegas[rows, col]):
                return -np.linalg.slogdet(np.einsum("k,kij->ij", x, stack))[1]

            starts = [np.full(rows.size, 1.0 / rows.size)]
            starts += [0.9 * np.eye(rows.size)[j] + 0.1 / rows.size for j in range(rows.size)]
            best = min(
                minimize(
                    cost,
                    x0,
                    bounds=[(0.0, 1.0)] * rows.size,
                    constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1.0}],
                    method="SLSQP",
                    options={"ftol": 1e-14, "maxiter": 500},
                ).fun
                for x0 in starts
            )
            assert cost(w[rows, col]) <= best + 1e-6


def chain_rounds(states: list, rounds: int) -> list:
    """``rounds`` consensus rounds on the chain 0 - 1 - ... - (n - 1)."""
    n = len(states)
    neighbours = {i: [j for j in (i - 1, i + 1) if 0 <= j < n] for i in range(n)}
    degrees = [len(neighbours[i]) for i in range(n)]
    for _ in range(rounds):
        states = [
            consensus.average(
                states[i], [(states[j], degrees[j]) for j in neighbours[i]], degrees[i]
            )
            for i in range(n)
        ]
    return states


def test_rounds_on_a_chain_never_count_a_reading_twice():
    """A chain 0 - 1 - 2 - 3 - 4, L rounds: the first round sums each robot's
    neighbourhood (weight 1 for itself and its neighbours, none for the others), later
    rounds average it (Metropolis weights are doubly stochastic: robot j's weights over
    the team still sum to its neighbourhood's size); omega times each robot's weight is
    at most 1 everywhere (exactly 1 for the most weighted), and alone a robot keeps its
    own update."""
    rng = np.random.default_rng(2)
    n = 5
    states = [random_state(rng, r) for r in range(n)]
    first = chain_rounds(states, 1)
    for i, state in enumerate(first):
        assert state.weights == {j: 1.0 for j in (i - 1, i, i + 1) if 0 <= j < n}
        novel = sum(states[j].novel_robots for j in state.weights)
        np.testing.assert_allclose(state.novel_robots, novel, rtol=1e-12)
    states = chain_rounds(states, 4)
    for state in states:
        omega = 1 / max(state.weights.values())
        assert max(omega * w for w in state.weights.values()) == pytest.approx(1.0)
        assert all(omega * w <= 1 + 1e-12 for w in state.weights.values())
    for j in range(n):
        size = 3 if 0 < j < n - 1 else 2
        assert sum(s.weights.get(j, 0.0) for s in states) == pytest.approx(size)
    alone = random_state(rng, 0)
    belief = consensus.fused_belief(consensus.average(alone, [], 0))
    np.testing.assert_allclose(
        np.linalg.inv(belief.robot_cov), alone.prior_robots + alone.novel_robots, rtol=1e-10
    )


def packed_rounds(states: list, edges, rounds: int, packed: bool = True) -> list:
    """``rounds`` packed consensus rounds on the graph of ``edges`` (the raw states are
    the first ones, with per-target weights as the node gives them; ``packed=False``:
    averaged)."""
    n = len(states)
    if packed:
        states = [
            dataclasses.replace(
                s, target_weights={i: np.ones(len(s.targets))}, observed={i: s.targets}
            )
            for i, s in enumerate(states)
        ]
    neighbours = {i: sorted({j for e in edges for j in e if i in e} - {i}) for i in range(n)}
    raw, degrees = states, [len(neighbours[i]) for i in range(n)]
    for _ in range(rounds):
        states = [
            consensus.average(
                states[i],
                [(states[j], degrees[j]) for j in neighbours[i]],
                degrees[i],
                raw=raw[i] if packed else None,
            )
            for i in range(n)
        ]
    return states


def test_packed_rounds_count_every_reading_within_reach_once():
    """consensus_novel: packed. On the chain 0 - 1 - 2 - 3 - 4 after L rounds robot i
    holds exactly the sum of the novel pairs of the robots within L hops (weight 1 each,
    none beyond), as relaying them would; on the 4-cycle 0 - 1 - 2 - 3 - 0 after two
    rounds every robot counts all four once (halves of overlapping sums), where the
    Metropolis average counts the opposite robot at 2/3."""
    rng = np.random.default_rng(4)
    chain = [random_state(rng, r, n=5) for r in range(5)]
    for rounds in (2, 3):
        for i, state in enumerate(packed_rounds(chain, [(k, k + 1) for k in range(4)], rounds)):
            reach = [j for j in range(5) if abs(i - j) <= rounds]
            assert state.weights == pytest.approx({j: 1.0 for j in reach}, abs=1e-9)
            for name in NOVEL:
                expected = sum(getattr(chain[j], name) for j in reach)
                np.testing.assert_allclose(getattr(state, name), expected, atol=1e-9)
    cycle = [random_state(rng, r, n=4) for r in range(4)]
    edges = [(0, 1), (1, 2), (2, 3), (3, 0)]
    for state in packed_rounds(cycle, edges, 2):
        omega = 1 / max(state.weights.values())
        assert {j: omega * w for j, w in state.weights.items()} == pytest.approx(
            dict.fromkeys(range(4), 1.0), abs=1e-9
        )
    for i, state in enumerate(packed_rounds(cycle, edges, 2, packed=False)):
        opposite = (i + 2) % 4
        assert state.weights[opposite] / max(state.weights.values()) == pytest.approx(2 / 3)


def test_filtering_last_step_again_adds_one_hop_of_its_readings_each_counted_once():
    """team.consensus_lag: on the chain 0 - 1 - 2 - 3 - 4 after one packed round robot i
    holds its neighbours' readings; repacking that step's final states with its
    neighbours' (``repack``) gives the readings of the robots within two hops, weight 1
    each and exactly their sum, as two rounds would have. The prior pairs stay the
    robot's own unless asked to be averaged, and then are the round's average."""
    rng = np.random.default_rng(7)
    chain = [random_state(rng, r, n=5) for r in range(5)]
    edges = [(k, k + 1) for k in range(4)]
    raw = packed_rounds(chain, edges, 0)
    final = packed_rounds(chain, edges, 1)
    degrees = [1, 2, 2, 2, 1]
    for i in range(5):
        neighbours = [(final[j], degrees[j]) for j in (i - 1, i + 1) if 0 <= j < 5]
        again = consensus.repack(final[i], raw[i], neighbours, priors=None)
        reach = [j for j in range(5) if abs(i - j) <= 2]
        assert again.weights == pytest.approx({j: 1.0 for j in reach}, abs=1e-9)
        for name in NOVEL:
            expected = sum(getattr(chain[j], name) for j in reach)
            np.testing.assert_allclose(getattr(again, name), expected, atol=1e-9)
        np.testing.assert_array_equal(again.prior_targets, final[i].prior_targets)
        averaged = consensus.repack(final[i], raw[i], neighbours, priors="metropolis")
        expected = consensus.average(final[i], neighbours, len(neighbours), "metropolis")
        np.testing.assert_allclose(averaged.prior_robots, expected.prior_robots, rtol=1e-12)
        np.testing.assert_allclose(averaged.prior_targets, expected.prior_targets, rtol=1e-12)


def test_packed_consensus_on_the_paper_settings_is_about_the_centralized_filter():
    """paper-n4m5 and paper-n6m5 with the paper's radio range, L = 3, seeds 0-1,
    observer_uncertainty on both sides: target errors and traces within 1.3x of the
    centralized filter's, robots' within 1.1x, and target NEES within 0.3 of the
    centralized filter's own."""
    from safetrack.experiments.accuracy import accuracy, with_team
    from safetrack.sim.loop import run_scenario

    for name in ("paper-n4m5", "paper-n6m5"):
        ratios, nees = [], []
        for seed in range(2):
            scenario = load_scenario(name).model_copy(update={"seed": seed})
            model = scenario.model.model_copy(update={"observer_uncertainty": True})
            scenario = with_team(scenario.model_copy(update={"model": model}), planning="parallel")
            central = accuracy(run_scenario(scenario))
            team = with_team(
                scenario, estimation="consensus", consensus_rounds=3, consensus_novel="packed"
            )
            result = accuracy(run_team(team))
            ratios.append({k: result[k] / central[k] for k in central if not k.startswith("nees")})
            nees.append(result["nees_targets"] - central["nees_targets"])
        mean = {k: np.mean([r[k] for r in ratios]) for k in ratios[0]}
        assert mean["sq_err_targets"] < 1.3 and mean["trace_targets"] < 1.3, (name, mean)
        assert mean["sq_err_robots"] < 1.1 and mean["trace_robots"] < 1.1, (name, mean)
        assert np.mean(nees) < 0.3, (name, nees)


def test_bounded_observer_correlation_makes_consensus_on_paper_n6m5_consistent():
    """paper-n6m5, L = 3, seeds 0-1: with the observer terms taken as independent the
    centralized filter is overconfident about targets, and consensus with it (NEES per
    dimension above 1.5); bounded (each robot counting the robots that may read its
    targets, ``likely_readers``) both are consistent, consensus within 1.3x of the
    centralized filter's errors and traces."""
    from safetrack.experiments.accuracy import accuracy, with_team
    from safetrack.sim.loop import run_scenario

    nees = {}
    for correlation in ("independent", "bounded"):
        rows = []
        for seed in range(2):
            scenario = load_scenario("paper-n6m5").model_copy(update={"seed": seed})
            update = {"observer_uncertainty": True, "observer_correlation": correlation}
            model = scenario.model.model_copy(update=update)
            scenario = with_team(scenario.model_copy(update={"model": model}), planning="parallel")
            central = accuracy(run_scenario(scenario))
            team = accuracy(run_team(with_team(scenario, estimation="consensus")))
            rows.append((central, team))
        nees[correlation] = [np.mean([row[k]["nees_targets"] for row in rows]) for k in (0, 1)]
        if correlation == "bounded":
            for key in ("sq_err_targets", "trace_targets"):
                ratio = np.mean([team[key] / central[key] for central, team in rows])
                assert ratio < 1.3, (key, ratio)
    assert min(nees["independent"]) > 1.5, nees
    assert max(nees["bounded"]) <= 1.5, nees


def test_filtering_past_steps_again_brings_one_round_a_step_to_the_reach_bound():
    """paper-n4m5 (the robots spread into a chain of three hops), observer noise, L = 1:
    with ``team.consensus_lag`` 1 the robots' and targets' traces are within 4 % of the
    reach bound's, where without it they are 8 % and more above it: every reading reaches
    one hop farther before priors are intersected."""
    from safetrack.experiments.accuracy import accuracy, late_steps, with_team
    from safetrack.experiments.reach import reach_bound

    scenario = load_scenario("paper-n4m5")
    model = scenario.model.model_copy(update={"observer_uncertainty": True})
    scenario = with_team(
        scenario.model_copy(update={"model": model}), planning="parallel", estimation="consensus"
    )
    above = {}
    for lag in (0, 1):
        result = run_team(with_team(scenario, consensus_rounds=1, consensus_lag=lag))
        row = accuracy(result)
        bound = reach_bound(result, 1, late_steps(len(result.metrics)))
        above[lag] = [
            row[key] / (bound[key] / bound[key + "_ratio"]) / bound[key + "_ratio"]
            for key in ("trace_robots", "trace_targets")
        ]
    assert max(above[1]) < 1.04, above
    assert min(above[0]) > 1.08, above


@pytest.mark.parametrize("lag", [0, 1])
def test_consensus_survives_a_robot_death_with_packed_pairs(lag):
    """team-n6m5-relay (10 % loss, robot 3 killed at step 25) under consensus with packed
    novel pairs, and with past steps filtered again (``team.consensus_lag``; lost records
    leave a step's neighbours out, the death the history): the survivors marginalise it
    out and go on with five, every belief stays finite, the robots' own consistent (mean
    NEES per dimension <= 1.5 after the death), and the true team connected."""
    scenario = load_scenario("team-n6m5-relay", steps=32)
    data = scenario.model_dump(mode="json")
    data["team"].update(estimation="consensus", planning="sequential", consensus_lag=lag)
    result = run_team(Scenario.model_validate(data))
    assert result.team["consensus_novel"] == "packed"
    assert result.network[-1]["live_robots"] == 5
    after = result.metrics[26:]
    assert all(np.isfinite(m["trace_robots"]) and np.isfinite(m["trace_targets"]) for m in after)
    assert np.mean([m["nees_robots"] for m in after]) <= 1.5
    assert min(m["lambda2_true"] for m in after) > 0


def test_consensus_run_on_team_n20m20_range_is_consistent_safe_and_local():
    """The built-in scale scenario as shipped (consensus, L = 3, parallel, memory): the true
    team connected and apart at every step from step 1, every robot's belief consistent
    (mean NEES per dimension <= 1.5 for robots and targets from step 5), fewer colours
    than robots."""
    scenario = load_scenario("team-n20m20-range")
    assert (scenario.team.estimation, scenario.team.planning) == ("consensus", "parallel")
    result = run_team(scenario)
    assert result.team["consensus_novel"] == "packed"  # (every belief holds the whole team)
    metrics, network = result.metrics[1:], result.network[1:]
    assert min(m["lambda2_true"] for m in metrics) > 0
    assert min(m["min_dist_true"] for m in metrics) > scenario.safety.d_min - 0.5
    assert np.mean([m["nees_robots"] for m in result.metrics[5:]]) <= 1.5
    assert np.mean([m["nees_targets"] for m in result.metrics[5:]]) <= 1.5
    assert all(r["colours"] < 20 for r in network)
    # Each robot's own fix reached its own filter (no outage here): recorded as used,
    # though no other robot's filter sees it.
    assert result.gps_used.all() and all(m["gps_fixes"] == 20 for m in result.metrics)


def test_consensus_at_ten_rounds_keeps_the_team_connected_while_robots_recover():
    """team-n20m20-range at L = 10 with averaged novel pairs (the beliefs in which the case
    arises), first 5 steps: at step 4 a robot recovers on its nominal graph (its
    pessimistic one is disconnected) while its neighbours plan on their pessimistic ones,
    and the true team stays connected. (Both its links broke when its budgets could reach
    r_c: the cap at r_c - m has its own test in tests/safety/test_cbf.py.)"""
    result = run_team(n20(5, consensus_rounds=10, consensus_novel="average"))
    assert min(m["lambda2_true"] for m in result.metrics[1:]) > 1e-9
    assert any(m["qp_mode"] == "nominal" for m in result.metrics[1:])


def test_a_robot_whose_link_shares_cannot_all_hold_keeps_the_team_connected():
    """team-n20m20-range with the paper's target update at L = 10: at step 4 robot 14's
    budgets for its links to robots 9 and 19 were both below their lengths, asking for
    opposite moves; relaxing those rows moved it 0.92 m along one link, and the true team
    split. Keeping each link no longer than the longer of its budget and now holds it."""
    data = n20(5, consensus_rounds=10).model_dump(mode="json")
    data["model"]["observer_uncertainty"] = False
    result = run_team(Scenario.model_validate(data))
    assert min(m["lambda2_true"] for m in result.metrics[1:]) > 1e-9


def test_robots_outside_the_safe_set_drop_no_link_of_their_graph():
    """team-n20m20-range with the target pass at L = 10: at step 3 the team's pessimistic
    lambda_2 is below eps, and the robots' plans (on different beliefs) each dropped a
    different link, counting on links another plan dropped: four links broke at once and
    the true team split. Outside the safe set no robot drops a link it has now."""
    result = run_team(n20(4, consensus_rounds=10, consensus_target_pass=True))
    assert min(m["lambda2_true"] for m in result.metrics[1:]) > 1e-9


def test_every_gps_fix_within_reach_counts_exactly_once():
    """The fixes are kept apart from the robot block's novel pair: on a chain of five with
    the same prior and only GPS fixes, four rounds give robot 0 the prior plus every
    robot's fix exactly once (the centralized update), where the shared omega = 1 /
    max_j w_0j counts the far ones at a fraction; local_state splits a robot's novel pair
    exactly into its fix and the rest."""
    rng = np.random.default_rng(5)
    n = 5
    prior = random_state(rng, 0, n=n)
    fixes = [np.eye(2) / rng.uniform(0.5, 2.0) for _ in range(n)]
    vectors = [rng.standard_normal(2) for _ in range(n)]
    states = []
    for r in range(n):
        novel_fixes, novel_fixes_vector = np.zeros((n, 2, 2)), np.zeros((n, 2))
        novel_fixes[r], novel_fixes_vector[r] = fixes[r], vectors[r]
        states.append(
            dataclasses.replace(
                prior,
                novel_robots=np.zeros((2 * n, 2 * n)),
                novel_robots_vector=np.zeros(2 * n),
                novel_fixes=novel_fixes,
                novel_fixes_vector=novel_fixes_vector,
                weights={r: 1.0},
            )
        )
    state = chain_rounds(states, 4)[0]
    w = state.weights
    assert w[4] / max(w.values()) < 0.5  # what the shared omega would count of fix 4
    fused = consensus.fused_belief(state)
    information = prior.prior_robots.copy()
    vector = prior.prior_robots_vector.copy()
    for r in range(n):
        information[2 * r : 2 * r + 2, 2 * r : 2 * r + 2] += fixes[r]
        vector[2 * r : 2 * r + 2] += vectors[r]
    np.testing.assert_allclose(np.linalg.inv(fused.robot_cov), information, rtol=1e-10)
    np.testing.assert_allclose(fused.robot_mean.ravel(), np.linalg.solve(information, vector))
    # local_state: the novel pair minus the fix, and the fix in its own row
    cov = random_spd(rng, 2 * n, 1.0)
    predicted = Belief(rng.standard_normal((n, 2)), cov, np.zeros((1, 2)), np.eye(2)[None])
    updated = np.linalg.inv(np.linalg.inv(cov) + np.kron(np.eye(n), np.eye(2)))
    posterior = Belief(rng.standard_normal((n, 2)), updated, np.zeros((1, 2)), np.eye(2)[None])
    whole = consensus.local_state(2, predicted, posterior, tuple(range(n)), (0,))
    fix = (0.5 * np.eye(2), np.array([0.3, -0.1]))
    split = consensus.local_state(2, predicted, posterior, tuple(range(n)), (0,), fix=fix)
    rows = slice(4, 6)
    np.testing.assert_array_equal(split.novel_fixes[2], fix[0])
    assert not np.delete(split.novel_fixes, 2, axis=0).any()
    np.testing.assert_allclose(
        split.novel_robots[rows, rows] + fix[0], whole.novel_robots[rows, rows]
    )
    np.testing.assert_allclose(
        split.novel_robots_vector[rows] + fix[1], whole.novel_robots_vector[rows]
    )


def test_each_target_counts_its_observers_readings_at_most_once():
    """A chain 0 - 1 - 2 - 3 - 4 where only robots 3 and 4 measured target 0 and no robot
    target 1: after L rounds robot 0's fused information on target 0 is its prior plus
    omega_0 sum_j w_0j dOmega_j with omega_0 = 1 / max(w_03, w_04), so each reading counts
    at most once and the heavier observer's exactly once, and more than the team's
    omega (1 / w_00, robot 0 weighs itself most) would have counted them; target 1 keeps
    its prior."""
    rng = np.random.default_rng(4)
    n = 5
    states = []
    for r in range(n):
        state = random_state(rng, r)
        novel = state.novel_targets.copy()
        novel_vector = state.novel_targets_vector.copy()
        seen = (0,) if r >= 3 else ()
        novel[[t for t in range(2) if t not in seen]] = 0.0
        novel_vector[[t for t in range(2) if t not in seen]] = 0.0
        states.append(
            dataclasses.replace(
                state, novel_targets=novel, novel_targets_vector=novel_vector, observed={r: seen}
            )
        )
    novel_0 = {r: states[r].novel_targets[0] for r in range(n)}
    states = chain_rounds(states, 4)
    state = states[0]
    w = state.weights
    omegas = consensus.target_omegas(state)
    assert omegas[0] == pytest.approx(1 / max(w[3], w[4]))
    assert omegas[0] > 1 / max(w.values())  # the team's omega
    assert omegas[1] == pytest.approx(1 / max(w.values()))
    belief = consensus.fused_belief(state)
    counted = state.prior_targets[0] + omegas[0] * sum(w[r] * novel_0[r] for r in (3, 4))
    np.testing.assert_allclose(np.linalg.inv(belief.target_cov[0]), counted, rtol=1e-10)
    assert max(omegas[0] * w[r] for r in (3, 4)) == pytest.approx(1.0)
    np.testing.assert_allclose(
        np.linalg.inv(belief.target_cov[1]), state.prior_targets[1], rtol=1e-10
    )


def test_a_marginal_in_information_form_is_the_schur_complement():
    """_schur of a prior pair is the marginal's information (inverse of the covariance's
    sub-block) and vector, by pseudo-inverse and by solve; of a novel (PSD,
    rank-deficient) pair, a PSD matrix no larger than its sub-block."""
    rng = np.random.default_rng(3)
    cov = random_state(rng, 0, n=4).prior_robots
    mean = rng.standard_normal(8)
    omega, vector = consensus.information(cov, mean)
    keep, drop = np.array([0, 1, 4, 5]), np.array([2, 3, 6, 7])
    for definite in (False, True):  # the pseudo-inverse and the solve agree on a prior
        marginal, marginal_vector = consensus._schur(omega, vector, keep, drop, definite)
        np.testing.assert_allclose(marginal, np.linalg.inv(cov[np.ix_(keep, keep)]), rtol=1e-10)
        solved = np.linalg.solve(marginal, marginal_vector)
        np.testing.assert_allclose(solved, mean[keep], rtol=1e-10)
    a = rng.standard_normal((8, 3))
    novel = a @ a.T
    novel[np.ix_(drop, drop)] += 1e-17 * np.eye(4)  # a block of rounding noise
    reduced, _ = consensus._schur(novel, np.zeros(8), keep, drop)
    assert np.linalg.eigvalsh(reduced).min() > -1e-12
    assert np.linalg.eigvalsh(novel[np.ix_(keep, keep)] - reduced).min() > -1e-12


def test_a_neighbours_prior_replaces_the_marginal_on_the_robots_both_hold():
    """_replace_marginal (team.horizon), in place: afterwards the robot's marginal over
    the robots both hold is the covariance intersection w0 own + w1 theirs of the two
    marginals (each the inverse of its covariance's sub-block), and its conditional of
    the robot the neighbour lacks given those is unchanged (Omega_RR, Omega_RC, q_R)."""
    rng = np.random.default_rng(5)
    own = dataclasses.replace(random_state(rng, 0), robots=(0, 1, 3))
    theirs = dataclasses.replace(random_state(rng, 1), robots=(0, 1, 2))
    omega, vector = own.prior_robots.copy(), own.prior_robots_vector.copy()
    consensus._replace_marginal(omega, vector, own.robots, theirs, (0.9, 0.6), "metropolis")
    both, rest = np.arange(4), np.array([4, 5])  # robots 0 and 1 are rows 0-3 in both

    def marginal(information, information_vector):
        cov = np.linalg.inv(information)
        inverse = np.linalg.inv(cov[np.ix_(both, both)])
        return inverse, inverse @ (cov @ information_vector)[both]

    own_marginal = marginal(own.prior_robots, own.prior_robots_vector)
    their_marginal = marginal(theirs.prior_robots, theirs.prior_robots_vector)
    fused = marginal(omega, vector)
    for k in range(2):
        expected = 0.6 * own_marginal[k] + 0.4 * their_marginal[k]
        np.testing.assert_allclose(fused[k], expected, rtol=1e-10)
    np.testing.assert_array_equal(omega, omega.T)
    for rows, columns in ((rest, rest), (rest, both)):
        block = np.ix_(rows, columns)
        np.testing.assert_array_equal(omega[block], own.prior_robots[block])
    np.testing.assert_array_equal(vector[rest], own.prior_robots_vector[rest])


def test_with_a_horizon_a_robot_holds_only_what_is_near_and_stays_consistent():
    """team.horizon: every robot's belief holds itself and only bodies whose estimate was
    within the horizon at its last step (so within it plus a step's motion now); fewer
    than the team; the run stays safe on the truth and
    consistent; the bytes a robot sends stay below the whole-team consensus's."""
    from safetrack.experiments.bench_scale import scale_scenario

    scenario = scale_scenario(36, 8, "consensus")
    local = scenario.model_copy(update={"team": scenario.team.model_copy(update={"horizon": 30.0})})
    result = run_team(local)
    assert result.team["consensus_novel"] == "average"  # (the beliefs hold different bodies)
    beliefs = result.team["arrays"]["beliefs_robots"]  # (T+1, N, N, 2)
    for t in range(2, 9):  # (step 0's estimates, from the prior, move a lot in step 1)
        held = ~np.isnan(beliefs[t, :, :, 0])
        assert held[np.arange(36), np.arange(36)].all()  # itself, always
        own = beliefs[t, np.arange(36), np.arange(36)]
        gap = np.linalg.norm(beliefs[t] - own[:, None], axis=-1)
        assert np.all(gap[held] <= 30.0 + 2 * scenario.robots.u_max + 1.0)
        assert held.sum(axis=1).max() < 36
    assert min(m["lambda2_true"] for m in result.metrics[1:]) > 0
    assert min(m["min_dist_true"] for m in result.metrics[1:]) > scenario.safety.d_min - 0.5
    assert np.mean([m["nees_robots"] for m in result.metrics[4:]]) <= 1.5
    assert np.mean([m["nees_targets"] for m in result.metrics[4:]]) <= 1.5
    whole = run_team(scale_scenario(36, 3, "consensus"))
    sent = lambda r: np.median([row["bytes_sent"] for row in r.network[1:4]])  # noqa: E731
    assert sent(result) < 0.75 * sent(whole)


def test_one_round_on_a_complete_radio_graph_is_about_as_good_as_the_centralized_filter():
    """paper-n4m5 with every robot in radio range (40 m) and observer_uncertainty on both
    sides, L = 1, seeds 0-3: each robot hears every robot's novel information once per
    step, and the fused beliefs are nearly the centralized filter's (mean target error
    ratio within 1.25, robot error and trace ratios within 1.1): what limits small L on
    the paper's 10 m radio range is the hops."""
    from safetrack.config import load_scenario
    from safetrack.experiments.accuracy import accuracy, with_team
    from safetrack.sim.loop import run_scenario

    ratios = []
    for seed in range(4):
        scenario = load_scenario("paper-n4m5").model_copy(update={"seed": seed})
        scenario = scenario.model_copy(
            update={
                "model": scenario.model.model_copy(update={"observer_uncertainty": True}),
                "safety": scenario.safety.model_copy(update={"comm_range": 40.0}),
            }
        )
        scenario = with_team(scenario, planning="parallel")
        central = accuracy(run_scenario(scenario))
        team = with_team(scenario, estimation="consensus", consensus_rounds=1)
        result = accuracy(run_team(team))
        ratios.append({k: result[k] / central[k] for k in central if not k.startswith("nees")})
    mean = {k: np.mean([r[k] for r in ratios]) for k in ratios[0]}
    assert mean["sq_err_targets"] < 1.25 and mean["trace_targets"] < 1.25
    assert mean["sq_err_robots"] < 1.1 and mean["trace_robots"] < 1.1


def test_the_target_pass_pair_is_one_iterated_ekf_step_from_the_fused_estimate():
    """target_pass keeps the last round's target priors and linearises the robot's own
    reading at the fused estimate x_f: prior + its pair is the iterated EKF's iterate
    x = xbar + K (z - h(x_f) - H (xbar - x_f)), P = (I - K H) Pbar; an unseen target gets
    no information; there is no robot block."""
    from safetrack.config import ModelConfig
    from safetrack.models.measurements import Measurements

    rng = np.random.default_rng(8)
    state = random_state(rng, 0, n=2, m=2)
    model = SystemModel.from_config(ModelConfig())
    robots = np.array([[0.0, 0.0], [4.0, 0.0]])
    x_f = np.array([[2.0, 3.0], [9.0, 9.0]])
    fused = Belief(robots, 0.1 * np.eye(4), x_f, np.tile(np.eye(2), (2, 1, 1)))
    z_t = np.zeros((2, 2, 2))
    z_t[0, 0] = [3.9, 1.0]  # robot 0 reads target 0 (range, bearing); nothing else
    valid = np.zeros((2, 2), dtype=bool)
    valid[0, 0] = True
    z = Measurements(
        np.zeros((2, 2)), np.zeros(2, bool), np.zeros((2, 2, 2)), np.zeros((2, 2), bool), z_t, valid
    )
    out = consensus.target_pass(0, state, fused, z, model)
    assert out.robots == () and out.prior_robots.shape == (0, 0) and out.weights == {0: 1.0}
    np.testing.assert_array_equal(out.prior_targets, state.prior_targets)
    assert not out.novel_targets[1].any() and not out.novel_targets_vector[1].any()
    sensor = model.target_sensor
    delta = x_f[0] - robots[0]
    H, R = sensor.jacobian(delta), np.diag(sensor.noise_variances(delta))
    P_bar = np.linalg.inv(state.prior_targets[0])
    x_bar = P_bar @ state.prior_targets_vector[0]
    K = P_bar @ H.T @ np.linalg.inv(H @ P_bar @ H.T + R)
    innovation = sensor.residual(z_t[0, 0], sensor.h(delta)) - H @ (x_bar - x_f[0])
    omega = state.prior_targets[0] + out.novel_targets[0]
    np.testing.assert_allclose(np.linalg.inv(omega), (np.eye(2) - K @ H) @ P_bar, atol=1e-12)
    mean = np.linalg.solve(omega, state.prior_targets_vector[0] + out.novel_targets_vector[0])
    np.testing.assert_allclose(mean, x_bar + K @ innovation, atol=1e-10)
