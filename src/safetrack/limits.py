"""What a planning request from outside may ask for (`safetrack plan`, `safetrack serve`;
reference 4 and 9), checked before the work it asks for starts.

A request is read in this order, each step bounding what the next can cost: its size in
bytes; its nesting depth, by a scan of the bytes (json recurses once per level); the
JSON, with integer literals of more than :data:`MAX_DIGITS` digits refused where they
stand (converting one costs time quadratic in its length); the team's and the targets'
counts, before the covariances are validated; the schema (finite numbers only: a NaN or
Infinity literal is refused naming its field); the candidates per robot and the
objective evaluations the planner would make, before the candidate set is built. A plan
whose numbers are not finite, or whose arithmetic overflows, is refused too, naming the
request's largest and smallest numbers: JSON has no NaN."""

from __future__ import annotations

import json
import math
import re
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from safetrack.errors import InputError

# A problem file nests five levels deep (targets.cov's blocks); a little room beyond.
MAX_DEPTH = 16
# An integer literal's digits: a 128-bit seed has 39.
MAX_DIGITS = 40


@dataclass(frozen=True)
class Limits:
    """The largest request served; each is a flag of `plan` and `serve`."""

    robots: int = 200  # --max-robots
    targets: int = 200  # --max-targets
    candidates: int = 32  # --max-candidates: |U| per robot
    evaluations: int = 1_000_000  # --max-evaluations: of f, by greedy N |U|, exhaustive |U|^N
    bytes: int = 8 * 2**20  # --max-bytes: of the problem's JSON


# A JSON string (escapes included): removed before counting brackets.
_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def nesting_depth(payload: bytes) -> int:
    """The deepest nesting of arrays and objects in JSON text (brackets in strings do not
    count), without parsing it."""
    brackets = np.frombuffer(_STRING.sub(b"", payload).translate(None, _NOT_BRACKETS), np.uint8)
    opens = (brackets == ord("[")) | (brackets == ord("{"))
    steps = opens.view(np.int8) * np.int8(2) - np.int8(1)  # +1 opens a level, -1 closes one
    return int(np.cumsum(steps, dtype=np.int32).max(initial=0))


class _LongInteger:
    """An integer literal too long to convert, kept in its place to name its field."""

    def __init__(self, digits: int):
        self.digits = digits


def _integer(text: str) -> int | _LongInteger:
    digits = len(text) - text.startswith("-")
    return _LongInteger(digits) if digits > MAX_DIGITS else int(text)


def parse_json(payload: bytes, limits: Limits, where: str) -> Any:
    """The JSON value of ``payload`` within ``limits``; InputError naming what is wrong."""
    if len(payload) > limits.bytes:
        raise InputError(f"{where}: {len(payload)} bytes; at most {limits.bytes} (--max-bytes)")
    depth = nesting_depth(payload)
    if depth > MAX_DEPTH:
        raise InputError(f"{where}: nested {depth} levels deep; at most {MAX_DEPTH}")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(f"{where}: not UTF-8 (byte {error.start}: {error.reason})") from None
    try:
        data = json.loads(text, parse_int=_integer)
    except json.JSONDecodeError as error:
        raise InputError(f"{where}: not valid JSON (line {error.lineno}: {error.msg})") from None
    found = _find(data, _LongInteger)
    if found is not None:
        path, value = found
        raise InputError(
            f"{where}: {path or '(top level)'}: an integer of {value.digits} digits; at most "
            f"{MAX_DIGITS}"
        )
    return data


def _find(data: Any, kind: type, path: str = "") -> tuple[str, Any] | None:
    """(dotted path, value) of the first value of type ``kind`` in ``data``."""
    if isinstance(data, kind):
        return path, data
    for key, value in _children(data):
        found = _find(value, kind, f"{path}.{key}" if path else str(key))
        if found is not None:
            return found
    return None


def _children(data: Any):
    """(key or index, value) of a parsed JSON object or array; none of anything else."""
    if isinstance(data, dict):
        return data.items()
    return enumerate(data) if isinstance(data, list) else ()


def check_counts(data: Any, limits: Limits, where: str) -> None:
    """The team's and the targets' sizes, on the parsed JSON before its validation (which
    checks the covariances: work that grows with the cube of their sizes)."""
    for block, limit, flag in (
        ("robots", limits.robots, "--max-robots"),
        ("targets", limits.targets, "--max-targets"),
    ):
        node = data.get(block) if isinstance(data, dict) else None
        mean = node.get("mean") if isinstance(node, dict) else None
        if isinstance(mean, list) and len(mean) > limit:
            raise InputError(
                f"{where}: {block}.mean: {len(mean)} {block}; at most {limit} ({flag})"
            )


