"""Learned direct-illumination techniques (paper Sec. 8.3 generalized), in SOLID ANGLE.

Techniques whose parameters ``mislab design`` learns by autograd. They are ordinary techniques of
the registries -- sampling, pdfs and the integrand assembly are the techniques' own code; only the
parameters are new -- so a design run evaluates them through the experiments layer like any other
technique, and any rendering config can use a learned technique by naming the parameters a design
run wrote (``parameters: runs/nomax/learned.pt``):

* light selection ``learned`` (:class:`LearnedGridSelection`): a free probability table per grid
  cell and light, ``P(l | cell) = softmax_l(logits[cell, l])``, on a grid over the scene bounds.
  Untrained (no ``parameters``) the logits are 0: every light with probability 1 / L. *NoMax* is the
  special table "Trained with the strongest light at 0"; the design finds its own.

      {type: light, selection: {type: learned, grid: 8, parameters: runs/nomax/learned.pt}, point: spherical}

* technique ``learned-plane``: a light selection followed by plane-projection light-point sampling
  (:class:`LearnedPlaneSampler`, a :class:`~mislab.techniques.light_points.ParallelSampler` with
  another plane normal). The plane normal is a rotation from the light-facing normal ``m0 = -n_light``
  towards the shading normal ``n`` along their great circle: ``m(t) = cos(t theta) m0 + sin(t theta) u``
  with ``theta = angle(m0, n)``, ``u`` the unit tangent from m0 towards n. ``t = 0`` is *Uniform
  area* (projection onto a plane parallel to the light is a uniform rescaling of the light),
  ``t = 1`` is *Parallel*; ``t`` is learnable, one global value or one per grid region (past the
  paper). ``p(w) = 1 / (A_proj(m) (m . w)^3)`` is differentiable in ``t`` through ``m``.

      {type: learned-plane, selection: uniform, initial_fraction: 0.5, regions: 4, parameters: runs/p/learned.pt}

``parameters`` names a ``learned.pt`` (a ``torch.save`` of the module's ``state_dict``: ``logits``
[cells, L] for a selection, ``fraction`` [1 or cells] for a plane sampler; paths relative to the
working directory). In a design config the learned technique has no ``parameters``: the run trains
the very instance its experiment renders (:meth:`mislab.experiments.runner.Experiment.techniques`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated

import pydantic
import torch
from pydantic import Field
from torch import Tensor, nn

from mislab.config import ConfigError
from mislab.techniques.geometry import QuadLights, ShadingPoints, safe_normalize
from mislab.techniques.light_points import ParallelSampler
from mislab.techniques.light_selection import GridLightSelection, LightSelection, LightTechnique
from mislab.techniques.registry import (
    LIGHT_SELECTIONS,
    TECHNIQUES,
    BuildContext,
    DirectionTechniqueEntry,
    GridResolution,
    LightSelectionEntry,
    TechniqueOptions,
    spec_path,
)

__all__ = ["LearnedGridSelection", "LearnedPlaneSampler", "effective_selection", "slerp_towards",
           "load_parameters"]


def effective_selection(probabilities: Tensor, can_sample: Tensor) -> Tensor:
    """Selection restricted to samplable lights, renormalised (as LightTechnique does): [P, L] -> [P, L].

    probabilities: [P, L] (differentiable); can_sample: [P, L] bool. Rows with no samplable light are 0.
    """
    masked = probabilities * can_sample.to(probabilities.dtype)
    total = masked.sum(-1, keepdim=True)
    safe_total = torch.where(total > 0, total, torch.ones_like(total))
    return torch.where(total > 0, masked / safe_total, torch.zeros_like(masked))


def load_parameters(module: nn.Module, path: str | os.PathLike, where: str) -> None:
    """Load a ``learned.pt`` (``torch.save`` of a ``state_dict``) into ``module``; ConfigError naming
    ``where`` (the ``parameters`` key) when the file is not one of this module with these shapes."""
    try:
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError, EOFError) as error:
        raise ConfigError(f"config: key '{where}': cannot read {str(path)!r} as learned parameters ({error})") from None
    expected = {name: tuple(value.shape) for name, value in module.state_dict().items()}
    found = ({name: tuple(value.shape) for name, value in state.items() if isinstance(value, Tensor)}
             if isinstance(state, dict) else None)
    if found != expected:
        raise ConfigError(f"config: key '{where}': {str(path)!r} holds {found} but this technique needs "
                          f"{expected} (a learned.pt of a design run of the same kind, grid and scene lights)")
    with torch.no_grad():
        module.load_state_dict({name: value.to(torch.float64) for name, value in state.items()})


class LearnedGridSelection(nn.Module, LightSelection):
    """Free per-cell light selection on a regular grid (module docstring).

    bounds: [2, 3] scene box; resolution: cells per axis (int or 3 ints), the cells of
    :class:`~mislab.techniques.light_selection.GridLightSelection`; light_count: L.
    ``logits`` [cells, L] float64 parameter (0: uniform); ``table`` [cells, L] = softmax(logits);
    ``probabilities(points) -> [P, L]`` the learned row of each point's cell (differentiable).
    """

    def __init__(self, bounds: Tensor, resolution: int | tuple[int, int, int], light_count: int,
                 name: str = "learned"):
        nn.Module.__init__(self)
        if int(light_count) < 1:
            raise ValueError(f"light_count: expected >= 1, got {light_count}")
        cells = math.prod((resolution,) * 3 if isinstance(resolution, int) else tuple(resolution))
        self.grid = GridLightSelection(bounds, resolution, torch.zeros(cells, int(light_count), dtype=torch.float64),
                                       name=name)
        self.light_count = int(light_count)
        self.name = name
        self.logits = nn.Parameter(torch.zeros(cells, int(light_count), dtype=torch.float64))

    @property
    def resolution(self) -> tuple[int, int, int]:
        return self.grid.resolution

    @property
    def cell_count(self) -> int:
        return self.grid.cell_count

    @property
    def table(self) -> Tensor:
        """[cells, L] selection probability of every light in every cell (rows sum to 1)."""
        return torch.softmax(self.logits, dim=-1)

    def cell_index(self, positions: Tensor) -> Tensor:
        """[P] long cell of world positions [P, 3] (the grid's lookup)."""
        return self.grid.cell_index(positions)

    def probabilities(self, points: ShadingPoints) -> Tensor:
        """[P, L] the learned row of each point's cell (differentiable in the logits)."""
        return self.table.to(points.position.dtype)[self.cell_index(points.position)]

    def start_from(self, table: Tensor) -> None:
        """Set the logits to ``log(table)`` (rows of a selection table [cells, L], e.g. Trained's; 0 -> tiny)."""
        if tuple(table.shape) != tuple(self.logits.shape):
            raise ValueError(f"table: expected shape {tuple(self.logits.shape)}, got {tuple(table.shape)}")
        with torch.no_grad():
            self.logits.copy_(torch.log(table.double().clamp_min(torch.finfo(torch.float64).tiny)))


def slerp_towards(start: Tensor, target: Tensor, fraction: Tensor) -> Tensor:
    """Unit vectors a fraction of the way from unit ``start`` to unit ``target`` along the great circle.

    start, target: [..., 3] unit; fraction: [...] (any real; 0 -> start, 1 -> target, beyond 1
    keeps rotating). Where start and target are (anti)parallel the rotation axis is undefined and
    ``start`` is returned for fraction 0..1 in the parallel case (angle 0); in the antiparallel
    case a fixed tangent is used. Differentiable in ``fraction``.
    """
    cosine = (start * target).sum(-1).clamp(-1.0, 1.0)
    tangent_raw = target - cosine.unsqueeze(-1) * start
    fallback_axis = torch.where(start[..., :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0], dtype=start.dtype),
                                torch.tensor([0.0, 1.0, 0.0], dtype=start.dtype))
    fallback = safe_normalize(fallback_axis - (fallback_axis * start).sum(-1, keepdim=True) * start, start)
    tangent = safe_normalize(tangent_raw, fallback)
    angle = torch.atan2(tangent_raw.norm(dim=-1), cosine)                       # theta in [0, pi]
    turn = (fraction * angle).unsqueeze(-1)
    return torch.cos(turn) * start + torch.sin(turn) * tangent


