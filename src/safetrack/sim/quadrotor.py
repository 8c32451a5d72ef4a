"""The quadrotor backend (extra ``quad``): the paper's Gazebo Hummingbirds as RotorPy
``Multirotor`` models with ``hummingbird_params``, and its Scarab ground robots as
unicycles.

Each planning step of ``dt`` seconds, every drone tracks a smooth reference from where it
is to where the safety filter's displacement u sends it: a minimum-jerk segment
p0 + b(s) u, b(s) = 10 s^3 - 15 s^4 + 6 s^5, s = t / dt (at rest at both ends, peak speed
1.875 |u| / dt), with its velocity and acceleration as feed-forward, at a fixed
altitude, through RotorPy's SE3 controller. Physics and control run at ``physics_hz``.
The run starts on the ground: the altitude reference climbs from 0 during the first
``takeoff_time`` seconds (the same blend), while the planar reference already moves.

RotorPy draws its motor noise from numpy's global random state; here that draw is made
from the scenario's Generator instead (same model: Gaussian noise of ``motor_noise_std``
rad/s added to the rotor speeds after each physics step), so runs stay deterministic.

The estimator, planner and safety filter are unchanged: only the truth advances
differently, and the estimator's q_r now stands for tracking error.
"""

from __future__ import annotations

import numpy as np

from safetrack.config import QuadrotorConfig, Scenario
from safetrack.errors import InputError
from safetrack.models.sensors import wrap_angle
from safetrack.results import QUADROTOR_COLUMNS

try:
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.hummingbird_params import quad_params as HUMMINGBIRD
    from rotorpy.vehicles.multirotor import Multirotor
except ImportError:  # the `quad` extra is not installed
    Multirotor = None

GRAVITY = 9.81
# The metrics.csv columns this backend adds to every step after the first.
STEP_COLUMNS = QUADROTOR_COLUMNS