def candidate_count(candidates) -> int:
    """|U| of a :class:`~safetrack.config.CandidatesConfig`, without building U."""
    return int(candidates.include_zero) + candidates.headings * (1 + len(candidates.magnitudes))


def check_work(kind: str, robots: int, candidates: int, limits: Limits, where: str) -> None:
    """The objective evaluations planner ``kind`` would make for ``robots`` robots with
    ``candidates`` inputs each, against ``limits.evaluations`` (greedy: N |U|; exhaustive:
    |U|^N; random: one; the NLP baselines: as many as their solver takes, bounded by the
    service's deadline alone)."""
    if kind == "greedy":
        work, what = robots * candidates, f"greedy's {robots} x {candidates}"
    elif kind == "exhaustive":
        work = candidates**robots
        shown = work if work < 10**15 else f"about 10^{len(str(work)) - 1}"
        what = f"exhaustive search over {candidates}^{robots} = {shown}"
    else:
        return
    if work > limits.evaluations:
        raise InputError(
            f"{where}: planner: {what} objective evaluations; at most {limits.evaluations} "
            "(--max-evaluations)"
        )


def check_planner(planner, robots: int, limits: Limits, where: str) -> None:
    """A validated :class:`~safetrack.config.PlannerConfig` for ``robots`` robots against
    ``limits``, before its candidate set is built."""
    count = candidate_count(planner.candidates)
    if count > limits.candidates:
        c = planner.candidates
        raise InputError(
            f"{where}: planner.candidates: {count} inputs per robot (headings {c.headings} "
            f"on {1 + len(c.magnitudes)} ring(s){' and zero' if c.include_zero else ''}); "
            f"at most {limits.candidates} (--max-candidates)"
        )
    check_work(planner.kind, robots, count, limits, where)


def read_problem(payload: bytes, limits: Limits, where: str = "problem"):
    """(:class:`~safetrack.planning.PlanningProblem`, the JSON it came from) of a request's
    bytes, every limit checked before the work it bounds; InputError with one line naming
    the field."""
    from safetrack.config import ProblemFile, validate
    from safetrack.planning import problem_from_file

    data = parse_json(payload, limits, where)
    check_counts(data, limits, where)
    problem_file = validate(ProblemFile, data, where)
    check_planner(problem_file.planner, len(problem_file.robots.mean), limits, where)
    with overflow_named(data, where):
        return problem_from_file(problem_file, where), data


def read_problem_path(path, limits: Limits):
    """:func:`read_problem` of a file, read no further than ``limits.bytes``."""
    from pathlib import Path

    path = Path(path)
    try:
        with path.open("rb") as file:
            payload = file.read(limits.bytes + 1)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as error:
        raise InputError(f"{path}: cannot read ({error.strerror})") from None
    if len(payload) > limits.bytes:
        raise InputError(f"{path}: more than {limits.bytes} bytes (--max-bytes)")
    return read_problem(payload, limits, str(path))


@contextmanager
def overflow_named(data: Any, where: str):
    """An arithmetic error (a float's square that overflows, ...) raised in the block as
    InputError naming the request's extreme numbers, its usual cause."""
    try:
        yield
    except ArithmeticError as error:
        raise InputError(
            f"{where}: {type(error).__name__} while planning; {_scale(data)}"
        ) from None


def plan_json(result, data: Any, where: str) -> dict:
    """``result.to_json()`` once every number in it is finite; InputError naming the first
    that is not (and the request's extreme numbers, the usual cause)."""
    values = result.to_json()
    for key in ("objective", "trace_robots", "trace_targets"):
        if not math.isfinite(values[key]):
            raise InputError(
                f"{where}: {key}: {values[key]} at the chosen controls; {_scale(data)}"
            )
    if not np.all(np.isfinite(result.controls)):
        raise InputError(f"{where}: controls: not finite; {_scale(data)}")
    return values


def _scale(data: Any) -> str:
    numbers = list(_numbers(data))
    (big, largest), (tiny, smallest) = (
        max(numbers, key=lambda item: abs(item[1]), default=("(none)", 0.0)),
        min(
            (item for item in numbers if item[1] != 0),
            key=lambda item: abs(item[1]),
            default=("(none)", 0.0),
        ),
    )
    return (
        f"planning's arithmetic fails at this problem's numbers (largest: {big} = "
        f"{largest:.3g}, smallest nonzero: {tiny} = {smallest:.3g})"
    )


def _numbers(data: Any, path: str = ""):
    """(dotted path, value) of every number in parsed JSON."""
    if isinstance(data, int | float) and not isinstance(data, bool):
        yield path, float(data)
    for key, value in _children(data):
        yield from _numbers(value, f"{path}.{key}" if path else str(key))


def dumps(value: Any, **options) -> str:
    """JSON text with NaN and infinity refused (ValueError), never written."""
    return json.dumps(value, allow_nan=False, **options)
