"""Veach's MIS scene (Veach and Guibas 1995; paper Fig. 9, Table 1): four plates of increasing
glossiness under four lights of increasing size and equal power."""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from mislab.scenes.description import SceneDescription, rotation_x
from mislab.scenes.registry import RGB, SCENES, ReferenceSettings, SceneOptions, SceneType

__all__ = ["VeachMisOptions", "build_veach_mis"]


class VeachMisOptions(SceneOptions):
    """Veach's MIS scene: four plates of increasing glossiness, four lights of increasing size."""

    exponents: tuple[Annotated[float, Field(gt=0)], ...] = Field(
        (20.0, 100.0, 500.0, 5000.0), description="Phong exponent of each plate, front (roughest) to back")
    light_sizes: tuple[Annotated[float, Field(gt=0, le=2.0)], ...] = Field(
        (0.05, 0.15, 0.45, 1.2), description="side of each square light, metres, left to right")
    light_power: Annotated[float, Field(gt=0)] = Field(
        1.5, description="radiance x area of every light (equal power, as in Veach's figure)")
    plate_albedo: RGB = Field((0.6, 0.6, 0.6), description="RGB reflectance of the plates")

    def count_lights(self) -> int:
        return len(self.light_sizes)

    def default_camera(self) -> dict[str, Any]:
        # the plates are tilted towards THIS position (build_veach_mis), whatever camera renders
        return dict(position=(0.0, 2.2, 7.5), look_at=(0.0, 1.1, 0.0), up=(0.0, 1.0, 0.0), vertical_fov=38.0)

    @model_validator(mode="after")
    def _four(self) -> "VeachMisOptions":
        if len(self.exponents) != 4:
            raise ValueError(f"exponents: expected 4 Phong exponents (one per plate), got {len(self.exponents)}")
        if len(self.light_sizes) != 4:
            raise ValueError(f"light_sizes: expected 4 light side lengths, got {len(self.light_sizes)}")
        return self


def build_veach_mis(options: VeachMisOptions) -> SceneDescription:
    scene = SceneDescription()
    floor = scene.material((0.25, 0.25, 0.25))
    wall = scene.material((0.3, 0.3, 0.32))
    scene.add_rectangle((-8, 0, -6), (0, 0, 14), (16, 0, 0), floor)
    scene.add_rectangle((-8, 0, -6), (16, 0, 0), (0, 8, 0), wall)
    camera_position = np.array(options.default_camera()["position"], dtype=float)  # the default, not an override
    light_row = np.array([0.0, 3.2, -2.5])
    # Plates front (roughest) to back (smoothest) like steps; each tilted so the camera sees the
    # light row in its mirror direction (normal = half vector of the directions to camera and lights).
    plate_centres = [np.array([0.0, 0.35 + 0.3 * i, 1.9 - 0.85 * i]) for i in range(4)]
    for centre, exponent in zip(plate_centres, options.exponents):
        to_camera = camera_position - centre
        to_lights = light_row - centre
        half = to_camera / np.linalg.norm(to_camera) + to_lights / np.linalg.norm(to_lights)
        half /= np.linalg.norm(half)
        tilt = math.degrees(math.atan2(half[2], half[1]))  # rotation about x taking +y to `half`
        material = scene.material(options.plate_albedo, exponent)
        scene.add_box(centre - np.array([3.6, 0.012, 0.32]), centre + np.array([3.6, 0.012, 0.32]), material,
                      rotation=rotation_x(tilt), pivot=centre)
    tints = [(1.0, 0.6, 0.5), (0.9, 0.9, 0.55), (0.55, 0.9, 0.6), (0.55, 0.65, 1.0)]
    target = np.mean(plate_centres, axis=0)
    for i, (size, tint) in enumerate(zip(options.light_sizes, tints)):
        centre = light_row + np.array([-3.0 + 2.0 * i, 0.0, 0.0])
        # Equal power: radiance inversely proportional to area, as in Veach's figure.
        radiance = np.asarray(tint) * options.light_power / (size * size)
        scene.add_light(centre, target - centre, size, size, radiance)
    scene.camera = options.default_camera()
    return scene


SCENES.register(SceneType(
    name="veach-mis", options=VeachMisOptions, build=build_veach_mis,
    summary="Veach's MIS scene: four plates of increasing glossiness, four lights of increasing size (paper Fig. 9)",
    reference=ReferenceSettings(light_samples=64, bsdf_samples=64, batches=8, glossy_batches=32),
    examples=({}, {"exponents": (5.0, 50.0, 200.0, 20000.0), "light_sizes": (0.1, 0.2, 0.3, 0.4)}),
))
