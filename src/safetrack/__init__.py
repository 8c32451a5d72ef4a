"""safetrack: multi-robot joint localization and target tracking with connectivity
maintenance and collision avoidance (Zahroof, Liu, Zhou, Kumar).

The public API in a few names::

    from safetrack import load_problem, get_planner
    problem = load_problem("examples/plan-n4m4.json")
    result = get_planner(problem.planner).plan(problem, rng)
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("safetrack")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"

from safetrack.estimation.belief import Belief  # noqa: E402
from safetrack.planning import PlanningProblem, PlanResult, get_planner, load_problem  # noqa: E402

__all__ = ["Belief", "PlanResult", "PlanningProblem", "get_planner", "load_problem", "__version__"]
