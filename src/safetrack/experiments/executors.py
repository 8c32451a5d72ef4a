"""How the comparison's tasks are executed: in this process, a local process pool, or a
Dask cluster. Every executor maps tasks to rows and yields each row as it finishes; the
rows do not depend on which executor ran them (timings aside)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed

from safetrack.errors import InputError
from safetrack.experiments.compare import Task, run_task

Executor = Callable[[list[Task]], Iterator[dict]]


def local_executor(workers: int = 1) -> Executor:
    """``workers`` = 1: one task after another in this process (the cleanest timings);
    more: a process pool of that size."""

    def execute(tasks: list[Task]) -> Iterator[dict]:
        if workers <= 1:
            for task in tasks:
                yield run_task(task)
            return
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(run_task, task) for task in tasks]
            try:
                for future in as_completed(futures):
                    yield future.result()
            finally:
                for future in futures:
                    future.cancel()

    return execute


def dask_executor(workers: int = 2, scheduler: str | None = None) -> Executor:
    """Tasks on a Dask cluster: the scheduler at ``scheduler`` (an address such as
    tcp://host:8786), or a ``LocalCluster`` of ``workers`` single-threaded processes."""
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise InputError("--executor dask: needs dask (pip install 'safetrack[dist]')") from None

    def execute(tasks: list[Task]) -> Iterator[dict]:
        if not tasks:
            return
        cluster = None
        if scheduler is None:
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
        client = Client(scheduler or cluster)
        try:
            futures = client.map(run_task, tasks, pure=False)
            for future in dask_completed(futures):
                yield future.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()

    return execute


def make_executor(kind: str, workers: int, scheduler: str | None = None) -> Executor:
    if workers < 1:
        raise InputError("--workers: must be at least 1")
    if kind == "dask":
        return dask_executor(workers, scheduler)
    if scheduler is not None:
        raise InputError("--scheduler: only with --executor dask")
    return local_executor(workers)
