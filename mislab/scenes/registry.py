"""The scene registry: what a scene type is, and ``SCENES``, every scene type by name.

A scene type is ONE declaration beside its geometry code (see
:mod:`mislab.scenes.procedural.quad_over_floor` for a short one)::

    class MyRoomOptions(SceneOptions):
        \"\"\"One line for ``mislab list``.\"\"\"
        light_radiance: float = Field(10.0, gt=0, description="emitted radiance, W/(m^2 sr)")

        def count_lights(self) -> int:
            return 1

        def default_camera(self) -> dict:
            return dict(position=(0, 1.5, 4), look_at=(0, 1, 0), up=(0, 1, 0), vertical_fov=50.0)

    def build_my_room(options: MyRoomOptions) -> SceneDescription:
        ...

    SCENES.register(SceneType(name="my-room", options=MyRoomOptions, build=build_my_room,
                              summary="...", reference=ReferenceSettings(light_samples=64, batches=8),
                              examples=({}, {"light_radiance": 2.0})))

* ``options`` -- a :class:`SceneOptions` subclass: image size, seed and camera overrides (shared by
  every scene) plus the scene's own options (defaults, constraints, one line of help each). It
  answers without building any geometry what other config parts check before expensive work:
  :meth:`SceneOptions.count_lights` and :meth:`SceneOptions.default_camera`.
* ``build`` -- options -> :class:`mislab.scenes.description.SceneDescription` (triangles with
  materials, rectangular lights). It must make exactly ``count_lights()`` lights.
* ``reference`` -- the default :class:`ReferenceSettings` of the scene's reference images
  (:mod:`mislab.scenes.reference`).
* ``examples`` -- option sets the generated contract tests build (:mod:`mislab.testing.scenes`).

A config names a scene as ``{type: NAME, <its options>}``; :func:`mislab.scenes.config.parse_scene_config`
validates it against this registry (errors name ``scene.<key>`` and list the registered types).
The built-in scenes live in :mod:`mislab.scenes.procedural`; a plugin (:mod:`mislab.plugins`)
registers its own the same way. Units: metres, degrees, radiance W/(m^2 sr) per RGB channel.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import Field, model_validator

from mislab.registry import Entry, Options, Registry
from mislab.scenes.camera import PinholeCamera

if TYPE_CHECKING:  # annotations only (the description module needs trimesh)
    from mislab.scenes.description import SceneDescription

__all__ = ["SCENES", "SceneType", "SceneOptions", "CameraOverrides", "ReferenceSettings", "Vector3", "RGB"]

Vector3 = tuple[float, float, float]
"""A point or direction, metres."""
RGB = tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]]
"""Three non-negative channel values (albedo or radiance)."""


class CameraOverrides(Options):
    """Optional changes to a scene's default camera (unset keys keep the scene's value)."""

    position: Vector3 | None = Field(None, description="eye position, metres")
    look_at: Vector3 | None = Field(None, description="point the camera looks at, metres")
    up: Vector3 | None = Field(None, description="up direction (not parallel to the view)")
    vertical_fov: Annotated[float, Field(gt=0, lt=180)] | None = Field(None, description="vertical field of view, degrees")


class SceneOptions(Options):
    """Options every scene has: image size, seed, camera overrides. Subclasses add their own and
    define :meth:`count_lights` and :meth:`default_camera`."""

    width: Annotated[int, Field(ge=1, le=4096)] = Field(160, description="image width, pixels")
    height: Annotated[int, Field(ge=1, le=4096)] = Field(120, description="image height, pixels")
    seed: int = Field(0, description="seed of the scene's own random choices (e.g. light powers)")
    camera: CameraOverrides = Field(CameraOverrides(), description="changes to the default camera")

    def count_lights(self) -> int:
        """Number of area lights the scene will have (the builder's lights, known from the options)."""
        raise NotImplementedError(f"{type(self).__name__}.count_lights")

    def default_camera(self) -> dict[str, Any]:
        """The scene type's camera: position, look_at, up (3-tuples, metres), vertical_fov (degrees)."""
        raise NotImplementedError(f"{type(self).__name__}.default_camera")

    def camera_settings(self) -> dict[str, Any]:
        """Keyword arguments of :class:`mislab.scenes.camera.PinholeCamera`: the default camera with
        the ``camera`` overrides applied, plus the image size."""
        settings = dict(self.default_camera())
        for key, value in self.camera.model_dump().items():
            if value is not None:
                settings[key] = tuple(value) if isinstance(value, (list, tuple)) else value
        return dict(settings, width=self.width, height=self.height)

    @model_validator(mode="after")
    def _camera_frame(self) -> "SceneOptions":
        try:
            PinholeCamera(**self.camera_settings())
        except ValueError as error:  # message "up: ..." -> key 'camera.up'
            raise ValueError(f"camera.{error}") from None
        return self


@dataclasses.dataclass(frozen=True)
class ReferenceSettings:
    """Budget of the reference estimator (:mod:`mislab.scenes.reference`).

    light_samples: stratified area samples per light per batch (a perfect square);
    bsdf_samples: stratified lobe samples per light per batch at GLOSSY (Phong) points (a perfect
    square or 0; Lambertian points use light samples only, where cosine samples do not help);
    batches: independent replicas (>= 2, for the standard error) at Lambertian points;
    glossy_batches: replicas at glossy points (default = batches; more where variance concentrates);
    seed: torch generator seed."""

    light_samples: int = 64
    bsdf_samples: int = 0
    batches: int = 8
    seed: int = 12345
    glossy_batches: int | None = None

    def __post_init__(self) -> None:
        for name in ("light_samples", "bsdf_samples"):
            value = getattr(self, name)
            root = math.isqrt(max(value, 0))
            if value < 0 or root * root != value:
                raise ValueError(f"{name}: expected a perfect square >= 0 (stratified grid), got {value}")
        if self.light_samples == 0:
            raise ValueError("light_samples: must be positive")
        if self.batches < 2:
            raise ValueError(f"batches: expected >= 2 (for the standard error), got {self.batches}")
        if self.glossy_batches is not None and self.glossy_batches < 2:
            raise ValueError(f"glossy_batches: expected >= 2 (for the standard error), got {self.glossy_batches}")

    def as_dict(self) -> dict[str, int]:
        settings = dict(light_samples=self.light_samples, bsdf_samples=self.bsdf_samples, batches=self.batches,
                        seed=self.seed)
        if self.glossy_batches is not None:
            settings["glossy_batches"] = self.glossy_batches
        return settings

    def for_points(self, glossy: bool) -> "ReferenceSettings":
        """The settings used for the Lambertian (glossy=False) or the Phong (glossy=True) points."""
        if glossy:
            return ReferenceSettings(self.light_samples, self.bsdf_samples, self.glossy_batches or self.batches,
                                     self.seed)
        return ReferenceSettings(self.light_samples, 0, self.batches, self.seed)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneType(Entry):
    """A registered scene type (see the module docstring).

    options: its :class:`SceneOptions` subclass; build: options -> SceneDescription with exactly
    ``options.count_lights()`` lights; reference: default reference settings (sized so the reference
    standard error is small next to the errors the lab measures on the scene)."""

    options: type[SceneOptions]
    build: Callable[[Any], "SceneDescription"]
    reference: ReferenceSettings = ReferenceSettings()

    def __post_init__(self) -> None:
        if not (isinstance(self.options, type) and issubclass(self.options, SceneOptions)):
            raise TypeError(f"entry.options: a scene's options must subclass SceneOptions, got {self.options!r}")
        for method in ("count_lights", "default_camera"):
            if getattr(self.options, method) is getattr(SceneOptions, method):
                raise TypeError(f"entry.options: {self.options.__name__} must define {method}()")
        if not callable(self.build):
            raise TypeError(f"entry.build: expected a callable options -> SceneDescription, got {self.build!r}")
        if not isinstance(self.reference, ReferenceSettings):
            raise TypeError(f"entry.reference: expected ReferenceSettings, got {type(self.reference).__name__}")


SCENES: Registry[SceneType] = Registry("scene", key="type", entry_type=SceneType)
"""Every scene type by name. The built-ins register when :mod:`mislab.scenes.procedural` is imported
(:mod:`mislab.scenes.config` does that); plugins register their own."""
