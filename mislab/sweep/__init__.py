"""``mislab sweep CONFIG --grid KEY=V1,V2 [--zip KEY=...] --out DIR [--engine local|dask]``: many
runs from one config.

The plan (:mod:`mislab.sweep.plan`): the config after ``--set``, its ``sweep:`` block, ``--grid`` and
``--zip`` give the runs; every run's config is validated before any work (an error names the run's
overrides and the key). The sweep folder ``DIR`` holds ``sweep.json`` (the sweep id, the swept keys,
every run's name, overrides and values) and one run folder per run, ``DIR/<name>/``, written all or
nothing by :mod:`mislab.runs` (completion marker last). Rerunning the same command resumes: complete
runs are kept (``status: kept``), incomplete ones -- an interrupt, a killed worker -- are redone.

Shared heavy inputs are tasks the runs depend on: the reference of each distinct scene config and
reference settings is made once, in the shared cache root (an absolute path, ``--cache-root``, else
the client's ``<cache folder>/references``; written into each rendering run's ``reference.root``).
Trained light-selection tables (*Trained*, *NoMax*) are shared inputs too: one table task per
distinct (scene config, dtype, the selection's grid / training_samples / floor, its training seed)
-- a sweep over a weighting option, a budget or anything else that keeps the run seed (or a
selection's own ``seed``) trains each table once, in the shared table cache (an absolute path,
``--tables-root``, else the config's ``tables.root``, else the client's ``<cache folder>/tables``;
written into each run's ``tables.root``; :mod:`mislab.techniques.table_cache`). The runs that use a
table depend on its task and load it; ``tables: {cache: false}`` in the config turns this off.
A sweep over the run seed still trains one table per seed (their training seeds differ).

Engines (:mod:`mislab.sweep.engines`): ``local`` (a process pool, default), ``dask`` (an existing
scheduler at ``--address``, else a LocalCluster on 127.0.0.1).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from mislab.config import ConfigError, load_config
from mislab.runs import RunFolderError, is_complete, is_staging_folder, remove_stale_staging
from mislab.sweep.plan import SweepPlan, make_plan, parse_sweep_block
from mislab.sweep.tasks import ReferenceTask, RunTask, TableTask

__all__ = ["run_sweep", "plan_sweep", "SweepOutcome", "SWEEP_FILE", "read_sweep"]

SWEEP_FILE = "sweep.json"
SWEEP_VERSION = 1
_log = logging.getLogger(__name__)


@dataclass
class SweepOutcome:
    """What a sweep did: its folder, id, and one result per run (``name``, ``status``: done / kept /
    failed, ``error``)."""

    out: Path
    sweep_id: str
    results: list[dict[str, Any]] = field(default_factory=list)
    shared: list[dict[str, Any]] = field(default_factory=list)
    """the light-table tasks' results: ``{key, source: trained | cache}`` each"""

    def count(self, status: str) -> int:
        return sum(1 for result in self.results if result.get("status") == status)

    def summary(self) -> str:
        return (f"sweep {self.sweep_id}: {len(self.results)} runs: {self.count('done')} done, {self.count('kept')} kept "
                f"(already complete: resumed), {self.count('failed')} failed; in {self.out}")

    def tables_trained(self) -> int:
        """How many light tables the sweep's table tasks trained (the others were in the cache)."""
        return sum(1 for made in self.shared if made.get("source") == "trained")


def plan_sweep(config: Path | str, overrides: list[str] = (), grid: list[str] = (), zipped: list[str] = ()
               ) -> tuple[SweepPlan, Any]:
    """(plan, the config's sweep block): the config read and the runs made and validated."""
    raw = load_config(config, list(overrides))
    block = parse_sweep_block(raw)
    plan = make_plan(raw, list(overrides), block, list(grid), list(zipped))
    return plan, block


