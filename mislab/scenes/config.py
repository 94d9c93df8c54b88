"""Scene configs: which registered scene type, its size, its lights, its camera.

A scene config is a plain mapping with a ``type`` key (or just the type's name), e.g.::

    {type: staircase-2, width: 160, height: 120, light_count: 6, light_size: 0.25,
     light_radiance: 40.0, seed: 3, camera: {vertical_fov: 50}}

:func:`parse_scene_config` validates it against :data:`mislab.scenes.registry.SCENES` into a
:class:`SceneConfig` and raises :class:`mislab.config.ConfigError` naming the full key path
(``config: key 'scene.light_size': ...``, an unknown type lists the registered ones). The options of
every scene type are listed by ``mislab list scenes``. Lengths are metres, angles degrees, radiance
W/(m^2 sr) per RGB channel (the scale is arbitrary but consistent).

A :class:`SceneConfig` also answers, without building any geometry, what other config parts need to
check before expensive work: :meth:`SceneConfig.count_lights` (e.g. a ``single-light`` technique's
index) and :meth:`SceneConfig.camera_settings` (the default camera of the scene type with the
``camera`` overrides applied; validated here, so a zero or view-parallel ``up`` or
``position == look_at`` is a ``scene.camera.up`` error at config time).

Importing this module registers the built-in scenes (:mod:`mislab.scenes.procedural`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import AfterValidator, ValidationError

import mislab.scenes.procedural  # noqa: F401  (registers the built-in scene types)
from mislab.config import validation_error
from mislab.plugins import load_entry_point_plugins
from mislab.registry import Spec
from mislab.scenes.registry import SCENES, CameraOverrides, SceneOptions, SceneType

__all__ = ["SceneConfig", "SceneField", "parse_scene_config", "scene_config_hash", "SCENES", "SceneOptions",
           "SceneType", "CameraOverrides", "SCENE_TYPES"]


@dataclasses.dataclass(frozen=True)
class SceneConfig(Spec[SceneType]):
    """A validated scene config: the registered :class:`~mislab.scenes.registry.SceneType` (``entry``)
    and its options instance (``options``). ``dump()`` is the plain mapping with every option
    (``{type: NAME, ...}``; it keys the reference cache and seeds, see :func:`scene_config_hash`)."""

    @classmethod
    def of(cls, spec: Spec[SceneType]) -> "SceneConfig":
        """The SceneConfig of a validated scene spec (``SCENES.parse(...)``)."""
        return spec if isinstance(spec, cls) else cls(spec.entry, spec.options, spec.key)

    @property
    def type(self) -> str:
        """The scene type's registered name."""
        return self.entry.name

    def count_lights(self) -> int:
        """Number of area lights the scene will have (known without building it)."""
        return self.options.count_lights()

    def camera_settings(self) -> dict[str, Any]:
        """Keyword arguments of :class:`mislab.scenes.camera.PinholeCamera` (default camera, overrides, size)."""
        return self.options.camera_settings()

    def __reduce__(self):  # picklable by name: the unpickling process re-imports the registering module
        return (_scene_config_from, (self.entry.origin, self.dump()))


def _scene_config_from(module: str, dumped: dict[str, Any]) -> SceneConfig:
    importlib.import_module(module)
    return parse_scene_config(dumped)


def parse_scene_config(config: Mapping[str, Any] | str | Spec, path: str = "scene",
                       source: str = "config") -> SceneConfig:
    """Validate a scene config (a mapping with a ``type`` key, a bare type name, or a validated spec).

    path: where the scene block sits in the whole config (errors name ``<path>.<key>``);
    source: the first word of error messages. A type that no registered scene has makes mislab
    load the ``mislab.plugins`` entry points once (:mod:`mislab.plugins`) before it is an error.
    Raises :class:`mislab.config.ConfigError` naming the key path and listing the registered types.
    """
    name = config.get("type") if isinstance(config, Mapping) else config if isinstance(config, str) else None
    if isinstance(name, str) and name not in SCENES:
        load_entry_point_plugins()   # an installed plugin may register it
    try:
        return SceneConfig.of(SCENES.validate(config))
    except ValidationError as error:
        raise validation_error(error, source, prefix=path) from None


def scene_config_hash(config: Mapping[str, Any] | str | Spec) -> str:
    """Stable 16-hex-digit hash of the validated config (defaults filled in, keys sorted).

    It names reference cache entries (:func:`mislab.scenes.reference.entry_name`): the form is
    ``sha256(json.dumps({type: NAME, **options}, sort_keys=True))`` and must not change, or every
    cached reference is rendered again."""
    text = json.dumps(parse_scene_config(config).dump(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


SceneField = Annotated[SCENES.field(), AfterValidator(SceneConfig.of)]
"""A pydantic field type for a scene block: ``scene: SceneField`` validates ``{type: NAME, ...}``
into a :class:`SceneConfig` (error locations ``scene.<key>``; plugins registered later are found)."""


def __getattr__(name: str):
    if name == "SCENE_TYPES":   # kept for callers of the old constant: the registered names, plugins included
        return SCENES.names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
