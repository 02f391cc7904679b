"""Run a list of independent jobs in parallel on an engine chosen by flag (``--executor``).

``process`` (default, :class:`concurrent.futures.ProcessPoolExecutor` with spawned workers),
``serial`` (in this process, for debugging), ``ray`` and ``dask`` (used if installed, never
required: :class:`ExecutorUnavailable` says how to get them). Results come back in job order
whichever engine runs them, so a seeded job gives the same result on every engine.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any, Callable, Sequence

from hil.experiments.options import positive_int

log = logging.getLogger(__name__)

EXECUTORS = ("process", "serial", "ray", "dask")


class ExecutorUnavailable(ValueError):
    """The chosen executor's package is not installed."""


def check_executor(executor: str) -> None:
    """Raise :class:`ExecutorUnavailable` (or ValueError) unless ``executor`` can run here."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r}: expected one of {', '.join(EXECUTORS)}")
    need = {"ray": ("ray", "pip install 'ray[default]'"), "dask": ("dask", "pip install 'dask[distributed]'")}
    if executor in need:
        import importlib.util

        module, how = need[executor]
        if importlib.util.find_spec(module) is None:
            raise ExecutorUnavailable(
                f"executor={executor!r}: the {module!r} package is not installed in this Python "
                f"({sys.executable}); install it with `{how}` or use --executor process (the default). "
                "It is not a dependency of this package: results are identical with any executor."
            )
        if executor == "dask" and importlib.util.find_spec("distributed") is None:
            log.info("dask.distributed not installed: using dask's multiprocessing scheduler")


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], *, executor: str = "process", workers: int | None = None,
             desc: str = "jobs", progress: bool = True, unit: str = "job",
             status: Callable[[], str] | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]``, in parallel on ``executor``, results in job order.

    ``fn`` and the jobs must be picklable (module-level function, plain data). A tqdm bar on
    stderr shows the jobs done when ``progress``; ``status()``, if given, is polled about
    twice a second for a short text shown beside it (e.g. the iterations of running
    learners). An exception in a job is re-raised here (the other jobs are cancelled where
    the engine allows it).
    """
    check_executor(executor)
    jobs = list(jobs)
    workers = positive_int("workers", workers if workers is not None else default_workers())
    if not jobs:
        return []
    bar = _bar(progress, len(jobs), desc, unit)
    bar.poll = (lambda: bar.set_postfix_str(status(), refresh=True)) if (status and progress) else (lambda: None)
    try:
        if executor == "serial" or (executor == "process" and (workers == 1 or len(jobs) == 1)):
            return _run_here(fn, jobs, bar, live=status is not None and progress)
        if executor == "process":
            return _run_process(fn, jobs, workers, bar)
        if executor == "ray":
            return _run_ray(fn, jobs, workers, bar)
        return _run_dask(fn, jobs, workers, bar)
    finally:
        bar.close()


def _bar(enabled: bool, total: int, desc: str, unit: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not enabled, dynamic_ncols=True, leave=False,
                mininterval=1.0)


def _run_here(fn, jobs, bar, live: bool) -> list[Any]:
    """In this process, one job after another; with ``live``, each job runs on a helper
    thread so that the bar's status keeps being polled while it works."""
    results = []
    if not live:
        for job in jobs:
            results.append(fn(job))
            bar.update(1)
        return results
    from concurrent.futures import ThreadPoolExecutor, wait

    with ThreadPoolExecutor(max_workers=1) as pool:
        for job in jobs:
            future = pool.submit(fn, job)
            while not wait([future], timeout=0.5).done:
                bar.poll()
            results.append(future.result())
            bar.update(1)
    return results


def _run_process(fn, jobs, workers, bar) -> list[Any]:
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    results: list[Any] = [None] * len(jobs)
    # "spawn": workers must not inherit this process's threads (zenoh, tqdm) or pybullet clients.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            bar.poll()
            for f in done:
                exc = f.exception()
                if exc is not None:
                    for p in pending:
                        p.cancel()
                    raise exc
                results[futures[f]] = f.result()
                bar.update(1)
    return results


def _run_ray(fn, jobs, workers, bar) -> list[Any]:
    import ray

    started = not ray.is_initialized()
    if started:
        # A local, loopback-only Ray instance without the dashboard; an existing cluster
        # is used as is when RAY_ADDRESS is set.
        kwargs = {"include_dashboard": False, "log_to_driver": False}
        if not os.environ.get("RAY_ADDRESS"):
            kwargs.update(num_cpus=workers, _node_ip_address="127.0.0.1")
        ray.init(**kwargs)
    try:
        remote = ray.remote(fn)
        refs = [remote.remote(job) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(jobs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            bar.poll()
            for ref in done:
                results[index[ref]] = ray.get(ref)
                bar.update(1)
        return results
    finally:
        if started:
            ray.shutdown()


def _run_dask(fn, jobs, workers, bar) -> list[Any]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        import dask

        # no dask.distributed: dask's own multiprocessing scheduler (progress at the end only)
        results = dask.compute(*[dask.delayed(fn)(job) for job in jobs], scheduler="processes", num_workers=workers)
        bar.update(len(jobs))
        return list(results)
    address = os.environ.get("DASK_SCHEDULER_ADDRESS")
    cluster = None
    if address:
        client = Client(address)
    else:
        # loopback only: the scheduler, the workers and the diagnostics server (any free port)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0")
        client = Client(cluster)
    try:
        futures = client.map(fn, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(jobs)
        for f in as_completed(futures):
            results[index[f.key]] = f.result()
            bar.update(1)
        return results
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
