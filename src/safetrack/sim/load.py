"""Reading a run's folder back (reference 4): the :class:`RunResult` that
:mod:`safetrack.sim.output` wrote, for the figure functions and anything else that takes
one. A folder is outside input: every file is checked before it is trusted (one-line
InputError naming the file, and the field or array), and the arrays are bounded by the
shapes the run's own scenario gives them before any is read."""

from __future__ import annotations

import csv
import json
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from safetrack.config import Scenario, position_count, validate
from safetrack.errors import InputError
from safetrack.estimation.belief import Belief
from safetrack.results import (
    COLUMNS,
    NETWORK_COLUMNS,
    RUN_ARRAYS,
    TEAM_ARRAYS,
    RunResult,
    TeamRecord,
)

# The arrays a folder holds may take at most this much memory together, whatever its
# scenario says (a team of 200 robots over 50 steps needs a tenth of it).
LOAD_LIMIT_BYTES = 2 * 2**30
SUMMARY_LIMIT_BYTES = 64 * 2**20  # summary.json holds the scenario and a few numbers
STRING_COLUMNS = ("qp_status", "qp_mode", "qp_active")
POSTERIOR0 = (
    "posterior0_robots",
    "posterior0_robot_cov",
    "posterior0_targets",
    "posterior0_target_cov",
)
_INT = re.compile(r"-?[0-9]{1,30}")  # (a run writes no integer longer; Python's limit is 4300)


