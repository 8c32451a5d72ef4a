"""What each figure must show, read from the figure itself: its panels, its series and
the data they carry (cheaper and stricter than an image size)."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from problems import random_problem

from safetrack.config import load_scenario
from safetrack.planning import get_planner
from safetrack.sim.loop import run_scenario
from safetrack.viz import plots


@pytest.fixture(scope="module")
def run():
    return run_scenario(load_scenario("paper-n4m5", steps=6))


def lines_by_label(ax) -> dict:
    return {line.get_label(): line for line in ax.get_lines()}


def test_fig2_has_the_papers_four_panels_with_the_runs_series(run):
    fig = plots.plot_fig2(run)
    err, trace, l2, dist = fig.axes
    col = lambda key: [row[key] for row in run.metrics]  # noqa: E731
    np.testing.assert_array_equal(lines_by_label(err)["robots"].get_ydata(), col("sq_err_robots"))
    np.testing.assert_array_equal(
        lines_by_label(trace)["targets"].get_ydata(), col("trace_targets")
    )
    np.testing.assert_array_equal(lines_by_label(l2)["true"].get_ydata(), col("lambda2_true"))
    np.testing.assert_array_equal(lines_by_label(dist)["true"].get_ydata(), col("min_dist_true"))
    assert lines_by_label(dist)["d_min = 3 m"].get_ydata()[0] == 3.0
    assert lines_by_label(l2)["ε = 0.03"].get_ydata()[0] == 0.03
    assert not dist.patches  # no GPS windows in this scenario
    plt.close(fig)


def test_map_draws_every_body_its_ellipse_and_the_edges(run):
    t = 6
    fig = plots.plot_map(run, t=t)
    (ax,) = fig.axes
    scatters = {c.get_label(): c for c in ax.collections}
    np.testing.assert_allclose(scatters["robot (true)"].get_offsets(), run.true_robots[t])
    np.testing.assert_allclose(scatters["target (estimate, 2σ)"].get_offsets(), run.est_targets[t])
    ellipses = [p for p in ax.patches if p.__class__.__name__ == "Ellipse"]
    assert len(ellipses) == 4 + 5
    for i in range(4):  # robot ellipses centred on the estimates, 2 sigma wide
        block = run.robot_cov[t][2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
        np.testing.assert_allclose(ellipses[i].center, run.est_robots[t, i])
        assert ellipses[i].width == pytest.approx(4 * np.sqrt(np.linalg.eigvalsh(block)[1]))
    plt.close(fig)


def test_plan_figure_draws_a_move_per_robot_and_every_candidate():
    problem = random_problem(np.random.default_rng(0), 3, 2)
    result = get_planner(problem.planner).plan(problem, np.random.default_rng(0))
    fig = plots.plot_plan(problem, result)
    (ax,) = fig.axes
    arrows = [a for a in ax.texts if getattr(a, "arrow_patch", None) is not None]
    assert len(arrows) == 3
    for i, arrow in enumerate(arrows):
        np.testing.assert_allclose(arrow.xy, problem.belief.robot_mean[i] + result.controls[i])
    rings = [c for c in ax.collections if len(c.get_offsets()) == len(problem.candidates)]
    assert len(rings) == 3
    plt.close(fig)


def test_comparison_figure_has_a_series_per_planner_and_size():
    rows = [
        {"planner": p, "size": n, "trial": k, "objective": f, "time_ms": 1.0 + n}
        for n in (2, 3)
        for k in range(2)
        for p, f in (("greedy", 1.0 + n), ("exhaustive", 0.9 + n), ("random", 2.0 + n))
    ]
    fig = plots.plot_comparison(rows)
    ax_obj, ax_time, ax_ratio = fig.axes
    series = lines_by_label(ax_obj)
    assert set(series) == {"greedy", "exhaustive", "random"}
    np.testing.assert_allclose(series["random"].get_ydata(), [4.0, 5.0])
    ratio = lines_by_label(ax_ratio)["greedy / exhaustive"].get_ydata()
    np.testing.assert_allclose(ratio, [3.0 / 2.9, 4.0 / 3.9])
    plt.close(fig)


def test_a_written_figure_is_an_image_with_content(run, tmp_path):
    path = tmp_path / "fig2.png"
    assert plots.plot_fig2(run, path) is None
    image = plt.imread(path)
    assert image.shape[0] > 1000 and image.shape[1] > 400  # 5 x 10 in at 130 dpi
    assert image[..., :3].std() > 0.05  # not a blank page