def min_jerk(s: float) -> tuple[float, float, float]:
    """b(s), b'(s), b''(s) of the minimum-jerk blend on s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        30 * s**2 - 60 * s**3 + 30 * s**4,
        60 * s - 180 * s**2 + 120 * s**3,
    )


def rk4(f, s: np.ndarray, t_step: float, substeps: int) -> np.ndarray:
    """The classical fourth-order Runge-Kutta method for the autonomous ODE s' = f(s) over
    ``t_step`` in ``substeps`` equal steps."""
    h = t_step / substeps
    for _ in range(substeps):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


if Multirotor is not None:

    class SeededMultirotor(Multirotor):
        """RotorPy's Multirotor with its motor-noise draw taken from a Generator and, with
        ``integrator="rk4"``, its own equations (``Multirotor._s_dot_fn``) integrated by
        fixed-step RK4 instead of a ``solve_ivp`` call per physics step. The stiffest
        mode is the motors' first-order lag (tau_m = 5 ms for the Hummingbird); RK4 is
        stable for steps up to 2.78 tau_m, and steps of at most 2 tau_m are taken (one
        step, four derivative calls, at 100 Hz). Measured against RotorPy's RK45 on
        paper-n6m5: `safetrack bench --sections quadrotor`."""

        def __init__(
            self,
            params: dict,
            state: dict,
            noise_std: float,
            rng: np.random.Generator,
            integrator: str = "rk4",
        ):
            super().__init__(
                {**params, "motor_noise_std": 0.0},
                initial_state=state,
                control_abstraction="cmd_motor_speeds",
            )
            self.noise_std = noise_std
            self.rng = rng
            self.integrator = integrator

        def step(self, state, control, t_step):
            if self.integrator == "rk45":  # RotorPy's own step, solve_ivp(RK45)
                state = super().step(state, control, t_step)
            else:  # Multirotor.step with the integration by rk4
                cmd = np.clip(
                    self.get_cmd_motor_speeds(state, control),
                    self.rotor_speed_min,
                    self.rotor_speed_max,
                )
                substeps = max(1, int(np.ceil(t_step / (2.0 * self.tau_m) - 1e-9)))
                s = rk4(
                    lambda s: self._s_dot_fn(0.0, s, cmd), self._pack_state(state), t_step, substeps
                )
                state = self._unpack_state(s)
                state["q"] = state["q"] / np.linalg.norm(state["q"])
                if self._enable_ground and self._on_ground(state):
                    state = self._handle_vehicle_on_ground(state)
                state["rotor_speeds"] = np.clip(
                    state["rotor_speeds"], self.rotor_speed_min, self.rotor_speed_max
                )
            if self.noise_std > 0:
                noisy = state["rotor_speeds"] + self.rng.normal(
                    0.0, self.noise_std, self.num_rotors
                )
                state["rotor_speeds"] = np.clip(noisy, self.rotor_speed_min, self.rotor_speed_max)
            return state


class Fleet:
    """Some of the drones, flown one planning step at a time: their RotorPy vehicles (each
    drawing its motor noise from its own stream, ``SeedSequence([seed, 3, i])``, so that
    a drone's flight does not depend on which process flies it), their states and an SE3
    controller. ``QuadrotorRobots`` keeps one here or one per worker process."""

    def __init__(self, indices, states, config: QuadrotorConfig, dt: float, seed: int):
        self.config, self.dt = config, dt
        self.states = list(states)
        self.controller = SE3Control(HUMMINGBIRD)
        self.vehicles = [
            SeededMultirotor(
                HUMMINGBIRD,
                state,
                config.motor_noise_std,
                np.random.default_rng([seed, 3, int(i)]),
                config.integrator,
            )
            for i, state in zip(indices, self.states, strict=True)
        ]

    def _altitude_reference(self, t: float) -> tuple[float, float, float]:
        b, db, ddb = min_jerk(t / self.config.takeoff_time)  # the same blend for the climb
        T, h = self.config.takeoff_time, self.config.altitude
        return h * b, h * db / T, h * ddb / T**2

    def fly(self, starts: np.ndarray, u: np.ndarray, time: float) -> list:
        """Every drone of the fleet from starts (K, 2) towards starts + u over one step
        beginning at ``time``; returns the new states."""
        substeps = int(round(self.config.physics_hz * self.dt))
        h = self.dt / substeps
        for k in range(substeps):
            t_local = k * h
            b, db, ddb = min_jerk(t_local / self.dt)
            z, dz, ddz = self._altitude_reference(time + t_local)
            for i, vehicle in enumerate(self.vehicles):
                flat = {
                    "x": np.array([*(starts[i] + b * u[i]), z]),
                    "x_dot": np.array([*(db * u[i] / self.dt), dz]),
                    "x_ddot": np.array([*(ddb * u[i] / self.dt**2), ddz]),
                    "x_dddot": np.zeros(3),
                    "x_ddddot": np.zeros(3),
                    "yaw": 0.0,
                    "yaw_dot": 0.0,
                }
                control = self.controller.update(time + t_local, self.states[i], flat)
                self.states[i] = vehicle.step(self.states[i], control, h)
        return self.states


def _fleet_worker(connection, indices, states, config, dt, seed) -> None:
    """A worker process: fly its fleet each time the parent sends (starts, u, time);
    ends on None, or when the parent is gone (the pipe closes)."""
    fleet = Fleet(indices, states, config, dt, seed)
    try:
        while (request := connection.recv()) is not None:
            connection.send(fleet.fly(*request))
    except (EOFError, KeyboardInterrupt):
        pass


class QuadrotorRobots:
    """True drone states; ``positions`` (N, 2) are the planar parts, in metres. With
    ``quadrotor.workers`` > 1 the drones are shared out among that many spawned worker
    processes (the same flights: each drone's noise is its own); ``close()`` stops them."""

    def __init__(self, positions: np.ndarray, scenario: Scenario):
        if Multirotor is None:
            raise InputError("backend: quadrotor needs rotorpy (pip install 'safetrack[quad]')")
        self.config: QuadrotorConfig = scenario.quadrotor
        self.dt = scenario.dt
        self.seed = scenario.seed
        self.hover_speed = np.sqrt(HUMMINGBIRD["mass"] * GRAVITY / (4 * HUMMINGBIRD["k_eta"]))
        self.states = [
            {
                "x": np.array([p[0], p[1], 0.0]),
                "v": np.zeros(3),
                "q": np.array([0.0, 0.0, 0.0, 1.0]),
                "w": np.zeros(3),
                "wind": np.zeros(3),
                "rotor_speeds": np.full(4, self.hover_speed),
            }
            for p in positions
        ]
        n = len(self.states)
        self.groups = [
            g for g in np.array_split(np.arange(n), min(self.config.workers, n)) if g.size
        ]
        self.fleet = None  # in this process (one group)
        self.workers: list = []  # (process, connection) per group otherwise
        if len(self.groups) == 1:
            self.fleet = Fleet(self.groups[0], self.states, self.config, self.dt, self.seed)
        else:
            self._start_workers()
        self.time = 0.0
        self.history_3d = [self.positions_3d()]
        self.tracking_errors: list[np.ndarray] = []
        self._last: dict = {}

    def _start_workers(self) -> None:
        import multiprocessing
        import weakref

        context = multiprocessing.get_context("spawn")
        for group in self.groups:
            parent, child = context.Pipe()
            process = context.Process(
                target=_fleet_worker,
                args=(
                    child,
                    group,
                    [self.states[i] for i in group],
                    self.config,
                    self.dt,
                    self.seed,
                ),
                daemon=True,
                name=f"safetrack-drones-{group[0]}",
            )
            process.start()
            child.close()
            self.workers.append((process, parent))
        self._finalizer = weakref.finalize(self, _stop_workers, list(self.workers))

    def close(self) -> None:
        """Stop the worker processes (if any)."""
        if self.workers:
            self._finalizer()
            self.workers = []

    @property
    def positions(self) -> np.ndarray:
        return np.array([s["x"][:2] for s in self.states])

    def positions_3d(self) -> np.ndarray:
        return np.array([s["x"].copy() for s in self.states])

    def advance(self, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Fly every drone through one planning step towards its start + u (N, 2). (The
        drones' noise is their own; ``rng``, the run's stream, is not drawn from.)"""
        starts = self.positions
        if self.fleet is not None:
            self.states = list(self.fleet.fly(starts, u, self.time))
        else:
            try:
                for group, (_, connection) in zip(self.groups, self.workers, strict=True):
                    connection.send((starts[group], u[group], self.time))
                for group, (_, connection) in zip(self.groups, self.workers, strict=True):
                    for i, state in zip(group, connection.recv(), strict=True):
                        self.states[i] = state
            except (EOFError, OSError) as error:
                self.close()
                raise RuntimeError(f"a quadrotor worker process died ({error!r})") from None
        self.time += self.dt
        error = np.linalg.norm(self.positions - (starts + u), axis=1)
        self.tracking_errors.append(error)
        self.history_3d.append(self.positions_3d())
        altitude = self.positions_3d()[:, 2]
        self._last = dict(
            zip(
                STEP_COLUMNS,
                (float(error.max()), float(altitude.min()), float(altitude.max())),
                strict=True,
            )
        )
        return self.positions

    def step_metrics(self) -> dict:
        """Extra metrics.csv columns of the step just flown."""
        return dict(self._last)

    def metrics(self) -> dict:
        """Arrays for trajectory.npz and the summary."""
        errors = np.array(self.tracking_errors)
        positions = np.array(self.history_3d)
        times = self.dt * np.arange(len(positions))
        after_takeoff = positions[times > self.config.takeoff_time, :, 2]
        return {
            "positions_3d": positions,
            "tracking_error": errors,
            "summary": {
                "tracking_error_max_m": float(errors.max()) if errors.size else 0.0,
                "tracking_error_median_m": float(np.median(errors)) if errors.size else 0.0,
                "altitude_range_after_takeoff_m": [
                    float(after_takeoff.min()) if after_takeoff.size else float("nan"),
                    float(after_takeoff.max()) if after_takeoff.size else float("nan"),
                ],
            },
        }


def _stop_workers(workers) -> None:
    for _process, connection in workers:
        try:
            connection.send(None)
        except (BrokenPipeError, OSError):
            pass
    for process, connection in workers:
        process.join(timeout=5)
        if process.is_alive():
            process.kill()
            process.join()
        connection.close()


class UnicycleTargets:
    """Ground vehicles with unicycle kinematics (speed and turn-rate limits) that follow
    the scenario's target trajectories: each step the reference advances one step and
    each vehicle steers towards it (pure pursuit), integrated at ``physics_hz``."""

    def __init__(self, reference, config: QuadrotorConfig, dt: float):
        self.reference = reference
        self.config = config
        self.dt = dt
        self.positions = reference.positions.copy()
        self.heading = np.zeros(len(self.positions))
        self._headed = False

    def advance(self, rng: np.random.Generator) -> np.ndarray:
        goal = self.reference.advance(rng).copy()
        if not self._headed:  # start facing the first goal
            delta = goal - self.positions
            self.heading = np.arctan2(delta[:, 1], delta[:, 0])
            self._headed = True
        substeps = max(1, int(round(self.config.physics_hz * self.dt / 10)))
        h = self.dt / substeps
        for _ in range(substeps):
            delta = goal - self.positions
            distance = np.linalg.norm(delta, axis=1)
            error = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - self.heading)
            turn = np.clip(
                4.0 * error, -self.config.target_max_turn_rate, self.config.target_max_turn_rate
            )
            speed = np.clip(distance / self.dt, 0.0, self.config.target_max_speed) * np.maximum(
                np.cos(error), 0.0
            )
            self.heading = self.heading + turn * h
            self.positions = self.positions + (speed * h)[:, None] * np.stack(
                [np.cos(self.heading), np.sin(self.heading)], axis=-1
            )
        return self.positions
