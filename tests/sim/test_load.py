"""`safetrack.load_run` and `safetrack plot`: a run folder read back is the result the
loop returned (arrays, metrics, team records), `plot` redraws the same pixels, and a
folder that is not a finished run is one line, exit 2, nothing drawn."""

import json
import math
import shutil
import zipfile

import numpy as np
import pytest
import yaml
from PIL import Image, ImageSequence

import safetrack
from safetrack.cli import main
from safetrack.config import builtin_scenarios, load_scenario
from safetrack.sim.loop import RUN_ARRAYS, run_scenario
from safetrack.sim.output import write_run


def team_scenario(tmp_path):
    """paper-n4m5 in team mode over memory: loss, and robot 3 dying at step 2."""
    data = yaml.safe_load(builtin_scenarios()["paper-n4m5"])
    data.update(
        steps=3,
        team={"transport": "memory"},
        network={"loss": 0.2},
        failures=[{"robot": 3, "step": 2}],
    )
    path = tmp_path / "team.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def same_value(a, b) -> bool:
    """Equal, with NaN equal to NaN, and of the same type (an int is not a float)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def assert_same_rows(loaded, original):
    assert len(loaded) == len(original)
    for row, want in zip(loaded, original, strict=True):
        assert row.keys() == want.keys(), row["step"]
        for key in want:
            assert same_value(row[key], want[key]), (row["step"], key, row[key], want[key])


def assert_same_array(a, b, name):
    assert a.dtype == b.dtype and a.shape == b.shape, name
    np.testing.assert_array_equal(a, b, err_msg=name)  # NaN == NaN here (dead robots)


def assert_same_result(loaded, result):
    assert loaded.scenario == result.scenario
    for name in RUN_ARRAYS:
        assert_same_array(getattr(loaded, name), getattr(result, name), name)
    assert_same_rows(loaded.metrics, result.metrics)
    assert_same_rows(loaded.network, result.network)
    for name in ("robot_mean", "robot_cov", "target_mean", "target_cov"):
        assert_same_array(getattr(loaded.posterior0, name), getattr(result.posterior0, name), name)
    assert loaded.backend_metrics.keys() == result.backend_metrics.keys()
    for key, value in result.backend_metrics.items():
        if key == "summary":
            assert loaded.backend_metrics[key] == value
        else:
            assert_same_array(loaded.backend_metrics[key], value, key)
    team, want = dict(loaded.team), dict(result.team)
    arrays, want_arrays = team.pop("arrays", {}), want.pop("arrays", {})
    assert team == want
    assert arrays.keys() == want_arrays.keys()
    for key in want_arrays:
        assert_same_array(arrays[key], want_arrays[key], key)


def pixels(path):
    """Every frame of an image as RGBA arrays."""
    with Image.open(path) as image:
        return [np.asarray(frame.convert("RGBA")) for frame in ImageSequence.Iterator(image)]


FIGURES = {
    "run": ["figures/fig2.png", "figures/map.png", "animation.gif"],
    "team": ["figures/fig2.png", "figures/map.png", "figures/network.png"],
    "quadrotor": ["figures/fig2.png", "figures/map.png", "figures/view3d.png"],
}


@pytest.mark.parametrize("kind", list(FIGURES))
def test_a_run_read_back_is_the_result_and_plot_redraws_its_figures(tmp_path, capsys, kind):
    if kind == "team":
        from safetrack.team.launch import run_team

        result = run_team(load_scenario(team_scenario(tmp_path)))
        assert result.team["faults"] and result.network  # a death to read back
    else:
        backend = "quadrotor" if kind == "quadrotor" else None
        result = run_scenario(load_scenario("paper-n4m5", steps=3, backend=backend))
    out = tmp_path / "out"
    write_run(result, out, animation=kind == "run")
    assert_same_result(safetrack.load_run(out), result)

    originals = {name: pixels(out / name) for name in FIGURES[kind]}
    shutil.rmtree(out / "figures")
    (out / "animation.gif").unlink(missing_ok=True)
    args = ["plot", str(out)] + ([] if kind == "run" else ["--no-animation"])
    assert main(args) == 0
    said = capsys.readouterr().out
    assert said.startswith(f"{out}/: redrew ") and all(name in said for name in FIGURES[kind])
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.png")) == sorted(
        name for name in FIGURES[kind] if name.endswith(".png")
    )
    assert (out / "animation.gif").exists() == (kind == "run")
    for name, frames in originals.items():
        redrawn = pixels(out / name)
        assert len(redrawn) == len(frames), name
        for frame, original in zip(redrawn, frames, strict=True):
            np.testing.assert_array_equal(frame, original, err_msg=name)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run's folder without its figures (what `plot` would draw)."""
    out = tmp_path_factory.mktemp("finished") / "run"
    write_run(run_scenario(load_scenario("paper-n4m5", steps=3)), out, animation=False)
    shutil.rmtree(out / "figures")
    return out


def rewrite_npz(path, change):
    with np.load(path) as data:
        arrays = dict(data)
    change(arrays)
    np.savez_compressed(path, **arrays)


def edit_json(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def replace_field(lines, line, field, text):
    """``lines`` with field ``field`` of line ``line`` (0: the header) replaced; the
    fields before it hold no commas."""
    fields = lines[line].split(",", field + 1)
    fields[field] = text
    return [*lines[:line], ",".join(fields), *lines[line + 1 :]]


def csv_lines(path, change):
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(change(lines)))


