"""The trained light-selection table cache (*Trained* and *NoMax*,
:func:`~mislab.techniques.light_selection.train_light_table`).

A Trained table is a deterministic function of its inputs, so it is computed once and kept on disk
with the entry mechanism of :mod:`mislab.cache` (the one the reference cache uses: staged atomic
writes, a SHA-256 of the arrays verified on load, a damaged or stale entry trained again with a
one-line warning). *NoMax* is derived from the Trained table of the same training
(:func:`nomax_table`), so a Trained technique and its NoMax partner share one entry.

Key: EVERYTHING the table depends on, taken from the very inputs of :func:`train_light_table`
(not from a description of them, so no config path can bypass it):

* the scene's lights (their kind, quad or triangle, and ``corner``, ``edge_u``, ``edge_v``, ``radiance``: dtype and bytes) and the
  bounds of its grid -- what the scene config determines for the table (a camera or image-size
  change keeps the entry; a change of the scene code that moves a light makes a new one);
* the selection's seed-form options: ``grid`` (resolution), ``training_samples``, ``floor``, and
  the work chunking (it orders the random draws);
* the training randomness: the SHA-256 of the generator's state when training starts (the run's
  training seed, :func:`mislab.experiments.runner.technique_seed`, or the spec's own ``seed``);
* the table's dtype (the lights'), and :data:`TABLE_CODE_VERSION` of the training algorithm.

The entry ``<root>/trained-<rx>x<ry>x<rz>-<key hash>/`` holds ``table.npz`` (``table`` [cells, L]
in the lights' dtype; ``generator_after``: the generator's state after training, restored on a hit
so that everything drawn from the same generator afterwards is unchanged) and ``meta.json`` (the key
fields, the code version, the training seconds and the checksum). Results are bit-identical with the
cache cold, warm and off.

Use: :func:`use_table_cache` makes a :class:`TableCache` the active one for the code inside it (a
context variable: the thread that builds techniques; a thread pool does not inherit it); without an
active cache :func:`train_or_load_table` just trains. A run enables it from its config's ``tables``
block (:class:`TableCacheOptions`: ``cache`` (default true), ``root``); the root is
:func:`table_root`: absolute, relative to the cache folder, or ``<cache folder>/tables`` (beside
``references/``).
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import Field, StrictBool
from torch import Tensor

from mislab.cache import CacheEntryError, arrays_sha256, cache_root, check_entry, key_hash, load_or_make, read_entry, write_entry
from mislab.registry import Options
from mislab.techniques.geometry import QuadLights

__all__ = ["TABLE_CODE_VERSION", "TableCache", "TableCacheOptions", "TableCacheError", "table_root",
           "use_table_cache", "active_table_cache", "train_or_load_table", "table_key", "table_entry_name",
           "load_table", "CHUNK_CELLS"]

_log = logging.getLogger(__name__)

TABLE_CODE_VERSION = "1"
"""Bump when :func:`~mislab.techniques.light_selection.train_light_table` changes its numbers; cached
tables of another version are trained again."""

CHUNK_CELLS = 4096
"""The cell chunk of :func:`train_light_table` (its default; part of the key: it orders the draws)."""

_ARRAYS = ("table", "generator_after")
Trainer = Callable[..., Tensor]
"""``train_light_table(lights, bounds, resolution, training_samples, generator, floor[, chunk_cells])``."""
_ARRAY_FILE = "table.npz"


class TableCacheError(CacheEntryError):
    """A table entry that cannot be used (missing, stale, damaged); the message names the reason."""


class TableCacheOptions(Options):
    """The ``tables`` block of a rendering or scene-design config: the trained light-table cache."""

    cache: StrictBool = Field(True, description="keep trained light-selection tables in the cache (results "
                              "are bit-identical either way)")
    root: str | None = Field(None, description="the tables' folder: absolute, or relative to the cache folder "
                             "(default <cache folder>/tables)")


def table_root(root: str | os.PathLike | None = None) -> Path:
    """The folder of cached tables: ``root`` when absolute, ``cache_folder() / root`` when relative,
    ``cache_folder() / "tables"`` when None (:func:`mislab.cache.cache_root`)."""
    return cache_root(root, "tables")


def _generator_state(generator: torch.Generator) -> np.ndarray:
    return generator.get_state().numpy().copy()


def table_key(lights: QuadLights, bounds: Tensor, resolution: tuple[int, int, int], training_samples: int,
              generator: torch.Generator, floor: float, chunk_cells: int = CHUNK_CELLS) -> dict[str, Any]:
    """The key fields of the table :func:`train_light_table` makes from these inputs (module docstring);
    JSON values. lights: [L, 3] tensors; bounds: [2, 3]; generator: in the state training starts from."""
    light_arrays = {name: getattr(lights, name).detach().cpu().numpy()
                    for name in ("corner", "edge_u", "edge_v", "radiance")}
    return {
        "code_version": TABLE_CODE_VERSION,
        "lights_sha256": arrays_sha256(light_arrays),
        "light_count": int(lights.count),
        "light_kind": type(lights).__name__,   # a triangle and a quad with the same corner and edges differ
        "bounds": torch.as_tensor(bounds).detach().to(torch.float64).tolist(),
        "bounds_sha256": arrays_sha256({"bounds": torch.as_tensor(bounds).detach().cpu().numpy()}),
        "resolution": [int(r) for r in resolution],
        "training_samples": int(training_samples),
        "floor": float(floor),
        "chunk_cells": int(chunk_cells),
        "generator_sha256": hashlib.sha256(_generator_state(generator).tobytes()).hexdigest(),
        "dtype": str(lights.corner.dtype).removeprefix("torch."),
    }


def table_entry_name(key: dict[str, Any]) -> str:
    """Entry folder name: ``trained-<rx>x<ry>x<rz>-<16 hex digits of the key>``."""
    return "trained-" + "x".join(str(r) for r in key["resolution"]) + "-" + key_hash(key)


def load_table(directory: str | os.PathLike, key: dict[str, Any]) -> tuple[Tensor, np.ndarray, dict[str, Any]]:
    """(table [cells, L], generator state after training, meta) of a cached entry, verified: the key
    fields, the checksum, the table's shape, dtype, finiteness and sign, the state's dtype. Raises
    :class:`TableCacheError` naming the reason."""
    meta, arrays = read_entry(directory, _ARRAY_FILE, _ARRAYS, error=TableCacheError)
    check_entry(directory, meta, arrays, key, error=TableCacheError)
    table, state = arrays["table"], arrays["generator_after"]
    shape = (math.prod(key["resolution"]), key["light_count"])
    if table.shape != shape or str(table.dtype) != key["dtype"]:
        raise TableCacheError(f"table {table.dtype}{list(table.shape)} != {key['dtype']}{list(shape)}")
    if not np.isfinite(table).all() or (table < 0).any():
        raise TableCacheError("table holds NaN/inf or negative values")
    if state.dtype != np.uint8 or state.ndim != 1:
        raise TableCacheError(f"generator_after: expected a uint8 vector, got {state.dtype}{list(state.shape)}")
    return torch.from_numpy(table.copy()), state, meta


@dataclass
class TableCache:
    """A folder of cached tables (``root``: :func:`table_root`) and what this process did with it:
    ``events`` -- one ``{entry, source: trained | cache, seconds}`` per table asked for."""

    root: Path
    events: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_options(cls, options: TableCacheOptions | dict[str, Any] | None) -> "TableCache | None":
        """The cache of a config's ``tables`` block, or None when ``cache: false``."""
        options = TableCacheOptions.model_validate(options or {})
        return cls(table_root(options.root)) if options.cache else None

    def table(self, train: Trainer, lights: QuadLights, bounds: Tensor, resolution: tuple[int, int, int],
              training_samples: int, generator: torch.Generator, floor: float) -> Tensor:
        """The Trained table [cells, L] of these inputs: loaded (and ``generator`` set to its state after
        training) or made by ``train`` (:func:`train_light_table`) and written. Bit-identical to
        ``train``'s."""
        key = table_key(lights, bounds, resolution, training_samples, generator, floor)
        directory = self.root / table_entry_name(key)
        started = time.perf_counter()

        def load(folder: Path) -> Tensor:
            table, state, _ = load_table(folder, key)
            generator.set_state(torch.from_numpy(state))
            self.events.append({"entry": str(folder), "source": "cache", "seconds": time.perf_counter() - started})
            return table

        def make() -> Tensor:
            table = train(lights, bounds, resolution, training_samples, generator, floor, CHUNK_CELLS)
            seconds = time.perf_counter() - started
            arrays = {"table": table.detach().cpu().numpy(), "generator_after": _generator_state(generator)}
            try:
                write_entry(directory, dict(key, seconds=seconds), _ARRAY_FILE, arrays)
            except OSError as error:   # a read-only or full disk: the run goes on with the table it trained
                _log.warning("light table cache %s: not written (%s)", directory, error)
            self.events.append({"entry": str(directory), "source": "trained", "seconds": seconds})
            return table

        return load_or_make(directory, load, make, "light table cache", "training it again", _log)


