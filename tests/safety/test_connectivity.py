"""Connectivity: the adjacency's hand values, lambda_2, and beta against finite differences."""

import math

import numpy as np
import pytest

from safetrack.safety.connectivity import (
    adjacency,
    algebraic_connectivity,
    closest_pair_between_components,
    connectivity,
)

R_C = 10.0


def test_adjacency_hand_values():
    sigma = R_C**4 / math.log(2)
    positions = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 10.0], [0.0, 0.0]])
    A = adjacency(positions[:3], R_C)
    assert A[0, 1] == pytest.approx(math.exp((100 - 36) ** 2 / sigma) - 1, rel=1e-14)
    assert A[0, 2] == 0.0  # exactly at r_c the weight has fallen to 0
    assert A[1, 2] == 0.0  # beyond r_c
    assert adjacency(positions[[0, 3]], R_C)[0, 1] == pytest.approx(1.0, rel=1e-14)  # d = 0
    # Margins inflate the distance: 4 + 2 = 6.
    inflated = adjacency(np.array([[0.0, 0.0], [4.0, 0.0]]), R_C, margins=2.0)
    assert inflated[0, 1] == pytest.approx(A[0, 1], rel=1e-14)


def test_two_robot_lambda2_is_twice_the_weight():
    positions = np.array([[0.0, 0.0], [6.0, 0.0]])
    a = adjacency(positions, R_C)[0, 1]
    assert algebraic_connectivity(positions, R_C) == pytest.approx(2 * a, rel=1e-12)
    graph = connectivity(positions, R_C)
    assert graph.lambda2 == pytest.approx(2 * a, rel=1e-12)
    assert np.linalg.norm(graph.v2) == pytest.approx(1.0)


def test_disconnected_graph_and_closest_pair():
    positions = np.array([[0.0, 0.0], [3.0, 0.0], [30.0, 0.0], [33.0, 1.0]])
    assert algebraic_connectivity(positions, R_C) == pytest.approx(0.0, abs=1e-12)
    assert closest_pair_between_components(positions, adjacency(positions, R_C)) == (1, 2)


@pytest.mark.parametrize("kappa_margin", [0.0, 1.0])
def test_beta_matches_central_differences(kappa_margin):
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 30:
        n = int(rng.integers(3, 7))
        positions = rng.uniform(-6, 6, (n, 2))
        margins = kappa_margin * rng.uniform(0, 1, (n, n))
        margins = (margins + margins.T) / 2
        np.fill_diagonal(margins, 0.0)
        values = np.linalg.eigvalsh(
            np.diag(adjacency(positions, R_C, margins).sum(1)) - adjacency(positions, R_C, margins)
        )
        if values[1] < 1e-3 or values[2] - values[1] < 1e-3:
            continue  # beta needs a simple, nonzero lambda_2
        beta = connectivity(positions, R_C, margins).beta
        numeric = np.zeros_like(beta)
        h = 1e-6
        for i in range(n):
            for k in range(2):
                step = np.zeros_like(positions)
                step[i, k] = h
                numeric[i, k] = (
                    algebraic_connectivity(positions + step, R_C, margins)
                    - algebraic_connectivity(positions - step, R_C, margins)
                ) / (2 * h)
        np.testing.assert_allclose(beta, numeric, rtol=1e-5, atol=1e-8)
        checked += 1


def test_min_distance_is_the_closest_pair_and_single_robots_are_trivial():
    from safetrack.safety.connectivity import connectivity, min_distance

    rng = np.random.default_rng(3)
    for n in (2, 3, 5, 8):
        positions = rng.uniform(0, 10, (n, 2))
        brute = min(
            np.linalg.norm(positions[i] - positions[j]) for i in range(n) for j in range(i + 1, n)
        )
        assert min_distance(positions) == pytest.approx(brute, rel=1e-15)
    one = np.zeros((1, 2))
    assert min_distance(one) == float("inf")
    assert algebraic_connectivity(one, 10.0) == 0.0
    graph = connectivity(one, 10.0)
    assert graph.lambda2 == 0.0 and graph.beta.shape == (1, 2) and not graph.beta.any()