def load_run(folder: str | Path) -> RunResult:
    """The result a finished run wrote to ``folder`` (``safetrack run`` or ``team``), as
    the loop returned it: the scenario, every array of trajectory.npz, the metrics.csv
    (and, for a team run, network.csv) rows with their numbers as numbers, the team's
    transport, modes and faults from summary.json, and the belief the first plan saw
    (without a joint estimator's full covariance, which the folder does not keep).
    InputError (one line) for a folder that is not a finished run or whose files do not
    fit each other."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such run folder")
    summary = _read_summary(folder / "summary.json", folder)
    scenario = validate(Scenario, summary["scenario"], f"{folder / 'summary.json'}: scenario")
    steps = scenario.steps
    done = summary.get("steps")
    team_block = summary.get("team")
    if isinstance(team_block, dict) and team_block.get("ended") is not None:
        # a team run that lost every robot wrote the steps it did, fewer than its scenario's
        if not (isinstance(done, int) and not isinstance(done, bool) and 0 <= done < steps):
            raise InputError(f"{folder / 'summary.json'}: steps: must count the steps done")
        steps = done
    n = position_count(scenario.robots.initial)
    m = position_count(scenario.targets.initial)
    d = _target_dim(scenario)
    team = summary.get("team")
    metrics = _read_rows(folder / "metrics.csv", steps + 1, COLUMNS)
    network: list[dict] = []
    team_arrays: tuple[str, ...] = ()
    if team is not None:
        network = _read_rows(folder / "network.csv", steps + 1, NETWORK_COLUMNS)
        team_arrays = TEAM_ARRAYS
    shapes = {
        "true_robots": (steps + 1, n, 2),
        "est_robots": (steps + 1, n, 2),
        "robot_cov": (steps + 1, 2 * n, 2 * n),
        "true_targets": (steps + 1, m, 2),
        "est_targets": (steps + 1, m, d),
        "target_cov": (steps + 1, m, d, d),
        "u_des": (steps, n, 2),
        "u": (steps, n, 2),
        "gps_used": (steps + 1, n),
        "sq_err_per_robot": (steps + 1, n),
    }
    if team is not None:
        shapes.update(
            alive=(steps + 1, n),
            beliefs_robots=(steps + 1, n, n, 2),
            beliefs_targets=(steps + 1, n, m, 2),
        )
    arrays = _read_arrays(folder / "trajectory.npz", shapes, {*shapes})
    # A team run's first plan is robot 0's, on the robots and targets it holds.
    posterior0 = _posterior0(arrays, n, m, d, exact=team is None, where=folder / "trajectory.npz")
    known = {*shapes, *POSTERIOR0}
    extras = {key: value for key, value in arrays.items() if key not in known}
    backend = summary.get("backend", {})
    return RunResult(
        scenario=scenario,
        metrics=metrics,
        backend_metrics={**extras, "summary": backend} if extras or backend else {},
        network=network,
        team=TeamRecord() if team is None else _team(team, arrays, team_arrays, n, steps, folder),
        posterior0=posterior0,
        **{key: arrays[key] for key in RUN_ARRAYS},
    )


def _read_summary(path: Path, folder: Path) -> dict:
    if not path.is_file():
        raise InputError(f"{folder}: not a finished run (no summary.json, which a run writes last)")
    if path.stat().st_size > SUMMARY_LIMIT_BYTES:
        raise InputError(
            f"{path}: larger than {SUMMARY_LIMIT_BYTES // 2**20} MiB; not a run's summary"
        )
    try:
        summary = json.loads(path.read_bytes())
    except (OSError, ValueError, RecursionError) as error:
        raise InputError(f"{path}: not a run's summary ({_one_line(error)})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("scenario"), dict):
        raise InputError(f"{path}: not a run's summary (no scenario mapping)")
    for key, kind in (("backend", dict), ("team", dict)):
        if key in summary and not isinstance(summary[key], kind):
            raise InputError(f"{path}: {key}: must be a mapping")
    return summary


def _target_dim(scenario: Scenario) -> int:
    from safetrack.models.motion import target_motion

    return target_motion(
        scenario.model.target_model, scenario.model.target_process_std, scenario.dt
    ).dim


def _read_rows(path: Path, expected: int, columns: tuple[str, ...]) -> list[dict]:
    """The rows of a metrics-like CSV: ``expected`` of them, numbers parsed back to the
    int or float that was written (floats are written by repr, so exactly), a cell left
    empty meaning the row had no such key."""
    if not path.is_file():
        raise InputError(f"{path.parent}: not a finished run (no {path.name})")
    rows: list[dict] = []
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            header = next(reader, [])
            missing = [column for column in columns if column not in header]
            if missing:
                raise InputError(f"{path}: no column {missing[0]}")
            if len(set(header)) != len(header):
                raise InputError(f"{path}: a column is named twice in the header")
            for record in reader:
                line = reader.line_num
                if len(rows) == expected:
                    raise InputError(f"{path}: line {line}: more than the run's {expected} rows")
                if len(record) != len(header):
                    raise InputError(
                        f"{path}: line {line}: {len(record)} fields, the header has {len(header)}"
                    )
                row = {}
                for key, text in zip(header, record, strict=True):
                    value = _cell(text, key, key in columns)
                    if value is not None:
                        row[key] = value
                    elif key in columns and key not in STRING_COLUMNS:
                        raise InputError(f"{path}: line {line}: {key}: not a number ({text!r:.40})")
                if row.get("step") != len(rows):
                    raise InputError(f"{path}: line {line}: step must be {len(rows)}")
                rows.append(row)
    except (csv.Error, UnicodeDecodeError, OSError) as error:
        raise InputError(f"{path}: not a readable CSV file ({_one_line(error)})") from None
    if len(rows) != expected:
        raise InputError(
            f"{path}: {len(rows)} rows; the run has {expected} (steps 0..{expected - 1})"
        )
    return rows


def _cell(text: str, key: str, known: bool) -> Any:
    """A cell's value: text for a text column, else the number (None: empty or, in a
    known column, not a number; another column's text stays text)."""
    if key in STRING_COLUMNS:
        return text
    if text == "":
        return None
    if _INT.fullmatch(text):
        return int(text)
    if text in ("True", "False"):
        return text == "True"
    try:
        return float(text)
    except ValueError:
        return None if known else text


def _read_arrays(path: Path, shapes: dict, required: set[str]) -> dict[str, np.ndarray]:
    """Every array of an .npz, after checking each one's header: the arrays of ``shapes``
    must have those shapes, ``required`` ones must be there, any other (a backend's, the
    posterior0_* ones) may be no larger than the largest of ``shapes``; no object arrays;
    at most LOAD_LIMIT_BYTES in all."""
    if not path.is_file():
        raise InputError(f"{path.parent}: not a finished run (no {path.name})")
    largest = max(int(np.prod(shape)) for shape in shapes.values())
    total, names = 0, []
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                name = info.filename.removesuffix(".npy")
                if not info.filename.endswith(".npy") or name in names:
                    raise InputError(f"{path}: {info.filename!r}: not an array of a run")
                with archive.open(info) as member:
                    shape, dtype = _npy_header(member)
                size = int(np.prod(shape))
                if dtype.hasobject:
                    raise InputError(f"{path}: {name!r}: holds Python objects, not numbers")
                if name in shapes:
                    wanted = np.dtype(bool if name in ("gps_used", "alive") else np.float64)
                    if tuple(shape) != shapes[name] or dtype != wanted:
                        raise InputError(
                            f"{path}: {name}: {dtype} array of shape {tuple(shape)}; the run's "
                            f"scenario gives {wanted} {shapes[name]}"
                        )
                elif size > largest:
                    raise InputError(f"{path}: {name!r}: shape {tuple(shape)}, larger than a run's")
                total += size * dtype.itemsize
                names.append(name)
        missing = sorted(required - set(names))
        if missing:
            raise InputError(f"{path}: no array {missing[0]}")
        if total > LOAD_LIMIT_BYTES:
            raise InputError(f"{path}: its arrays take more than {LOAD_LIMIT_BYTES >> 30} GiB")
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in names}
        for name, array in arrays.items():  # (NaN marks the dead and the unheld; inf no one)
            if array.dtype.kind == "f" and np.isinf(array).any():
                raise InputError(f"{path}: {name}: an infinite value")
        return arrays
    except InputError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as error:
        raise InputError(f"{path}: not a readable .npz file ({_one_line(error)})") from None


