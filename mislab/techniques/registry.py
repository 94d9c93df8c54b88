"""The technique registries: direction techniques, light selections, point samplers, 1-D techniques.

Each entry is declared NEXT TO its code (``light_selection.py``, ``light_points.py``, ``bsdf.py``,
``oned.py``) with its options model, a one-line summary, examples for the contract tests
(:mod:`mislab.testing.techniques`) and its build callable; adding a technique, a light selection
or a point sampler is one file (a plugin module works the same way: define, then ``register``).

==================  =================  ===============================================================
registry            key                entries (built in)
==================  =================  ===============================================================
``TECHNIQUES``      ``type``           ``light``, ``single-light``, ``bsdf`` (direction techniques)
``LIGHT_SELECTIONS`` ``type``          ``uniform``, ``power``, ``trained``, ``nomax``
``POINT_SAMPLERS``  ``type``           ``uniform-area``, ``spherical``, ``parallel``
``TECHNIQUES_1D``   ``type``           ``uniform``, ``truncated_normal``, ``piecewise_constant``,
                                       ``linear_ramp``, ``mixture``
==================  =================  ===============================================================

Specs nest where an option belongs to a part (Mitsuba style), with the string shorthand for all
defaults::

    {type: light, selection: {type: trained, grid: 32}, point: spherical}
    {type: light, selection: uniform, point: {type: parallel, clip_epsilon: 0.05}}
    {type: single-light, light: 2, point: spherical}
    {type: bsdf}

An option an entry does not have is an error naming the full key path and listing the entry's
options; an option written at the wrong level (``grid`` next to ``type: light``) says where it
belongs. Errors are :class:`mislab.config.ConfigError` (a ValueError).

Seeds. A run derives the seed that builds (trains) a technique, and the seed of every sample group,
from the spec's :func:`seed_form`: the pre-nesting flat form (``{type: light, selection: trained,
grid: 32, point: spherical}``) holding the type, the name of every part, and the options that differ
from their defaults. For every spec that names its parts and states no option at its default value
-- every shipped config -- this is exactly the dict the specs were written as before nesting, so
seeds and numbers are unchanged; equivalent specs (an option written at its default or left out)
now get one seed. :func:`training_form` additionally maps a selection that shares its training run
with another (``nomax`` -> ``trained``, :attr:`LightSelectionEntry.shares_training_with`) to that
one, so NoMax is built from the same training as the Trained technique it is paired with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Annotated, Any, ClassVar

import pydantic
import torch
from pydantic import model_validator
from pydantic_core import to_jsonable_python
from torch import Tensor

from mislab.config import ConfigError
from mislab.registry import Entry, Options, Registry, Spec
from mislab.techniques.geometry import QuadLights

if TYPE_CHECKING:  # typing only (the code modules import this one)
    from mislab.techniques.light_points import LightPointSampler
    from mislab.techniques.light_selection import LightSelection
    from mislab.techniques.oned import Technique1D
    from mislab.techniques.protocols import DirectionTechnique

__all__ = [
    "TechniqueOptions", "BuildContext",
    "DirectionTechniqueEntry", "LightSelectionEntry", "PointSamplerEntry", "Technique1DEntry",
    "TECHNIQUES", "LIGHT_SELECTIONS", "POINT_SAMPLERS", "TECHNIQUES_1D",
    "GridResolution", "check_grid",
    "parse_technique_spec", "make_technique", "check_technique_for_scene",
    "per_light_spec", "seed_form", "training_form", "spec_path",
]


# ------------------------------------------------------------------------------------------ options


def spec_path(path: str, key: str) -> str:
    """``methods.0.techniques.1`` + ``selection`` -> ``methods.0.techniques.1.selection``."""
    return f"{path}.{key}" if path else key


class TechniqueOptions(Options):
    """Base of the technique options models.

    A key that is not an option here but an option of a nested part (``parts``: option name ->
    registry, e.g. ``{"selection": LIGHT_SELECTIONS}``) is an error saying where it belongs
    (``grid`` -> ``selection: {type: trained, grid: ...}``); any other unknown key is the registry's
    error listing the valid options.
    """

    parts: ClassVar[Mapping[str, Registry[Any]]] = {}

    @model_validator(mode="before")
    @classmethod
    def _options_of_parts(cls, values: Any) -> Any:
        if not isinstance(values, Mapping):
            return values
        for key in values:
            if key in cls.model_fields:
                continue
            for part, registry in cls.parts.items():
                owners = [entry.name for entry in registry if key in entry.options.model_fields]
                if owners:
                    chosen = values.get(part)
                    chosen = chosen.get(registry.key) if isinstance(chosen, Mapping) else chosen
                    owner = chosen if chosen in owners else owners[0]
                    raise ValueError(f"{key}: not an option here (choose one of {list(cls.model_fields)}); it is an "
                                     f"option of the {registry.concept} {', '.join(map(repr, owners))}: write "
                                     f"{part}: {{{registry.key}: {owner}, {key}: ...}}")
        return values


def check_grid(value: Any) -> int | tuple[int, int, int]:
    """A Trained / NoMax grid resolution: an int >= 1 (cells per axis) or 3 ints >= 1 (ValueError)."""
    sizes = [value] if not isinstance(value, (list, tuple)) else list(value)
    if (len(sizes) not in (1, 3) or not isinstance(value, (int, list, tuple))
            or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in sizes)):
        raise ValueError(f"expected an integer >= 1 or a list of 3 integers >= 1 (cells per axis), got {value!r}")
    return sizes[0] if len(sizes) == 1 and not isinstance(value, (list, tuple)) else tuple(sizes)


GridResolution = Annotated[int | tuple[int, int, int], pydantic.BeforeValidator(check_grid)]
"""Option type of a grid resolution (see :func:`check_grid`)."""


# ------------------------------------------------------------------------------------------ entries


@dataclasses.dataclass(frozen=True)
class BuildContext:
    """What building a direction technique may need besides its options.

    lights: the scene's QuadLights (None for techniques that need none, e.g. ``bsdf``);
    bounds: [2, 3] scene box (trained selections); generator: training randomness when the spec
    has no ``seed``; path: the spec's key path, for error messages (``methods.0.techniques.1``).
    """

    lights: QuadLights | None = None
    bounds: Tensor | None = None
    generator: torch.Generator | None = None
    path: str = ""

    def part(self, key: str) -> "BuildContext":
        """The context of the nested part ``key`` (its key path extended)."""
        return dataclasses.replace(self, path=spec_path(self.path, key))

    def require_lights(self) -> QuadLights:
        if self.lights is None:
            raise ConfigError(f"{_where(self.path)}this technique samples the scene's lights: pass lights")
        return self.lights


@dataclasses.dataclass(frozen=True, kw_only=True)
class DirectionTechniqueEntry(Entry):
    """A direction technique (``sample`` / ``pdf`` in solid angle, :class:`~mislab.techniques.DirectionTechnique`).

    build(options, context) -> the technique.
    per_light(options, light) -> the spec used in light ``light``'s problem when a scene's lights are
        estimated separately (Veach, ``per_light: true``); None: the spec is used as given.
    check_lights(options, light_count, path) -> raise ConfigError naming the key when the spec does
        not fit a scene of ``light_count`` lights (checked from the config, before building); or None.
    """

    build: Callable[[Options, BuildContext], "DirectionTechnique"]
    per_light: Callable[[Options, int], Spec[Any]] | None = None
    check_lights: Callable[[Options, int, str], None] | None = None


@dataclasses.dataclass(frozen=True, kw_only=True)
class LightSelectionEntry(Entry):
    """A light selection (probabilities [P, L] per shading point).

    build(options, context) -> a :class:`~mislab.techniques.light_selection.LightSelection`.
    shares_training_with: the selection whose training run this one reuses (NoMax: ``trained``); the
        two then get ONE training seed (:func:`training_form`). None: its own.
    """

    build: Callable[[Options, BuildContext], "LightSelection"]
    shares_training_with: str | None = None


@dataclasses.dataclass(frozen=True, kw_only=True)
class PointSamplerEntry(Entry):
    """A light point sampler: build(options, lights) -> a :class:`~mislab.techniques.light_points.LightPointSampler`."""

    build: Callable[[Options, QuadLights], "LightPointSampler"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Technique1DEntry(Entry):
    """A 1-D technique (density on an interval, :class:`~mislab.techniques.oned.Technique1D`).

    build(options, dtype) -> the technique (dtype None: ``torch.get_default_dtype()``).
    """

    build: Callable[[Options, "torch.dtype | None"], "Technique1D"]


TECHNIQUES: Registry[DirectionTechniqueEntry] = Registry("technique", entry_type=DirectionTechniqueEntry)
LIGHT_SELECTIONS: Registry[LightSelectionEntry] = Registry("light selection", entry_type=LightSelectionEntry)
POINT_SAMPLERS: Registry[PointSamplerEntry] = Registry("point sampler", entry_type=PointSamplerEntry)
TECHNIQUES_1D: Registry[Technique1DEntry] = Registry("1-D technique", entry_type=Technique1DEntry)


# ------------------------------------------------------------------------------------------ building


def _where(path: str) -> str:
    return f"config: key '{path}': " if path else ""


def parse_technique_spec(spec: Any, path: str = "") -> Spec[DirectionTechniqueEntry]:
    """Validate a direction-technique spec (a mapping, a name, or a Spec) into a :class:`Spec`;
    ConfigError naming ``path.<key>`` and listing the valid choices."""
    return TECHNIQUES.parse(spec, path)


def make_technique(spec: Any, lights: QuadLights | None = None, bounds: Tensor | None = None,
                   generator: torch.Generator | None = None, path: str = ""):
    """The direction technique of ``spec`` (see the module docstring).

    lights: the scene's QuadLights; bounds: [2, 3] scene box (trained / nomax selections);
    generator: training randomness for trained / nomax selections whose spec has no ``seed``;
    path: the spec's key path for error messages.
    """
    parsed = parse_technique_spec(spec, path)
    context = BuildContext(lights=lights, bounds=bounds, generator=generator, path=path)
    if lights is not None and parsed.entry.check_lights is not None:
        parsed.entry.check_lights(parsed.options, lights.count, path)
    return parsed.entry.build(parsed.options, context)


def check_technique_for_scene(spec: Any, light_count: int, path: str = "") -> Spec[DirectionTechniqueEntry]:
    """Validate ``spec`` and check it against a scene of ``light_count`` lights (e.g. a
    ``single-light`` index), from the config alone; returns the Spec. ConfigError naming the key."""
    parsed = parse_technique_spec(spec, path)
    if parsed.entry.check_lights is not None:
        parsed.entry.check_lights(parsed.options, light_count, path)
    return parsed



def per_light_spec(spec: Any, light: int, path: str = "") -> Spec[DirectionTechniqueEntry]:
    """The spec of ``spec``'s technique in light ``light``'s problem (``light`` -> ``single-light``;
    techniques without a per-light form are used as given)."""
    parsed = parse_technique_spec(spec, path)
    if parsed.entry.per_light is None:
        return parsed
    return parsed.entry.per_light(parsed.options, light)


# ------------------------------------------------------------------------------------------ seeds


def _differs_from_default(options: Options, name: str, value: Any) -> bool:
    """Is the JSON value of option ``name`` not its default (required options always count)?"""
    field = type(options).model_fields[name]
    if field.is_required():
        return True
    return value != to_jsonable_python(field.get_default(call_default_factory=True))


def seed_form(spec: Any) -> dict[str, Any]:
    """The flat pre-nesting form of a spec, for seeds and sample-group keys (module docstring).

    ``{type: light, selection: {type: trained, grid: 32}, point: spherical}`` ->
    ``{type: light, selection: trained, grid: 32, point: spherical}``: the type, every part by its
    name, and every option (of the spec and of its parts) that differs from its default, JSON values.
    A part option whose name is already taken is written ``<part>.<option>``.
    """
    parsed = spec if isinstance(spec, Spec) else parse_technique_spec(spec)
    form: dict[str, Any] = {parsed.key: parsed.name}
    nested: list[tuple[str, Spec[Any]]] = []
    dumped = parsed.options.model_dump(mode="json")
    for name in type(parsed.options).model_fields:
        value = getattr(parsed.options, name)
        if isinstance(value, Spec):
            form[name] = value.name
            nested.append((name, value))
        elif _differs_from_default(parsed.options, name, dumped[name]):
            form[name] = dumped[name]
    for part, value in nested:
        part_dumped = value.options.model_dump(mode="json")
        for name in type(value.options).model_fields:
            if isinstance(getattr(value.options, name), Spec):
                raise ValueError(f"{part}.{name}: seed_form supports one level of nested parts")
            if _differs_from_default(value.options, name, part_dumped[name]):
                form[name if name not in form else f"{part}.{name}"] = part_dumped[name]
    return form


def training_form(spec: Any) -> dict[str, Any]:
    """:func:`seed_form` with every light selection that shares another's training run named as
    that one (``nomax`` -> ``trained``): the key of the seed that builds (trains) the technique."""
    parsed = spec if isinstance(spec, Spec) else parse_technique_spec(spec)
    form = seed_form(parsed)
    for name in type(parsed.options).model_fields:
        value = getattr(parsed.options, name)
        if isinstance(value, Spec) and isinstance(value.entry, LightSelectionEntry) \
                and value.entry.shares_training_with is not None:
            form[name] = value.entry.shares_training_with
    return form
