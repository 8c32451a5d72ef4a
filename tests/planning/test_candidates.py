"""The candidate input set U (reference 2.5), extra rings included."""

import numpy as np
import pytest

from safetrack.config import CandidatesConfig, load_scenario
from safetrack.planning.candidates import candidate_inputs, closed_loop_inputs
from safetrack.sim.loop import run_scenario


def test_rings_in_order_zero_first_then_each_magnitude():
    config = CandidatesConfig(headings=4, magnitude=1.0, magnitudes=[0.5, 2.0])
    U = candidate_inputs(config)
    assert U.shape == (1 + 3 * 4, 2)
    np.testing.assert_array_equal(U[0], [0.0, 0.0])
    for ring, radius in enumerate((1.0, 0.5, 2.0)):
        block = U[1 + 4 * ring : 1 + 4 * (ring + 1)]
        np.testing.assert_allclose(np.linalg.norm(block, axis=1), radius)
        np.testing.assert_allclose(block[1], [0.0, radius], atol=1e-15)  # headings 0, 90, ...
    without_zero = candidate_inputs(config.model_copy(update={"include_zero": False}))
    np.testing.assert_array_equal(without_zero, U[1:])


def test_closed_loop_first_ring_defaults_to_the_speed_limit():
    U = closed_loop_inputs(CandidatesConfig(headings=8, magnitudes=[0.4]), u_max=1.5)
    np.testing.assert_allclose(np.linalg.norm(U[1:9], axis=1), 1.5)
    np.testing.assert_allclose(np.linalg.norm(U[9:], axis=1), 0.4)
    with pytest.raises(ValueError, match="planner.candidates.magnitude"):
        candidate_inputs(CandidatesConfig())


def test_a_run_with_extra_rings_chooses_from_them():
    scenario = load_scenario("paper-n4m5", steps=8)
    candidates = scenario.planner.candidates.model_copy(update={"magnitudes": [0.3]})
    planner = scenario.planner.model_copy(update={"candidates": candidates})
    result = run_scenario(scenario.model_copy(update={"planner": planner}))
    U = closed_loop_inputs(candidates, scenario.robots.u_max)
    chosen = result.u_des.reshape(-1, 2)
    distance = np.linalg.norm(chosen[:, None] - U[None], axis=-1).min(axis=1)
    assert distance.max() < 1e-12  # every desired input is a candidate
    radii = np.linalg.norm(chosen, axis=1)
    assert np.any(np.isclose(radii, 0.3))  # and the small ring is used
