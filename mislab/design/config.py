"""Schemas of ``mislab design`` configs, validated before any work (errors name the full key path).

The top-level key ``design`` selects the kind:

* ``oned`` (:class:`OneDDesignConfig`): a learned 1-D mixture added to fixed 1-D techniques,
  evaluated by exact quadrature (:mod:`mislab.design.run_oned`);
* ``light_selection`` (:class:`LightSelectionDesignConfig`): a learned per-cell light selection
  next to Trained (NoMax rediscovered, Sec. 8.3);
* ``plane_orientation`` (:class:`PlaneDesignConfig`): a plane-projection light sampler with a
  learned plane orientation next to Spherical (Parallel rediscovered).

A scene design config IS a rendering experiment config (:class:`~mislab.experiments.schema.ExperimentConfig`:
``scene``, ``reference``, ``budget``, ``methods``, ``comparisons``, ... with the same meaning) plus
what is trained::

    design: light_selection
    scene: {type: staircase-2, width: 128, height: 96}
    x-techniques:                                   # YAML anchors (keys starting with x- are ignored)
      trained: &trained {type: light, selection: {type: trained, grid: 8, seed: 2}, point: spherical}
      uniform: &uniform {type: light, selection: uniform, point: spherical}
      learned: &learned {type: light, selection: {type: learned, grid: 8}, point: spherical}
    learned: {technique: *learned, init: uniform}   # the technique whose parameters are trained
    training: {proposal: [*trained, *uniform], fixed: [*trained], steps: 200, ...}
    budget: {samples_per_technique: 20}
    methods:                                        # evaluated on the held-out pixels
      - {label: Direct Train+Learned, techniques: [*trained, *learned], weighting: {method: direct}}
      - {label: Direct Train+Uni, techniques: [*trained, *uniform], weighting: {method: direct}}
    comparisons:
      - {name: learned-vs-uniform, method: Direct Train+Learned, baseline: Direct Train+Uni}

The learned technique is a registry entry (:mod:`mislab.techniques.learned`) without
``parameters``: the run builds it through its experiment, trains that instance, then renders the
methods. Every technique named in ``training`` and ``methods`` is ONE instance per spec (the same
Trained table in training and evaluation): give trained selections an explicit ``seed`` to pin them.
"""

from __future__ import annotations

import json
from typing import Any, Literal

import torch
from pydantic import Field, StrictBool, ValidationError, model_validator

from mislab.config import ConfigError, validation_error
from mislab.design.oned import BumpIntegrands
from mislab.experiments.runner import parse_config, scene_light_count
from mislab.experiments.schema import ExperimentConfig
from mislab.plugins import PluginsKey
from mislab.registry import Options, Spec
from mislab.techniques.light_selection import grid_resolution
from mislab.techniques.oned import make_technique as make_technique_1d
from mislab.techniques.registry import TECHNIQUES, check_technique_for_scene, seed_form

__all__ = ["OneDDesignConfig", "SceneTraining", "SceneDesignConfig", "LightSelectionDesignConfig",
           "PlaneDesignConfig", "KINDS", "parse_design_config"]

KINDS = ("oned", "light_selection", "plane_orientation")
Objective = Literal["optimal", "balance", "power"]
"""A training objective (:func:`mislab.design.objective.variance_objective`): the estimated variance of
the optimal weights (Eq. 16/18), of the balance heuristic or of the power heuristic (Eq. 7)."""


# ============================================================================================ 1-D design
class IntegrandsConfig(Options):
    """Either explicit bumps (``centres`` [B] shared, ``heights`` [P][B], ``widths`` [B]) or a
    sweep of one bump (``count`` integrands, centres from ``centre_low`` to ``centre_high``)."""

    type: Literal["bumps", "sweep"] = "bumps"
    centres: list[float] = Field(default_factory=lambda: [0.25, 0.7])
    widths: list[float] = Field(default_factory=lambda: [0.05, 0.05])
    heights: list[list[float]] = Field(default_factory=lambda: [[1.0, 0.3], [0.0, 0.3]])
    count: int = Field(24, ge=1, le=4096)
    centre_low: float = 0.1
    centre_high: float = 0.9
    width: float = Field(0.03, gt=0)
    height: float = Field(1.0, ge=0)
    offset: float = Field(0.2, ge=0)

    @model_validator(mode="after")
    def _shapes(self):
        if self.type == "bumps":
            if len(self.widths) != len(self.centres) or any(w <= 0 for w in self.widths):
                raise ValueError("widths: needs one positive width per centre")
            if not self.heights or any(len(row) != len(self.centres) for row in self.heights):
                raise ValueError("heights: needs one row per integrand with one height per centre")
            if any(h < 0 for row in self.heights for h in row):
                raise ValueError("heights: must be non-negative")
        return self

    def build(self, low: float, high: float, dtype: torch.dtype) -> BumpIntegrands:
        """The :class:`mislab.design.oned.BumpIntegrands` on [low, high]."""
        if self.type == "sweep":
            return BumpIntegrands.sweep(self.count, self.centre_low, self.centre_high, self.width, self.height,
                                        self.offset, low, high, dtype)
        centres = [self.centres] * len(self.heights)
        return BumpIntegrands(centres, self.heights, self.widths, self.offset, low, high, dtype)


