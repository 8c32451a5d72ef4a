"""Planners: belief -> desired inputs, every one behind :class:`Planner`.

Adding a planner: write its module with a :class:`Planner` subclass and add one line to
:data:`safetrack.registry.PLANNERS`.
"""

from __future__ import annotations

from pathlib import Path

from safetrack.config import PlannerConfig, ProblemFile, read_json, validate
from safetrack.errors import InputError
from safetrack.planning.base import Planner, PlanningProblem, PlanResult, PlanStatus
from safetrack.planning.objective import Objective, ObjectiveValues
from safetrack.registry import PLANNERS


def planner_names() -> list[str]:
    return list(PLANNERS)


def load_problem(source: str | Path | dict) -> PlanningProblem:
    """A :class:`PlanningProblem` from a problem file (reference 4) or its dict; InputError
    with a one-line message naming the field on bad input."""
    name = "problem" if isinstance(source, dict) else str(source)
    data = source if isinstance(source, dict) else read_json(source)
    return problem_from_file(validate(ProblemFile, data, name), name)


def problem_from_file(problem_file: ProblemFile, name: str) -> PlanningProblem:
    """The :class:`PlanningProblem` of a validated problem file; InputError naming the
    field (prefixed by ``name``) when its parts do not fit together."""
    try:
        return PlanningProblem.from_file(problem_file)
    except ValueError as error:
        raise InputError(f"{name}: {error}") from None


def warm_up(problem: PlanningProblem) -> float:
    """Load the kernels (in their current form) that planning ``problem`` uses, by a
    greedy plan of a two-robot, one-target copy of it (same model and candidates, so the
    same kernel signatures); returns its wall time in ms: the start-up a first plan in a
    process would otherwise count as its own."""
    import time

    import numpy as np

    from safetrack.estimation.belief import Belief

    start = time.perf_counter()
    d = problem.model.target_motion.dim
    tiny = Belief(
        robot_mean=np.array([[0.0, 0.0], [3.0, 0.0]]),
        robot_cov=np.eye(4),
        target_mean=np.ones((1, d)),
        target_cov=np.eye(d)[None],
    )
    config = problem.planner.model_copy(update={"kind": "greedy"})
    copy = PlanningProblem(tiny, problem.model, config, problem.candidates, problem.seed)
    get_planner(config).plan(copy, np.random.default_rng(0))
    return 1e3 * (time.perf_counter() - start)


def get_planner(config: PlannerConfig, **options) -> Planner:
    """The planner ``config.kind``, configured by ``config``."""
    import importlib

    module_name, class_name = PLANNERS[config.kind].split(":")
    return getattr(importlib.import_module(module_name), class_name)(config, **options)


__all__ = [
    "Objective",
    "ObjectiveValues",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlanningProblem",
    "get_planner",
    "load_problem",
    "planner_names",
    "problem_from_file",
    "warm_up",
]
