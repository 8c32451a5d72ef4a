"""safetrack: multi-robot joint localization and target tracking with connectivity
maintenance and collision avoidance (Zahroof, Liu, Zhou, Kumar).

The public API in a few names::

    from safetrack import load_problem, get_planner
    problem = load_problem("examples/plan-n4m4.json")
    result = get_planner(problem.planner).plan(problem, rng)
    run = load_run("results/paper-n4m5")  # a finished run's folder, as the loop returned it
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("safetrack")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"

# The public names load on first use (PEP 562): `import safetrack` and every command that
# does not plan stay free of the planner's compiled kernels (numba) and their start-up.
_LAZY = {
    "Belief": "safetrack.estimation.belief",
    "PlanResult": "safetrack.planning",
    "PlanningProblem": "safetrack.planning",
    "get_planner": "safetrack.planning",
    "load_problem": "safetrack.planning",
    "load_run": "safetrack.sim.load",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'safetrack' has no attribute {name!r}")


__all__ = [
    "Belief",
    "PlanResult",
    "PlanningProblem",
    "get_planner",
    "load_problem",
    "load_run",
    "__version__",
]
