"""`safetrack compare`: the paper's single-step comparison (its section V-B and Fig. 3).

For each size N = M and trial, the ``single-step`` scenario is drawn from a seed derived
from (size, trial): robots and targets uniform in the square, initial estimates drawn
around the truth. The belief takes one measurement update; then each planner chooses,
and the world moves by that choice and is measured once more (common random numbers:
every planner of a trial sees the same draws), so that the squared errors after moving
and updating can be compared too.

Rows are appended (and flushed) to ``comparison.csv`` as they finish; a rerun skips the
(size, trial, planner) rows already there, so an interrupted sweep loses nothing finished.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safetrack.config import PlannerConfig, load_scenario, validate
from safetrack.errors import InputError
from safetrack.estimation import make_estimator
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem, get_planner
from safetrack.planning.candidates import candidate_inputs
from safetrack.sim.loop import initial_belief
from safetrack.sim.world import World

FIELDS = (
    "size",
    "trial",
    "planner",
    "objective",
    "trace_robots",
    "trace_targets",
    "sq_err_robots",
    "sq_err_targets",
    "time_ms",
    "evaluations",
    "status",
)
DEFAULT_PLANNERS = ("greedy", "nlp", "nlp-bounded", "random", "exhaustive")


@dataclass(frozen=True)
class Task:
    size: int
    trial: int
    planner: str

    @property
    def key(self) -> tuple[int, int, str]:
        return (self.size, self.trial, self.planner)


def trial_seed(size: int, trial: int) -> np.random.SeedSequence:
    """The random stream of one (size, trial): independent of the planners and executor."""
    return np.random.SeedSequence([20260, size, trial])


def exhaustive_fits(size: int, config: PlannerConfig) -> bool:
    candidates = candidate_inputs(config.candidates).shape[0]
    return candidates**size <= config.max_evaluations


def run_task(task: Task, scenario_name: str = "single-step") -> dict:
    """One row: draw the trial, update once, plan with ``task.planner``, move, update."""
    base = load_scenario(scenario_name)
    data = base.model_dump()
    for key in ("robots", "targets"):
        data[key]["initial"]["count"] = task.size
    data["planner"]["kind"] = task.planner
    scenario = validate(type(base), data, scenario_name)
    world_rng, plan_rng = (
        np.random.default_rng(s) for s in trial_seed(task.size, task.trial).spawn(2)
    )
    model = SystemModel.from_config(scenario.model, scenario.dt)
    world = World(scenario, model, world_rng)
    ekf = make_estimator(model)
    belief = ekf.update(initial_belief(scenario, model, world, world_rng), world.measure(world_rng))
    candidates = candidate_inputs(scenario.planner.candidates)
    problem = PlanningProblem(belief, model, scenario.planner, candidates, scenario.seed)
    result = get_planner(scenario.planner).plan(problem, plan_rng)
    world.step(result.controls, world_rng)
    after = ekf.update(ekf.predict(belief, result.controls), world.measure(world_rng))
    return {
        "size": task.size,
        "trial": task.trial,
        "planner": task.planner,
        "objective": result.objective,
        "trace_robots": result.trace_robots,
        "trace_targets": result.trace_targets,
        "sq_err_robots": float(np.sum((after.robot_mean - world.robot_positions) ** 2)),
        "sq_err_targets": float(np.sum((after.target_positions - world.target_positions) ** 2)),
        "time_ms": result.time_ms,
        "evaluations": result.evaluations,
        "status": result.status.value,
    }


def plan_tasks(sizes: Iterable[int], trials: int, planners: Iterable[str]) -> list[Task]:
    """Every (size, trial, planner); exhaustive only where |U|^N fits its limit."""
    base = load_scenario("single-step").planner
    tasks = []
    for size in sizes:
        for trial in range(trials):
            for planner in planners:
                if planner == "exhaustive" and not exhaustive_fits(size, base):
                    continue
                tasks.append(Task(size, trial, planner))
    return tasks


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [_typed(row) for row in rows if row.get("status")]  # a torn last line is dropped


_INTEGER_FIELDS = ("size", "trial", "evaluations")
_TEXT_FIELDS = ("planner", "status")


def _typed(row: dict) -> dict:
    """A CSV row with its numbers parsed."""
    out = dict(row)
    for key in FIELDS:
        if key in _INTEGER_FIELDS:
            out[key] = int(row[key])
        elif key not in _TEXT_FIELDS:
            out[key] = float(row[key])
    return out


def compare(
    out: Path,
    sizes: Iterable[int],
    trials: int,
    planners: Iterable[str],
    executor: Callable[[list[Task]], Iterator[dict]],
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Run the missing rows with ``executor`` (tasks -> rows as they finish), appending each
    to out/comparison.csv; returns all rows, sorted."""
    planners = list(planners)
    for planner in planners:
        validate(PlannerConfig, {"kind": planner}, "--planners")
    out.mkdir(parents=True, exist_ok=True)
    path = out / "comparison.csv"
    _repair(path)
    done = {(r["size"], r["trial"], r["planner"]) for r in read_rows(path)}
    todo = [t for t in plan_tasks(sizes, trials, planners) if t.key not in done]
    fresh = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=FIELDS, lineterminator="\n")
        if fresh:
            writer.writeheader()
        for k, row in enumerate(executor(todo), start=1):
            writer.writerow({key: repr(v) if isinstance(v, float) else v for key, v in row.items()})
            handle.flush()
            if progress is not None:
                progress(k, len(todo))
    rows = read_rows(path)
    return sorted(rows, key=lambda r: (r["size"], r["trial"], r["planner"]))


