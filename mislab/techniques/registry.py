"""Build direction techniques from plain config dicts (Mitsuba style: a ``type`` key plus options).

Specs (validated by the pydantic models below; a bad key raises :class:`mislab.config.ConfigError`,
a ValueError, whose message names the key path)::

    {type: light, selection: uniform|power|trained|nomax, point: uniform-area|spherical|parallel,
     grid: 8 | [8, 8, 8], training_samples: 64, floor: 0.001, seed: null,
     min_solid_angle: 1e-5, clip_epsilon: 0.001, name: null}
    {type: single-light, light: 2, point: spherical, min_solid_angle: 1e-5, clip_epsilon: 0.001}
    {type: bsdf}

``grid``, ``training_samples``, ``floor``, ``seed`` only matter for trained / nomax selection;
training draws from ``torch.Generator().manual_seed(seed)`` when ``seed`` is given, else from the
``generator`` passed to :func:`make_technique` (required then).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

import pydantic
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from mislab.config import ConfigError, validation_error
from mislab.techniques.bsdf import BSDFTechnique
from mislab.techniques.geometry import QuadLights
from mislab.techniques.light_points import make_point_sampler
from mislab.techniques.light_selection import (
    LightTechnique,
    PowerSelection,
    SingleLightTechnique,
    UniformSelection,
    nomax_selection,
    trained_selection,
)

__all__ = ["LightSpec", "SingleLightSpec", "BSDFSpec", "TechniqueSpec", "parse_technique_spec", "make_technique"]

PointName = Literal["uniform-area", "spherical", "parallel"]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN/inf numbers: error naming the key
    name: str | None = None


class _PointOptions(_Spec):
    point: PointName = "spherical"
    min_solid_angle: float = Field(1e-5, ge=0)
    clip_epsilon: float = Field(1e-3, gt=0)

    def point_options(self) -> dict[str, float]:
        if self.point == "spherical":
            return {"min_solid_angle": self.min_solid_angle}
        if self.point == "parallel":
            return {"clip_epsilon": self.clip_epsilon}
        return {}


class LightSpec(_PointOptions):
    """Light selection + point sampling (:class:`LightTechnique`)."""

    type: Literal["light"]
    selection: Literal["uniform", "power", "trained", "nomax"] = "uniform"
    grid: Annotated[int, Field(ge=1)] | tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)],
                                             Annotated[int, Field(ge=1)]] = 8
    training_samples: int = Field(64, ge=1)
    floor: float = Field(1e-3, ge=0)
    seed: int | None = None


class SingleLightSpec(_PointOptions):
    """One fixed light (:class:`SingleLightTechnique`)."""

    type: Literal["single-light"]
    light: int = Field(ge=0)


class BSDFSpec(_Spec):
    """BRDF lobe sampling (:class:`BSDFTechnique`)."""

    type: Literal["bsdf"]


TechniqueSpec = Annotated[Union[LightSpec, SingleLightSpec, BSDFSpec], Field(discriminator="type")]
_ADAPTER = pydantic.TypeAdapter(TechniqueSpec)


def parse_technique_spec(spec: dict[str, Any] | BaseModel, source: str = "technique") -> BaseModel:
    """Validate a spec dict into a LightSpec / SingleLightSpec / BSDFSpec; ConfigError names the key."""
    if isinstance(spec, (LightSpec, SingleLightSpec, BSDFSpec)):
        return spec
    if not isinstance(spec, dict):
        raise ConfigError(f"{source}: a technique spec must be a mapping with a 'type' key, got {type(spec).__name__}")
    try:
        return _ADAPTER.validate_python(spec)
    except pydantic.ValidationError as error:
        raise validation_error(error, source) from error


def make_technique(spec: dict[str, Any] | BaseModel, lights: QuadLights, bounds: Tensor | None = None,
                   generator: torch.Generator | None = None, source: str = "technique"):
    """DirectionTechnique from a spec (see the module docstring).

    lights: the scene's QuadLights; bounds: [2, 3] scene box (needed by trained / nomax);
    generator: training randomness for trained / nomax when the spec has no ``seed``.
    """
    parsed = parse_technique_spec(spec, source)
    if isinstance(parsed, BSDFSpec):
        return BSDFTechnique(name=parsed.name or "bsdf")
    if isinstance(parsed, SingleLightSpec):
        if parsed.light >= lights.count:
            raise ConfigError(f"{source}: key 'light': index {parsed.light} but the scene has {lights.count} lights")
        sampler = make_point_sampler(parsed.point, lights, **parsed.point_options())
        return SingleLightTechnique(sampler, parsed.light, name=parsed.name)
    sampler = make_point_sampler(parsed.point, lights, **parsed.point_options())
    if parsed.selection == "uniform":
        selection = UniformSelection(lights.count)
    elif parsed.selection == "power":
        selection = PowerSelection(lights)
    else:
        if bounds is None:
            raise ConfigError(f"{source}: key 'selection': {parsed.selection!r} needs the scene bounds")
        if parsed.seed is not None:
            generator = torch.Generator().manual_seed(parsed.seed)
        if generator is None:
            raise ConfigError(f"{source}: key 'seed': {parsed.selection!r} selection needs a seed or a generator")
        build = trained_selection if parsed.selection == "trained" else nomax_selection
        selection = build(lights, bounds, parsed.grid, parsed.training_samples, generator, parsed.floor)
    return LightTechnique(selection, sampler, name=parsed.name)
