"""The tasks a sweep sends to its workers (a local process pool or Dask workers): plain picklable
data and two module-level functions, so any engine can run them.

* :func:`ensure_reference` -- one per distinct (scene config, reference settings, cache root): the
  reference image in the shared cache (:func:`mislab.scenes.reference.load_or_make_reference`);
  the rendering runs that need it depend on it and then load it from the cache.
* :func:`ensure_light_table` -- one per distinct trained light-selection table (scene config, dtype,
  the selection's grid / training_samples / floor and its training seed, cache root): the table in
  the shared table cache (:mod:`mislab.techniques.table_cache`), built exactly as the run builds it;
  the runs that use it depend on it and then load it from the cache.
* :func:`execute_run` -- one run into its folder, all or nothing (:func:`mislab.runs.staged_run`
  with ``resume``: a complete run of the same config is kept, an incomplete one -- a killed worker's
  staging folder -- is redone). Its ``run_info.json`` records the overrides and the sweep id.

Both set torch's intra-op threads for their own duration (a Dask task runs on a worker thread, and
threads do not inherit torch's settings) so that every engine computes with the same threads and
gives bit-identical metrics.
"""

from __future__ import annotations

import os
import resource
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["RunTask", "ReferenceTask", "TableTask", "execute_run", "ensure_reference", "ensure_light_table",
           "one_line"]


@dataclass(frozen=True)
class RunTask:
    """name: the run's folder name; config: its full config mapping; out: its folder (absolute);
    overrides: the ``--set`` and sweep overrides (provenance); sweep_id; reference_entry: the cache
    entry of the reference it reads (a :class:`ReferenceTask`'s ``entry``; None: none); threads: torch
    threads; table_keys: the :class:`TableTask` keys of the light tables it reads."""

    name: str
    config: dict[str, Any]
    out: str
    overrides: tuple[str, ...]
    sweep_id: str
    reference_entry: str | None = None
    threads: int = 1
    table_keys: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReferenceTask:
    """scene: the scene block; reference: the reference block (its ``root`` absolute); entry: the
    cache entry folder it makes (its key)."""

    scene: dict[str, Any]
    reference: dict[str, Any]
    entry: str
    threads: int = 1


@dataclass(frozen=True)
class TableTask:
    """A trained light-selection table to make in the shared table cache: scene: the scene block;
    dtype: the run's (``float32`` / ``float64``); spec: the technique spec whose selection trains it;
    seed: the run seed (its training seed is derived from it as in the run); root: the table cache
    folder (absolute); key: the task's key (JSON of what determines the table)."""

    scene: dict[str, Any]
    dtype: str
    spec: dict[str, Any]
    seed: int
    root: str
    key: str
    threads: int = 1


def one_line(error: BaseException) -> str:
    """``Type: message`` on one line."""
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


class _Threads:
    def __init__(self, threads: int) -> None:
        self.threads = threads

    def __enter__(self):
        import torch

        self.previous = torch.get_num_threads()
        torch.set_num_threads(self.threads)

    def __exit__(self, *exc) -> None:
        import torch

        torch.set_num_threads(self.previous)


def ensure_reference(task: ReferenceTask) -> str:
    """Make (or verify) the cached reference of ``task``; returns its entry folder."""
    from mislab.scenes.reference import load_or_make_reference, reference_settings_from_config

    settings, root = reference_settings_from_config(task.reference)
    with _Threads(task.threads):
        load_or_make_reference(task.scene, settings, root=root, progress=False)
    return task.entry


def ensure_light_table(task: TableTask) -> dict[str, Any]:
    """Make (or verify) the cached table of ``task``, built as the run builds it (the scene's lights and
    bounds, the generator of :func:`mislab.experiments.runner.technique_seed`); returns ``{key,
    source}`` (source: ``trained`` now or found in the ``cache``)."""
    import torch

    from mislab.experiments.runner import make_techniques, technique_seed
    from mislab.scenes.scene import build_scene
    from mislab.techniques.table_cache import TableCache, use_table_cache

    cache = TableCache(Path(task.root))
    with _Threads(task.threads), torch.no_grad():
        scene = build_scene(task.scene, workers=1)
        try:
            generator = torch.Generator().manual_seed(technique_seed(task.seed, task.spec))
            with use_table_cache(cache):
                make_techniques([task.spec], scene, generator, per_light=False, dtype=getattr(torch, task.dtype))
        finally:
            scene.close()
    sources = [event["source"] for event in cache.events]
    return {"key": task.key, "source": "trained" if "trained" in sources else "cache"}


def execute_run(task: RunTask, *dependencies: Any) -> dict[str, Any]:
    """Run ``task`` (after its ``dependencies``: the references it reads, already made). Returns
    ``{name, status, seconds, cpu_seconds, host, pid, run_id, error}`` (seconds: the run's wall time;
    cpu_seconds: this worker process's CPU time during it, all its threads): status ``done`` (written now), ``kept`` (a
    complete run of the same config was there) or ``failed`` (``error``: one line; ``traceback``).
    Never leaves a half-written folder: the staging of :mod:`mislab.runs` is the unit of atomicity."""
    from mislab.kinds import run_kind_config
    from mislab.runs import provenance, read_marker

    out = Path(task.out)
    before = read_marker(out)
    started, cpu_started = time.perf_counter(), time.process_time()
    result = {"name": task.name, "host": socket.gethostname(), "pid": os.getpid(), "error": None}
    try:
        with _Threads(task.threads), provenance(task.overrides, task.sweep_id, task.name):
            # no progress bars from a worker; a kept run is counted in the sweep's summary, not logged here
            run_kind_config(task.config, out, resume=True, show_progress=False, announce_kept=False)
    except Exception as error:   # noqa: BLE001 - reported per run; the sweep goes on with the others
        result.update(status="failed", error=one_line(error), traceback=traceback.format_exc(),
                      seconds=time.perf_counter() - started, cpu_seconds=time.process_time() - cpu_started,
                      run_id=None)
        return result
    after = read_marker(out)
    result["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024   # this worker's peak so far
    kept = before is not None and after is not None and before.get("run_id") == after.get("run_id")
    result.update(status="kept" if kept else "done", seconds=time.perf_counter() - started,
                  cpu_seconds=time.process_time() - cpu_started,
                  run_id=None if after is None else after.get("run_id"))
    return result
