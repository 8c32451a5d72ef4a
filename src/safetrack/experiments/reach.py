"""The reach bound: what L rounds a step can tell a robot, filtered as well as we can.

Under consensus with L rounds a step nothing is relayed beyond them: robot j's readings of
step s are within L hops of j after step s's rounds, and spread L hops a step on each
later step's radio graph. Whatever a robot's messages carry (readings, information pairs,
anything), at step t it cannot know more than the readings that such paths can have
brought it. :func:`reach_beliefs` runs the centralized filter on exactly those readings, for
each robot and step, re-filtering from the oldest step whose readings it has just heard
of (an out-of-sequence update done by re-running the filter). The ratio of its errors and
traces to the same filter on every reading is the accuracy that L rounds a step cost
before any consensus scheme loses more: a goal below it cannot be met without relaying.

It replays a run's true trajectories and inputs with readings drawn anew from one seed,
and compares both filters on those same draws.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from safetrack.estimation import make_estimator
from safetrack.geometry import pairwise_distances
from safetrack.models import SystemModel
from safetrack.models.measurements import draw_measurements
from safetrack.sim.loop import initial_belief
from safetrack.sim.metrics import estimate_metrics

KEYS = ("sq_err_robots", "sq_err_targets", "trace_robots", "trace_targets")


def reachable(true_robots: np.ndarray, comm_range: float, rounds: int) -> np.ndarray:
    """(T+1, T+1, N, N) bool: ``known[t, s, i, j]``, robot j's readings of step s have
    reached robot i by the end of step t's ``rounds`` rounds (false for s > t). A round
    crosses one link of the radio graph of the step's true positions (T+1, N, 2)."""
    steps, n = true_robots.shape[:2]
    known = np.zeros((steps, steps, n, n), dtype=bool)
    held = np.zeros((steps, n, n), dtype=bool)  # held[s]: who holds whose step-s readings
    for t in range(steps):
        held[t] = np.eye(n, dtype=bool)
        hop = pairwise_distances(true_robots[t]) <= comm_range  # (with itself)
        for _ in range(rounds):
            held[: t + 1] = np.einsum("ik,skj->sij", hop, held[: t + 1]) > 0
        known[t] = held
    return known


def _masked(z, origins: np.ndarray):
    """The readings of the robots in ``origins`` (N,) bool only."""
    return replace(
        z,
        gps_valid=z.gps_valid & origins,
        robots_valid=z.robots_valid & origins[:, None],
        targets_valid=z.targets_valid & origins[:, None],
    )


class Replay:
    """A run (a centralized or team :class:`RunResult` of a scenario without GPS events)
    replayed: its true trajectories and applied inputs, its prior drawn anew, and every
    step's readings drawn anew from ``seed``."""

    def __init__(self, result, seed: int = 0):
        scenario = result.scenario
        if scenario.gps.outages or scenario.gps.faults:
            raise ValueError("the reach bound replays no GPS events: the scenario has some")
        model = SystemModel.from_config(scenario.model, scenario.dt)
        self.estimator = make_estimator(model)
        self.u = result.u
        rng = np.random.default_rng(seed)
        robots, targets = result.true_robots, result.true_targets
        start = SimpleNamespace(robot_positions=robots[0], target_positions=targets[0])
        self.prior = initial_belief(scenario, model, start, rng)
        self.z = [draw_measurements(model, robots[t], targets[t], rng) for t in range(len(robots))]
        if not scenario.sense_before_moving:  # no reading before the first move
            self.z[0] = _masked(self.z[0], np.zeros(robots.shape[1], dtype=bool))

    def step(self, belief, t: int, origins: np.ndarray):
        """The belief after step t from the one after step t - 1 (the prior for t = 0),
        updated with the readings of the robots in ``origins`` (N,) bool. Each reading
        has the noise it has in the filter on every reading: with
        ``model.observer_correlation: bounded`` its observer term counts every robot that
        read its target in the step, not only those in ``origins`` (fewer would weigh a
        reading more for being fused with fewer of its correlated fellows, and the bound
        would compare two filters instead of two sets of readings)."""
        predicted = belief if t == 0 else self.estimator.predict(belief, self.u[t - 1])
        z = self.z[t]
        return self.estimator.update(predicted, _masked(z, origins), z.targets_valid.sum(axis=0))

    def filter(self, origins: np.ndarray) -> list:
        """The beliefs after steps 0.. len(origins) - 1, step s on the readings of the
        robots ``origins[s]`` (S, N) bool."""
        beliefs, belief = [], self.prior
        for t, row in enumerate(origins):
            belief = self.step(belief, t, row)
            beliefs.append(belief)
        return beliefs


def reach_beliefs(result, rounds: int, seed: int = 0) -> tuple[list, list]:
    """A :class:`Replay` of the run: (``everyone``: the filter's belief on every reading,
    per step; ``beliefs[t][i]``: robot i's on the readings within its reach at step t,
    :func:`reachable`)."""
    replay = Replay(result, seed)
    robots = result.true_robots
    steps, n = robots.shape[:2]
    everyone = replay.filter(np.ones((steps, n), dtype=bool))
    known = reachable(robots, result.scenario.safety.comm_range, rounds)
    beliefs = [[None] * n for _ in range(steps)]
    for i in range(n):
        used = np.zeros((steps, n), dtype=bool)  # the readings each posterior holds
        posteriors: list = [None] * steps
        for t in range(steps):
            heard = known[t, : t + 1, i]  # (t+1, N)
            changed = np.flatnonzero(np.any(heard[:t] != used[:t], axis=1))
            first = int(changed[0]) if changed.size else t
            for s in range(first, t + 1):  # re-filter from the oldest news
                before = replay.prior if s == 0 else posteriors[s - 1]
                posteriors[s] = replay.step(before, s, heard[s])
                used[s] = heard[s]
            beliefs[t][i] = posteriors[t]
    return everyone, beliefs


def reach_bound(result, rounds: int, late: slice, seed: int = 0) -> dict:
    """The reach bound of a run (see :func:`reach_beliefs`): errors and traces averaged
    over the robots and the steps ``late`` picks, and each as a ratio to the filter on
    every reading (``*_ratio``), on the same draws."""
    everyone, beliefs = reach_beliefs(result, rounds, seed)
    robots, targets = result.true_robots, result.true_targets
    comm_range = result.scenario.safety.comm_range
    late = range(len(everyone))[late]

    def mean(rows, key):
        return float(np.mean([row[key] for row in rows]))

    full = [estimate_metrics(everyone[t], robots[t], targets[t], comm_range) for t in late]
    bound = [
        estimate_metrics(belief, robots[t], targets[t], comm_range)
        for t in late
        for belief in beliefs[t]
    ]
    out = {}
    for key in KEYS:
        out[key] = mean(bound, key)
        out[key + "_ratio"] = out[key] / mean(full, key)
    return out
