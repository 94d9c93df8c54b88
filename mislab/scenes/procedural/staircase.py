"""The staircase scenes: ``staircase-1`` (paper Fig. 1, Staircase I: exactly two lights) and
``staircase-2`` (paper Figs. 6 and 10, Staircase II: 2..8 lights, several hidden under the stairs),
both in Table 1. One room, one builder, two scene types."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import Field

from mislab.scenes.description import SceneDescription
from mislab.scenes.registry import SCENES, ReferenceSettings, SceneOptions, SceneType

__all__ = ["STAIRCASE_CAMERA", "StaircaseOneOptions", "StaircaseTwoOptions", "build_staircase_one", "build_staircase_room",
           "build_staircase_two"]

# the camera of every staircase scene (staircase-1, staircase-2, staircase-many)
STAIRCASE_CAMERA = dict(position=(0.4, 1.6, 3.9), look_at=(0.0, 1.0, -1.5), up=(0.0, 1.0, 0.0), vertical_fov=62.0)

_LIGHT_SLOTS = [
    # (centre, emitting normal, tint): the first two are staircase-1's lights.
    ((1.2, 2.99, 0.6), (0, -1, 0), (1.0, 0.85, 0.65)),      # ceiling, warm
    ((-0.6, 0.7, -2.99), (0, 0, 1), (0.65, 0.8, 1.0)),      # back wall under the stairs, cool
    ((-2.99, 1.9, 0.8), (1, 0, 0), (1.0, 0.95, 0.85)),      # left wall
    ((1.3, 1.4, -2.99), (0, 0, 1), (0.9, 1.0, 0.8)),        # back wall under the upper stairs
    ((-1.4, 2.99, 2.2), (0, -1, 0), (1.0, 0.9, 0.8)),       # ceiling, front left
    ((2.99, 0.45, -0.6), (-1, 0, 0), (1.0, 0.75, 0.6)),     # right wall, low, behind the cabinet
    ((-1.8, 0.25, -2.99), (0, 0, 1), (0.8, 0.9, 1.0)),      # back wall, floor level, under the stairs
    ((2.2, 2.99, 2.4), (0, -1, 0), (0.95, 0.95, 1.0)),      # ceiling, front right
]
_POWER_FACTORS = (1.0, 0.6, 1.6, 0.8, 1.3, 0.5, 1.1, 0.9)


class StaircaseOneOptions(SceneOptions):
    """A floating-slab staircase along the back wall of a room, exactly two small area lights."""

    light_size: Annotated[float, Field(gt=0, le=1.0)] = Field(0.3, description="side of each square light, metres")
    light_radiance: Annotated[float, Field(gt=0)] = Field(30.0, description="radiance scale (times each light's tint)")

    def count_lights(self) -> int:
        return 2

    def default_camera(self) -> dict[str, Any]:
        return dict(STAIRCASE_CAMERA)


class StaircaseTwoOptions(SceneOptions):
    """The same staircase with ``light_count`` small lights (2..8), several hidden under the stairs."""

    light_count: Annotated[int, Field(ge=2, le=8)] = Field(6, description="number of lights (slots in a fixed order)")
    light_size: Annotated[float, Field(gt=0, le=1.0)] = Field(0.25, description="side of each square light, metres")
    light_radiance: Annotated[float, Field(gt=0)] = Field(30.0, description="radiance scale (times each light's "
                                                                           "tint and power factor)")

    def count_lights(self) -> int:
        return self.light_count

    def default_camera(self) -> dict[str, Any]:
        return dict(STAIRCASE_CAMERA)


def build_staircase_room(scene: SceneDescription) -> None:
    """The staircase room without its lights (walls, floor, ceiling, steps) added to ``scene``; shared by the
    staircase scenes and ``staircase-many``."""
    wall = scene.material((0.75, 0.72, 0.68))
    floor = scene.material((0.45, 0.38, 0.30))
    ceiling = scene.material((0.8, 0.8, 0.8))
    stair = scene.material((0.65, 0.55, 0.45))
    cabinet = scene.material((0.35, 0.45, 0.55))
    # Room x in [-3, 3], y in [0, 3], z in [-3, 4]; open towards the camera side (+z).
    scene.add_rectangle((-3, 0, -3), (0, 0, 7), (6, 0, 0), floor)
    scene.add_rectangle((-3, 3, -3), (6, 0, 0), (0, 0, 7), ceiling)
    scene.add_rectangle((-3, 0, -3), (6, 0, 0), (0, 3, 0), wall)
    scene.add_rectangle((-3, 0, -3), (0, 3, 0), (0, 0, 7), wall)
    scene.add_rectangle((3, 0, -3), (0, 0, 7), (0, 3, 0), wall)
    # Nine floating slab steps cantilevered from the back wall, rising from left to right.
    for step in range(9):
        x0 = -2.6 + 0.5 * step
        top = 0.3 * (step + 1)
        scene.add_box((x0, top - 0.06, -3.0), (x0 + 0.52, top, -1.9), stair)
    # A side stringer under the steps' front edge would hide the lights below; a low cabinet instead.
    scene.add_box((1.7, 0.0, -1.2), (2.6, 0.9, -0.3), cabinet)
    scene.add_box((-2.2, 0.0, 0.6), (-1.5, 0.5, 1.3), cabinet)


def _staircase(options: StaircaseOneOptions | StaircaseTwoOptions, light_count: int) -> SceneDescription:
    scene = SceneDescription()
    build_staircase_room(scene)
    rng = np.random.default_rng(options.seed)
    factors = np.asarray(_POWER_FACTORS[:light_count])
    if light_count > 2 and options.seed != 0:
        factors = rng.permutation(factors)
    for slot in range(light_count):
        center, normal, tint = _LIGHT_SLOTS[slot]
        radiance = np.asarray(tint) * options.light_radiance * factors[slot]
        scene.add_light(center, normal, options.light_size, options.light_size, radiance)
    scene.camera = options.default_camera()
    return scene


def build_staircase_one(options: StaircaseOneOptions) -> SceneDescription:
    return _staircase(options, 2)


def build_staircase_two(options: StaircaseTwoOptions) -> SceneDescription:
    return _staircase(options, options.light_count)


# Reference budgets: the reference standard error is <= 5% of the RMSE of a 40-samples-per-pixel
# balance render (measured by scripts/make_references.py).
SCENES.register(SceneType(
    name="staircase-1", options=StaircaseOneOptions, build=build_staircase_one,
    summary="floating-slab staircase in a room, two small area lights (paper Fig. 1, Table 1)",
    reference=ReferenceSettings(light_samples=256, batches=8),
    examples=({}, {"light_size": 0.1, "light_radiance": 80.0}),
))
SCENES.register(SceneType(
    name="staircase-2", options=StaircaseTwoOptions, build=build_staircase_two,
    summary="the staircase with 2..8 small lights, several hidden under the stairs (paper Figs. 6, 10)",
    reference=ReferenceSettings(light_samples=64, batches=8),
    examples=({}, {"light_count": 2}, {"light_count": 8, "seed": 3}),
))
