"""Contract checks over every registered scene type (generated from SCENES: a new scene is tested
without editing this file), and the checks themselves catch broken scenes."""

from __future__ import annotations

from typing import Any

import pytest

from mislab.scenes.description import SceneDescription
from mislab.scenes.registry import SceneOptions, SceneType
from mislab.testing.scenes import check_scene_example, check_scene_type, scene_cases

pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.mark.parametrize("scene, example", scene_cases())
def test_every_registered_scene_example_meets_the_contract(scene, example):
    check_scene_example(scene, example)


def test_the_cases_cover_every_builtin_scene_and_example():
    cases = scene_cases()
    assert {name for name, _ in cases} >= {"staircase-1", "staircase-2", "dining-room", "veach-mis", "quad-over-floor"}
    assert ("staircase-2", 2) in cases


class _Options(SceneOptions):
    look_up: bool = False

    def count_lights(self) -> int:
        return 1

    def default_camera(self) -> dict[str, Any]:
        look_at = (0.0, 10.0, 0.0) if self.look_up else (0.0, 0.0, 0.0)
        return dict(position=(0.0, 1.0, 2.0), look_at=look_at, up=(0.0, 0.0, -1.0) if self.look_up else (0.0, 1.0, 0.0),
                    vertical_fov=40.0)


def _floor(options: _Options, lights: int = 1, radiance: float = 1.0) -> SceneDescription:
    scene = SceneDescription()
    floor = scene.material((0.5, 0.5, 0.5))
    scene.add_rectangle((-1, 0, -1), (0, 0, 2), (2, 0, 0), floor)
    for index in range(lights):
        scene.add_light((0.3 * index, 1.0, 0.0), (0, -1, 0), 0.2, 0.2, (radiance,) * 3)
    scene.camera = options.default_camera()
    return scene


def _entry(build, **options) -> SceneType:
    return SceneType(name="broken", options=_Options, build=build, summary="a test scene", examples=(options,))


def test_a_well_formed_unregistered_scene_passes():
    check_scene_type(_entry(_floor))


@pytest.mark.parametrize("build, options, message", [
    (lambda options: _floor(options, lights=2), {}, r"built 2 lights, count_lights\(\) says 1"),
    (lambda options: _floor(options, radiance=0.0), {}, "every light is black"),
    (lambda options: _floor(options, radiance=float("nan")), {}, r"radiance \(nan"),
    (_floor, {"look_up": True}, "the camera sees no shading point"),
    (lambda options: {"not": "a description"}, {}, "not a SceneDescription"),
])
def test_the_checks_catch_a_broken_scene(build, options, message):
    with pytest.raises(AssertionError, match=message):
        check_scene_type(_entry(build, **options))


def test_scene_types_must_declare_their_lights_and_camera():
    class Incomplete(SceneOptions):
        pass

    with pytest.raises(TypeError, match="must define count_lights"):
        SceneType(name="x", options=Incomplete, build=_floor, summary="")
