"""A sweep's plan: its runs from a grid and a zip of overrides, their folder names, its id.

Grammar (command line and the config's ``sweep:`` block say the same):

* ``--grid KEY=V1,V2,...`` (repeatable; ``sweep.grid: {KEY: [V1, V2, ...]}``): every combination of
  the values of all grid keys (the cartesian product, in the order given);
* ``--zip KEY=V1,V2,...`` (repeatable; ``sweep.zip: {KEY: [...]}``): keys that move together -- all
  zip keys have the same number of values, and the i-th values go into one run; the zipped rows
  are combined with every grid combination.

KEY is any override key path (:func:`mislab.config.apply_override`: ``seed``,
``methods.0.weighting.beta``, ``methods.'Direct Train+Uni'.weighting.method``); each value is read
as YAML 1.2 (:func:`mislab.config.load_yaml`), and the values on the command line are split at the
commas outside brackets, braces and quotes (``--grid "budget.ladder=[2,4],[8]"`` is two values).
A key given on the command line replaces the same key of the ``sweep:`` block.

A run's folder is named from its overrides, readably, plus a short hash of them:
``seed-1_weighting.beta-3-1f2e3d4c`` (:func:`run_name`). The sweep id is a hash of the base config
(after ``--set``), the grid and the zip: the same command gives the same id and the same folders,
which is what makes a rerun resume.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from mislab.config import (ConfigError, apply_override, key_path, load_yaml, override_keys, split_key_value,
                           validation_error)

__all__ = ["SweepRun", "SweepPlan", "SweepBlock", "split_values", "parse_axis", "make_plan", "run_name",
           "is_seed_key"]


class SweepBlock(BaseModel):
    """The ``sweep:`` block of a config. grid / zip: ``{KEY: [values]}`` (module docstring); engine,
    workers, address, out: defaults for the command-line options of the same names."""

    model_config = ConfigDict(extra="forbid")

    grid: dict[str, list[Any]] = Field(default_factory=dict)
    zip: dict[str, list[Any]] = Field(default_factory=dict)
    engine: str | None = None
    workers: int | None = Field(None, ge=1)
    address: str | None = None
    out: str | None = None

    @field_validator("grid", "zip")
    @classmethod
    def _non_empty(cls, value: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in value.items():
            if not values:
                raise ValueError(f"{key}: needs at least one value")
        return value

    @field_validator("engine")
    @classmethod
    def _engine(cls, value: str | None) -> str | None:
        if value is not None and value not in ("local", "dask"):
            raise ValueError(f"expected 'local' or 'dask', got {value!r}")
        return value


def parse_sweep_block(raw: dict[str, Any]) -> SweepBlock:
    """The config's ``sweep:`` block (removed from ``raw``), validated; errors name ``sweep.<key>``."""
    block = raw.pop("sweep", None)
    if block is None:
        return SweepBlock()
    if not isinstance(block, dict):
        raise ConfigError(f"config: key 'sweep': expected a mapping with grid / zip, got {block!r}")
    try:
        return SweepBlock.model_validate(block)
    except ValidationError as error:
        raise validation_error(error, prefix="sweep") from error


def split_values(text: str) -> list[str]:
    """``"1,2,[3,4],'a,b'"`` -> ``["1", "2", "[3,4]", "'a,b'"]``: split at commas outside brackets,
    braces and quotes."""
    values, depth, quote, current = [], 0, None, ""
    for character in text:
        if quote:
            quote = None if character == quote else quote
        elif character in "'\"":
            quote = character
        elif character in "[{":
            depth += 1
        elif character in "]}":
            depth -= 1
        elif character == "," and depth == 0:
            values.append(current)
            current = ""
            continue
        current += character
    values.append(current)
    return [value.strip() for value in values]


def parse_axis(text: str, option: str = "--grid") -> tuple[str, list[str]]:
    """``"seed=1,2,3"`` -> ``("seed", ["1", "2", "3"])`` (values kept as YAML text; checked here)."""
    key, rest = split_key_value(text, option, "KEY=V1,V2,...")
    key = key.strip()
    values = split_values(rest)
    override_keys(key, f"{option} {text!r}")
    if not values or any(value == "" for value in values):
        raise ConfigError(f"{option} {text!r}: an empty value (write KEY=V1,V2,...)")
    for value in values:
        load_yaml(value, f"{option} {text!r}")
    return key, values


def _yaml_text(value: Any) -> str:
    """A value of the ``sweep:`` block as override text (JSON is YAML 1.2; a string stays a string)."""
    return json.dumps(value, allow_nan=False)


