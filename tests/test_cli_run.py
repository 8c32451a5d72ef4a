"""`safetrack run`, `scenarios`, `show`: outputs, and bad scenarios (one line, exit 2,
nothing written)."""

import csv
import json

import numpy as np
import pytest
import yaml

from safetrack.cli import main
from safetrack.config import builtin_scenarios
from safetrack.sim.metrics import TIMING_COLUMNS

BASE_TEXT = builtin_scenarios()["paper-n4m5"]
BASE = yaml.safe_load(BASE_TEXT)
SEED_LINE = BASE_TEXT.splitlines().index("seed: 0") + 1
U_MAX_LINE = BASE_TEXT.splitlines().index("  u_max: 1.0") + 1


def write(tmp_path, data, name="s.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def test_run_writes_every_output(capsys, tmp_path):
    out = tmp_path / "out"
    code = main(["run", "paper-n4m5", "--steps", "4", "--out", str(out), "--quiet"])
    assert code == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [0, 1, 2, 3, 4]
    data = np.load(out / "trajectory.npz")
    assert data["true_robots"].shape == (5, 4, 2) and data["u"].shape == (4, 4, 2)
    assert data["target_cov"].shape == (5, 5, 2, 2)
    # metrics.csv agrees with trajectory.npz, recomputed here row by row.
    for t, row in enumerate(rows):
        true, est = data["true_robots"][t], data["est_robots"][t]
        assert float(row["sq_err_robots"]) == pytest.approx(np.sum((est - true) ** 2), rel=1e-12)
        assert float(row["sq_err_targets"]) == pytest.approx(
            np.sum((data["est_targets"][t][:, :2] - data["true_targets"][t]) ** 2), rel=1e-12
        )
        assert float(row["trace_robots"]) == pytest.approx(np.trace(data["robot_cov"][t]))
        gaps = np.linalg.norm(true[:, None] - true[None], axis=-1)[np.triu_indices(4, 1)]
        assert float(row["min_dist_true"]) == pytest.approx(gaps.min(), rel=1e-12)
    for t in range(1, 5):  # the planned configuration: the estimate the plan saw + u
        seen = data["posterior0_robots"] if t == 1 else data["est_robots"][t - 1]
        planned = seen + data["u"][t - 1]
        gaps = np.linalg.norm(planned[:, None] - planned[None], axis=-1)[np.triu_indices(4, 1)]
        assert float(rows[t]["min_dist_planned"]) == pytest.approx(gaps.min(), rel=1e-12)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 0 and summary["scenario"]["steps"] == 4
    assert summary["scenario"]["model"]["gps_std"] == 1.0  # defaults resolved
    for figure in ("figures/fig2.png", "figures/map.png", "animation.gif"):
        assert (out / figure).stat().st_size > 1000
    assert not list(out.rglob(".*partial*"))


def test_run_overrides(capsys, tmp_path):
    out = tmp_path / "o"
    args = ["run", "paper-n4m5", "--steps", "2", "--seed", "3", "--planner", "random"]
    assert main([*args, "--out", str(out), "--no-animation", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["scenario"]["planner"]["kind"] == "random"
    assert not (out / "animation.gif").exists()


def test_scenarios_and_show(capsys):
    assert main(["scenarios"]) == 0
    listed = capsys.readouterr().out
    for name in ("paper-n4m5", "paper-n5m5", "paper-n6m5", "single-step"):
        assert name in listed
    assert main(["show", "paper-n5m5"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["safety"]["comm_range"] == 10.0 and shown["model"]["ekf_iterations"] >= 1


def mutate(path, value):
    data = json.loads(json.dumps(BASE))
    *parents, last = path
    node = data
    for key in parents:
        node = node[key]
    node[last] = value
    return data


BAD = [
    ("yaml", "robots: [unclosed", "not valid YAML"),
    (
        "a-million-robots",
        mutate(("robots", "initial"), {"layout": "grid", "count": 10**6}),
        "robots.initial: 1000000 bodies, more than the 1000 allowed",
    ),
    ("too-many-steps", mutate(("steps",), 10**12), "steps: Input should be less than or equal"),
    ("not-a-mapping", "- 1\n- 2\n", "a scenario must be a mapping"),
    (
        "unknown-key",
        mutate(("safety", "dmin"), 3.0),
        "safety.dmin: unknown key; did you mean d_min?",
    ),
    ("unknown-top-key", mutate(("stpes",), 3), "stpes: unknown key; did you mean steps?"),
    (
        "unknown-key-in-a-layout",
        mutate(("targets", "initial"), {"layout": "circle", "cout": 3}),
        "targets.initial.cout: unknown key; did you mean count?",
    ),
    (
        "unknown-key-in-a-list",
        mutate(("gps",), {"outages": [{"robots": [0], "form": 1, "to": 2}]}),
        "gps.outages.0.form: unknown key; did you mean from?",
    ),
    ("unknown-key-far-from-any", mutate(("safety", "zzz"), 3.0), "safety.zzz: unknown key\n"),
    ("wrong-type", mutate(("steps",), "fifty"), "steps: Input should be a valid integer"),
    ("negative-steps", mutate(("steps",), -5), "steps: Input should be greater than or equal to 1"),
    (
        "nan",
        "steps: 5\nrobots: {initial: [[0, 0]], u_max: .nan}\ntargets: {initial: [[1, 1]]}\n",
        "robots.u_max: Input should be a finite number",
    ),
    (
        "negative-std",
        mutate(("model", "gps_std"), -1.0),
        "model.gps_std: Input should be greater than 0",
    ),
    (
        "collide",
        mutate(("robots", "initial"), [[0, 0], [1, 0]]),
        "robots.initial: robots start 1 m apart, closer than safety.d_min = 3",
    ),
    (
        "disconnected",
        mutate(("robots", "initial"), [[0, 0], [50, 0]]),
        "robots.initial: the initial team is disconnected",
    ),
    (
        "velocities",
        mutate(("targets", "motion", "velocities"), [[0, 0]]),
        "targets.motion.velocities: must be 5 [vx, vy] pairs",
    ),
    (
        "cov",
        mutate(("robots", "initial_cov"), [[1, 2], [2, 1]]),
        "robots.initial_cov: must be positive definite",
    ),
    ("planner", mutate(("planner", "kind"), "magic"), "planner.kind: unknown planner"),
    ("estimator", mutate(("model", "estimator"), "kalman"), "model.estimator: Input should be"),
    (
        "layout-name",
        mutate(("targets", "initial"), {"layout": "circl", "count": 3}),
        "targets.initial.layout: Input should be 'circle', 'line', 'grid' or 'uniform'",
    ),
    (
        "positions-shape",
        mutate(("targets", "initial"), 5),
        "targets.initial: must be a list of [x, y] positions, or a layout mapping",
    ),
    (
        "cov-shape",
        mutate(("targets", "initial_cov"), "big"),
        "targets.initial_cov: must be a positive number (s I), a 2 x 2 matrix or the full",
    ),
    (
        "gps-window-order",
        mutate(("gps",), {"outages": [{"robots": [0], "from": 9, "to": 3}]}),
        "gps.outages.0: from (9) is after to (3)",
    ),
    (
        "gps-window-beyond",
        mutate(("gps",), {"outages": [{"robots": [0], "from": 9, "to": 60}]}),
        "gps.outages.0.to: step 60 is beyond steps = 50",
    ),
    (
        "gps-robot",
        mutate(("gps",), {"faults": [{"robots": [4], "from": 1, "to": 2, "bias": [8, 0]}]}),
        "gps.faults.0.robots: no robot 4 (the team has 4: 0..3)",
    ),
    ("gps-gate", mutate(("gps",), {"gate": 1.5}), "gps.gate: Input should be less than 1"),
    ("gps-gate-zero", mutate(("gps",), {"gate": 0.0}), "gps.gate: Input should be greater than 0"),
    (
        "duplicate-key",
        BASE_TEXT + "seed: 4\n",
        f"seed: duplicate key (line {len(BASE_TEXT.splitlines()) + 1}; first at line {SEED_LINE})",
    ),
    (
        "duplicate-nested-key",
        BASE_TEXT.replace("  u_max: 1.0\n", "  u_max: 1.0\n  u_max: 2.0\n", 1),
        f"robots.u_max: duplicate key (line {U_MAX_LINE + 1}; first at line {U_MAX_LINE})",
    ),
    (
        "duplicate-key-in-a-list",
        BASE_TEXT + "failures: [{robot: 0, step: 1, step: 2}]\n",
        f"failures.0.step: duplicate key (line {len(BASE_TEXT.splitlines()) + 1}; first at line",
    ),
    ("too-deep", "[" * 5000, "not valid YAML (nested too deeply)"),
]


@pytest.mark.parametrize(("case", "data", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_is_one_line_exit_2_nothing_written(capsys, tmp_path, case, data, message):
    out = tmp_path / "out"
    code = main(["run", str(write(tmp_path, data)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert message in err, err
    assert not out.exists()


def test_missing_scenario_file(capsys, tmp_path):
    assert main(["run", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file or built-in scenario" in capsys.readouterr().err


def test_run_warns_once_that_it_ignores_team_blocks(capsys, tmp_path):
    """`run` ignores team:, network: and failures:; a scenario that sets them gets one
    warning line naming them, and the same results as without them."""
    team = {
        **BASE,
        "team": {"transport": "zenoh"},
        "network": {"loss": 0.2},
        "failures": [{"robot": 1, "step": 2}],
    }
    at_defaults = {**BASE, "team": {"transport": "memory"}, "network": {}, "failures": []}
    outs = {}
    for name, data in (("plain", BASE), ("team", team), ("defaults", at_defaults)):
        outs[name] = tmp_path / name
        path = write(tmp_path, data, f"{name}.yaml")
        args = ["run", str(path), "--steps", "2", "--out", str(outs[name]), "--no-animation"]
        assert main([*args, "--quiet"]) == 0
        err = capsys.readouterr().err
        if name == "team":
            assert err.count("\n") == 1, err
            assert "warning: run ignores the scenario's team:, network:, failures:" in err
            assert "`safetrack team` runs them" in err
        else:
            assert err == ""
    plain = np.load(outs["plain"] / "trajectory.npz")
    for name in ("team", "defaults"):
        data = np.load(outs[name] / "trajectory.npz")
        assert sorted(data) == sorted(plain)
        for key in plain:
            np.testing.assert_array_equal(data[key], plain[key], err_msg=key)
        rows = list(csv.DictReader((outs[name] / "metrics.csv").open()))
        plain_rows = list(csv.DictReader((outs["plain"] / "metrics.csv").open()))
        for row, plain_row in zip(rows, plain_rows, strict=True):
            for key in TIMING_COLUMNS:
                del row[key], plain_row[key]
            assert row == plain_row