def _repair(path: Path) -> None:
    """Drop a torn last line left by an interrupted write, so appends start on a fresh line."""
    if not path.exists():
        return
    text = path.read_text()
    if text and not text.endswith("\n"):
        path.write_text(text[: text.rfind("\n") + 1])


def parse_sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise InputError(f"--sizes: not a comma-separated list of integers: {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise InputError("--sizes: sizes must be positive integers")
    return sizes


def summary_table(rows: list[dict]) -> str:
    """Per size: mean objective per planner, greedy/NLP and random/greedy objective ratios,
    median time per planner and the NLP/greedy median-time ratio (a Markdown table)."""
    planners = [p for p in DEFAULT_PLANNERS if any(r["planner"] == p for r in rows)]
    planners += sorted({r["planner"] for r in rows} - set(planners))
    sizes = sorted({r["size"] for r in rows})
    cell: dict[tuple[int, str], list[dict]] = {}
    for r in rows:
        cell.setdefault((r["size"], r["planner"]), []).append(r)

    def mean(size, planner, key="objective"):
        values = [r[key] for r in cell.get((size, planner), [])]
        return float(np.mean(values)) if values else float("nan")

    def median_time(size, planner):
        values = [r["time_ms"] for r in cell.get((size, planner), [])]
        return float(np.median(values)) if values else float("nan")

    head = [
        "N",
        *[f"f {p}" for p in planners],
        "greedy/nlp",
        "greedy/nlp-b",
        "random/greedy",
        *[f"ms {p}" for p in planners],
        "nlp/greedy time",
        "trials",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n in sizes:
        g = mean(n, "greedy")
        values = [
            f"{n}",
            *[f"{mean(n, p):.4f}" for p in planners],
            f"{g / mean(n, 'nlp'):.4f}",
            f"{g / mean(n, 'nlp-bounded'):.4f}",
            f"{mean(n, 'random') / g:.4f}",
            *[f"{median_time(n, p):.3g}" for p in planners],
            f"{median_time(n, 'nlp') / median_time(n, 'greedy'):.3g}",
            f"{len(cell.get((n, 'greedy'), []))}",
        ]
        lines.append("| " + " | ".join(values) + " |")
    return "\n".join(lines)