def _posterior0(arrays: dict, n: int, m: int, d: int, exact: bool, where: Path) -> Belief | None:
    """The belief the first plan saw, if the folder has it: k <= n robots and j <= m
    targets (exactly n and m with ``exact``), its four arrays of matching shapes."""
    present = [key in arrays for key in POSTERIOR0]
    if not any(present):
        return None
    if not all(present):
        raise InputError(f"{where}: no array {POSTERIOR0[present.index(False)]}")
    robots, robot_cov, targets, target_cov = (arrays[key] for key in POSTERIOR0)
    k = robots.shape[0] if robots.ndim == 2 else -1
    j = targets.shape[0] if targets.ndim == 2 else -1
    wanted = (
        (robots, (k, 2)),
        (robot_cov, (2 * k, 2 * k)),
        (targets, (j, d)),
        (target_cov, (j, d, d)),
    )
    fits = all(a.shape == shape and a.dtype == np.float64 for a, shape in wanted)
    counts = (k, j) == (n, m) if exact else (1 <= k <= n and 0 <= j <= m)
    if not (fits and counts):
        raise InputError(
            f"{where}: posterior0_*: shapes {[a.shape for a, _ in wanted]} are not a belief "
            f"on the run's {n} robots and {m} targets"
        )
    return Belief(robots, robot_cov, targets, target_cov)


def _npy_header(member) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) from an .npy stream's header, without reading its data."""
    from numpy.lib import format as npy

    version = npy.read_magic(member)
    if version == (1, 0):
        shape, _, dtype = npy.read_array_header_1_0(member)
    elif version == (2, 0):
        shape, _, dtype = npy.read_array_header_2_0(member)
    else:
        raise ValueError(f"unsupported .npy version {version}")
    return shape, dtype


def _team(
    block: dict, arrays: dict, team_arrays: tuple[str, ...], n: int, steps: int, folder: Path
) -> TeamRecord:
    """RunResult.team from summary.json's team block and the team arrays."""
    where = f"{folder / 'summary.json'}: team"
    for key in ("transport", "estimation", "planning"):
        if not isinstance(block.get(key), str):
            raise InputError(f"{where}.{key}: must be a string")
    faults = block.get("faults")
    if not isinstance(faults, list):
        raise InputError(f"{where}.faults: must be a list")
    for k, fault in enumerate(faults):
        ok = isinstance(fault, dict) and all(
            isinstance(fault.get(key), int) and not isinstance(fault.get(key), bool)
            for key in ("robot", "step")
        )
        # (a run that lost every robot ends at the step that found none: one past its last)
        if not ok or not (0 <= fault["robot"] < n and 0 <= fault["step"] <= steps + 1):
            raise InputError(
                f"{where}.faults.{k}: must name a robot of the team and a step of the run"
            )
    team = {
        "faults": faults,
        "transport": block["transport"],
        "arrays": {key: arrays[key] for key in team_arrays},
        "estimation": block["estimation"],
        "planning": block["planning"],
    }
    if "consensus_novel" in block:
        team["consensus_novel"] = block["consensus_novel"]
    for key, valid in (
        ("rejected_by_robots", _counts),
        ("rejected_by_world", _counts),
        ("inputs_clipped", _count),
        ("ended", lambda v: v is None or isinstance(v, str)),
    ):
        if key in block:
            if not valid(block[key]):
                raise InputError(f"{where}.{key}: not what a team run writes there")
            team[key] = block[key]
    return TeamRecord(**team)


def _count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _counts(value) -> bool:
    """A map of reason -> count, as summary.json's rejection counts are."""
    return isinstance(value, dict) and all(
        isinstance(k, str) and _count(c) for k, c in value.items()
    )


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__
