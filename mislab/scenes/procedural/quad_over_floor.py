"""One rectangular light over an unoccluded Lambertian floor: the scene with a closed-form answer
(:func:`mislab.scenes.closed_form.quad_over_floor_radiance`, Lambert's formula), for exact tests."""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from mislab.scenes.description import Light, SceneDescription, rotation_x
from mislab.scenes.registry import RGB, SCENES, ReferenceSettings, SceneOptions, SceneType

__all__ = ["QuadOverFloorOptions", "build_quad_over_floor"]


class QuadOverFloorOptions(SceneOptions):
    """One rectangular light over an unoccluded Lambertian floor (closed-form radiance, Lambert's formula).

    The light (light_width along x, light_depth along z) is centred at height light_height over the
    floor's origin, tilted by tilt degrees about the x axis; all of it must stay above the floor.
    """

    width: Annotated[int, Field(ge=1, le=4096)] = Field(96, description="image width, pixels")
    height: Annotated[int, Field(ge=1, le=4096)] = Field(72, description="image height, pixels")
    light_width: Annotated[float, Field(gt=0)] = Field(1.0, description="light extent along x, metres")
    light_depth: Annotated[float, Field(gt=0)] = Field(0.6, description="light extent along z (before the tilt), metres")
    light_height: Annotated[float, Field(gt=0)] = Field(1.0, description="height of the light's centre, metres")
    tilt: Annotated[float, Field(ge=-80, le=80)] = Field(0.0, description="rotation of the light about x, degrees")
    light_radiance: RGB = Field((5.0, 5.0, 5.0), description="RGB radiance of the light")
    floor_albedo: RGB = Field((0.7, 0.7, 0.7), description="RGB reflectance of the floor (each <= 1)")
    floor_size: Annotated[float, Field(gt=0)] = Field(6.0, description="side of the square floor, metres")

    def count_lights(self) -> int:
        return 1

    def default_camera(self) -> dict[str, Any]:
        return dict(position=(0.0, 2.4, 3.4), look_at=(0.0, 0.0, -0.2), up=(0.0, 1.0, 0.0), vertical_fov=60.0)

    @model_validator(mode="after")
    def _above_floor(self) -> "QuadOverFloorOptions":
        lowest = self.light_height - 0.5 * self.light_depth * abs(math.sin(math.radians(self.tilt)))
        if lowest <= 1e-3 * max(self.light_height, 1.0):
            raise ValueError(
                f"light_height: the tilted light reaches down to {lowest:.4g} m; it must stay above the floor"
            )
        if any(a > 1 for a in self.floor_albedo):
            raise ValueError("floor_albedo: components must be <= 1")
        return self


def build_quad_over_floor(options: QuadOverFloorOptions) -> SceneDescription:
    scene = SceneDescription()
    floor = scene.material(options.floor_albedo)
    half = options.floor_size / 2
    scene.add_rectangle((-half, 0, -half), (0, 0, 2 * half), (2 * half, 0, 0), floor)
    rotation = rotation_x(options.tilt)
    edge_u = np.array([options.light_width, 0.0, 0.0])
    edge_v = rotation @ np.array([0.0, 0.0, options.light_depth])  # edge_u x edge_v points down at tilt 0
    centre = np.array([0.0, options.light_height, 0.0])
    scene.lights.append(Light(centre - edge_u / 2 - edge_v / 2, edge_u, edge_v, tuple(options.light_radiance)))
    scene.camera = options.default_camera()
    return scene


SCENES.register(SceneType(
    name="quad-over-floor", options=QuadOverFloorOptions, build=build_quad_over_floor,
    summary="one rectangular light over an unoccluded Lambertian floor (closed-form radiance)",
    reference=ReferenceSettings(light_samples=256, batches=8),
    examples=({}, {"tilt": 35.0, "light_height": 0.8, "light_radiance": (1.0, 2.0, 3.0)}),
))
