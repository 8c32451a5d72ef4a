"""The kernels, in both forms (compiled and numpy), against numpy's own linear algebra."""

import numpy as np
import pytest
from problems import random_problem, random_spd

from safetrack.planning import get_planner, kernels
from safetrack.planning.objective import trace_inverse_spd


@pytest.fixture(autouse=True, params=kernels.BACKENDS)
def backend(request):
    """Every test here runs with each form of the kernels."""
    previous = kernels.backend()
    kernels.use(request.param)
    yield request.param
    kernels.use(previous)


@pytest.mark.parametrize("n", [1, 2, 7, 10, 33, 70, 130])
def test_trace_of_the_inverse_equals_numpy(n):
    rng = np.random.default_rng(n)
    Lambda = np.array([random_spd(rng, n, scale) for scale in (1e-3, 1.0, 1e3)])
    expected = np.trace(np.linalg.inv(Lambda), axis1=1, axis2=2)
    np.testing.assert_allclose(trace_inverse_spd(Lambda), expected, rtol=1e-11)


def test_trace_of_the_inverse_refuses_an_indefinite_matrix():
    Lambda = np.eye(4)[None].copy()
    Lambda[0, 3, 3] = -1.0
    with pytest.raises(np.linalg.LinAlgError):
        trace_inverse_spd(Lambda)


def test_kron_identity_check():
    rng = np.random.default_rng(0)
    M = np.kron(random_spd(rng, 5), np.eye(2))
    assert kernels.is_kron_identity(M, 1e-13)
    off = M.copy()
    off[2, 5] += 1e-9  # an x-y coupling
    assert not kernels.is_kron_identity(off, 1e-13)
    unequal = M.copy()
    unequal[4, 4] *= 1 + 1e-9  # x and y of a block differ
    assert not kernels.is_kron_identity(unequal, 1e-13)
    assert kernels.is_kron_identity(unequal, 1e-6)  # the tolerance is relative


def test_target_traces_equal_numpy():
    rng = np.random.default_rng(3)
    base = np.array([random_spd(rng, 2) for _ in range(6)])
    added = np.array([[random_spd(rng, 2, 0.1) for _ in range(6)] for _ in range(4)])
    expected = np.trace(np.linalg.inv(base + added), axis1=-2, axis2=-1).sum(-1)
    np.testing.assert_allclose(kernels.target_traces(base, added), expected, rtol=1e-13)


def test_star_update_is_the_change_of_the_block_laplacian():
    """Moving robot i's pair weights from W_old to W_new changes the block Laplacian of
    all pairs by exactly star_update's entries, for 1 x 1 and 2 x 2 blocks (symmetric,
    as information matrices are, with W_ij = W_ji)."""
    rng = np.random.default_rng(4)
    n, i = 5, 3
    for b in (1, 2):
        W = rng.uniform(0, 1, (n, n, b, b))
        W = W + W.transpose(1, 0, 2, 3) + W.transpose(0, 1, 3, 2) + W.transpose(1, 0, 3, 2)
        W[np.arange(n), np.arange(n)] = 0.0

        def laplacian(W, b=b):
            L = -W.transpose(0, 2, 1, 3).reshape(b * n, b * n)
            for j in range(n):
                L[j * b : (j + 1) * b, j * b : (j + 1) * b] += W[j].sum(axis=0)
            return L

        W_moved = W.copy()
        W_i = rng.uniform(0, 1, (n, b, b))
        W_moved[i] = W_i + W_i.transpose(0, 2, 1)
        W_moved[i, i] = 0.0
        W_moved[:, i] = W_moved[i]
        M = laplacian(W)
        kernels.star_update(M, i, W_moved[i], W[i])
        np.testing.assert_allclose(M, laplacian(W_moved), rtol=0, atol=1e-14)


def test_both_forms_plan_alike():
    """The greedy planner with the numpy kernels against the compiled ones: the same
    controls and f to 1e-12 (the fixture's form against the other)."""
    for seed in range(6):
        problem = random_problem(np.random.default_rng(seed), 6, 4, isotropic=seed % 2 == 0)
        planner = get_planner(problem.planner)
        mine = planner.plan(problem, np.random.default_rng(0))
        other = "numpy" if kernels.backend() == "compiled" else "compiled"
        kernels.use(other)
        theirs = planner.plan(problem, np.random.default_rng(0))
        np.testing.assert_array_equal(mine.controls, theirs.controls)
        assert mine.objective == pytest.approx(theirs.objective, rel=1e-12)


def test_an_unknown_form_is_refused():
    with pytest.raises(ValueError, match="choices: compiled, numpy"):
        kernels.use("fortran")
