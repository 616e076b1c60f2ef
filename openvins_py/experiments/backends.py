"""Where the jobs run: a local process pool (one fresh process per job) or a Dask cluster.

Dask is optional: it is imported only when ``parallel.backend: dask`` is asked for. The Dask
workers must see the same paths as this machine (configs, datasets, the output folder) and
should run one thread each (``dask worker --nthreads 1``): a job redirects its process's
output into its log.
"""
from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from .jobs import STATUS_FAILED, Job, execute_job, write_record
from .spec import ExperimentError


def default_workers(num_jobs):
    return max(1, min(os.cpu_count() or 1, num_jobs))


def _lost_record(job: Job, exc):
    """Record of a job whose worker never returned (killed, crashed, or a Dask failure)."""
    if isinstance(exc, BrokenProcessPool):
        why = ("its worker process died (killed or crashed, e.g. out of memory); "
               "a crash in one worker also stops the jobs that were waiting")
    else:
        why = f"{type(exc).__name__}: {exc}"
    record = {"algorithm": job.algorithm.name, "dataset": job.dataset.name, "seed": job.seed,
              "run_dir": job.run_dir, "fingerprint": job.fingerprint(),
              "status": STATUS_FAILED, "error": f"the job did not return: {why}", "summary": {},
              "wall_s": None}
    try:
        os.makedirs(job.run_dir, exist_ok=True)
        write_record(job, record)
    except OSError:
        pass
    return record


def run_local(jobs, workers, on_done):
    """Run ``jobs`` in a pool of ``workers`` processes, a new process per job (spawned: no
    state shared with this process). ``on_done(job, record)`` is called as each finishes."""
    if not jobs:
        return
    ctx = multiprocessing.get_context("spawn")
    try:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, max_tasks_per_child=1)
    except TypeError:  # Python < 3.11: workers are reused
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futures = {pool.submit(execute_job, job): job for job in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                record = fut.result()
            except Exception as exc:  # noqa: BLE001 - reported as the job's failure
                record = _lost_record(job, exc)
            on_done(job, record)
    except BaseException:
        # Ctrl-C: do not start the waiting jobs (unfinished ones have no record: rerun later)
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def import_dask(source=""):
    """``(Client, LocalCluster, as_completed)`` of dask.distributed, or a clear error."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed as dask_completed
    except ImportError as exc:
        where = f"{source}: key 'parallel.backend'" if source else "parallel.backend"
        raise ExperimentError(
            f"{where}: the dask backend needs the optional package dask.distributed, which "
            f"is not installed ({exc}); install it with `pip install \"dask[distributed]\"` "
            f"or use backend: local") from None
    return Client, LocalCluster, dask_completed


def run_dask(jobs, workers, scheduler, on_done, source=""):
    """Run ``jobs`` on a Dask cluster: the one at ``scheduler`` (address), or a local cluster
    of ``workers`` single-threaded worker processes."""
    Client, LocalCluster, dask_completed = import_dask(source)
    if not jobs:
        return
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True)
        client = Client(cluster)
    try:
        futures = [client.submit(execute_job, job, pure=False) for job in jobs]
        job_of = {fut.key: job for fut, job in zip(futures, jobs)}
        for fut in dask_completed(futures):
            job = job_of[fut.key]
            try:
                record = fut.result()
            except Exception as exc:  # noqa: BLE001 - reported as the job's failure
                record = _lost_record(job, exc)
            on_done(job, record)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
