"""Manifest jobs on a Dask distributed cluster: an existing scheduler (``tcp://HOST:8786``) or a
local cluster of worker processes. Each job is ``tracking.run.run_job`` as the sequential mode
runs it (skip done, resume partial), so the outputs are the same files."""

from __future__ import annotations

import re
import sys
from collections.abc import Callable

from ..errors import GloProError
from .run import TrackOptions, run_job


def _worker_log(message: str) -> None:
    """A job's progress lines on the worker's stderr (a local cluster's is the command's)."""
    print(message, file=sys.stderr, flush=True)


def _job(j: dict, opts: TrackOptions) -> dict:
    return run_job(j, opts, _worker_log)


def _quiet_dask(local: bool) -> None:
    """Dask's own lines (scheduler and worker start and stop; on a loaded machine, a worker's
    missed heartbeat at shutdown, with its traceback) would bury the command's one-line
    messages; a job's failure is reported by its line here anyway. A local cluster's worker
    processes read the level from the environment when they start."""
    import logging
    import os

    if local:
        os.environ["DASK_LOGGING__DISTRIBUTED"] = "critical"
    logging.getLogger("distributed").setLevel(logging.CRITICAL if local else logging.ERROR)


def run_on_dask(
    jobs: list[dict],
    opts: TrackOptions,
    report: Callable[[dict], dict],
    scheduler: str | None = None,
    workers: int | None = None,
    log: Callable[[str], None] = lambda m: None,
) -> list[dict]:
    """Run ``jobs`` (from ``run.plan_manifest``) one task each, on the scheduler at ``scheduler``
    or on a local cluster of ``workers`` processes (one thread each, loopback only). Returns the
    results in the jobs' order; ``report`` sees each as it finishes. A job whose worker raised
    (not a GloProError: those are results) or died is reported as failed; the others go on.
    The workers must see the manifest's files at the same paths (a shared file system)."""
    if scheduler is not None and workers is not None:
        raise GloProError("give --scheduler (an existing cluster) or --workers (a local one), not both")
    if scheduler is not None and not re.fullmatch(r"([a-z]+://)?(\[[0-9A-Fa-f:.]+\]|[^\s/:\[\]]+):\d+/?", scheduler):
        raise GloProError(f"--scheduler expects an address such as tcp://HOST:8786, got {scheduler!r}")
    if workers is not None and workers < 1:
        raise GloProError(f"--workers must be at least 1, got {workers}")
    _quiet_dask(local=scheduler is None)
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler is not None:
            client = Client(scheduler, timeout="10s")
        else:
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None, memory_limit=0
            )
            client = Client(cluster)
    except (OSError, TimeoutError, ValueError) as e:
        if cluster is not None:
            cluster.close()
        where = scheduler or f"a local cluster of {workers} workers"
        raise GloProError(f"cannot reach the Dask scheduler at {where}: {e}") from None
    try:
        log(f"running {len(jobs)} jobs on {client.scheduler.address} ({len(client.scheduler_info()['workers'])} workers)")
        futures = {client.submit(_job, j, opts, pure=False, key=f"glopro-line-{j['line']}-{k}"): k for k, j in enumerate(jobs)}
        results: list[dict | None] = [None] * len(jobs)
        for fut in as_completed(futures):
            k = futures[fut]
            try:
                r = fut.result()
            except Exception as e:  # a crash inside the job or a lost worker: this job only
                why = " ".join(f"{type(e).__name__}: {e}".split())  # one line, whatever the worker said
                r = {"line": jobs[k]["line"], "error": f"the job failed on its worker: {why}"}
            results[k] = report(r)
        return results
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