_ACTIVE: contextvars.ContextVar[TableCache | None] = contextvars.ContextVar("mislab_table_cache", default=None)


@contextlib.contextmanager
def use_table_cache(cache: TableCache | None) -> Iterator[TableCache | None]:
    """Make ``cache`` the active table cache inside the block (None: no cache)."""
    token = _ACTIVE.set(cache)
    try:
        yield cache
    finally:
        _ACTIVE.reset(token)


def active_table_cache() -> TableCache | None:
    """The cache set by the innermost :func:`use_table_cache` of this thread, or None."""
    return _ACTIVE.get()


def train_or_load_table(train: Trainer, lights: QuadLights, bounds: Tensor, resolution: tuple[int, int, int],
                        training_samples: int, generator: torch.Generator, floor: float) -> Tensor:
    """The Trained table [cells, L]: from the active :class:`TableCache` when there is one, else
    ``train(lights, bounds, resolution, training_samples, generator, floor)`` (:func:`train_light_table`,
    passed by its module: this one does not import it). Same numbers either way."""
    cache = active_table_cache()
    valid = int(training_samples) >= 1 and floor >= 0 and math.isfinite(floor)
    if cache is None or not valid:   # (invalid options: the trainer's error names them)
        return train(lights, bounds, resolution, training_samples, generator, floor)
    return cache.table(train, lights, bounds, resolution, training_samples, generator, floor)
