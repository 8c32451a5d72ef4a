"""`safetrack plan`: output contract, and one-line errors with exit status 2."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from safetrack.cli import main

ROOT = Path(__file__).parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden"
PROBLEM = json.loads((GOLDEN / "plan-2.json").read_text())


def run(capsys, tmp_path, problem, *args):
    path = tmp_path / "problem.json"
    path.write_text(problem if isinstance(problem, str) else json.dumps(problem))
    code = main(["plan", str(path), *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_prints_the_documented_json(capsys, tmp_path):
    code, out, err = run(capsys, tmp_path, PROBLEM)
    assert code == 0 and err == ""
    result = json.loads(out)
    expected = json.loads((GOLDEN / "plan-2.expected.json").read_text())["greedy"]
    assert {
        "planner",
        "controls",
        "objective",
        "trace_robots",
        "trace_targets",
        "evaluations",
        "time_ms",
        "startup_ms",
    } <= set(result)
    # The decision's time excludes loading the compiled kernels (measured in startup_ms).
    assert 0 < result["time_ms"] and 0 < result["startup_ms"]
    assert result["planner"] == "greedy"
    assert result["objective"] == pytest.approx(expected["objective"], rel=1e-9)
    assert result["evaluations"] == 2 * 9


def test_plan_planner_override_and_figure(capsys, tmp_path):
    figure = tmp_path / "fig" / "plan.png"
    code, out, _ = run(
        capsys, tmp_path, PROBLEM, "--planner", "exhaustive", "--figure", str(figure)
    )
    assert code == 0
    assert json.loads(out)["evaluations"] == 81
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def mutated(path, value):
    problem = copy.deepcopy(PROBLEM)
    *parents, last = path
    node = problem
    for key in parents:
        node = node[key]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return problem


NAN = float("nan")
BAD = [
    (("robots",), KeyError, "robots: missing required key"),
    (("model", "gps_sd"), 1.0, "model.gps_sd: unknown key"),
    (("model", "gps_std"), "1.0", "model.gps_std: Input should be a valid number"),
    (("model", "gps_std"), NAN, "model.gps_std: Input should be a finite number"),
    (("model", "gps_std"), -1.0, "model.gps_std: Input should be greater than 0"),
    (("model", "relative", "std0"), 0.0, "model.relative.std0: Input should be greater than 0"),
    (("robots", "cov"), [[1.0, 0.0], [0.0, 1.0]], "robots.cov: must have shape (4, 4)"),
    (("robots", "mean"), [[0.0, 1.0, 2.0]], "robots.mean: must be a non-empty list of [x, y]"),
    (
        ("targets", "cov"),
        [[[1.0, 0.0], [0.0, 1.0]], [[1.0, 2.0], [2.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]],
        "targets.cov: target 1's covariance must be positive definite",
    ),
    (
        ("targets", "cov"),
        [[[1.0, 0.5], [0.0, 1.0]]] * 3,
        "targets.cov: target 0's covariance must be symmetric",
    ),
    (
        ("planner", "candidates", "headings"),
        0,
        "planner.candidates.headings: Input should be greater than or equal to 1",
    ),
    (("planner", "kind"), "magic", "planner.kind: unknown planner 'magic'"),
    (("seed",), 1.5, "seed: Input should be a valid integer"),
    (("planner", "candidates", "magnitude"), KeyError, "planner.candidates.magnitude: required"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD, ids=[".".join(b[0]) for b in BAD])
def test_bad_problem_is_one_line_exit_2(capsys, tmp_path, path, value, message):
    figure = tmp_path / "plan.png"
    code, out, err = run(capsys, tmp_path, mutated(path, value), "--figure", str(figure))
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert message in err, err
    assert not figure.exists()


def test_exhaustive_too_large_names_the_field(capsys, tmp_path):
    problem = json.loads((GOLDEN / "plan-4.json").read_text())
    problem["planner"]["kind"] = "exhaustive"
    problem["planner"]["max_evaluations"] = 1000
    code, _, err = run(capsys, tmp_path, problem)
    assert code == 2 and "planner.max_evaluations: exhaustive search over 9^4 = 6561" in err


@pytest.mark.parametrize(
    ("text", "message"), [("{", "not valid JSON"), ("[]", "Input should be a valid dictionary")]
)
def test_unreadable_problem(capsys, tmp_path, text, message):
    code, _, err = run(capsys, tmp_path, text)
    assert code == 2 and message in err


def test_missing_file(capsys, tmp_path):
    assert main(["plan", str(tmp_path / "nope.json")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_console_script_exit_status_and_help():
    exe = Path(sys.executable).with_name("safetrack")
    ok = subprocess.run([exe, "plan", "--help"], capture_output=True, text=True)
    assert ok.returncode == 0 and "PROBLEM.json" in ok.stdout
    bad = subprocess.run([exe, "plan", "missing.json"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


N10 = json.loads((ROOT / "examples" / "plan-n10m10.json").read_text())


def n10_with(path, value):
    problem = copy.deepcopy(N10)
    *parents, last = path
    node = problem
    for key in parents:
        node = node.setdefault(key, {}) if isinstance(node, dict) else node[key]
    node[last] = value
    return json.dumps(problem)


HOSTILE = [
    ("[" * 100_000, (), "nested 100000 levels deep; at most 16"),
    ('{"a":' * 100_000, (), "nested 100000 levels deep; at most 16"),
    (
        json.dumps(N10).replace('"seed": 0', '"seed": ' + "7" * 5000),
        (),
        "seed: an integer of 5000 digits; at most 40",
    ),
    (
        n10_with(("planner", "candidates", "headings"), 10**9),
        (),
        "planner.candidates: 1000000001 inputs per robot",
    ),
    (
        n10_with(("planner",), {**N10["planner"], "kind": "exhaustive", "max_evaluations": 10**12}),
        (),
        "planner: exhaustive search over 9^10 = 3486784401 objective evaluations; at most 1000000",
    ),
    (json.dumps(N10), ("--planner", "exhaustive"), "--planner: planner: exhaustive search over"),
    (
        n10_with(("robots", "mean", 0), [1e308, 0.0]),
        (),
        "objective: nan at the chosen controls; planning's arithmetic fails at this problem's "
        "numbers (largest: robots.mean.0.0 = 1e+308, smallest nonzero: ",
    ),
    (
        n10_with(("model", "gps_std"), 1e300),
        (),
        "OverflowError while planning; planning's arithmetic fails at this problem's numbers "
        "(largest: model.gps_std = 1e+300, smallest nonzero: ",
    ),
    (json.dumps(N10), ("--max-robots", "9"), "robots.mean: 10 robots; at most 9 (--max-robots)"),
    (json.dumps(N10), ("--max-bytes", "1000"), "more than 1000 bytes (--max-bytes)"),
]


@pytest.mark.parametrize(
    ("text", "args", "message"), HOSTILE, ids=[f"{h[2][:30]}" for h in HOSTILE]
)
def test_hostile_problem_is_one_line_exit_2(capsys, tmp_path, text, args, message):
    figure = tmp_path / "plan.png"
    code, out, err = run(capsys, tmp_path, text, *args, "--figure", str(figure))
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and "Traceback" not in err and "Warning" not in err
    assert message in err, err
    assert not figure.exists()


def test_plan_output_is_strict_json(capsys, tmp_path):
    code, out, _ = run(capsys, tmp_path, json.dumps(N10))
    result = json.loads(out, parse_constant=lambda name: pytest.fail(name))
    assert code == 0 and result["status"] == "ok"


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--max-robots", "0", "argument --max-robots: must be at least 1, got 0"),
        ("--max-bytes", "1e3", "argument --max-bytes: not an integer: '1e3'"),
    ],
)
def test_a_bad_limit_flag_is_one_line_exit_2(capsys, flag, value, message):
    with pytest.raises(SystemExit) as exit:
        main(["plan", str(ROOT / "examples" / "plan-n10m10.json"), flag, value])
    err = capsys.readouterr().err
    assert exit.value.code == 2 and err.count("\n") == 1 and message in err, err
