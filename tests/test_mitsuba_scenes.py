"""``type: mitsuba`` scenes (Mitsuba 3's own XML loader, optional) and the exporter's round trip.

Every procedural scene, written by :func:`write_mitsuba_xml` and loaded back as ``type: mitsuba``, gives
the same scene: primary hits, emitters, materials, camera, and the same rendered image for the same seed
within float32 tolerance (Mitsuba stores float32).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

pytest.importorskip("mitsuba")

from mislab.config import ConfigError  # noqa: E402
from mislab.estimators import estimate  # noqa: E402
from mislab.scenes import build_scene, make_scene_techniques, sample_direct_illumination  # noqa: E402
from mislab.scenes.config import parse_scene_config  # noqa: E402
from mislab.scenes.procedural.mitsuba_xml import write_mitsuba_xml  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_torch_thread")

PROCEDURAL = ("quad-over-floor", "dining-room", "staircase-1", "staircase-2", "veach-mis")
TECHNIQUES = [{"type": "light", "selection": "power", "point": "spherical"}, {"type": "bsdf"}]


def _image(scene, hits):
    generator = torch.Generator().manual_seed(11)
    techniques = make_scene_techniques(scene, TECHNIQUES, generator)
    f, pdf, counts = sample_direct_illumination(scene, hits.points, techniques, [2, 2], 4, generator)
    return estimate("balance", f, pdf, counts)


@pytest.mark.parametrize("scene_type", PROCEDURAL)
def test_procedural_scene_round_trips_through_mitsuba_xml(scene_type, tmp_path):
    original = build_scene({"type": scene_type, "width": 32, "height": 24}, workers=1)
    path = write_mitsuba_xml(original, tmp_path / f"{scene_type}.xml")
    loaded = build_scene({"type": "mitsuba", "file": path.name, "base_directory": str(tmp_path)}, workers=1)
    assert (loaded.camera.width, loaded.camera.height) == (32, 24)
    assert type(loaded.lights) is type(original.lights) and loaded.lights.count == original.lights.count
    for name in ("corner", "edge_u", "edge_v", "radiance"):
        a, b = getattr(original.lights, name), getattr(loaded.lights, name)
        assert torch.allclose(a, b, rtol=1e-6, atol=1e-6 * float(original.bounds.abs().max())), name
    hits_a, hits_b = original.shading_points(), loaded.shading_points()
    assert torch.equal(hits_a.shading_mask, hits_b.shading_mask) and torch.equal(hits_a.emitter_mask, hits_b.emitter_mask)
    for name in ("position", "normal", "albedo"):
        assert torch.allclose(getattr(hits_a.points, name), getattr(hits_b.points, name), rtol=1e-5, atol=1e-5), name
    assert torch.allclose(hits_a.points.exponent, hits_b.points.exponent, rtol=1e-5)
    image_a, image_b = _image(original, hits_a), _image(loaded, hits_b)
    scale = float(image_a.abs().mean())
    close = ((image_a - image_b).abs() <= 1e-4 * (image_a.abs() + scale)).all(-1)
    assert float(close.double().mean()) >= 0.995, float(close.double().mean())   # shadow edges may flip a ray
    assert abs(float(image_b.sum() / image_a.sum()) - 1) < 1e-3
    original.close()
    loaded.close()


def test_mitsuba_scene_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"key 'scene.file'.*does not exist"):
        parse_scene_config({"type": "mitsuba", "file": str(tmp_path / "missing.xml")})
    (tmp_path / "bad.xml").write_text("<scene version='3.0.0'><shape type='nonexistent'/></scene>")
    with pytest.raises(ConfigError, match=r"key 'scene.file'.*Mitsuba cannot load"):
        parse_scene_config({"type": "mitsuba", "file": str(tmp_path / "bad.xml")})
    (tmp_path / "dark.xml").write_text(
        "<scene version='3.0.0'><shape type='rectangle'/><sensor type='perspective'>"
        "<film type='hdrfilm'><integer name='width' value='8'/><integer name='height' value='6'/></film>"
        "</sensor></scene>")
    with pytest.raises(ConfigError, match=r"key 'scene.file'.*no area emitter"):
        parse_scene_config({"type": "mitsuba", "file": str(tmp_path / "dark.xml")})


def test_mitsuba_materials_map_to_the_nearest_model_and_are_listed(tmp_path, capsys):
    """diffuse -> Lambertian; rough plastic -> Lambertian (listed); an unknown BSDF -> black (listed);
    a sphere with an area emitter -> an emissive mesh (triangle emitters)."""
    (tmp_path / "scene.xml").write_text("""<scene version="3.0.0">
  <shape type="rectangle" id="a"><bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.4, 0.6"/></bsdf></shape>
  <shape type="cube" id="b"><transform name="to_world"><translate value="3, 0, 0"/></transform>
    <bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.5, 0.5, 0.5"/></bsdf></shape>
  <shape type="cube" id="c"><transform name="to_world"><translate value="-3, 0, 0"/></transform>
    <bsdf type="dielectric"/></shape>
  <shape type="sphere" id="lamp"><point name="center" value="0, 0, 2"/><float name="radius" value="0.2"/>
    <emitter type="area"><rgb name="radiance" value="5, 5, 5"/></emitter></shape>
  <sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 6" target="0, 0, 0" up="0, 1, 0"/>
    </transform><film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="12"/></film></sensor>
</scene>""")
    config = parse_scene_config({"type": "mitsuba", "file": "scene.xml", "base_directory": str(tmp_path)})
    loaded = config.options.loaded()
    notes = "\n".join(loaded.approximations)
    assert re.search(r"shape b: RoughPlastic -> Lambertian", notes) and re.search(r"shape c: .*black", notes)
    assert "approximations made" in capsys.readouterr().err
    albedos = sorted(tuple(round(a, 6) for a in surface[1]) for surface in loaded.surfaces)
    assert albedos == [(0.0, 0.0, 0.0), (0.2, 0.4, 0.6), (0.5, 0.5, 0.5)]
    scene = build_scene(config, workers=1)
    assert type(scene.lights).__name__ == "TriangleLights" and scene.lights.count == config.count_lights() > 10
    assert scene.shading_points().points.count > 0
    scene.close()
