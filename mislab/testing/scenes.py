"""Contract checks for scene types, generated from the scene registry and public for plugin authors.

One call checks a scene type you wrote (every example of its entry, on a tiny image)::

    from mislab.testing.scenes import check_scene_type
    check_scene_type("my-room")                 # raises AssertionError naming what is wrong

and ``tests/test_scene_contracts.py`` runs the same checks over every registered scene type
(:func:`scene_cases`), so a scene added to :data:`mislab.scenes.registry.SCENES` is tested without
editing any test file. For each example (the entry's option sets, on a ``width`` x ``height`` image):

1. the options validate; a registered scene's config round-trips (``parse(dump) == dump``, the same
   :func:`~mislab.scenes.config.scene_config_hash`, pickling), and an option it does not have is a
   ConfigError naming ``scene.<option>`` and listing its options;
2. the builder returns a :class:`~mislab.scenes.description.SceneDescription` with exactly
   ``count_lights()`` (>= 1) emitters (rectangles, or triangles with emissive meshes), finite triangles, material indices in range, albedos in [0, 1],
   exponents >= 0, lights of positive area with finite radiance >= 0, not all black;
3. the camera sees shading points (some primary ray hits a non-emitting surface);
4. the entry's default reference settings validate;
5. a tiny reference render (:func:`mislab.scenes.reference.render_reference`, 4 light samples, 4
   lobe samples where the default uses lobe samples, 2 batches) is finite, with radiance and
   standard errors >= 0 everywhere.
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from mislab.config import ConfigError
from mislab.scenes.camera import PinholeCamera
from mislab.scenes.config import SCENES, SceneConfig, parse_scene_config, scene_config_hash
from mislab.scenes.description import Light, SceneDescription
from mislab.scenes.reference import render_reference
from mislab.scenes.registry import ReferenceSettings, SceneType
from mislab.scenes.scene import Scene

__all__ = ["scene_cases", "check_scene_type", "check_scene_example", "TINY_WIDTH", "TINY_HEIGHT"]

TINY_WIDTH, TINY_HEIGHT = 8, 6
"""Image size of the checks (an example's own width/height is replaced: the checks must stay fast)."""

_NOT_AN_OPTION = "not_an_option_of_this_scene"


def scene_cases() -> list[tuple[str, int]]:
    """``(scene type, example index)`` for every example of every registered scene type (for
    ``pytest.mark.parametrize``)."""
    return [(entry.name, index) for entry in SCENES for index in range(len(entry.examples))]


def _entry(scene: str | SceneType) -> SceneType:
    return SCENES.entry(scene) if isinstance(scene, str) else scene


def check_scene_type(scene: str | SceneType, width: int = TINY_WIDTH, height: int = TINY_HEIGHT) -> None:
    """Run :func:`check_scene_example` on every example of a scene type (a registered name, or a
    :class:`SceneType` not registered yet: then the registry round-trip checks are skipped)."""
    entry = _entry(scene)
    if not entry.examples:
        raise AssertionError(f"scene {entry.name!r}: no examples (give the entry at least one option set, e.g. {{}})")
    for index in range(len(entry.examples)):
        check_scene_example(entry, index, width=width, height=height)


def check_scene_example(scene: str | SceneType, example: int | Mapping[str, Any] = 0, width: int = TINY_WIDTH,
                        height: int = TINY_HEIGHT) -> None:
    """The checks of the module docstring for one example (an index into the entry's examples, or an
    option mapping). Raises AssertionError whose message names the scene, the example and the check."""
    entry = _entry(scene)
    options_given = dict(entry.examples[example] if isinstance(example, int) else example)
    label = f"scene {entry.name!r} example {options_given}"
    raw = {**options_given, "width": width, "height": height}
    config = _validated(entry, raw, label)
    description = _built(entry, config, label)
    scene_object = Scene(description, PinholeCamera(**config.camera_settings()),
                         config=config if _registered(entry) else None, workers=1)
    try:
        hits = scene_object.shading_points(torch.float64)
        if not bool(hits.shading_mask.any()):
            raise AssertionError(f"{label}: the camera sees no shading point at {width}x{height} "
                                 "(check default_camera() and the geometry)")
        try:
            default = ReferenceSettings(**entry.reference.as_dict())
        except ValueError as error:
            raise AssertionError(f"{label}: default reference settings do not validate: {error}") from None
        tiny = ReferenceSettings(light_samples=4, bsdf_samples=4 if default.bsdf_samples else 0, batches=2,
                                 seed=default.seed)
        reference = render_reference(scene_object, tiny)
    finally:
        scene_object.close()
    image, error = reference.image.numpy(), reference.standard_error.numpy()
    for name, values in (("radiance", image), ("standard error", error)):
        if not np.isfinite(values).all():
            raise AssertionError(f"{label}: tiny reference render: {int((~np.isfinite(values)).sum())} non-finite "
                                 f"{name} values")
        if (values < 0).any():
            raise AssertionError(f"{label}: tiny reference render: negative {name} (min {values.min():.3g})")


def _registered(entry: SceneType) -> bool:
    return entry.name in SCENES and SCENES.entry(entry.name) is entry


def _validated(entry: SceneType, raw: dict[str, Any], label: str) -> SceneConfig:
    if not _registered(entry):
        try:
            options = entry.options.model_validate(raw)
        except Exception as error:  # noqa: BLE001 -- report any validation failure of the example
            raise AssertionError(f"{label}: does not validate: {error}") from None
        return SceneConfig(entry, options)
    try:
        config = parse_scene_config({"type": entry.name, **raw})
    except ConfigError as error:
        raise AssertionError(f"{label}: does not validate: {error}") from None
    dumped = config.dump()
    again = parse_scene_config(dumped)
    if again.dump() != dumped or scene_config_hash(dumped) != scene_config_hash(config):
        raise AssertionError(f"{label}: parse(dump) changes the config (hash {scene_config_hash(config)} -> "
                             f"{scene_config_hash(dumped)}); defaults must survive a round trip")
    if pickle.loads(pickle.dumps(config)) != config:
        raise AssertionError(f"{label}: the config does not survive pickling")
    try:
        parse_scene_config({"type": entry.name, _NOT_AN_OPTION: 1})
    except ConfigError as error:
        if f"scene.{_NOT_AN_OPTION}" not in str(error) or "width" not in str(error):
            raise AssertionError(f"{label}: an unknown option's error does not name it and list the options: "
                                 f"{error}") from None
    else:
        raise AssertionError(f"{label}: an unknown option {_NOT_AN_OPTION!r} was accepted")
    return config


def _built(entry: SceneType, config: SceneConfig, label: str) -> SceneDescription:
    description = entry.build(config.options)
    if not isinstance(description, SceneDescription):
        raise AssertionError(f"{label}: build returned {type(description).__name__}, not a SceneDescription")
    lights, expected = description.emitter_count(), config.count_lights()
    if lights != expected or lights < 1:
        raise AssertionError(f"{label}: built {lights} lights, count_lights() says {expected} (must agree, >= 1)")
    if not description.triangles:
        raise AssertionError(f"{label}: no surface triangles")
    triangles = np.concatenate(description.triangles)
    materials = np.concatenate(description.material_index)
    if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or not np.isfinite(triangles).all():
        raise AssertionError(f"{label}: triangles must be finite [T, 3, 3], got shape {triangles.shape}")
    if materials.shape != (len(triangles),) or materials.min() < 0 or materials.max() >= len(description.materials):
        raise AssertionError(f"{label}: material indices must be [T] in [0, {len(description.materials)})")
    for index, material in enumerate(description.materials):
        if not all(0 <= a <= 1 for a in material.albedo) or not (material.exponent >= 0):
            raise AssertionError(f"{label}: material {index} has albedo {material.albedo} (each in [0, 1]) and "
                                 f"exponent {material.exponent} (>= 0)")
    bright = False
    for index, light in enumerate(description.lights):
        area = float(np.linalg.norm(np.cross(light.edge_u, light.edge_v)))
        radiance = np.asarray(light.radiance, dtype=float)
        if not (math.isfinite(area) and area > 0):
            raise AssertionError(f"{label}: light {index} has area {area} (must be > 0)")
        if radiance.shape != (3,) or not np.isfinite(radiance).all() or (radiance < 0).any():
            raise AssertionError(f"{label}: light {index} radiance {light.radiance} (3 finite values >= 0)")
        bright = bright or bool((radiance > 0).any())
    for index, mesh in enumerate(description.emissive):  # emissive triangle meshes
        triangles = np.asarray(mesh.triangles, dtype=float)
        area = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)
        radiance = np.asarray(mesh.radiance, dtype=float)
        if not (np.isfinite(area).all() and (area > 0).all()):
            raise AssertionError(f"{label}: emissive mesh {index} has triangles of area <= 0")
        if radiance.shape != (3,) or not np.isfinite(radiance).all() or (radiance < 0).any():
            raise AssertionError(f"{label}: emissive mesh {index} radiance {mesh.radiance} (3 finite values >= 0)")
        bright = bright or bool((radiance > 0).any())
    if not bright:
        raise AssertionError(f"{label}: every light is black")
    return description


