"""The true world: robots (through a backend), targets on their scenario trajectories,
and the measurements drawn from the true states."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from safetrack.config import GpsConfig, Scenario, TargetMotionConfig, layout_positions
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements, draw_measurements


class TargetTrajectories:
    """True target motion, one step at a time.

    - ``constant_velocity``: p += v (m per step);
    - ``waypoints``: move at ``speed`` towards the next waypoint of the target's route,
      cycling through the route;
    - ``random_walk``: p += N(0, std^2 I), drawn from the scenario's Generator.
    """

    def __init__(self, positions: np.ndarray, motion: TargetMotionConfig):
        self.positions = np.array(positions, dtype=float)
        self.motion = motion
        self.next_waypoint = np.zeros(len(self.positions), dtype=int)

    def advance(self, rng: np.random.Generator) -> np.ndarray:
        motion = self.motion
        if motion.kind == "constant_velocity":
            self.positions = self.positions + np.asarray(motion.velocities, dtype=float)
        elif motion.kind == "random_walk":
            self.positions = self.positions + motion.std * rng.standard_normal(self.positions.shape)
        else:
            for j, route in enumerate(motion.waypoints):
                self.positions[j] = self._towards(j, np.asarray(route, dtype=float))
        return self.positions

    def _towards(self, j: int, route: np.ndarray) -> np.ndarray:
        position, budget = self.positions[j].copy(), self.motion.speed
        for _ in range(len(route)):  # may pass several close waypoints in one step
            goal = route[self.next_waypoint[j] % len(route)]
            gap = np.linalg.norm(goal - position)
            if gap > budget:
                return position + budget * (goal - position) / gap
            position, budget = goal.copy(), budget - gap
            self.next_waypoint[j] = (self.next_waypoint[j] + 1) % len(route)
        return position


def gps_schedule(gps: GpsConfig, step: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Step ``step``'s GPS conditions (reference 8): (N,) bool, which robots' receivers are
    out, and (N, 2) m, the spoofing bias each fix carries."""
    out = np.zeros(n, dtype=bool)
    bias = np.zeros((n, 2))
    for window in gps.outages:
        if window.covers(step):
            out[window.robots] = True
    for fault in gps.faults:
        if fault.covers(step):
            bias[fault.robots] += fault.bias
    return out, bias


class World:
    """Truth for one run. Random draws, in this order each step: the robots' process noise
    (inside the backend), the targets' motion noise, the measurements.

    ``step_index`` counts the steps taken (0 before the first): GPS outages and faults
    (``scenario.gps``) apply to the measurements of the steps they name."""

    def __init__(self, scenario: Scenario, model: SystemModel, rng: np.random.Generator):
        self.model = model
        self.gps = scenario.gps
        self.step_index = 0
        robots = layout_positions(scenario.robots.initial, rng)
        targets = layout_positions(scenario.targets.initial, rng)
        self.robots = make_backend(scenario, robots, model)
        self.targets = TargetTrajectories(targets, scenario.targets.motion)
        if scenario.backend == "quadrotor":  # the paper's ground robots: unicycles
            from safetrack.sim.quadrotor import UnicycleTargets

            self.targets = UnicycleTargets(self.targets, scenario.quadrotor, scenario.dt)

    @property
    def robot_positions(self) -> np.ndarray:
        return self.robots.positions

    @property
    def target_positions(self) -> np.ndarray:
        return self.targets.positions

    def step(self, u: np.ndarray, rng: np.random.Generator) -> None:
        self.robots.advance(u, rng)
        self.targets.advance(rng)
        self.step_index += 1

    def close(self) -> None:
        """Release what the backend holds (the quadrotor's worker processes)."""
        getattr(self.robots, "close", lambda: None)()

    def step_metrics(self) -> dict:
        """The backend's extra metrics of the step just taken (none for kinematics)."""
        return getattr(self.robots, "step_metrics", dict)()

    def measure(self, rng: np.random.Generator) -> Measurements:
        """The measurements of the current true state. Every fix is drawn whatever the
        GPS windows say (the random stream does not depend on them); an outage then
        removes the fix and a fault adds its bias."""
        z = draw_measurements(self.model, self.robot_positions, self.target_positions, rng)
        if not (self.gps.outages or self.gps.faults):
            return z
        out, bias = gps_schedule(self.gps, self.step_index, len(z.gps))
        return replace(z, gps=z.gps + bias, gps_valid=z.gps_valid & ~out)


def make_backend(scenario: Scenario, positions: np.ndarray, model: SystemModel):
    """The robot backend the scenario names; each has ``positions`` and ``advance(u, rng)``."""
    if scenario.backend == "quadrotor":
        from safetrack.sim.quadrotor import QuadrotorRobots

        return QuadrotorRobots(positions, scenario)
    from safetrack.sim.kinematic import KinematicRobots

    return KinematicRobots(positions, np.sqrt(model.robot_process_var))