BAD = [
    ("no-summary", lambda d: (d / "summary.json").unlink(), "not a finished run (no summary.json"),
    ("no-metrics", lambda d: (d / "metrics.csv").unlink(), "not a finished run (no metrics.csv)"),
    (
        "no-trajectory",
        lambda d: (d / "trajectory.npz").unlink(),
        "not a finished run (no trajectory.npz)",
    ),
    (
        "team-without-network",
        lambda d: edit_json(
            d / "summary.json", lambda s: s.update(team={"transport": "memory", "faults": []})
        ),
        "not a finished run (no network.csv)",
    ),
    (
        "summary-not-json",
        lambda d: (d / "summary.json").write_text("{"),
        "summary.json: not a run's summary",
    ),
    (
        "summary-not-a-mapping",
        lambda d: (d / "summary.json").write_text("[1]"),
        "summary.json: not a run's summary (no scenario mapping)",
    ),
    (
        "summary-bad-scenario",
        lambda d: edit_json(d / "summary.json", lambda s: s["scenario"].update(steps="x")),
        "summary.json: scenario: steps: Input should be a valid integer",
    ),
    (
        "metrics-short",
        lambda d: csv_lines(d / "metrics.csv", lambda lines: lines[:-1]),
        "metrics.csv: 3 rows; the run has 4 (steps 0..3)",
    ),
    (
        "metrics-long",
        lambda d: csv_lines(d / "metrics.csv", lambda lines: [*lines, lines[-1]]),
        "metrics.csv: line 6: more than the run's 4 rows",
    ),
    (
        "metrics-not-a-number",
        lambda d: csv_lines(d / "metrics.csv", lambda lines: replace_field(lines, 2, 1, "abc")),
        "metrics.csv: line 3: sq_err_robots: not a number ('abc')",
    ),
    (
        "metrics-wrong-step",
        lambda d: csv_lines(d / "metrics.csv", lambda lines: replace_field(lines, 2, 0, "2")),
        "metrics.csv: line 3: step must be 1",
    ),
    (
        "metrics-no-column",
        lambda d: csv_lines(
            d / "metrics.csv", lambda lines: [lines[0].replace("trace_robots", "trace_robot")]
        ),
        "metrics.csv: no column trace_robots",
    ),
    (
        "npz-not-a-zip",
        lambda d: (d / "trajectory.npz").write_bytes(b"not a zip"),
        "trajectory.npz: not a readable .npz file",
    ),
    (
        "npz-no-array",
        lambda d: rewrite_npz(d / "trajectory.npz", lambda a: a.pop("u")),
        "trajectory.npz: no array u",
    ),
    (
        "npz-wrong-shape",
        lambda d: rewrite_npz(d / "trajectory.npz", lambda a: a.update(u=a["u"][:2])),
        "trajectory.npz: u: float64 array of shape (2, 4, 2); the run's scenario gives "
        "float64 (3, 4, 2)",
    ),
    (
        "npz-wrong-dtype",
        lambda d: rewrite_npz(
            d / "trajectory.npz", lambda a: a.update(gps_used=a["gps_used"].astype(float))
        ),
        "trajectory.npz: gps_used: float64 array of shape (4, 4); the run's scenario gives bool",
    ),
    (
        "npz-objects",
        lambda d: rewrite_npz(
            d / "trajectory.npz", lambda a: a.update(extra=np.array([{}, 1], dtype=object))
        ),
        "trajectory.npz: 'extra': holds Python objects",
    ),
    (
        "npz-too-large",
        lambda d: rewrite_npz(d / "trajectory.npz", lambda a: a.update(extra=np.zeros(10**6))),
        "trajectory.npz: 'extra': shape (1000000,), larger than a run's",
    ),
    (
        "npz-infinite",
        lambda d: rewrite_npz(
            d / "trajectory.npz", lambda a: a["true_robots"].__setitem__((1, 0, 0), np.inf)
        ),
        "trajectory.npz: true_robots: an infinite value",
    ),
    (
        "metrics-a-5000-digit-integer",
        lambda d: csv_lines(
            d / "metrics.csv", lambda lines: replace_field(lines, 2, 0, "9" * 5000)
        ),
        "metrics.csv: line 3: step must be 1",
    ),
    (
        "npz-posterior0-incomplete",
        lambda d: rewrite_npz(d / "trajectory.npz", lambda a: a.pop("posterior0_targets")),
        "trajectory.npz: no array posterior0_targets",
    ),
    (
        "npz-posterior0-wrong",
        lambda d: rewrite_npz(
            d / "trajectory.npz",
            lambda a: a.update(posterior0_robots=a["posterior0_robots"][:3]),
        ),
        "trajectory.npz: posterior0_*: shapes",
    ),
]


@pytest.mark.parametrize(("case", "damage", "message"), BAD, ids=[b[0] for b in BAD])
def test_a_folder_that_is_not_a_finished_run_is_one_line_exit_2(
    tmp_path, capsys, finished, case, damage, message
):
    folder = tmp_path / "run"
    shutil.copytree(finished, folder)
    damage(folder)
    before = sorted(folder.rglob("*"))
    assert main(["plot", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err, err
    assert sorted(folder.rglob("*")) == before  # nothing drawn


def test_plot_of_no_folder(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "nope")]) == 2
    assert "nope: no such run folder" in capsys.readouterr().err


def test_the_damage_cases_start_from_a_folder_that_loads(finished):
    """The cases above fail for their damage, not for the folder they start from."""
    result = safetrack.load_run(finished)
    assert result.true_robots.shape == (4, 4, 2) and len(result.metrics) == 4
    with zipfile.ZipFile(finished / "trajectory.npz") as archive:
        assert "u.npy" in archive.namelist()
