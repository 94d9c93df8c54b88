"""Where a sweep's tasks run: ``local`` (a process pool, the default: nothing to start) or ``dask``
(:mod:`distributed`: an existing scheduler at ``address``, else a ``LocalCluster`` on this machine).

Both run the same tasks (:mod:`mislab.sweep.tasks`): first the shared inputs (references, trained
light tables), then the runs, each run after the shared inputs it reads (Dask: the runs' futures
depend on the reference and table futures; local: the shared-input tasks run in the pool first). Both run every task with one torch
thread per worker process, so their metrics are bit-identical.

Security: a Dask scheduler runs whatever it is sent. The ``LocalCluster`` made here listens on
127.0.0.1 only (scheduler, workers; no dashboard). A remote scheduler is reached with
``distributed``'s security settings: pass a :class:`distributed.Security` (``mislab sweep --tls-ca-file
--tls-cert --tls-key``, or dask's ``distributed.comm.tls.*`` configuration) and a ``tls://`` address.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable

from mislab.sweep.tasks import (ReferenceTask, RunTask, TableTask, ensure_light_table, ensure_reference, execute_run,
                                one_line)

__all__ = ["run_local", "run_dask", "dask_security", "ENGINES"]

ENGINES = ("local", "dask")

Report = Callable[[dict[str, Any]], None]


def _worker_start() -> None:
    """Each pool process: one torch thread (the tasks set it again for their own duration)."""
    import torch

    torch.set_num_threads(1)


_PRELOAD = ["torch", "mislab.sweep.tasks", "mislab.kinds", "mislab.lab1d.run", "mislab.experiments.runner"]


def _pool_context():
    """Pool processes forked from a fork server that imported torch and the runners once (a fresh
    single-threaded process: safe to fork; each pool process then starts in milliseconds instead of
    re-importing torch); ``spawn`` where there is no fork server."""
    try:
        context = multiprocessing.get_context("forkserver")
    except ValueError:
        return multiprocessing.get_context("spawn")
    context.set_forkserver_preload(_PRELOAD)
    return context


def run_local(references: list[ReferenceTask], runs: list[RunTask], workers: int, report: Report,
              tables: list[TableTask] = (), shared: list[dict] | None = None) -> list[dict]:
    """Run on a pool of ``workers`` processes (:func:`_pool_context`). The shared inputs (references,
    ``tables``; each table's ``{key, source}`` appended to ``shared``) first, then the runs. ``report`` is called with each run's result as it finishes. On an
    interrupt the pool is stopped (every process unwinds its staging folder) and the interrupt
    re-raised: rerunning the sweep resumes it."""
    results = []
    context = _pool_context()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_start)
    try:
        failed_entries = {}
        pending = {pool.submit(ensure_reference, task): (task.entry, "reference") for task in references}
        pending.update({pool.submit(ensure_light_table, task): (task.key, "light table") for task in tables})
        for future in pending:
            key, what = pending[future]
            try:
                made = future.result()
            except Exception as error:  # noqa: BLE001 - the runs that need it fail with this line
                failed_entries[key] = f"its {what} failed: {one_line(error)}"
                continue
            if what == "light table" and shared is not None:
                shared.append(made)
        futures = {}
        for task in runs:
            failed = [failed_entries[key] for key in (task.reference_entry, *task.table_keys) if key in failed_entries]
            if failed:
                result = {"name": task.name, "status": "failed", "error": failed[0]}
                results.append(result)
                report(result)
                continue
            futures[pool.submit(execute_run, task)] = task
        waiting = set(futures)
        while waiting:
            done, waiting = wait(waiting, return_when=FIRST_COMPLETED)
            for future in done:
                try:
                    result = future.result()
                except Exception as error:  # noqa: BLE001 - a pool process died (killed, out of memory)
                    result = {"name": futures[future].name, "status": "failed",
                              "error": f"its worker process died ({one_line(error)}); rerun the sweep to redo it"}
                results.append(result)
                report(result)
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


def dask_security(ca_file: str | None = None, cert: str | None = None, key: str | None = None):
    """A :class:`distributed.Security` for TLS to a remote scheduler (all three files: the CA that
    signed the scheduler's certificate, this client's certificate and its key), or None (then dask's
    own configuration, ``distributed.comm.tls.*``, applies)."""
    given = [value for value in (ca_file, cert, key) if value]
    if not given:
        return None
    if len(given) != 3:
        raise ValueError("--tls-ca-file, --tls-cert and --tls-key: give all three (or none)")
    from distributed import Security

    return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key, require_encryption=True)


def local_cluster(workers: int):
    """A ``LocalCluster`` of ``workers`` processes, one thread each, listening on 127.0.0.1 only, no
    dashboard."""
    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, protocol="tcp", silence_logs=logging.ERROR)


def run_dask(references: list[ReferenceTask], runs: list[RunTask], workers: int, report: Report,
             address: str | None = None, security: Any = None, client: Any = None,
             tables: list[TableTask] = (), shared: list[dict] | None = None) -> list[dict]:
    """Run on Dask: ``client`` if given, else a client of the scheduler at ``address`` (with
    ``security``), else of a new :func:`local_cluster` of ``workers`` processes (closed at the end).
    Each run is a task depending on its reference's task and its light tables' tasks (each table's
    ``{key, source}`` appended to ``shared``). A worker that dies mid-run has its tasks
    rescheduled by the scheduler on another worker (the run's staging folder of the dead process is
    removed when the retry stages the same folder); a run is reported once, from the task that
    finished it."""
    from distributed import Client, as_completed

    own_cluster = own_client = None
    if client is None:
        if address:
            client = own_client = Client(address, security=security, timeout="30s")
        else:
            own_cluster = local_cluster(workers)
            client = own_client = Client(own_cluster)
    results = []
    try:
        reference_futures = {task.entry: client.submit(ensure_reference, task, key=f"mislab-reference-{_key(task.entry)}",
                                                       pure=False) for task in references}
        table_futures = {task.key: client.submit(ensure_light_table, task, key=f"mislab-table-{_key(task.key)}",
                                                 pure=False) for task in tables}
        futures = {}
        for task in runs:
            dependency = reference_futures.get(task.reference_entry)
            arguments = (dependency,) if dependency is not None else ()
            arguments += tuple(table_futures[key] for key in task.table_keys if key in table_futures)
            future = client.submit(execute_run, task, *arguments, key=f"mislab-run-{task.sweep_id}-{_key(task.name)}",
                                   pure=False)
            futures[future] = task
        for future in as_completed(list(futures)):
            task = futures[future]
            try:
                result = future.result()
            except Exception as error:  # noqa: BLE001 - KilledWorker (too many deaths), a failed reference
                result = {"name": task.name, "status": "failed", "error": one_line(error)}
            results.append(result)
            report(result)
        for future in table_futures.values():
            if shared is not None and future.status == "finished":
                shared.append(future.result())
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    return results


def _key(text: str) -> str:
    import hashlib

    return hashlib.sha256(text.encode()).hexdigest()[:16] + "-" + str(os.getpid())
