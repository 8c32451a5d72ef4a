"""Every bad command line is one line on stderr naming the flag or argument, exit 2, and
writes nothing."""

import pytest

from safetrack.cli import main

CASES = [
    (["run", "paper-n4m5", "--steps", "abc"], "--steps"),
    (["run"], "SCENARIO"),
    (["run", "paper-n4m5", "--bogus"], "--bogus"),
    (["run", "paper-n4m5", "--steps", "0"], "--steps: Input should be greater than or equal to 1"),
    (["run", "paper-n4m5", "--seed", "-1"], "--seed: Input should be greater than or equal"),
    (["run", "paper-n4m5", "--backend", "gazebo"], "--backend: Input should be 'kinematic'"),
    (["run", "paper-n4m5", "--planner", "magic"], "--planner: unknown planner 'magic'; known"),
    (["run", "gps-denied-n5m5", "--steps", "5"], "--steps: gps.outages.0.to: step 35 is beyond"),
    (["team", "team-n6m5-relay", "--steps", "5"], "--steps: failures.0.step: 25 is beyond"),
    (["team", "paper-n4m5", "--loss", "1.5"], "--loss: Input should be less than 1 (got 1.5)"),
    (["compare", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler: only with --executor dask"),
    (["team", "paper-n4m5", "--transport", "pigeon"], "--transport"),
    (["team", "paper-n4m5", "--loss", "lots"], "--loss"),
    (["compare", "--trials", "0"], "--trials"),
    (["compare", "--trials", "-3"], "--trials"),
    (["compare", "--workers", "0"], "--workers"),
    (["bench", "--sections", "nope"], "--sections"),
    (["plan"], "PROBLEM.json"),
    (["fly"], "fly"),
    ([], "COMMAND"),
]


@pytest.mark.parametrize(
    ("argv", "named"), CASES, ids=lambda c: " ".join(c) if isinstance(c, list) else c
)
def test_every_cli_error_is_one_line_exit_2(tmp_path, monkeypatch, capsys, argv, named):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    assert code == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], lines
    assert "Traceback" not in captured.err and captured.out == ""
    assert not list(tmp_path.iterdir())  # nothing written
