"""A flag or a setting that needs an optional extra which is not installed is refused
before any work: one line naming the flag and the extra, exit 2, nothing written. The
extra is made absent by barring its module from import (every extra is installed here)."""

import sys

import pytest

from safetrack.cli import main

STEPS = ["--steps", "2", "--no-animation", "--quiet"]
CASES = [
    (["run", "paper-n4m5", *STEPS, "--mcap"], "foxglove", "--mcap: needs the `viz` extra"),
    (["team", "paper-n4m5", *STEPS, "--mcap"], "foxglove", "--mcap: needs the `viz` extra"),
    (["run", "paper-n4m5", *STEPS, "--live"], "foxglove", "--live: needs the `viz` extra"),
    (["view", "."], "foxglove", "view: needs the `viz` extra"),
    (["view", "."], "mcap", "view: needs the `viz` extra"),
    (
        ["team", "paper-n4m5", *STEPS, "--transport", "zenoh"],
        "zenoh",
        "--transport zenoh: needs the `team` extra",
    ),
    (
        ["run", "paper-n4m5", *STEPS, "--backend", "quadrotor"],
        "rotorpy",
        "--backend quadrotor: needs the `quad` extra",
    ),
    (
        ["run", "paper-n4m5", *STEPS, "--planner", "nlp-bounded"],
        "pydrake",
        "--planner nlp-bounded: needs the `nlp` extra",
    ),
    (
        ["compare", "--sizes", "2", "--trials", "1", "--quiet"],
        "pydrake",
        "--planners nlp: needs the `nlp` extra",
    ),
]


@pytest.mark.parametrize(("argv", "module", "named"), CASES, ids=lambda c: str(c))
def test_a_missing_extra_is_one_line_before_any_work(
    tmp_path, monkeypatch, capsys, argv, module, named
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    assert main(argv) == 2
    assert not list(tmp_path.iterdir())  # nothing written
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], lines
    assert f"pip install 'safetrack[{named.split('`')[1]}]'" in lines[0]
    assert "Traceback" not in captured.err and captured.out == ""


def test_wait_without_live_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper-n4m5", *STEPS, "--wait"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == ["safetrack: error: --wait: only with --live"]
    assert not list(tmp_path.iterdir())