class LearnedPlaneSampler(nn.Module, ParallelSampler):
    """Plane-projection light-point sampler with a learned plane orientation (module docstring).

    lights: the scene's QuadLights; reference_light: the light whose facing normal is ``m0``
    (default: the most powerful one); regions: None for one global fraction ``t``, or a
    :class:`GridLightSelection`-style grid (anything with ``cell_index(positions) -> [P]`` and
    ``cell_count``) for one ``t`` per cell; initial_fraction: starting ``t`` (0 = Uniform area,
    1 = Parallel, 0.5 = halfway). ``fraction`` [1 or cells] float64 parameter;
    ``plane_normal(points) -> [P, 3]``.
    """

    def __init__(self, lights: QuadLights, initial_fraction: float = 0.0, regions=None,
                 reference_light: int | None = None, clip_epsilon: float = 1e-3, name: str = "learned-plane"):
        nn.Module.__init__(self)
        ParallelSampler.__init__(self, lights, clip_epsilon)
        if not math.isfinite(initial_fraction):
            raise ValueError(f"initial_fraction: must be finite, got {initial_fraction}")
        if reference_light is None:
            reference_light = int(torch.argmax(lights.power))
        if not 0 <= reference_light < lights.count:
            raise ValueError(f"reference_light: must lie in [0, {lights.count}), got {reference_light}")
        self.reference_light = int(reference_light)
        self.regions = regions
        count = 1 if regions is None else int(regions.cell_count)
        self.fraction = nn.Parameter(torch.full((count,), float(initial_fraction), dtype=torch.float64))
        self.name = name

    def point_fraction(self, points: ShadingPoints) -> Tensor:
        """[P] the learned fraction t at each point (its region's, or the global one)."""
        if self.regions is None:
            return self.fraction.expand(points.count)
        return self.fraction[self.regions.cell_index(points.position)]

    def light_facing_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] m0 = -n of the reference light (the plane parallel to the light, facing x)."""
        normal = self.lights_for(points).normal[self.reference_light]
        return (-normal).expand(points.count, 3)

    def plane_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] unit plane normal m(t) between the light-facing normal (t=0) and the shading normal (t=1)."""
        fraction = self.point_fraction(points).to(points.position.dtype)
        return slerp_towards(self.light_facing_normal(points), points.normal, fraction)

    def angle_to_shading_normal(self, points: ShadingPoints) -> Tensor:
        """[P] angle (radians) between the learned plane normal and the shading normal."""
        cosine = (self.plane_normal(points) * points.normal).sum(-1).clamp(-1.0, 1.0)
        return torch.arccos(cosine)