def _table_tasks(config: dict[str, Any], root: str, threads: int) -> list[TableTask]:
    """The light-table tasks of one validated rendering / scene-design config: one per technique spec
    (methods, ``training.fixed``, ``training.proposal``) whose light selection trains a table (Trained,
    or one sharing its training: NoMax), keyed by what determines the table. None per light (no
    selection there) or with ``tables.cache: false``."""
    from mislab.experiments.runner import technique_seed
    from mislab.scenes.config import parse_scene_config, scene_config_hash
    from mislab.techniques.registry import LightSelectionEntry, Spec, parse_technique_spec

    if config.get("per_light") or not (config.get("tables") or {}).get("cache", True):
        return []
    specs = [spec for method in config.get("methods") or [] for spec in method.get("techniques") or []]
    training = config.get("training") if isinstance(config.get("training"), dict) else {}
    specs += list(training.get("fixed") or []) + list(training.get("proposal") or [])
    scene_hash = scene_config_hash(parse_scene_config(config["scene"]))
    dtype = config.get("dtype", "float32")
    seed = int(config.get("seed", 0))
    tasks = {}
    for spec in specs:
        parsed = parse_technique_spec(spec)
        for name in type(parsed.options).model_fields:
            part = getattr(parsed.options, name)
            if not (isinstance(part, Spec) and isinstance(part.entry, LightSelectionEntry)):
                continue
            if (part.entry.shares_training_with or part.entry.name) != "trained":
                continue
            options = part.options.model_dump(mode="json")
            training_seed = options["seed"] if options.get("seed") is not None else technique_seed(seed, spec)
            key = json.dumps({"scene": scene_hash, "dtype": dtype, "grid": options["grid"],
                              "training_samples": options["training_samples"], "floor": options["floor"],
                              "training_seed": training_seed, "explicit_seed": options.get("seed") is not None,
                              "root": root}, sort_keys=True)
            tasks.setdefault(key, TableTask(config["scene"], dtype, spec, seed, root, key, threads))
    return list(tasks.values())


def _prepare(plan: SweepPlan, out: Path, cache_root: str | None, threads: int, tables_root: str | None = None
             ) -> tuple[list[ReferenceTask], list[RunTask], list[TableTask]]:
    """Validate every run's config (before any work) and make the tasks: rendering runs and scene
    designs get the absolute shared reference root and depend on one reference task per distinct entry."""
    from mislab.kinds import validate_kind_config

    from mislab.techniques.table_cache import table_root

    references: dict[str, ReferenceTask] = {}
    tables: dict[str, TableTask] = {}
    runs = []
    for run in plan.runs:
        config = plan.run_config(run)
        where = ", ".join(run.overrides) or "the base config"
        try:
            kind = validate_kind_config(config)
        except ConfigError as error:
            raise ConfigError(f"sweep run {run.name} ({where}): {error}") from None
        entry = None
        if "scene" in config:   # a rendering run or a scene design: both read the scene's reference
            from mislab.scenes.config import parse_scene_config
            from mislab.scenes.reference import entry_name, reference_root, reference_settings_from_config

            block = dict(config.get("reference") or {})
            given = cache_root if cache_root is not None else block.get("root")
            block["root"] = str(reference_root(given).resolve())
            config["reference"] = block
            settings, root = reference_settings_from_config(block)
            if settings is None:
                from mislab.scenes.reference import default_reference_settings

                settings = default_reference_settings(config["scene"]["type"])
            entry = str(reference_root(root) / entry_name(parse_scene_config(config["scene"]), settings))
            if not is_complete(out / run.name) and entry not in references:
                references[entry] = ReferenceTask(config["scene"], block, entry, threads)
        table_keys: tuple[str, ...] = ()
        if "scene" in config:   # the trained light tables of its techniques: shared, in an absolute root
            block = dict(config.get("tables") or {})
            given = tables_root if tables_root is not None else block.get("root")
            block["root"] = str(table_root(given).resolve())
            config["tables"] = block
            needed = _table_tasks(config, block["root"], threads)
            table_keys = tuple(task.key for task in needed)
            if not is_complete(out / run.name):
                for task in needed:
                    tables.setdefault(task.key, task)
        runs.append(RunTask(run.name, config, str((out / run.name).resolve()), tuple(plan.base_overrides) + run.overrides,
                            plan.sweep_id, entry, threads, table_keys))
    return list(references.values()), runs, list(tables.values())


