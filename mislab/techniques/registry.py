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

__all__ = ["LightSpec", "SingleLightSpec", "BSDFSpec", "TechniqueSpec", "TECHNIQUE_TYPES", "parse_technique_spec",
           "check_light_index", "check_grid", "make_technique"]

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


def check_grid(value: Any) -> int | tuple[int, int, int]:
    """A Trained / NoMax grid resolution: an int >= 1 (cells per axis) or 3 ints >= 1 (ValueError)."""
    sizes = [value] if not isinstance(value, (list, tuple)) else list(value)
    if (len(sizes) not in (1, 3) or not isinstance(value, (int, list, tuple))
            or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in sizes)):
        raise ValueError(f"expected an integer >= 1 or a list of 3 integers >= 1 (cells per axis), got {value!r}")
    return sizes[0] if len(sizes) == 1 and not isinstance(value, (list, tuple)) else tuple(sizes)


GridResolution = Annotated[Any, pydantic.AfterValidator(check_grid)]


class LightSpec(_PointOptions):
    """Light selection + point sampling (:class:`LightTechnique`)."""

    type: Literal["light"]
    selection: Literal["uniform", "power", "trained", "nomax"] = "uniform"
    grid: GridResolution = 8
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


TECHNIQUE_TYPES = ("light", "single-light", "bsdf")


def parse_technique_spec(spec: dict[str, Any] | BaseModel, source: str = "technique") -> BaseModel:
    """Validate a spec dict into a LightSpec / SingleLightSpec / BSDFSpec; ConfigError names the key
    (``source`` is the spec's key path, e.g. ``config: key 'methods.0.techniques.1'``)."""
    if isinstance(spec, (LightSpec, SingleLightSpec, BSDFSpec)):
        return spec
    if not isinstance(spec, dict):
        raise ConfigError(f"{source}: a technique spec must be a mapping with a 'type' key, got {type(spec).__name__}")
    kind = spec.get("type")
    if kind not in TECHNIQUE_TYPES:
        problem = "missing" if kind is None else f"unknown technique {kind!r}"
        raise ConfigError(f"{_key(source, 'type')}: {problem}; one of {', '.join(TECHNIQUE_TYPES)}")
    try:
        return _ADAPTER.validate_python(spec)
    except pydantic.ValidationError as error:
        # drop pydantic's union tag from the locations ("light.grid" -> "grid")
        text = str(validation_error(error, source)).replace(f"key '{kind}.", "key '")
        raise ConfigError(_nest(text, source)) from None


def _key(source: str, key: str) -> str:
    """``config: key 'methods.0.techniques.1'`` + ``light`` -> ``config: key 'methods.0.techniques.1.light'``."""
    if source.endswith("'") and "key '" in source:
        return f"{source[:-1]}.{key}'"
    return f"{source}: key '{key}'"


def _nest(text: str, source: str) -> str:
    # validation_error wrote "<source>: key 'grid': ..."; with a key-path source write one path
    if source.endswith("'") and "key '" in source:
        return text.replace(f"{source}: key '", f"{source[:-1]}.")
    return text


def check_light_index(spec: dict[str, Any] | BaseModel, light_count: int, source: str = "technique") -> None:
    """ConfigError naming ``<source>.light`` when a ``single-light`` spec's index is not one of the
    scene's ``light_count`` lights (the count comes from the scene config, no scene needs building)."""
    parsed = parse_technique_spec(spec, source)
    if isinstance(parsed, SingleLightSpec) and parsed.light >= light_count:
        raise ConfigError(f"{_key(source, 'light')}: light index {parsed.light} out of range: the scene has "
                          f"{light_count} light{'s' if light_count != 1 else ''} (indices 0..{light_count - 1})")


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
        check_light_index(parsed, lights.count, source)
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