def many_emitters_scene(grid: int, stacked: int = 0, width: int = 24, height: int = 18) -> Scene:
    """A floor under ``grid`` x ``grid`` small rectangular lights at height 2 (metres) and ``stacked`` lights
    stacked above each other over the floor's centre (a vertical ray crosses all of them), all emitting
    downwards: ``grid**2 + stacked`` emitters, for many-emitter tests and benchmarks (one ray worker)."""
    description = SceneDescription()
    floor = description.material((0.7, 0.7, 0.7))
    description.add_rectangle((-3, 0, -3), (0, 0, 6), (6, 0, 0), floor)
    size = 4.0 / grid
    for i in range(grid):
        for j in range(grid):
            corner = np.array([-2 + (i + 0.25) * size, 2.0, -2 + (j + 0.25) * size])
            description.lights.append(Light(corner, np.array([size / 2, 0, 0]), np.array([0, 0, size / 2]),
                                            (5.0, 4.0, 3.0)))
    for level in range(stacked):
        corner = np.array([-0.5, 2.5 + 0.01 * level, -0.5])
        description.lights.append(Light(corner, np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), (1.0, 1.0, 1.0)))
    return Scene(description, PinholeCamera((0, 1.2, 3.4), (0, 0, -0.2), (0, 1, 0), 60.0, width, height), workers=1)