def is_seed_key(key: str) -> bool:
    """Whether an override key sets a seed (its last part is ``seed``): such keys are the replicas of
    one configuration, the others tell configurations apart (the aggregated report)."""
    parts = override_keys(key)
    return parts[-1][0] == "seed"


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep. name: its folder name; overrides: its ``KEY=VALUE`` texts (the sweep's, after
    the base ``--set``); values: ``{KEY: parsed value}`` (the report's columns)."""

    name: str
    overrides: tuple[str, ...]
    values: tuple[tuple[str, Any], ...]


@dataclass
class SweepPlan:
    """base: the config mapping after ``--set`` without its ``sweep:`` block; base_overrides: those
    ``--set`` texts; grid / zip: ``{KEY: [value texts]}``; runs: in order; sweep_id: 12 hex digits."""

    base: dict[str, Any]
    base_overrides: list[str]
    grid: dict[str, list[str]]
    zip: dict[str, list[str]]
    runs: list[SweepRun] = field(default_factory=list)
    sweep_id: str = ""

    def run_config(self, run: SweepRun) -> dict[str, Any]:
        """The full config mapping of a run: the base with the run's overrides applied."""
        raw = copy.deepcopy(self.base)
        for override in run.overrides:
            apply_override(raw, override)
        return raw

    def describe(self) -> dict[str, Any]:
        """What ``sweep.json`` records."""
        return {"sweep_id": self.sweep_id, "base_overrides": self.base_overrides, "grid": self.grid,
                "zip": self.zip, "swept_keys": list(self.grid) + list(self.zip),
                "runs": [{"name": run.name, "overrides": list(run.overrides),
                          "values": {key: value for key, value in run.values}} for run in self.runs]}


def _slug(text: str) -> str:
    text = re.sub(r"[^A-Za-z0-9.+-]+", "-", text).strip("-.")
    return re.sub(r"-{2,}", "-", text) or "x"


def run_name(overrides: list[tuple[str, str]]) -> str:
    """A readable folder name from ``[(KEY, value text)]`` plus 8 hex digits of their hash: the last
    two parts of each key (labels slugged) and the value, ``seed-1_weighting.beta-3-1f2e3d4c``; the
    readable part is cut at 80 characters (the hash keeps names distinct)."""
    digest = hashlib.sha256(json.dumps(overrides).encode()).hexdigest()[:8]
    pieces = []
    for key, value in overrides:
        parts = [part for part, _ in override_keys(key)][-2:]
        pieces.append(_slug(".".join(parts)) + "-" + _slug(value))
    readable = "_".join(pieces)[:80].rstrip("-_.") or "base"
    return f"{readable}-{digest}"


def make_plan(base: dict[str, Any], base_overrides: list[str], block: SweepBlock, grid: list[str],
              zipped: list[str]) -> SweepPlan:
    """The plan of a sweep over ``base`` (already with its ``--set`` applied and its ``sweep:`` block
    removed): the block's grid and zip, replaced key by key by the command line's ``--grid`` /
    ``--zip`` texts. Every run's overrides are applied here (paths, labels and values checked: a
    ConfigError names the key before any work)."""
    grid_axes = {key: [_yaml_text(value) for value in values] for key, values in block.grid.items()}
    zip_axes = {key: [_yaml_text(value) for value in values] for key, values in block.zip.items()}
    for text in grid:
        key, values = parse_axis(text, "--grid")
        zip_axes.pop(key, None)
        grid_axes[key] = values
    for text in zipped:
        key, values = parse_axis(text, "--zip")
        grid_axes.pop(key, None)
        zip_axes[key] = values
    lengths = {key: len(values) for key, values in zip_axes.items()}
    if len(set(lengths.values())) > 1:
        raise ConfigError("sweep: the zipped keys need the same number of values; got "
                          + ", ".join(f"{key}: {count}" for key, count in lengths.items()))
    zip_rows = list(zip(*[[(key, value) for value in values] for key, values in zip_axes.items()])) or [()]
    grid_rows = list(itertools.product(*[[(key, value) for value in values] for key, values in grid_axes.items()]))
    plan = SweepPlan(base=base, base_overrides=list(base_overrides), grid=grid_axes, zip=zip_axes)
    names: set[str] = set()
    for grid_row in grid_rows:
        for zip_row in zip_rows:
            assignment = list(grid_row) + list(zip_row)
            overrides = tuple(f"{key}={value}" for key, value in assignment)
            source = "sweep"
            values = tuple((key, load_yaml(value, f"{source} {key}={value}")) for key, value in assignment)
            name = run_name(assignment)
            if name in names:
                raise ConfigError(f"sweep: the run {', '.join(overrides)} appears twice (a value repeated in --grid?)")
            names.add(name)
            run = SweepRun(name, overrides, values)
            plan.run_config(run)        # every path, label and value checked now
            plan.runs.append(run)
    identity = json.dumps({"base": base, "grid": grid_axes, "zip": zip_axes}, sort_keys=True, default=str)
    plan.sweep_id = hashlib.sha256(identity.encode()).hexdigest()[:12]
    return plan


def swept_key_label(key: str) -> str:
    """A sweep key as the report writes it (one key-path form, :func:`mislab.config.key_path`)."""
    return key_path(*[part if not quoted else f"'{part}'" for part, quoted in override_keys(key)])
