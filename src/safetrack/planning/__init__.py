"""Planners: belief -> desired inputs, every one behind :class:`Planner`.

Adding a planner: write its module with a :class:`Planner` subclass and add one line to
``_REGISTRY``.
"""

from __future__ import annotations

from safetrack.config import PlannerConfig
from safetrack.planning.base import Planner, PlanningProblem, PlanResult, PlanStatus
from safetrack.planning.objective import Objective, ObjectiveValues

# name -> "module:Class", imported on use so that optional dependencies stay optional.
_REGISTRY: dict[str, str] = {
    "greedy": "safetrack.planning.greedy:GreedyPlanner",
    "random": "safetrack.planning.random:RandomPlanner",
    "exhaustive": "safetrack.planning.exhaustive:ExhaustivePlanner",
    "nlp": "safetrack.planning.nlp:UnboundedNLPPlanner",
    "nlp-bounded": "safetrack.planning.nlp:BoundedNLPPlanner",
}


def planner_names() -> list[str]:
    return list(_REGISTRY)


def get_planner(config: PlannerConfig, **options) -> Planner:
    """The planner ``config.kind``, configured by ``config``."""
    import importlib

    module_name, class_name = _REGISTRY[config.kind].split(":")
    return getattr(importlib.import_module(module_name), class_name)(config, **options)


__all__ = [
    "Objective",
    "ObjectiveValues",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlanningProblem",
    "get_planner",
    "planner_names",
]
