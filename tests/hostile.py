"""Hostile planning requests (reference 4, 9): each payload with the start and the gist
of the error reply it must get; and requests within the limits that take too long or too
much memory."""

import json
from pathlib import Path

from safetrack.experiments.bench_core import benchmark_problem_json
from safetrack.limits import Limits

VALID = json.loads((Path(__file__).parents[1] / "examples" / "plan-n10m10.json").read_text())
LIMITS = Limits()


def with_(path, value, problem=VALID):
    """The JSON of a copy of ``problem`` with the value at dotted ``path`` set."""
    copy = json.loads(json.dumps(problem))
    *parents, last = path.split(".")
    node = copy
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    node[int(last) if isinstance(node, list) else last] = value
    return json.dumps(copy).encode()


HOSTILE = [
    (b"[" * 100_000, "problem: nested 100000 levels deep", "at most 16"),
    (b'{"a":' * 100_000, "problem: nested 100000 levels deep", "at most 16"),
    (
        json.dumps(VALID).replace('"seed": 0', '"seed": ' + "7" * 5000).encode(),
        "problem: seed: an integer of 5000 digits",
        "at most 40",
    ),
    (
        with_("robots.mean.3.1", int("9" * 300)),
        "problem: robots.mean.3.1: an integer of 300 digits",
        "at most 40",
    ),
    (b" " * (LIMITS.bytes + 1), f"problem: {LIMITS.bytes + 1} bytes", "--max-bytes"),
    (b'{"robots": \xff}', "problem: not UTF-8 (byte 11", "invalid start byte"),
    (b"{not json", "problem: not valid JSON (line 1", "property name"),
    (b"[]", "problem: (top level): Input should be a valid dictionary", ""),
    (
        with_("planner.candidates.headings", 10**9),
        "problem: planner.candidates: 1000000001 inputs per robot",
        "at most 32 (--max-candidates)",
    ),
    (
        with_("planner.candidates.magnitudes", [0.5] * 100),
        "problem: planner.candidates: 809 inputs per robot (headings 8 on 101 ring(s)",
        "--max-candidates",
    ),
    (
        with_("planner", {**VALID["planner"], "kind": "exhaustive", "max_evaluations": 10**12}),
        "problem: planner: exhaustive search over 9^10 = 3486784401 objective evaluations",
        "at most 1000000 (--max-evaluations)",
    ),
    (
        with_("robots.mean", [[3.0 * i, 0.0] for i in range(201)]),
        "problem: robots.mean: 201 robots; at most 200 (--max-robots)",
        "",
    ),
    (
        with_("targets.mean", [[1.0, 1.0]] * 201),
        "problem: targets.mean: 201 targets; at most 200 (--max-targets)",
        "",
    ),
    (
        with_("robots.mean.0.0", float("nan")),
        "problem: robots.mean.0.0: Input should be a finite number",
        "",
    ),
    (
        with_("robots.cov.0.0", float("inf")),
        "problem: robots.cov.0.0: Input should be a finite number",
        "",
    ),
    (
        with_("robots.mean.0.0", 1e308),
        "problem: objective: nan at the chosen controls",
        "(largest: robots.mean.0.0 = 1e+308, smallest nonzero",
    ),
    (
        with_("model.range_bearing", {"bearing_std0": 1e-300, "range_std0": 1e-300}),
        "problem: objective: nan at the chosen controls",
        "smallest nonzero: model.range_bearing.bearing_std0 = 1e-300",
    ),
    (
        with_("model.gps_std", 1e300),
        "problem: OverflowError while planning",
        "(largest: model.gps_std = 1e+300, smallest nonzero",
    ),
]

# At every default limit (robots, targets, candidates), so within the default memory
# limit, and far longer to plan than any deadline of a test: greedy at N = M = 200
# without a sensing range, 32 candidates per robot.
SLOW = benchmark_problem_json(200, 200)
SLOW["planner"]["candidates"]["headings"] = LIMITS.candidates - 1
# Within every limit, and memory without bound: the NLP baseline's automatic
# differentiation at N = 200 (its robot block's inverse has 2N derivatives per entry).
HUNGRY = benchmark_problem_json(200, 200)
HUNGRY["planner"]["kind"] = "nlp"
