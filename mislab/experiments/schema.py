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
        weighting: {method: power, beta: 2}
      - label: Direct Train+Uni
        techniques: ...same...
        weighting: {method: direct}
    comparisons:
      - {name: staircase-1 Direct vs power, method: Direct Train+Uni, baseline: power Train+Uni,
         paper: 9.56, paper_equal_time: 8.89, paper_overhead: 0.062}

``samples_per_technique`` is the number of iterations K with one sample per technique per
iteration (n_i = 1, paper Sec. 8.1); ``counts`` changes n_i per technique. Top-level keys starting
with ``x-`` are ignored (a place for YAML anchors, e.g. ``x-techniques: {pair: &pair [...]}``).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator, model_validator

from mislab.plugins import PluginsKey
from mislab.techniques.registry import TECHNIQUES

WEIGHTING_METHODS = ("balance", "power", "maximum", "cutoff", "technique", "direct", "progressive", "fan2006")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN/inf numbers: error naming the key


class Weighting(_Strict):
    """How the samples of a method are combined (a method of :func:`mislab.estimators.estimate`).

    method: balance | power | maximum | cutoff | technique | direct | progressive | fan2006
    beta: exponent of the power heuristic; cutoff: threshold of the cutoff heuristic;
    index: the technique used alone (method ``technique``); update_step: U of the Progressive
    estimator (Alg. 1); skip / batch_size: the skipped technique and the batch size in samples
    of Fan et al. 2006 and their ridge ``regularization`` (0: exactly Direct per batch).
    """

    method: Literal["balance", "power", "maximum", "cutoff", "technique", "direct", "progressive", "fan2006"]
    beta: float = Field(2.0, gt=0)
    cutoff: float = Field(0.1, ge=0, le=1)
    index: int = Field(0, ge=0)
    update_step: int = Field(1, ge=1)
    skip: int = Field(0, ge=0)
    batch_size: int = Field(8, ge=1)
    regularization: float = Field(0.0, ge=0)

    def options(self) -> dict[str, Any]:
        """Keyword options of :func:`mislab.estimators.estimate` for this method."""
        if self.method == "power":
            return {"beta": self.beta}
        if self.method == "cutoff":
            return {"alpha": self.cutoff}
        if self.method == "technique":
            return {"index": self.index}
        if self.method == "progressive":
            return {"update_step": self.update_step}
        if self.method == "fan2006":
            return {"skip": self.skip, "batch_size": self.batch_size, "regularization": self.regularization}
        return {}

    @property
    def is_optimal(self) -> bool:
        return self.method in ("direct", "progressive", "fan2006")


class MethodConfig(_Strict):
    """One compared method: techniques (``mislab.techniques.registry.TECHNIQUES`` specs, validated into
    :class:`~mislab.registry.Spec` s), samples per technique per iteration, weighting.

    samples_per_technique overrides the budget's K for this method (e.g. 40 for a technique used
    alone against 20 + 20 for a pair: same total sample count).
    """

    label: str = Field(min_length=1)
    techniques: list[TECHNIQUES.field()] = Field(min_length=1)
    counts: list[int] | None = None
    weighting: Weighting
    samples_per_technique: int | None = Field(None, ge=1)
    weight_map: StrictBool = True

    @model_validator(mode="after")
    def _consistent(self) -> "MethodConfig":
        count = len(self.techniques)
        if self.counts is None:
            self.counts = [1] * count
        if len(self.counts) != count:
            raise ValueError(f"counts: {len(self.counts)} entries for {count} techniques (one count per technique)")
        if any(c < 1 for c in self.counts):
            raise ValueError(f"counts: samples per technique per iteration must be integers >= 1, got {self.counts}")
        if self.weighting.method == "technique" and self.weighting.index >= count:
            raise ValueError(f"weighting.index: {self.weighting.index} is not a technique index (there are {count} "
                             "techniques)")
        if self.weighting.method == "fan2006" and self.weighting.skip >= count:
            raise ValueError(f"weighting.skip: {self.weighting.skip} is not a technique index (there are {count} "
                             "techniques)")
        return self


class Comparison(_Strict):
    """A Table-1 cell: ``method`` against ``baseline`` with the paper's figures (or null)."""

    name: str
    method: str
    baseline: str
    paper: float | None = None
    paper_equal_time: float | None = None
    paper_overhead: float | None = None
    target: float | None = None


class Budget(_Strict):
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


class ExperimentConfig(PluginsKey, _Strict):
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
            errors.append((f"methods.{index}.label", f"duplicate label {label!r}"))
    for index, comparison in enumerate(config.comparisons):
        for key in ("method", "baseline"):
            if getattr(comparison, key) not in labels:
                errors.append((f"comparisons.{index}.{key}",
                               f"{getattr(comparison, key)!r} is not a method label (labels: {labels})"))
    for index, name in enumerate(config.budget.ladder_methods or []):
        if name not in labels:
            errors.append((f"budget.ladder_methods.{index}", f"{name!r} is not a method label"))
    for index, method in enumerate(config.methods):
        if method.weighting.method == "fan2006":
            per_iteration = sum(method.counts or [1])
            if method.weighting.batch_size % per_iteration:
                errors.append((f"methods.{index}.weighting.batch_size",
                               f"{method.weighting.batch_size} is not a multiple of the samples per iteration "
                               f"{per_iteration}"))
            elif config.samples_of(method) % (method.weighting.batch_size // per_iteration):
                errors.append((f"methods.{index}.samples_per_technique",
                               f"K = {config.samples_of(method)} is not a whole number of fan2006 batches of "
                               f"{method.weighting.batch_size // per_iteration} iterations"))
    return errors