# ------------------------------------------------------------------------------------ registry


def _existing_file(value: str | None) -> str | None:
    if value is not None and not Path(value).is_file():
        raise ValueError(f"no such file {value!r} (a learned.pt written by `mislab design`; paths are relative to "
                         "the working directory)")
    return value


ParametersFile = Annotated[str | None, pydantic.AfterValidator(_existing_file)]
"""Option type of a learned technique's ``parameters``: None, or the path of an existing file."""

_PARAMETERS_HELP = ("a learned.pt written by `mislab design` (null: the untrained parameters; in a design "
                    "config: the parameters the run trains)")


class LearnedSelectionOptions(TechniqueOptions):
    grid: GridResolution = Field(8, description="cells per axis of the grid over the scene bounds (an int, or 3 ints)")
    parameters: ParametersFile = Field(None, description=_PARAMETERS_HELP + "; untrained: uniform")


def _build_learned_selection(options: LearnedSelectionOptions, context: BuildContext) -> LearnedGridSelection:
    lights = context.require_lights()
    if context.bounds is None:
        raise ConfigError(f"config: key '{context.path or 'selection'}': a grid selection needs the scene bounds")
    selection = LearnedGridSelection(context.bounds, options.grid, lights.count)
    if options.parameters is not None:
        load_parameters(selection, options.parameters, spec_path(context.path, "parameters"))
    return selection


