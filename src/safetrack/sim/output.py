"""Writing a run to its folder (reference 4): metrics.csv, trajectory.npz,
figures/, animation.gif and, last, summary.json. Every file is written to a temporary
name and renamed when complete, so an interrupted run leaves nothing that looks finished.
:mod:`safetrack.sim.load` reads a folder back."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from safetrack.io import atomic_path, write_text
from safetrack.sim.loop import RunResult
from safetrack.sim.metrics import COLUMNS


def summary(result: RunResult) -> dict:
    from safetrack import __version__

    after = result.metrics[1:] or result.metrics  # steps after the first update
    col = lambda key, rows=after: [row[key] for row in rows]  # noqa: E731
    finite_min = lambda values: float(min(values)) if values else math.nan  # noqa: E731
    plan_ms = col("plan_ms")
    statuses = col("qp_status")
    return {
        "scenario": result.scenario.model_dump(mode="json"),
        "seed": result.scenario.seed,
        "version": __version__,
        "steps": len(result.metrics) - 1,
        "final": {
            key: result.metrics[-1][key]
            for key in ("sq_err_robots", "sq_err_targets", "trace_robots", "trace_targets")
        },
        "min_lambda2": {
            "planned": finite_min(col("lambda2_planned")),
            "estimated": finite_min(col("lambda2_est")),
            "true": finite_min(col("lambda2_true")),
        },
        "min_distance": {
            "planned": finite_min(col("min_dist_planned")),
            "estimated": finite_min(col("min_dist_est")),
            "true": finite_min(col("min_dist_true")),
        },
        "plan_ms": {"mean": float(np.mean(plan_ms)), "max": float(np.max(plan_ms))},
        # Mean NEES per dimension over the steps after the first update (1 = consistent).
        "mean_nees": {
            "robots": float(np.mean(col("nees_robots"))),
            "targets": float(np.mean(col("nees_targets"))),
        },
        "qp": {status: statuses.count(status) for status in sorted(set(statuses))},
        # GPS fixes that reached the filter and fixes the gate rejected, over the run
        # (the measurement at t = 0 included).
        "gps": {
            "fixes": int(sum(col("gps_fixes", result.metrics))),
            "rejected": int(sum(col("gps_rejected", result.metrics))),
        },
        "backend": result.backend_metrics.get("summary", {}),
        **({"team": team_summary(result)} if result.network else {}),
    }


def team_summary(result: RunResult) -> dict:
    """Team mode's headline numbers: transport, faults, radio totals, belief spread."""
    rows = result.network[1:]
    total = lambda key: int(sum(row[key] for row in rows))  # noqa: E731
    steps = max(len(rows), 1)
    return {
        "transport": result.team["transport"],
        "estimation": result.team["estimation"],
        "planning": result.team["planning"],
        **(
            {"consensus_novel": result.team["consensus_novel"]}
            if "consensus_novel" in result.team
            else {}
        ),
        "faults": result.team["faults"],
        "messages_delivered": total("messages_delivered"),
        "messages_dropped": total("messages_dropped"),
        "bytes_delivered_per_step": total("bytes_delivered") / steps,
        "timeouts": total("timeouts"),
        # What arrived and was dropped unused (reference 7.6), and inputs clipped to u_max.
        **{
            key: result.team[key]
            for key in ("rejected_by_robots", "rejected_by_world", "inputs_clipped")
            if key in result.team
        },
        "ended": result.team.get("ended"),
        "max_belief_spread": {
            "robots": max((row["belief_spread_robots"] for row in rows), default=0.0),
            "targets": max((row["belief_spread_targets"] for row in rows), default=0.0),
        },
        "median_step_wall_ms": (
            float(np.median([row["step_wall_ms"] for row in rows])) if rows else 0.0
        ),
    }


def _posterior0(result: RunResult) -> dict:
    """The belief the first plan saw (after the measurement at t = 0), as arrays."""
    b = result.posterior0
    if b is None:
        return {}
    return {
        "posterior0_robots": b.robot_mean,
        "posterior0_robot_cov": b.robot_cov,
        "posterior0_targets": b.target_mean,
        "posterior0_target_cov": b.target_cov,
    }


def csv_columns(rows: list[dict], known: tuple[str, ...] = COLUMNS) -> list[str]:
    """The header of the CSV file of ``rows``: ``known``, then a backend's columns in order."""
    extra = [k for row in rows for k in row if k not in known]
    return list(known) + list(dict.fromkeys(extra))


def metrics_csv(rows: list[dict], known: tuple[str, ...] = COLUMNS) -> str:
    buffer = io.StringIO()
    columns = csv_columns(rows, known)
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    return buffer.getvalue()


def write_figures(result: RunResult, out: str | Path) -> list[Path]:
    """A run's figures/ (network.png for a team run, fig2.png, map.png, view3d.png for the
    quadrotor backend); returns the files written."""
    from safetrack.viz.plots import plot_fig2, plot_map

    figures = Path(out) / "figures"
    written = []
    if result.network:
        from safetrack.viz.plots import plot_network

        plot_network(result, figures / "network.png")
        written.append(figures / "network.png")
    plot_fig2(result, figures / "fig2.png")
    plot_map(result, figures / "map.png")
    written += [figures / "fig2.png", figures / "map.png"]
    if "positions_3d" in result.backend_metrics:
        from safetrack.viz.plots import plot_3d

        plot_3d(result, figures / "view3d.png")
        written.append(figures / "view3d.png")
    return written


def write_run(
    result: RunResult, out: str | Path, animation: bool = True, mcap: bool = False
) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "metrics.csv", metrics_csv(result.metrics))
    with atomic_path(out / "trajectory.npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle,
                true_robots=result.true_robots,
                est_robots=result.est_robots,
                robot_cov=result.robot_cov,
                true_targets=result.true_targets,
                est_targets=result.est_targets,
                target_cov=result.target_cov,
                u_des=result.u_des,
                u=result.u,
                gps_used=result.gps_used,
                # Per robot squared position error (T+1, N), m^2: metrics.csv's
                # sq_err_robots is its sum.
                sq_err_per_robot=np.sum((result.est_robots - result.true_robots) ** 2, axis=-1),
                **_posterior0(result),
                **{k: v for k, v in result.backend_metrics.items() if k != "summary"},
                **result.team.get("arrays", {}),
            )
    if result.network:
        from safetrack.team.launch import NETWORK_COLUMNS

        write_text(out / "network.csv", metrics_csv(result.network, NETWORK_COLUMNS))
    write_figures(result, out)
    if mcap:
        from safetrack.viz.foxglove import write_mcap

        write_mcap(result, out / "run.mcap")
    if animation:
        from safetrack.viz.animation import animate_map

        animate_map(result, out / "animation.gif")
    write_text(out / "summary.json", json.dumps(summary(result), indent=1))
    return out
