"""Scene configs (pydantic): which procedural scene, its size, its lights, its camera.

A scene config is a plain mapping with a ``type`` key, e.g.::

    {type: staircase-2, width: 160, height: 120, light_count: 6, light_size: 0.25,
     light_radiance: 40.0, seed: 3, camera: {vertical_fov: 50}}

:func:`parse_scene_config` validates it and raises :class:`mislab.config.ConfigError` naming the
failing key (``scene: key 'light_size': ...``). Lengths are metres, angles degrees, radiance
W/(m^2 sr) per RGB channel (the scale is arbitrary but consistent).

Every scene model also answers, without building any geometry, what other config parts need to
check before expensive work: :meth:`count_lights` (e.g. a ``single-light`` technique's index) and
:meth:`camera_settings` (the default camera of the scene type with the ``camera`` overrides
applied; validated here, so a zero or view-parallel ``up`` or ``position == look_at`` is a
``scene: key 'camera.up'`` error at config time).
"""

from __future__ import annotations

import hashlib
import json
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from mislab.config import ConfigError, validation_error

__all__ = [
    "CameraOverrides",
    "SceneConfig",
    "parse_scene_config",
    "scene_config_hash",
    "SCENE_TYPES",
]

Vector3 = tuple[float, float, float]
RGB = tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]]


