"""Data association (reference 2.8): clusters, GNN and the exact JPDA marginals against
the sum over every joint event, and against Stone Soup's JPDA and JPDAwithEHM2 fed the
same weights; the JIPDA existence update."""

import itertools
import math

import numpy as np
import pytest

from safetrack.estimation.association import (
    clusters,
    existence,
    gate_threshold,
    gnn,
    jpda,
    jpda_enumerated,
)
from safetrack.experiments.stone_soup import stone_soup_jpda


def scan(rng, n_tracks, n_detections, density=0.3):
    """Weights of a random scan: each pair gated with probability ``density``."""
    gated = rng.random((n_tracks, n_detections)) < density
    weights = np.where(gated, rng.gamma(2.0, 5.0, (n_tracks, n_detections)), 0.0)
    miss = rng.uniform(0.05, 0.6, n_tracks)
    return weights, miss


def test_the_gate_holds_its_probability_of_a_true_detection():
    assert gate_threshold(0.99, 2) == pytest.approx(-2 * math.log(0.01))  # chi2(2): exp
    rng = np.random.default_rng(0)
    d2 = np.sum(rng.standard_normal((200_000, 2)) ** 2, axis=1)
    assert np.mean(d2 <= gate_threshold(0.95)) == pytest.approx(0.95, abs=0.002)


def test_clusters_are_the_connected_components_of_the_gate_graph():
    valid = np.zeros((5, 6), dtype=bool)
    valid[0, [0, 1]] = valid[2, [1, 2]] = True  # tracks 0 and 2 share detection 1
    valid[3, 4] = True
    found = [(t.tolist(), d.tolist()) for t, d in clusters(valid)]
    assert found == [([0, 2], [0, 1, 2]), ([1], []), ([3], [4]), ([4], [])]


@pytest.mark.parametrize("seed", range(8))
def test_jpda_marginals_are_the_sum_over_every_joint_event(seed):
    rng = np.random.default_rng(seed)
    weights, miss = scan(rng, 6, 7, density=0.45)
    beta = jpda(weights, miss)
    np.testing.assert_allclose(beta, jpda_enumerated(weights, miss), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(beta.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(beta[:, 1:].sum(axis=0) <= 1 + 1e-12)  # a detection is one track's at most
    assert np.all(beta[:, 1:][weights == 0] == 0)  # never outside the gate


def test_the_marginals_of_two_tracks_sharing_one_detection_by_hand():
    weights = np.array([[4.0], [1.0]])
    miss = np.array([0.5, 0.25])
    # events: (miss, miss) 0.125, (0, miss) 1.0, (miss, 0) 0.5
    total = 0.125 + 1.0 + 0.5
    expected = np.array([[0.625 / total, 1.0 / total], [1.125 / total, 0.5 / total]])
    np.testing.assert_allclose(jpda(weights, miss), expected, rtol=1e-14)


def test_scaled_weights_of_a_long_cluster_give_finite_marginals():
    # Twenty tracks in a chain, each gating its own detection and the next one's: products
    # of weights around 1e30 each would overflow without the per-track scaling.
    n = 20
    weights = np.zeros((n, n + 1))
    weights[np.arange(n), np.arange(n)] = 1e30
    weights[np.arange(n), np.arange(n) + 1] = 2e30
    beta = jpda(weights, np.full(n, 1e29))
    assert np.all(np.isfinite(beta)) and np.allclose(beta.sum(axis=1), 1.0)
    small = jpda(weights[:6, :7] / 1e30, np.full(6, 0.1))
    np.testing.assert_allclose(small, jpda_enumerated(weights[:6, :7] / 1e30, np.full(6, 0.1)))


@pytest.mark.parametrize("seed", range(6))
def test_gnn_is_the_most_probable_joint_event(seed):
    rng = np.random.default_rng(seed)
    weights, miss = scan(rng, 5, 6, density=0.5)
    best, best_p = None, -1.0
    choices = [[-1, *np.flatnonzero(weights[t] > 0).tolist()] for t in range(5)]
    for event in itertools.product(*choices):
        used = [j for j in event if j >= 0]
        if len(used) == len(set(used)):
            p = math.prod(miss[t] if j < 0 else weights[t, j] for t, j in enumerate(event))
            if p > best_p:
                best, best_p = event, p
    assert gnn(weights, miss).tolist() == list(best)


def test_bad_weights_are_refused():
    with pytest.raises(ValueError, match="miss weights"):
        jpda(np.ones((2, 2)), np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="non-negative"):
        gnn(np.array([[np.nan]]), np.array([1.0]))


def test_the_existence_of_a_track_follows_its_miss_marginal():
    r, detect = np.array([0.5, 0.5, 0.9]), np.array([0.8, 0.8, 0.8])
    post = existence(r, detect, np.array([1.0, 0.0, 1.0]))
    assert post[1] == 1.0  # associated: it exists
    assert post[0] == pytest.approx(0.5 * 0.2 / (1 - 0.5 * 0.8))  # missed for sure: Bayes
    assert post[2] < 0.9


@pytest.mark.parametrize("associator", ["JPDA", "JPDAwithEHM2"])
@pytest.mark.parametrize("seed", range(3))
def test_the_marginals_are_stone_soups(associator, seed):
    rng = np.random.default_rng(seed)
    weights, miss = scan(rng, 6, 8, density=0.35)
    np.testing.assert_allclose(
        jpda(weights, miss), stone_soup_jpda(associator, weights, miss), atol=1e-9
    )


def test_a_cluster_of_more_detections_than_a_machine_word_has_bits():
    # Two tracks sharing 70 detections: the net's masks outgrow 64 bits.
    rng = np.random.default_rng(3)
    weights = rng.uniform(0.5, 2.0, (2, 70))
    miss = np.array([0.3, 0.4])
    beta = jpda(weights, miss)
    # By hand: events (miss, miss), (j, miss), (miss, k), (j, k != j).
    total = miss[0] * miss[1] + weights[0].sum() * miss[1] + miss[0] * weights[1].sum()
    total += weights[0].sum() * weights[1].sum() - weights[0] @ weights[1]
    p0 = weights[0] * (miss[1] + weights[1].sum() - weights[1]) / total
    np.testing.assert_allclose(beta[0, 1:], p0, rtol=1e-12)
    np.testing.assert_allclose(beta.sum(axis=1), 1.0, rtol=1e-12)
