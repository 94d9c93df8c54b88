"""The dining-room scene (paper Fig. 8, Table 1): table, four chairs and walls under one large
rectangular ceiling light."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import Field

from mislab.scenes.description import SceneDescription, rotation_x, rotation_y
from mislab.scenes.registry import SCENES, ReferenceSettings, SceneOptions, SceneType

__all__ = ["DiningRoomOptions", "build_dining_room"]


class DiningRoomOptions(SceneOptions):
    """Table, four chairs and walls under one large rectangular ceiling light."""

    light_width: Annotated[float, Field(gt=0, le=3.0)] = Field(1.4, description="light extent along x, metres")
    light_depth: Annotated[float, Field(gt=0, le=3.0)] = Field(0.9, description="light extent along z, metres")
    light_height: Annotated[float, Field(gt=1.2, le=2.9)] = Field(2.3, description="height of the light over the "
                                                                                  "floor, metres")
    light_radiance: Annotated[float, Field(gt=0)] = Field(4.0, description="radiance of the (warm white) light")

    def count_lights(self) -> int:
        return 1

    def default_camera(self) -> dict[str, Any]:
        return dict(position=(0.9, 1.75, 2.8), look_at=(-0.1, 0.6, -0.6), up=(0.0, 1.0, 0.0), vertical_fov=58.0)


def _chair(scene: SceneDescription, center_x: float, center_z: float, facing: float, material: int) -> None:
    """A chair whose seat is centred at (center_x, 0.46, center_z), backrest on the side away
    from the table; facing = +1 (faces +z) or -1 (faces -z)."""
    half = 0.22
    for dx in (-half + 0.02, half - 0.02):
        for dz in (-half + 0.02, half - 0.02):
            scene.add_box((center_x + dx - 0.02, 0.0, center_z + dz - 0.02),
                          (center_x + dx + 0.02, 0.44, center_z + dz + 0.02), material)
    scene.add_box((center_x - half, 0.44, center_z - half), (center_x + half, 0.48, center_z + half), material)
    back_z = center_z - facing * (half - 0.02)
    # Backrest tilted 12 degrees away from the table (not parallel to the light).
    tilt = rotation_x(-12.0 * facing)
    scene.add_box((center_x - half, 0.48, back_z - 0.02), (center_x + half, 1.0, back_z + 0.02), material,
                  rotation=tilt, pivot=(center_x, 0.48, back_z))


def build_dining_room(options: DiningRoomOptions) -> SceneDescription:
    scene = SceneDescription()
    wall = scene.material((0.78, 0.74, 0.66))
    side_wall = scene.material((0.55, 0.65, 0.6))
    floor = scene.material((0.42, 0.3, 0.2))
    ceiling = scene.material((0.85, 0.85, 0.85))
    table = scene.material((0.5, 0.33, 0.2))
    chair = scene.material((0.6, 0.25, 0.18))
    # Room x in [-2.5, 2.5], y in [0, 2.6], z in [-2.5, 3].
    scene.add_rectangle((-2.5, 0, -2.5), (0, 0, 5.5), (5, 0, 0), floor)
    scene.add_rectangle((-2.5, 2.6, -2.5), (5, 0, 0), (0, 0, 5.5), ceiling)
    scene.add_rectangle((-2.5, 0, -2.5), (5, 0, 0), (0, 2.6, 0), wall)
    scene.add_rectangle((-2.5, 0, -2.5), (0, 2.6, 0), (0, 0, 5.5), side_wall)
    scene.add_rectangle((2.5, 0, -2.5), (0, 0, 5.5), (0, 2.6, 0), side_wall)
    # Table 1.8 x 0.95 at 0.75 m, legs 6 cm square.
    scene.add_box((-0.9, 0.72, -0.95), (0.9, 0.77, 0.0), table)
    for x in (-0.84, 0.78):
        for z in (-0.89, -0.12):
            scene.add_box((x, 0.0, z), (x + 0.06, 0.72, z + 0.06), table)
    # Four chairs, two per long side; one turned a little.
    _chair(scene, -0.45, -1.35, +1, chair)
    _chair(scene, 0.45, -1.35, +1, chair)
    _chair(scene, -0.45, 0.42, -1, chair)
    _chair(scene, 0.5, 0.42, -1, chair)
    # A sideboard against the left wall with a sloped top board (not parallel to the light).
    scene.add_box((-2.5, 0.0, -1.6), (-2.05, 0.9, -0.2), table)
    scene.add_box((-2.45, 0.9, -1.5), (-2.3, 1.4, -0.3), wall, rotation=rotation_y(0) @ np.eye(3))
    scene.add_light((0.0, options.light_height, -0.475), (0, -1, 0), options.light_width, options.light_depth,
                    (options.light_radiance, 0.93 * options.light_radiance, 0.82 * options.light_radiance),
                    up_hint=(0, 0, -1))
    scene.camera = options.default_camera()
    return scene


SCENES.register(SceneType(
    name="dining-room", options=DiningRoomOptions, build=build_dining_room,
    summary="table, four chairs and walls under one large rectangular ceiling light (paper Fig. 8)",
    reference=ReferenceSettings(light_samples=256, batches=8),
    examples=({}, {"light_width": 0.4, "light_depth": 0.3, "light_height": 2.8}),
))