LIGHT_SELECTIONS.register(LightSelectionEntry(
    name="learned", options=LearnedSelectionOptions,
    summary="a free per-cell table P(l | cell) learned by `mislab design` (design: light_selection; untrained: uniform)",
    examples=({"grid": 2},), build=_build_learned_selection))


class LearnedPlaneOptions(TechniqueOptions):
    parts = {"selection": LIGHT_SELECTIONS}

    selection: LIGHT_SELECTIONS.field() = Field("uniform", description="how a light is chosen at each shading point "
                                                "(a light selection: name or {type: ..., options})")
    initial_fraction: float = Field(0.0, description="untrained t: 0 = plane parallel to the light (Uniform area), "
                                    "1 = parallel to the surface (Parallel)")
    regions: GridResolution | None = Field(None, description="null: one global t; a grid resolution (an int or 3 "
                                           "ints): one t per cell of a grid over the scene bounds")
    reference_light: int | None = Field(None, ge=0, description="the light whose facing normal is t = 0 (null: the "
                                        "most powerful)")
    clip_epsilon: float = Field(1e-3, gt=0, description="[scene units] the light is clipped to (y - x) . m >= "
                                "clip_epsilon before it is projected")
    parameters: ParametersFile = Field(None, description=_PARAMETERS_HELP + "; untrained: initial_fraction")
    name: str | None = Field(None, description="display name (default 'learned-plane')")


def _build_learned_plane(options: LearnedPlaneOptions, context: BuildContext) -> LightTechnique:
    lights = context.require_lights()
    regions = None
    if options.regions is not None:
        if context.bounds is None:
            raise ConfigError(f"config: key '{spec_path(context.path, 'regions')}': regions need the scene bounds")
        resolution = (options.regions,) * 3 if isinstance(options.regions, int) else tuple(options.regions)
        regions = GridLightSelection(context.bounds, resolution, torch.zeros(math.prod(resolution), lights.count),
                                     name="regions")
    sampler = LearnedPlaneSampler(lights, options.initial_fraction, regions, reference_light=options.reference_light,
                                  clip_epsilon=options.clip_epsilon)
    if options.parameters is not None:
        load_parameters(sampler, options.parameters, spec_path(context.path, "parameters"))
    selection = options.selection.entry.build(options.selection.options, context.part("selection"))
    return LightTechnique(selection, sampler, name=options.name or "learned-plane")


def _check_reference_light(options: LearnedPlaneOptions, light_count: int, path: str) -> None:
    if options.reference_light is not None and options.reference_light >= light_count:
        raise ConfigError(f"config: key '{spec_path(path, 'reference_light')}': light index {options.reference_light} "
                          f"out of range: the scene has {light_count} light{'s' if light_count != 1 else ''}")


TECHNIQUES.register(DirectionTechniqueEntry(
    name="learned-plane", options=LearnedPlaneOptions,
    summary="a light selection, then a point uniform on the light's projection onto a learned plane between the "
            "light's (t = 0, Uniform area) and the surface's (t = 1, Parallel) (design: plane_orientation)",
    # (t = 0.5 at the contract point facing away from the lights is a plane cutting a light: its pdf's
    # 1 / cos^3 near the clip line defeats the contract's fixed quadratures, as for Parallel)
    examples=({"selection": "uniform", "initial_fraction": 0.25},
              {"selection": "power", "initial_fraction": 0.0, "regions": 2}),
    build=_build_learned_plane, check_lights=_check_reference_light))
