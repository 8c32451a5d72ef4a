"""`safetrack compare`: rows, resuming an interrupted sweep, and executors that agree."""

import csv

import pytest

from safetrack.cli import main
from safetrack.experiments.compare import FIELDS, compare, plan_tasks, read_rows, run_task
from safetrack.experiments.executors import dask_executor, local_executor

DETERMINISTIC = [k for k in FIELDS if k != "time_ms"]


def keyed(rows):
    return {(r["size"], r["trial"], r["planner"]): {k: r[k] for k in DETERMINISTIC} for r in rows}


def test_tasks_include_exhaustive_only_where_it_fits():
    tasks = plan_tasks([2, 7], 1, ["greedy", "exhaustive"])
    assert [(t.size, t.planner) for t in tasks] == [(2, "greedy"), (2, "exhaustive"), (7, "greedy")]


def test_a_row_is_deterministic_and_planners_share_the_trial():
    a, b = run_task(plan_tasks([3], 1, ["random"])[0]), run_task(plan_tasks([3], 1, ["random"])[0])
    assert {k: a[k] for k in DETERMINISTIC} == {k: b[k] for k in DETERMINISTIC}
    greedy = run_task(plan_tasks([3], 1, ["greedy"])[0])
    exhaustive = run_task(plan_tasks([3], 1, ["exhaustive"])[0])
    assert exhaustive["objective"] <= greedy["objective"] * (1 + 1e-12)


def test_interrupted_sweep_resumes_without_duplicates_or_gaps(tmp_path):
    planners = ["greedy", "random", "exhaustive"]

    def dies_after(k):
        def execute(tasks):
            for n, task in enumerate(tasks):
                if n == k:
                    raise KeyboardInterrupt
                yield run_task(task)

        return execute

    with pytest.raises(KeyboardInterrupt):
        compare(tmp_path, [2, 3], 2, planners, dies_after(5))
    assert len(read_rows(tmp_path / "comparison.csv")) == 5
    # A torn last line, as a kill in mid-write would leave, is dropped and redone.
    with (tmp_path / "comparison.csv").open("a") as handle:
        handle.write("3,1,gree")
    rows = compare(tmp_path, [2, 3], 2, planners, local_executor(1))
    assert len(rows) == 12
    assert len(keyed(rows)) == 12
    with (tmp_path / "comparison.csv").open() as handle:
        assert len(list(csv.DictReader(handle))) == 12
    again = compare(tmp_path, [2, 3], 2, planners, dies_after(0))  # nothing left to run
    assert keyed(again) == keyed(rows)


def test_process_pool_and_dask_cluster_give_the_same_rows(tmp_path):
    planners = ["greedy", "random", "nlp-bounded"]
    serial = compare(tmp_path / "serial", [2, 3], 2, planners, local_executor(1))
    pool = compare(tmp_path / "pool", [2, 3], 2, planners, local_executor(2))
    cluster = compare(tmp_path / "dask", [2, 3], 2, planners, dask_executor(2))
    assert keyed(pool) == keyed(serial)
    assert keyed(cluster) == keyed(serial)


def test_compare_command_writes_rows_table_and_figure(tmp_path, capsys):
    args = ["compare", "--sizes", "2", "--trials", "2", "--planners", "greedy,random"]
    assert main([*args, "--out", str(tmp_path), "--quiet"]) == 0
    assert len(read_rows(tmp_path / "comparison.csv")) == 4
    assert "| 2 |" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "figures" / "fig3.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--sizes", "2,x"], "--sizes: not a comma-separated list"),
        (["--planners", "greedy,magic"], "--planners: kind: unknown planner 'magic'"),
        (["--workers", "0"], "--workers: must be at least 1"),
    ],
)
def test_compare_bad_arguments(tmp_path, capsys, args, message):
    assert main(["compare", *args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert not (tmp_path / "o" / "comparison.csv").exists()


def test_compare_on_a_running_dask_scheduler_gives_the_serial_rows(tmp_path, capsys):
    """--scheduler ADDRESS: the tasks go to a cluster started beforehand (here a local
    one, as `dask scheduler` + `dask worker` would give), the rows are the serial ones."""
    from dask.distributed import LocalCluster

    args = ["compare", "--sizes", "2,3", "--trials", "2", "--planners", "greedy,random", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "serial")]) == 0
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        remote = [*args, "--executor", "dask", "--scheduler", address]
        assert main([*remote, "--out", str(tmp_path / "remote")]) == 0
        assert cluster.scheduler.transition_counter > 0  # the work really went there
    rows = read_rows(tmp_path / "remote" / "comparison.csv")
    assert keyed(rows) == keyed(read_rows(tmp_path / "serial" / "comparison.csv"))
    assert len(rows) == 8


def test_paper_quick_writes_fig2_and_a_small_fig3(tmp_path, capsys):
    assert main(["paper", "--quick", "--out", str(tmp_path), "--no-animation"]) == 0
    for name in ("paper-n4m5", "paper-n5m5", "paper-n6m5"):
        assert (tmp_path / name / "metrics.csv").exists()
    assert (tmp_path / "fig2.png").exists()
    rows = read_rows(tmp_path / "compare" / "comparison.csv")
    assert sorted({row["size"] for row in rows}) == [2, 3, 4, 5]
    assert sorted({row["trial"] for row in rows}) == [0, 1, 2]
    planners = {row["planner"] for row in rows}
    assert {"greedy", "nlp", "nlp-bounded", "random", "exhaustive"} == planners
    assert (tmp_path / "compare" / "figures" / "fig3.png").exists()
    printed = capsys.readouterr().out
    assert "Fig. 2:" in printed and "Fig. 3:" in printed