class LearnedMixtureConfig(Options):
    """The learned 1-D mixture's initial components (means, widths) and the smallest width."""

    loc: list[float] = Field(default_factory=lambda: [0.3, 0.7], min_length=1)
    scale: list[float] = Field(default_factory=lambda: [0.2, 0.2], min_length=1)
    min_scale: float = Field(0.005, gt=0)

    @model_validator(mode="after")
    def _same_length(self):
        if len(self.loc) != len(self.scale):
            raise ValueError(f"scale: needs one width per component of loc ({len(self.loc)}), got {len(self.scale)}")
        return self


class OneDTraining(Options):
    samples: int = Field(4096, ge=16, description="uniform training points on [low, high], shared by all integrands")
    steps: int = Field(300, ge=0, description="Adam steps")
    learning_rate: float = Field(0.05, gt=0, description="Adam step size")


class OneDDesignConfig(PluginsKey, Options):
    """``design: oned`` (see :mod:`mislab.design.run_oned`)."""

    design: Literal["oned"]
    name: str = "design-oned"
    seed: int = 1
    low: float = 0.0
    high: float = 1.0
    integrands: IntegrandsConfig = IntegrandsConfig()
    fixed: list[dict] = Field(default_factory=lambda: [{"type": "uniform"}], min_length=1)
    learned: LearnedMixtureConfig = LearnedMixtureConfig()
    counts: list[int] = Field(default_factory=lambda: [1, 1])
    objectives: list[Objective] = Field(default_factory=lambda: ["optimal"], min_length=1)
    training: OneDTraining = OneDTraining()
    show_progress: StrictBool = True
    threads: int | None = Field(None, ge=1)

    @model_validator(mode="after")
    def _check(self):
        """Cross-key checks, before any work (messages start with the key path they are about)."""
        if not self.high > self.low:
            raise ValueError(f"high: must be greater than low = {self.low}, got {self.high}")
        if len(self.counts) != len(self.fixed) + 1:
            raise ValueError(f"counts: needs {len(self.fixed) + 1} entries (fixed techniques, then the learned one), "
                             f"got {len(self.counts)}")
        if any(n < 1 for n in self.counts):
            raise ValueError(f"counts: must be integers >= 1, got {self.counts}")
        learned = self.learned
        if any(not self.low < loc < self.high for loc in learned.loc):
            raise ValueError(f"learned.loc: every mean must lie strictly inside the domain ({self.low}, {self.high}), "
                             f"got {learned.loc}")
        if any(not scale > learned.min_scale for scale in learned.scale):
            raise ValueError(f"learned.scale: every width must exceed learned.min_scale = {learned.min_scale}, "
                             f"got {learned.scale}")
        for index, spec in enumerate(self.fixed):
            try:
                technique = make_technique_1d(dict(spec), dtype=torch.float64)
            except ValueError as error:
                raise ValueError(f"fixed[{index}]: {error}") from None
            low, high = (float(end) for end in technique.support)
            if low < self.low - 1e-12 or high > self.high + 1e-12:
                raise ValueError(f"fixed[{index}]: support [{low}, {high}] leaves the domain [{self.low}, {self.high}]")
        return self


# ============================================================================================ scene designs
class SceneTraining(Options):
    """How the learned technique is trained (Sec. 8.3) on the training pixels.

    A fixed training set: ``samples_per_pixel`` directions per training pixel from the equal-count
    mixture of ``proposal`` (q = mean_c p_c), the integrand f there (channel mean); then Adam on the
    summed estimated variance (``objective``) of [``fixed`` ..., learned] with one sample each per
    iteration, divided by the number of training pixels.
    """

    proposal: list[TECHNIQUES.field()] = Field(min_length=1, description="techniques whose equal-count mixture "
                                               "draws the training samples")
    fixed: list[TECHNIQUES.field()] = Field(min_length=1, description="the techniques the learned one is combined "
                                            "with in the objective")
    pixel_fraction: float = Field(0.5, gt=0, lt=1, description="share of the shading points used for training "
                                  "(the rest is held out for the evaluation)")
    max_pixels: int = Field(4096, ge=1, description="cap on training pixels (a random subset)")
    held_out_pixels: int = Field(8192, ge=2, description="cap on held-out pixels, the pixels the methods are "
                                 "evaluated on (>= 2, for the standard errors)")
    samples_per_pixel: int = Field(48, ge=3, description="training samples per pixel (split evenly over the "
                                   "proposal's techniques)")
    chunk_pixels: int = Field(1024, ge=1, description="training pixels per chunk while the training set is drawn "
                              "(bounds memory; the samples depend on it)")
    steps: int = Field(300, ge=0, description="Adam steps")
    learning_rate: float = Field(0.1, gt=0, description="Adam step size")
    objective: Objective = Field("optimal", description="the variance minimised: optimal (Eq. 16/18), balance or "
                                 "power (Eq. 7)")