class CameraOverrides(BaseModel):
    """Optional changes to a scene's default camera."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN/inf numbers: error naming the key
    position: Vector3 | None = None
    look_at: Vector3 | None = None
    up: Vector3 | None = None
    vertical_fov: Annotated[float, Field(gt=0, lt=180)] | None = None


class _SceneBase(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN/inf numbers: error naming the key
    width: Annotated[int, Field(ge=1, le=4096)] = 160
    height: Annotated[int, Field(ge=1, le=4096)] = 120
    seed: int = 0
    camera: CameraOverrides = CameraOverrides()

    def count_lights(self) -> int:
        """Number of area lights the scene will have (the builder's lights, known from the config)."""
        raise NotImplementedError

    def default_camera(self) -> dict[str, Any]:
        """The scene type's camera: position, look_at, up (3-tuples, metres), vertical_fov (degrees)."""
        raise NotImplementedError

    def camera_settings(self) -> dict[str, Any]:
        """Keyword arguments of :class:`mislab.scenes.camera.PinholeCamera`: the default camera with
        the ``camera`` overrides applied, plus the image size."""
        settings = dict(self.default_camera())
        for key, value in self.camera.model_dump().items():
            if value is not None:
                settings[key] = tuple(value) if isinstance(value, (list, tuple)) else value
        return dict(settings, width=self.width, height=self.height)

    @model_validator(mode="after")
    def _camera_frame(self) -> "_SceneBase":
        from mislab.scenes.camera import PinholeCamera

        try:
            PinholeCamera(**self.camera_settings())
        except ValueError as error:  # message "up: ..." -> key 'camera.up'
            raise ValueError(f"camera.{error}") from None
        return self


_STAIRCASE_CAMERA = dict(position=(0.4, 1.6, 3.9), look_at=(0.0, 1.0, -1.5), up=(0.0, 1.0, 0.0), vertical_fov=62.0)


class StaircaseOneConfig(_SceneBase):
    """A floating-slab staircase along the back wall of a room, exactly two small area lights."""

    type: Literal["staircase-1"]
    light_size: Annotated[float, Field(gt=0, le=1.0)] = 0.3
    light_radiance: Annotated[float, Field(gt=0)] = 30.0

    def count_lights(self) -> int:
        return 2

    def default_camera(self) -> dict[str, Any]:
        return dict(_STAIRCASE_CAMERA)


class StaircaseTwoConfig(_SceneBase):
    """The same staircase with ``light_count`` small lights (2..8), several hidden under the stairs."""

    type: Literal["staircase-2"]
    light_count: Annotated[int, Field(ge=2, le=8)] = 6
    light_size: Annotated[float, Field(gt=0, le=1.0)] = 0.25
    light_radiance: Annotated[float, Field(gt=0)] = 30.0

    def count_lights(self) -> int:
        return self.light_count

    def default_camera(self) -> dict[str, Any]:
        return dict(_STAIRCASE_CAMERA)


class DiningRoomConfig(_SceneBase):
    """Table, four chairs and walls under one large rectangular ceiling light."""

    type: Literal["dining-room"]
    light_width: Annotated[float, Field(gt=0, le=3.0)] = 1.4
    light_depth: Annotated[float, Field(gt=0, le=3.0)] = 0.9
    light_height: Annotated[float, Field(gt=1.2, le=2.9)] = 2.3
    light_radiance: Annotated[float, Field(gt=0)] = 4.0

    def count_lights(self) -> int:
        return 1

    def default_camera(self) -> dict[str, Any]:
        return dict(position=(0.9, 1.75, 2.8), look_at=(-0.1, 0.6, -0.6), up=(0.0, 1.0, 0.0), vertical_fov=58.0)


class VeachMisConfig(_SceneBase):
    """Veach's MIS scene: four plates of increasing glossiness, four lights of increasing size."""

    type: Literal["veach-mis"]
    exponents: tuple[Annotated[float, Field(gt=0)], ...] = (20.0, 100.0, 500.0, 5000.0)
    light_sizes: tuple[Annotated[float, Field(gt=0, le=2.0)], ...] = (0.05, 0.15, 0.45, 1.2)
    light_power: Annotated[float, Field(gt=0)] = 1.5
    plate_albedo: RGB = (0.6, 0.6, 0.6)

    def count_lights(self) -> int:
        return len(self.light_sizes)

    def default_camera(self) -> dict[str, Any]:
        # the plates are tilted towards THIS position (builders.build_veach_mis), whatever camera renders
        return dict(position=(0.0, 2.2, 7.5), look_at=(0.0, 1.1, 0.0), up=(0.0, 1.0, 0.0), vertical_fov=38.0)

    @model_validator(mode="after")
    def _four(self) -> "VeachMisConfig":
        if len(self.exponents) != 4:
            raise ValueError(f"exponents: expected 4 Phong exponents (one per plate), got {len(self.exponents)}")
        if len(self.light_sizes) != 4:
            raise ValueError(f"light_sizes: expected 4 light side lengths, got {len(self.light_sizes)}")
        return self


class QuadOverFloorConfig(_SceneBase):
    """One rectangular light over an unoccluded Lambertian floor (closed-form radiance, Lambert's formula).

    The light (light_width along x, light_depth along z) is centred at height light_height over the
    floor's origin, tilted by tilt degrees about the x axis; all of it must stay above the floor.
    """

    type: Literal["quad-over-floor"]
    width: Annotated[int, Field(ge=1, le=4096)] = 96
    height: Annotated[int, Field(ge=1, le=4096)] = 72
    light_width: Annotated[float, Field(gt=0)] = 1.0
    light_depth: Annotated[float, Field(gt=0)] = 0.6
    light_height: Annotated[float, Field(gt=0)] = 1.0
    tilt: Annotated[float, Field(ge=-80, le=80)] = 0.0
    light_radiance: RGB = (5.0, 5.0, 5.0)
    floor_albedo: RGB = (0.7, 0.7, 0.7)
    floor_size: Annotated[float, Field(gt=0)] = 6.0

    def count_lights(self) -> int:
        return 1

    def default_camera(self) -> dict[str, Any]:
        return dict(position=(0.0, 2.4, 3.4), look_at=(0.0, 0.0, -0.2), up=(0.0, 1.0, 0.0), vertical_fov=60.0)

    @model_validator(mode="after")
    def _above_floor(self) -> "QuadOverFloorConfig":
        import math

        lowest = self.light_height - 0.5 * self.light_depth * abs(math.sin(math.radians(self.tilt)))
        if lowest <= 1e-3 * max(self.light_height, 1.0):
            raise ValueError(
                f"light_height: the tilted light reaches down to {lowest:.4g} m; it must stay above the floor"
            )
        if any(a > 1 for a in self.floor_albedo):
            raise ValueError("floor_albedo: components must be <= 1")
        return self


SceneConfig = Annotated[
    Union[StaircaseOneConfig, StaircaseTwoConfig, DiningRoomConfig, VeachMisConfig, QuadOverFloorConfig],
    Field(discriminator="type"),
]
SCENE_TYPES = ("staircase-1", "staircase-2", "dining-room", "veach-mis", "quad-over-floor")
_ADAPTER = TypeAdapter(SceneConfig)


def parse_scene_config(config: dict[str, Any] | BaseModel, source: str = "scene") -> BaseModel:
    """Validate a scene mapping; ConfigError naming the key on bad input (e.g. ``scene: key 'width'``)."""
    if isinstance(config, BaseModel):
        return config
    if not isinstance(config, dict):
        raise ConfigError(f"{source}: expected a mapping with a 'type' key, got {type(config).__name__}")
    if "type" not in config:
        raise ConfigError(f"{source}: key 'type': missing; one of {', '.join(SCENE_TYPES)}")
    if config["type"] not in SCENE_TYPES:
        raise ConfigError(f"{source}: key 'type': unknown scene {config['type']!r}; one of {', '.join(SCENE_TYPES)}")
    try:
        return _ADAPTER.validate_python(config)
    except ValidationError as error:
        raise _strip_tag(validation_error(error, source), config["type"]) from None


def _strip_tag(error: ConfigError, tag: str) -> ConfigError:
    # pydantic prefixes discriminated-union locations with the tag ("staircase-1.width"); drop it.
    # (Cross-field validators name their field first, "camera.up: ...": validation_error appends it.)
    text = str(error).replace(f"key '{tag}.", "key '").replace(f"key '{tag}'", "key '(top level)'")
    return ConfigError(text)


def scene_config_hash(config: dict[str, Any] | BaseModel) -> str:
    """Stable 16-hex-digit hash of the validated config (defaults filled in)."""
    model = parse_scene_config(config)
    text = json.dumps(model.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
