"""What every section of `safetrack bench` shares: the :class:`Section` record the registry
(:mod:`safetrack.experiments.bench`) lists, the timer, and the paper's single-step problem.

Every timing is the median (with the 25-75 % spread) over repeated runs: the machines
this runs on are small and noisy, so single timings mean little and ratios measured in
the same run mean most.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from safetrack.config import CandidatesConfig, ModelConfig, PlannerConfig
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem
from safetrack.planning.candidates import candidate_inputs


def _no_notes(rows: list[dict]) -> list[str]:
    return []


@dataclass(frozen=True)
class Section:
    """One section of the bench: ``run(quick)`` measures and returns its rows (each with a
    ``section`` key, one of ``kinds``); ``lines(rows)`` is what `safetrack bench` prints
    for them; ``notes(rows)`` the figures derived from all of them (printed after the
    lines, and under the section's tables on the Markdown page); ``about`` says what it
    measures."""

    name: str
    run: Callable[[bool], list[dict]]
    lines: Callable[[list[dict]], list[str]]
    kinds: tuple[str, ...]
    about: str = ""
    notes: Callable[[list[dict]], list[str]] = field(default=_no_notes)

    def text(self, rows: list[dict]) -> list[str]:
        return [*self.lines(rows), *self.notes(rows)]


def each(
    line: Callable[[dict], str] | dict[str, Callable[[dict], str]],
) -> Callable[[list[dict]], list[str]]:
    """``lines`` for a section that prints one line (or block) per row: ``line`` formats
    every row, or (a dict) the rows of each kind."""
    if isinstance(line, dict):
        table = line
        return lambda rows: [table[row["section"]](row) for row in rows]
    return lambda rows: [line(row) for row in rows]


def about(function: Callable) -> str:
    """The first paragraph of ``function``'s docstring, on one line."""
    paragraph = (function.__doc__ or "").strip().split("\n\n")[0]
    return " ".join(paragraph.split())


def timed(function: Callable[[], object], repeats: int, budget_s: float = 5.0) -> dict:
    """Median and quartiles of ``function``'s wall time in ms over up to ``repeats`` runs
    (fewer if they would exceed ``budget_s``), after one warm-up run."""
    function()
    times = []
    start = time.perf_counter()
    while len(times) < repeats and (len(times) < 3 or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        function()
        times.append(1e3 * (time.perf_counter() - t0))
    q25, q50, q75 = np.percentile(times, [25, 50, 75])
    return {"median_ms": q50, "q25_ms": q25, "q75_ms": q75, "runs": len(times)}


def benchmark_problem(n: int, m: int, headings: int = 8, seed: int = 0) -> PlanningProblem:
    """The paper's single-step setting: robots and targets uniform in a 10 m square,
    P_R = I, P_T = 10 I, candidate magnitude 1.5 m."""
    rng = np.random.default_rng(seed)
    planner = PlannerConfig(candidates=CandidatesConfig(magnitude=1.5, headings=headings))
    belief = Belief(
        robot_mean=rng.uniform(0, 10, (n, 2)),
        robot_cov=np.eye(2 * n),
        target_mean=rng.uniform(0, 10, (m, 2)),
        target_cov=np.tile(10 * np.eye(2), (m, 1, 1)),
    )
    model = SystemModel.from_config(ModelConfig())
    return PlanningProblem(belief, model, planner, candidate_inputs(planner.candidates))


def benchmark_problem_json(n: int, m: int) -> dict:
    """:func:`benchmark_problem` as the JSON `safetrack plan` and `safetrack serve` read."""
    problem = benchmark_problem(n, m)
    b = problem.belief
    return {
        "robots": {"mean": b.robot_mean.tolist(), "cov": b.robot_cov.tolist()},
        "targets": {"mean": b.target_mean.tolist(), "cov": b.target_cov.tolist()},
        "planner": problem.planner.model_dump(mode="json"),
        "seed": problem.seed,
    }


def safe_grid(n: int, spacing: float = 3.6) -> np.ndarray:
    """A connected, collision-free team: n robots on a square grid."""
    cols = int(np.ceil(np.sqrt(n)))
    index = np.arange(n)
    return spacing * np.stack([index % cols, index // cols], axis=-1).astype(float)
