"""The scene type ``plugin-box``: a box on a floor in front of a wall, one or two square lights.

Everything a scene type needs is here: the options model (defaults, constraints, one line of help
each, the light count and the default camera), the builder and the registration.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field

from mislab.scenes.description import SceneDescription
from mislab.scenes.registry import RGB, SCENES, ReferenceSettings, SceneOptions, SceneType


class PluginBoxOptions(SceneOptions):
    """A grey box on a floor in front of a wall, lit by one ceiling light (and optionally a wall light)."""

    width: Annotated[int, Field(ge=1, le=4096)] = Field(32, description="image width, pixels")
    height: Annotated[int, Field(ge=1, le=4096)] = Field(24, description="image height, pixels")
    light_count: Annotated[int, Field(ge=1, le=2)] = Field(1, description="1: ceiling light; 2: plus a wall light")
    light_size: Annotated[float, Field(gt=0, le=1.5)] = Field(0.5, description="side of each square light, metres")
    light_radiance: RGB = Field((8.0, 8.0, 8.0), description="RGB radiance of every light")
    box_height: Annotated[float, Field(gt=0, le=1.5)] = Field(0.6, description="height of the box, metres")

    def count_lights(self) -> int:
        return self.light_count

    def default_camera(self) -> dict[str, Any]:
        return dict(position=(0.0, 1.4, 3.2), look_at=(0.0, 0.4, 0.0), up=(0.0, 1.0, 0.0), vertical_fov=55.0)


def build_plugin_box(options: PluginBoxOptions) -> SceneDescription:
    scene = SceneDescription()
    floor = scene.material((0.7, 0.7, 0.7))
    wall = scene.material((0.6, 0.55, 0.5))
    box = scene.material((0.5, 0.5, 0.6), exponent=30.0)   # a glossy box: BSDF sampling matters
    scene.add_rectangle((-2, 0, -2), (0, 0, 4), (4, 0, 0), floor)
    scene.add_rectangle((-2, 0, -2), (4, 0, 0), (0, 2.5, 0), wall)
    half = 0.3
    scene.add_box((-half, 0.0, -half), (half, options.box_height, half), box)
    scene.add_light((0.0, 2.2, 0.0), (0, -1, 0), options.light_size, options.light_size, options.light_radiance)
    if options.light_count == 2:
        scene.add_light((1.2, 1.0, -1.99), (0, 0, 1), options.light_size, options.light_size, options.light_radiance)
    scene.camera = options.default_camera()
    return scene


SCENES.register(SceneType(
    name="plugin-box", options=PluginBoxOptions, build=build_plugin_box,
    summary="test plugin: a glossy box on a floor in front of a wall, one or two square lights",
    reference=ReferenceSettings(light_samples=16, bsdf_samples=4, batches=4),
    examples=({}, {"light_count": 2, "box_height": 1.2}),
))