def read_sweep(out: Path | str) -> dict[str, Any] | None:
    """The parsed ``sweep.json`` of a sweep folder, or None."""
    try:
        data = json.loads((Path(out) / SWEEP_FILE).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("runs"), list) else None


def _write_sweep_file(plan: SweepPlan, out: Path, config: Path | str) -> None:
    """``sweep.json``: this plan, with the runs of earlier sweeps into the same folder kept (a grid
    extended later: the report still sees every run)."""
    from mislab.outputs import atomic_write

    if out.exists() and not out.is_dir():
        raise RunFolderError(f"sweep --out {str(out)!r}: is an existing file, not a folder")
    previous = read_sweep(out)
    if previous is None and out.is_dir() and any(not entry.name.startswith(".") for entry in out.iterdir()):
        raise RunFolderError(f"sweep --out {str(out)!r}: is not empty and holds no {SWEEP_FILE}; choose another --out")
    description = plan.describe()
    names = {run["name"] for run in description["runs"]}
    earlier = [run for run in (previous or {}).get("runs", []) if run.get("name") not in names
               and (out / str(run.get("name"))).is_dir()]
    swept = list(dict.fromkeys(list((previous or {}).get("swept_keys", [])) + description["swept_keys"]))
    data = dict(description, sweep_version=SWEEP_VERSION, config=str(Path(config).resolve()),
                swept_keys=swept, runs=earlier + description["runs"],
                sweep_ids=list(dict.fromkeys(list((previous or {}).get("sweep_ids", [])) + [plan.sweep_id])),
                updated_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=2, allow_nan=False, default=str) + "\n"
    atomic_write(out / SWEEP_FILE, lambda temporary: temporary.write_text(text))


def run_sweep(config: Path | str, out: Path | str | None = None, overrides: list[str] = (), grid: list[str] = (),
              zipped: list[str] = (), engine: str | None = None, workers: int | None = None,
              address: str | None = None, security: Any = None, cache_root: str | None = None,
              threads: int = 1, report: Callable[[dict[str, Any]], None] | None = None,
              client: Any = None, tables_root: str | None = None) -> SweepOutcome:
    """Plan, validate and run a sweep (module docstring); returns its :class:`SweepOutcome`.

    engine: ``local`` (default) or ``dask``; workers: processes (default 2; with ``--address`` the
    cluster's own); address: a Dask scheduler; security: a ``distributed.Security``; cache_root: the
    shared reference cache; tables_root: the shared light-table cache; threads: torch threads per run; report: called with each run's result;
    client: an existing ``distributed.Client`` (engine dask). ConfigError / RunFolderError before any
    work on a bad config or ``out``."""
    from mislab.sweep.engines import ENGINES, run_dask, run_local

    plan, block = plan_sweep(config, overrides, grid, zipped)
    engine = engine or block.engine or "local"
    if engine not in ENGINES:
        raise ConfigError(f"sweep: --engine: expected one of {list(ENGINES)}, got {engine!r}")
    workers = workers or block.workers or 2
    address = address or block.address
    if out is None:
        out = block.out or Path("runs") / ("sweep-" + Path(config).stem)
    out = Path(out)
    if is_staging_folder(out):
        raise RunFolderError(f"sweep --out {str(out)!r}: is a staging folder, not a sweep folder")
    references, runs, tables = _prepare(plan, out, cache_root, threads, tables_root)
    _write_sweep_file(plan, out, config)
    report = report or (lambda result: None)
    shared: list[dict[str, Any]] = []
    if engine == "local":
        results = run_local(references, runs, workers, report, tables=tables, shared=shared)
    else:
        results = run_dask(references, runs, workers, report, address=address, security=security, client=client,
                           tables=tables, shared=shared)
    for result in results:   # nothing half-written is reported: a run is done only with its marker
        remove_stale_staging(out / result["name"])   # a killed process's staging folder (kept runs too)
        if result.get("status") in ("done", "kept") and not is_complete(out / result["name"]):
            result.update(status="failed", error="no completion marker after the run")
    return SweepOutcome(out, plan.sweep_id, sorted(results, key=lambda result: result["name"]), shared)
