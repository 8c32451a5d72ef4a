"""The `gps` section of `safetrack bench` (reference 1 and 8): what sensing before moving
buys on the paper settings and random episodes, and how gps-denied-n5m5's robots fare
without a fix, with a spoofed one, with and without the gate."""

from __future__ import annotations

import numpy as np

from safetrack.config import Scenario, load_scenario
from safetrack.experiments.bench_core import Section, about, each
from safetrack.sim.loop import RunResult, run_scenario

PAPER = ("paper-n4m5", "paper-n5m5", "paper-n6m5")


def _sensing(scenario: Scenario, sense: bool) -> Scenario:
    return scenario.model_copy(update={"sense_before_moving": sense})


def _gps(scenario: Scenario, **update) -> Scenario:
    return scenario.model_copy(update={"gps": scenario.gps.model_copy(update=update)})


def bench_first_step(names=PAPER, backends=("kinematic", "quadrotor"), steps=None) -> list[dict]:
    """Paper settings, each backend, planning step 1 on the bare prior (before) or after
    the measurement at t = 0 (after): true minimum distance at step 1 and from step 1
    on, the smallest true lambda_2, the mean target error."""
    rows = []
    for backend in backends:
        for name in names:
            for sense in (False, True):
                scenario = _sensing(load_scenario(name, backend=backend, steps=steps), sense)
                metrics = run_scenario(scenario).metrics[1:]
                rows.append(
                    {
                        "section": "gps-first-step",
                        "scenario": name,
                        "backend": backend,
                        "sense_before_moving": sense,
                        "steps": len(metrics),
                        "d_min": scenario.safety.d_min,
                        "min_dist_true_step1": metrics[0]["min_dist_true"],
                        "min_dist_true": min(m["min_dist_true"] for m in metrics),
                        "min_lambda2_true": min(m["lambda2_true"] for m in metrics),
                        "mean_sq_err_targets": float(
                            np.mean([m["sq_err_targets"] for m in metrics])
                        ),
                        "mean_sq_err_robots": float(np.mean([m["sq_err_robots"] for m in metrics])),
                    }
                )
    return rows


def bench_episodes(episodes: int = 200, steps: int = 30) -> list[dict]:
    """Random episodes (experiments.episodes, kappa = 2): the share of steps whose true
    minimum distance is below d_min and d_min - 0.5, before and after."""
    from safetrack.experiments.episodes import safety_statistics

    rows = []
    for sense in (False, True):
        totals = safety_statistics(episodes, steps, 2.0, sense_before_moving=sense)
        rows.append(
            {
                "section": "gps-episodes",
                "sense_before_moving": sense,
                "episodes": episodes,
                "steps": totals["steps"],
                "true_closer": totals["true_closer"] / totals["steps"],
                "true_closer_by_0.5": totals["true_closer_by_0.5"] / totals["steps"],
                "true_disconnected": totals["true_disconnected"] / totals["steps"],
                "min_true_distance": totals["min_true_distance"],
            }
        )
    return rows


def _errors(result: RunResult) -> np.ndarray:
    return np.sum((result.est_robots - result.true_robots) ** 2, axis=-1)  # (T+1, N)


def _position_traces(result: RunResult) -> np.ndarray:
    cov = result.robot_cov
    return cov[:, ::2, ::2].diagonal(axis1=1, axis2=2) + cov[:, 1::2, 1::2].diagonal(
        axis1=1, axis2=2
    )  # (T+1, N) tr P_ii


def _nearest_with_gps(result: RunResult, robot: int, rows: slice) -> float:
    """Mean true distance from ``robot`` to the nearest robot whose fix reached the
    filter, over the steps ``rows`` (robots without a fix at a step do not count)."""
    distances = []
    for t in range(*rows.indices(len(result.metrics))):
        others = [j for j in np.flatnonzero(result.gps_used[t]) if j != robot]
        if others:
            gaps = result.true_robots[t, others] - result.true_robots[t, robot]
            distances.append(float(np.min(np.linalg.norm(gaps, axis=1))))
    return float(np.mean(distances)) if distances else float("nan")