class SceneDesignConfig(ExperimentConfig):
    """Keys shared by the scene designs: a rendering experiment (evaluated on the held-out pixels)
    plus ``training`` and ``learned``; ``seed`` also drives the pixel split and the training samples."""

    seed: int = 1
    dtype: Literal["float32", "float64"] = "float64"
    training: SceneTraining
    show_progress: StrictBool = True


class LearnedSelection(Options):
    technique: TECHNIQUES.field() = Field(description="the trained technique: a `light` technique with selection "
                                          "{type: learned, grid: ...}")
    init: Literal["uniform", "trained"] = Field("uniform", description="start the learned table at Uniform, or at "
                                                "the Trained table of training.fixed[0] (never at NoMax)")


class LightSelectionDesignConfig(SceneDesignConfig):
    """Learn a per-cell light selection next to Trained (NoMax rediscovered, Sec. 8.3)."""

    design: Literal["light_selection"]
    learned: LearnedSelection


class LearnedPlane(Options):
    technique: TECHNIQUES.field() = Field(description="the trained technique: {type: learned-plane, ...}")
    scan: list[float] = Field(default_factory=list, description="values of t (all fractions set to one value) at "
                              "which the training objective is also evaluated (chart objective_scan.png)")


class PlaneDesignConfig(SceneDesignConfig):
    """Learn the plane orientation of a plane-projection sampler (Parallel rediscovered, Sec. 8.3)."""

    design: Literal["plane_orientation"]
    learned: LearnedPlane


_MODELS = {"oned": OneDDesignConfig, "light_selection": LightSelectionDesignConfig,
           "plane_orientation": PlaneDesignConfig}


def _key(spec: Spec[Any]) -> str:
    return json.dumps(seed_form(spec), sort_keys=True)


def _scene_design_errors(config: SceneDesignConfig, light_count: int | None) -> list[tuple[str, str]]:
    """(key path, message) for every scene-design rule the schema alone does not check."""
    errors: list[tuple[str, str]] = []
    if config.per_light:
        errors.append(("per_light", "a design trains on the whole direct illumination of a pixel; per-light "
                                    "problems are not supported"))
    learned = config.learned.technique
    if not any(_key(spec) == _key(learned) for method in config.methods for spec in method.techniques):
        errors.append(("methods", "no method uses the learned technique (learned.technique); list one that does"))
    if isinstance(config, LightSelectionDesignConfig):
        selection = learned.options.selection if learned.name == "light" else None
        if selection is None or selection.name != "learned":
            errors.append(("learned.technique", "the light_selection design trains a `light` technique with "
                                                "selection {type: learned, grid: ...}"))
        else:
            base = config.training.fixed[0]
            base_selection = base.options.selection if base.name == "light" else None
            if base_selection is None or base_selection.name != "trained" \
                    or grid_resolution(base_selection.options.grid) != grid_resolution(selection.options.grid):
                errors.append(("training.fixed[0]", f"the learned table is trained next to a Trained table on its "
                                                   f"grid: a `light` technique with selection {{type: trained, grid: "
                                                   f"{json.dumps(selection.options.grid)}}}"))
    elif learned.name != "learned-plane":
        errors.append(("learned.technique", "the plane_orientation design trains a {type: learned-plane, ...} "
                                            "technique"))
    if light_count is not None:
        for key in ("proposal", "fixed"):
            for index, spec in enumerate(getattr(config.training, key)):
                try:
                    check_technique_for_scene(spec, light_count, f"training.{key}[{index}]")
                except ConfigError as error:
                    errors.append(("", str(error)))
        try:
            check_technique_for_scene(learned, light_count, "learned.technique")
        except ConfigError as error:
            errors.append(("", str(error)))
    return errors


def parse_design_config(raw: Any) -> OneDDesignConfig | SceneDesignConfig:
    """Validate a raw design config (the parsed YAML mapping) into its kind's model; every check that
    needs no scene geometry is done here, so errors name the key before any work (ConfigError)."""
    if not isinstance(raw, dict):
        raise ConfigError("config: the top level must be a mapping")
    kind = raw.get("design")
    if kind is None and ("problem" in raw or "scene" in raw):
        raise ConfigError("config: key 'design': missing; this is an experiment config, run it with `mislab run`")
    if kind not in KINDS:
        raise ConfigError(f"config: key 'design': expected one of {list(KINDS)}, got {kind!r}")
    if kind == "oned":
        try:
            return OneDDesignConfig.model_validate(raw)
        except ValidationError as error:
            raise validation_error(error) from error
    config = parse_config(raw, model=_MODELS[kind])     # with the experiment's checks (runner.check_config)
    problems = _scene_design_errors(config, scene_light_count(config.scene))
    if problems:
        raise ConfigError("; ".join(message if not key else f"config: key '{key}': {message}"
                                    for key, message in problems))
    return config
