"""Pydantic schema of a rendering experiment config (validated before any work is done).

A config names one scene, the methods to compare on the SAME pixels, the sample budget and the
seed. Example (see ``configs/table1/*.yaml``)::

    name: staircase-1
    scene: {type: staircase-1, width: 160, height: 120}
    seed: 1
    budget: {samples_per_technique: 20, ladder: [2, 4, 8, 16, 32, 64], equal_time: true}
    methods:
      - label: power Train+Uni
        techniques: [{type: light, selection: {type: trained, grid: 8}, point: spherical},
                     {type: light, selection: uniform, point: spherical}]
        weighting: {method: power, beta: 2}        # any registered method: mislab list methods
      - label: Direct Train+Uni
        techniques: ...same...
        weighting: {method: direct}
    comparisons:
      - {name: staircase-1 Direct vs power, method: Direct Train+Uni, baseline: power Train+Uni,
         paper: 9.56, paper_equal_time: 8.89, paper_overhead: 0.062}

``samples_per_technique`` is the number of iterations K with one sample per technique per
iteration (n_i = 1, paper Sec. 8.1); ``counts`` changes n_i per technique. Top-level keys starting
with ``x-`` are ignored (a place for YAML anchors, e.g. ``x-techniques: {pair: &pair [...]}``).
``tables: {cache: true, root: null}`` (the defaults): trained light-selection tables are kept in
the trained-table cache (:mod:`mislab.techniques.table_cache`; results are bit-identical with
``cache: false``).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, StrictBool, field_validator, model_validator

from mislab.experiments.allocation import AllocationOptions
from mislab.estimators.registry import WEIGHTINGS, Weighting, WeightingContext, spec_problem
from mislab.plugins import PluginsKey
from mislab.registry import Options
from mislab.techniques.registry import TECHNIQUES
from mislab.techniques.table_cache import TableCacheOptions

__all__ = ["Weighting", "WEIGHTING_METHODS", "MethodConfig", "Comparison", "Budget", "ExperimentConfig",
           "cross_reference_errors", "weighting_context"]

def __getattr__(name: str) -> Any:
    """``WEIGHTING_METHODS``: every registered weighting method (all of them run in a rendering config)."""
    if name == "WEIGHTING_METHODS":
        return WEIGHTINGS.names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


CHANNELS = 3
"""Colour channels of a rendering (a weighting's alpha may be given per channel: N x 3 numbers)."""


def weighting_context(method: "MethodConfig", iterations: int | None = None) -> WeightingContext:
    """What a rendering method's weighting is checked against: its techniques and counts, K, RGB;
    no independent sample set (the uncorrelated variants split the iterations), no exact alpha."""
    return WeightingContext(techniques=len(method.techniques), counts=tuple(method.counts or [1] * len(method.techniques)),
                            iterations=iterations, channels=CHANNELS)


class MethodConfig(Options):
    """One compared method: techniques (``mislab.techniques.registry.TECHNIQUES`` specs, validated into
    :class:`~mislab.registry.Spec` s), samples per technique per iteration, weighting (a
    ``{method: NAME, <its options>}`` spec of :data:`mislab.estimators.registry.WEIGHTINGS`, validated
    into a Spec; ``mislab list methods``).

    samples_per_technique overrides the budget's K for this method (e.g. 40 for a technique used
    alone against 20 + 20 for a pair: same total sample count).
    """

    label: str = Field(min_length=1)
    techniques: list[TECHNIQUES.field()] = Field(min_length=1)
    counts: list[int] | None = None
    weighting: Weighting
    samples_per_technique: int | None = Field(None, ge=1)
    weight_map: StrictBool = True
    allocation: AllocationOptions | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "MethodConfig":
        count = len(self.techniques)
        if self.counts is None:
            self.counts = [1] * count
        if len(self.counts) != count:
            raise ValueError(f"counts: {len(self.counts)} entries for {count} techniques (one count per technique)")
        if any(c < 1 for c in self.counts):
            raise ValueError(f"counts: samples per technique per iteration must be integers >= 1, got {self.counts}")
        problem = spec_problem(self.weighting, weighting_context(self), "weighting")
        if problem is not None:
            raise ValueError(f"{problem[0]}: {problem[1]}")
        if self.allocation is not None:   # per-pixel counts from a pilot pass (mislab.experiments.allocation)
            problem = self.allocation.problem(count, list(self.counts))
            if problem is not None:
                raise ValueError(f"allocation.{problem[0]}: {problem[1]}")
        return self


class Comparison(Options):
    """A Table-1 cell: ``method`` against ``baseline`` with the paper's figures (or null)."""

    name: str
    method: str
    baseline: str
    paper: float | None = None
    paper_equal_time: float | None = None
    paper_overhead: float | None = None
    target: float | None = None


class Budget(Options):
    """Sample budget: K iterations (one sample per technique each), an optional ladder of K for charts.

    ladder_stride / equal_time_stride: render the ladder / the equal-time runs on every s-th shading
    point only (cheaper; the MSE of a regular pixel subset estimates the image's, the baseline is
    evaluated on the same pixels and times are scaled by the pixel fraction).
    """

    samples_per_technique: int = Field(ge=1)
    ladder: list[int] = Field(default_factory=list)
    ladder_methods: list[str] | None = None
    equal_time: StrictBool = True
    ladder_stride: int = Field(1, ge=1)
    equal_time_stride: int = Field(1, ge=1)

    @field_validator("ladder")
    @classmethod
    def _positive(cls, ladder: list[int]) -> list[int]:
        if any(k < 1 for k in ladder):
            raise ValueError(f"every ladder entry (samples per technique) must be >= 1, got {ladder}")
        return sorted(set(ladder))


class ExperimentConfig(PluginsKey, Options):
    """A rendering experiment (see module docstring).

    clock: what ``time_s`` measures -- ``cpu`` (default): the CPU time of this process over all
    threads plus that of its ray-tracing helper processes; robust when other jobs share the machine.
    ``wall``: wall-clock time. Both are always recorded.
    threads: torch intra-op threads during the run (default 1: on the shared 2-core machine two
    OpenMP threads were measured 2-20x slower than one, and their CPU time is inflated by spin-waits).
    ray_workers: ray-tracing processes, which are also the threads that render the pixel blocks of a
    chunk at once (``mislab.scenes.sample_direct_illumination``). Default (null): the environment
    variable ``MISLAB_RAY_WORKERS`` if set, else 1 with ``clock: cpu`` (all work in one process) and
    2 with ``clock: wall``. Results do not depend on it (same seed: same images).
    block_samples: samples per pixel block (P_block * K_block * M; default 32768, cache-sized):
    the unit of work of one ray worker. Results depend on it (a block draws from its own generator).
    """

    name: str | None = None
    description: str = ""
    scene: dict[str, Any]
    reference: dict[str, Any] = Field(default_factory=dict)
    tables: TableCacheOptions = Field(default_factory=TableCacheOptions)
    seed: int = 0
    dtype: Literal["float32", "float64"] = "float32"
    chunk_pixels: int = Field(8192, ge=1)
    iteration_block: int = Field(8, ge=1)
    per_light: StrictBool = False
    clock: Literal["cpu", "wall"] = "cpu"
    threads: int = Field(1, ge=1)
    ray_workers: int | None = Field(None, ge=1)
    block_samples: int = Field(32768, ge=1)
    budget: Budget
    methods: list[MethodConfig] = Field(min_length=1)
    comparisons: list[Comparison] = Field(default_factory=list)
    stress: str | None = None

    @field_validator("scene")
    @classmethod
    def _scene_type(cls, scene: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(scene.get("type"), str):
            raise ValueError("scene needs a string 'type' key")
        return scene

    def method(self, label: str) -> MethodConfig:
        return next(m for m in self.methods if m.label == label)

    def samples_of(self, method: MethodConfig) -> int:
        """K (iterations = samples per technique per pixel) of ``method`` at the main budget."""
        return method.samples_per_technique or self.budget.samples_per_technique


def cross_reference_errors(config: ExperimentConfig) -> list[tuple[str, str]]:
    """(key path, message) for every reference between config parts that does not resolve."""
    errors = []
    labels = [m.label for m in config.methods]
    for index, label in enumerate(labels):
        if labels.index(label) != index:
            errors.append((f"methods[{index}].label", f"duplicate label {label!r}"))
    for index, comparison in enumerate(config.comparisons):
        for key in ("method", "baseline"):
            if getattr(comparison, key) not in labels:
                errors.append((f"comparisons[{index}].{key}",
                               f"{getattr(comparison, key)!r} is not a method label (labels: {labels})"))
    for index, name in enumerate(config.budget.ladder_methods or []):
        if name not in labels:
            errors.append((f"budget.ladder_methods[{index}]", f"{name!r} is not a method label"))
    for index, method in enumerate(config.methods):
        samples = config.samples_of(method)
        problem = spec_problem(method.weighting, weighting_context(method, samples), f"methods[{index}].weighting")
        if problem is not None:
            errors.append(problem)
    return errors
