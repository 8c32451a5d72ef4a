"""Planners: belief -> desired inputs, every one behind :class:`Planner`.

Adding a planner: write its module with a :class:`Planner` subclass and add one line to
:data:`safetrack.registry.PLANNERS`; another package adds one as a plugin, an entry point
in the group ``safetrack.planners`` naming its class (reference 4.1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safetrack.config import PlannerConfig, ProblemFile, read_json, validate
from safetrack.errors import InputError
from safetrack.planning.base import Planner, PlanningProblem, PlanResult, PlanStatus
from safetrack.planning.objective import Objective, ObjectiveValues
from safetrack.registry import PLANNERS, kinds, load, say_error, source


def planner_names() -> list[str]:
    """The built-in planners, then the plugins'."""
    return kinds("planner")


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
    """The planner ``config.kind``, configured by ``config``; a plugin's planner comes
    wrapped in :class:`PluginPlanner` (InputError if its entry point does not load or
    does not name a :class:`Planner` subclass)."""
    import importlib

    if config.kind not in PLANNERS:
        return PluginPlanner.of(config, **options)
    module_name, class_name = PLANNERS[config.kind].split(":")
    return getattr(importlib.import_module(module_name), class_name)(config, **options)


class PluginPlanner(Planner):
    """A plugin's planner, its decisions checked before anything acts on them: a
    :class:`PlanResult` whose controls are (N, 2) finite numbers (InputError otherwise,
    naming the plugin)."""

    def __init__(self, planner: Planner, source: str):
        super().__init__(planner.config)
        self.planner, self.source = planner, source
        self.name = getattr(planner, "name", planner.config.kind)

    @classmethod
    def of(cls, config: PlannerConfig, **options) -> PluginPlanner:
        try:
            target = load("planner", config.kind)
        except ValueError as error:
            raise InputError(str(error)) from None
        declared = source("planner", config.kind)
        if not (isinstance(target, type) and issubclass(target, Planner)):
            raise InputError(
                f"planner {config.kind!r}: its plugin's {declared} names {target!r}, not a "
                "subclass of safetrack.planning.Planner"
            )
        try:
            planner = target(config, **options)
        except Exception as error:  # its signature or its code: the plugin's to fix
            raise InputError(
                f"planner {config.kind!r} ({declared}): {target.__name__}(config) failed: "
                f"{say_error(error)}"
            ) from None
        return cls(planner, declared)

    def plan(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        return self._checked(self.planner.plan(problem, rng), problem)

    def choose(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        return self._checked(self.planner.choose(problem, rng), problem)

    def _checked(self, result: PlanResult, problem: PlanningProblem) -> PlanResult:
        n = problem.belief.n_robots
        if not isinstance(result, PlanResult):
            raise InputError(
                f"planner {self.config.kind!r} ({self.source}) returned {type(result).__name__}"
                ", not a safetrack.planning.PlanResult"
            )
        controls = np.asarray(result.controls)
        if controls.shape != (n, 2) or controls.dtype.kind != "f":
            raise InputError(
                f"planner {self.config.kind!r} ({self.source}) returned {controls.dtype} "
                f"controls of shape {controls.shape} for {n} robots; a planner returns (N, 2) "
                "floats"
            )
        if not np.all(np.isfinite(controls)):
            raise InputError(
                f"planner {self.config.kind!r} ({self.source}) returned controls that are "
                "not finite"
            )
        return result


__all__ = [
    "Objective",
    "ObjectiveValues",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlanningProblem",
    "PluginPlanner",
    "get_planner",
    "load_problem",
    "planner_names",
    "problem_from_file",
    "warm_up",
]
