"""Static figures (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from safetrack.io import atomic_path  # noqa: E402

ROBOT_COLOR = "tab:blue"
TARGET_COLOR = "tab:red"


def covariance_ellipse(mean, cov, sigmas: float = 2.0, **style) -> Ellipse:
    """The ``sigmas``-sigma ellipse of a 2-D Gaussian."""
    values, vectors = np.linalg.eigh(cov)
    angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    width, height = 2 * sigmas * np.sqrt(np.maximum(values[::-1], 0.0))
    return Ellipse(mean, width, height, angle=angle, fill=False, **style)


def save(fig, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format=Path(path).suffix[1:] or "png")
    plt.close(fig)


def plot_plan(problem, result, path: str | Path) -> None:
    """One planning decision: beliefs with 2-sigma ellipses, the candidate ring of every
    robot and the chosen moves."""
    belief = problem.belief
    fig, ax = plt.subplots(figsize=(6.5, 6))
    xhat = belief.robot_mean
    for i, p in enumerate(xhat):
        ring = p + problem.candidates
        ax.scatter(ring[:, 0], ring[:, 1], s=8, color="0.7", zorder=1)
        ax.add_patch(covariance_ellipse(p, belief.robot_block(i, i), color=ROBOT_COLOR, lw=1))
        ax.annotate(
            "",
            xy=p + result.controls[i],
            xytext=p,
            arrowprops={"arrowstyle": "->", "color": ROBOT_COLOR, "lw": 1.5},
        )
        ax.annotate(f"R{i}", p, textcoords="offset points", xytext=(4, -10), fontsize=8)
    ax.scatter(xhat[:, 0], xhat[:, 1], color=ROBOT_COLOR, label="robot estimate", zorder=3)
    targets = belief.target_positions
    for j, (m, P) in enumerate(zip(targets, belief.target_position_cov, strict=True)):
        ax.add_patch(covariance_ellipse(m, P, color=TARGET_COLOR, lw=1, ls="--"))
        ax.annotate(f"T{j}", m, textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.scatter(targets[:, 0], targets[:, 1], marker="x", color=TARGET_COLOR, label="target")
    ax.scatter([], [], s=8, color="0.7", label="candidate positions")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{result.planner}: f = {result.objective:.4f} "
        f"(robots {result.trace_robots:.3f}, targets {result.trace_targets:.3f})"
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, path)
