"""Run independent jobs on Dask distributed (a local cluster or an existing one), or serially.

``run_jobs(fn, jobs, workers=N, scheduler=ADDR)`` returns ``[fn(j) for j in jobs]`` in job order,
whatever order they finish in, so callers see exactly what a serial run gives:

- ``scheduler="tcp://HOST:8786"``: the jobs go to an existing cluster (``dask scheduler`` +
  ``dask worker`` processes, docs/batch.md); every worker must have shipatt installed, and files
  named in the jobs must be at the same paths on every worker (shared storage).
- otherwise ``workers > 1``: a Dask ``LocalCluster`` of ``workers`` single-threaded processes,
  listening on the loopback interface only, closed when the jobs are done.
- ``workers <= 1``: serially in this process (no Dask needed).

Dask is the optional extra ``cluster`` (``pip install 'shipatt[cluster]'``). Without it, a local
run with ``workers > 1`` falls back to the standard library's process pool (same results, same
order) and ``scheduler=`` raises :class:`JobsError` saying what to install.

A job that raises makes ``run_jobs`` raise that exception (after the other jobs are cancelled):
callers that want a failed job to be a row of results catch it inside ``fn``.
"""
from __future__ import annotations

import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Sequence, TypeVar

J = TypeVar("J")
R = TypeVar("R")
Progress = Callable[[int, int], None]

#: where a LocalCluster listens: never on the ship's network unless asked for a real cluster
LOCAL_HOST = "127.0.0.1"
LOCAL_DASHBOARD = f"{LOCAL_HOST}:0"   # the LocalCluster scheduler's HTTP server: any free loopback port
INSTALL_HINT = "pip install 'shipatt[cluster]'"


class JobsError(RuntimeError):
    """The jobs cannot be run as asked (Dask missing, scheduler unreachable)."""


def default_workers() -> int:
    return os.cpu_count() or 1


def have_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def run_jobs(fn: Callable[[J], R], jobs: Sequence[J], *, workers: int | None = None,
             scheduler: str | None = None, progress: Progress | None = None) -> list[R]:
    """``[fn(j) for j in jobs]``, run as the module docstring says; ``progress(done, total)`` after
    each finished job. ``fn`` must be a module-level function (it is pickled by name)."""
    jobs = list(jobs)
    workers = default_workers() if workers is None else workers
    if scheduler is not None:
        if not have_dask():
            raise JobsError(f"--scheduler needs Dask distributed: {INSTALL_HINT}")
        return _on_dask(fn, jobs, progress, address=scheduler)
    if workers <= 1 or len(jobs) <= 1:
        return _serial(fn, jobs, progress)
    if have_dask():
        return _on_dask(fn, jobs, progress, local_workers=min(workers, len(jobs)))
    return _on_pool(fn, jobs, progress, min(workers, len(jobs)))


def _serial(fn, jobs, progress):
    out = []
    for i, j in enumerate(jobs):
        out.append(fn(j))
        if progress:
            progress(i + 1, len(jobs))
    return out


def _collect(index_of: dict, key: Callable, as_done, n: int, progress) -> list:
    """Results of futures as they finish, each stored at its job's index (``index_of[key(f)]``)."""
    results: list = [None] * n
    for done, fut in enumerate(as_done, 1):
        results[index_of[key(fut)]] = fut.result()
        if progress:
            progress(done, n)
    return results


def _on_pool(fn, jobs, progress, workers: int) -> list:
    with ProcessPoolExecutor(workers) as pool:
        futures = [pool.submit(fn, j) for j in jobs]
        index_of = {id(f): i for i, f in enumerate(futures)}
        try:
            return _collect(index_of, id, as_completed(futures), len(jobs), progress)
        except BaseException:
            for f in futures:
                f.cancel()
            raise


def _on_dask(fn, jobs, progress, *, address: str | None = None, local_workers: int = 0) -> list:
    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed

    cluster = None
    try:
        if address is None:
            # The scheduler always runs an HTTP server (health and metrics routes), by default
            # on port 8787 with a "Port 8787 is already in use" warning when another cluster has
            # it, even with dashboard_address=None (distributed 2026.11): an ephemeral loopback
            # port, and no dashboard on it, keeps batch runs quiet and off the ship's network.
            cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1, processes=True,
                                   host=LOCAL_HOST, dashboard_address=LOCAL_DASHBOARD,
                                   scheduler_kwargs={"dashboard": False}, silence_logs=logging.ERROR)
            client = Client(cluster, set_as_default=False)
        else:
            client = Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise JobsError(f"cannot reach the Dask scheduler {address or 'LocalCluster'}: {exc}") from None
    try:
        # pure=False: equal jobs are still separate runs (a job is not assumed to be cacheable)
        futures = client.map(fn, jobs, pure=False)
        index_of = {f.key: i for i, f in enumerate(futures)}
        try:
            return _collect(index_of, lambda f: f.key, dask_completed(futures, loop=client.loop), len(jobs), progress)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