def bench_denied(name: str = "gps-denied-n5m5") -> list[dict]:
    """gps-denied-n5m5 against the same scenario and seed without its windows (nominal)
    and without the gate: per denied robot its error during the outage, the steps until
    its covariance is back within 1.5x nominal, its distance to the nearest robot with a
    fix; for the spoofed robot its error during the fault, gated and not."""
    scenario = load_scenario(name)
    runs = {
        "gated": run_scenario(scenario),
        "open": run_scenario(_gps(scenario, gate=None)),
        "nominal": run_scenario(_gps(scenario, outages=[], faults=[])),
    }
    errors = {k: _errors(r) for k, r in runs.items()}
    traces = {k: _position_traces(r) for k, r in runs.items()}
    rows = []
    for outage in scenario.gps.outages:
        window = slice(outage.from_, outage.to + 1)
        before = slice(1, outage.from_)
        for robot in outage.robots:
            nominal = float(errors["nominal"][1:, robot].mean())
            after = np.flatnonzero(
                traces["gated"][outage.to + 1 :, robot]
                <= 1.5 * traces["nominal"][outage.to + 1 :, robot]
            )
            rows.append(
                {
                    "section": "gps-outage",
                    "robot": robot,
                    "window": [outage.from_, outage.to],
                    "nominal_sq_err": nominal,
                    "outage_sq_err": float(errors["gated"][window, robot].mean()),
                    "outage_max_sq_err": float(errors["gated"][window, robot].max()),
                    "outage_trace": float(traces["gated"][window, robot].mean()),
                    "nominal_trace": float(traces["nominal"][window, robot].mean()),
                    "steps_to_recover": int(after[0]) + 1 if after.size else None,
                    "nearest_gps_before": _nearest_with_gps(runs["gated"], robot, before),
                    "nearest_gps_during": _nearest_with_gps(runs["gated"], robot, window),
                    "nominal_nearest_during": _nearest_with_gps(runs["nominal"], robot, window),
                }
            )
    for fault in scenario.gps.faults:
        window = slice(fault.from_, fault.to + 1)
        for robot in fault.robots:
            rows.append(
                {
                    "section": "gps-fault",
                    "robot": robot,
                    "window": [fault.from_, fault.to],
                    "bias": fault.bias,
                    "nominal_sq_err": float(errors["nominal"][1:, robot].mean()),
                    "gated_sq_err": float(errors["gated"][window, robot].mean()),
                    "gated_max_sq_err": float(errors["gated"][window, robot].max()),
                    "open_sq_err": float(errors["open"][window, robot].mean()),
                    "open_max_sq_err": float(errors["open"][window, robot].max()),
                    "rejected": int(sum(m["gps_rejected"] for m in runs["gated"].metrics)),
                    "rejected_in_window": int(
                        sum(m["gps_rejected"] for m in runs["gated"].metrics[window])
                    ),
                    "team_sq_err_gated": float(errors["gated"][window].sum(axis=1).mean()),
                    "team_sq_err_open": float(errors["open"][window].sum(axis=1).mean()),
                }
            )
    return rows


def bench_gps(quick: bool = False) -> list[dict]:
    """What sensing before moving buys on the paper settings and random episodes, and how
    gps-denied-n5m5's robots fare without a fix and with a spoofed one, with and without
    the gate."""
    if quick:
        return bench_first_step(("paper-n4m5",), ("kinematic",)) + bench_episodes(5, 10)
    return bench_first_step() + bench_episodes() + bench_denied()


def format_gps_row(row: dict) -> str:
    section = row["section"]
    if section == "gps-first-step":
        when = "after " if row["sense_before_moving"] else "before"
        return (
            f"gps first step {row['backend']:9s} {row['scenario']:10s} {when} (sense first "
            f"{'on' if row['sense_before_moving'] else 'off'}): true min distance step 1 "
            f"{row['min_dist_true_step1']:.2f} m, from step 1 {row['min_dist_true']:.2f} m "
            f"(d_min {row['d_min']:g}); min true lambda2 {row['min_lambda2_true']:.4f}; "
            f"mean sq. error targets {row['mean_sq_err_targets']:.3f}, robots "
            f"{row['mean_sq_err_robots']:.3f} m^2 ({row['steps']} steps)"
        )
    if section == "gps-episodes":
        return (
            f"gps episodes sense first {'on ' if row['sense_before_moving'] else 'off'}: "
            f"{row['episodes']} episodes, {row['steps']} steps; true distance below d_min in "
            f"{100 * row['true_closer']:.2f} % of steps, below d_min - 0.5 in "
            f"{100 * row['true_closer_by_0.5']:.2f} %, disconnected "
            f"{100 * row['true_disconnected']:.2f} %; min true distance "
            f"{row['min_true_distance']:.2f} m"
        )
    if section == "gps-outage":
        recover = row["steps_to_recover"]
        return (
            f"gps outage robot {row['robot']} steps {row['window'][0]}..{row['window'][1]}: "
            f"sq. error {row['outage_sq_err']:.3f} m^2 (max {row['outage_max_sq_err']:.3f}) "
            f"against nominal {row['nominal_sq_err']:.3f} "
            f"({row['outage_sq_err'] / row['nominal_sq_err']:.2f}x); tr P_ii "
            f"{row['outage_trace']:.3f} against {row['nominal_trace']:.3f} m^2, back within "
            f"1.5x nominal {recover if recover is not None else 'never'} step(s) after; "
            f"nearest robot with GPS {row['nearest_gps_before']:.2f} m before, "
            f"{row['nearest_gps_during']:.2f} m during (nominal run: "
            f"{row['nominal_nearest_during']:.2f} m)"
        )
    return (
        f"gps fault robot {row['robot']} steps {row['window'][0]}..{row['window'][1]} bias "
        f"{row['bias']} m: sq. error gated {row['gated_sq_err']:.3f} m^2 (max "
        f"{row['gated_max_sq_err']:.3f}), no gate {row['open_sq_err']:.3f} (max "
        f"{row['open_max_sq_err']:.3f}), nominal {row['nominal_sq_err']:.3f} "
        f"({row['gated_sq_err'] / row['nominal_sq_err']:.2f}x / "
        f"{row['open_sq_err'] / row['nominal_sq_err']:.2f}x); rejected {row['rejected_in_window']}"
        f" in the window, {row['rejected']} in the run; team sq. error gated "
        f"{row['team_sq_err_gated']:.3f}, no gate {row['team_sq_err_open']:.3f} m^2"
    )


SECTIONS = (
    Section(
        "gps",
        bench_gps,
        each(format_gps_row),
        ("gps-first-step", "gps-episodes", "gps-outage", "gps-fault"),
        about(bench_gps),
    ),
)
