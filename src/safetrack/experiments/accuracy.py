"""How a run's filter is judged against another's: its rows past the prior's transient,
and its mean errors, traces and NEES there (the bench's team sections and the tests of
consensus use the same)."""

from __future__ import annotations

import numpy as np

from safetrack.config import Scenario

JUDGED = ("sq_err_robots", "sq_err_targets", "trace_robots", "trace_targets")


def late_steps(rows: int) -> slice:
    """From step 5 (after the prior's transient), or the second half of a shorter run."""
    return slice(5, None) if rows > 10 else slice(rows // 2, None)


def late_rows(metrics: list[dict]) -> list[dict]:
    """The metrics rows that judge a filter (:func:`late_steps`)."""
    return metrics[late_steps(len(metrics))]


def accuracy(result) -> dict:
    """Mean squared errors, traces and NEES (robots and targets) over the late rows."""
    late = late_rows(result.metrics)
    keys = (*JUDGED, "nees_robots", "nees_targets")
    return {k: float(np.mean([m[k] for m in late])) for k in keys}


def with_team(scenario: Scenario, **team) -> Scenario:
    """The scenario with these `team:` settings changed."""
    return scenario.model_copy(update={"team": scenario.team.model_copy(update=team)})
