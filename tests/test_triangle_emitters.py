"""Triangle emitters (emissive meshes) and the ``mesh`` scene type.

Exact checks: a triangle emitter over an unoccluded floor against Lambert's polygon formula at every
pixel (z-scores, as the quad-over-floor test), for every point sampler; the crossing-based pdf of
1,280 emissive triangles against the dense all-emitters pdf; the compiled path takes triangle emitters
only for uniform-area and BSDF sampling. Config checks: every error of a mesh scene names its key or file before any work.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from mislab.cli import main
from mislab.config import ConfigError, load_config
from mislab.scenes import make_scene_techniques, sample_direct_illumination
from mislab.scenes.camera import PinholeCamera
from mislab.scenes.closed_form import polygon_cosine_solid_angle
from mislab.scenes.compiled import compiled_plan
from mislab.scenes.config import parse_scene_config
from mislab.scenes.description import SceneDescription
from mislab.scenes.scene import Scene, build_scene
from mislab.techniques.geometry import TriangleLights, emitter_crossings, intersect_triangle_lights
from mislab.techniques.light_points import make_point_sampler

pytestmark = pytest.mark.usefixtures("single_torch_thread")

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = np.array([[-0.5, 1.0, -0.4], [0.6, 0.8, -0.3], [0.0, 1.1, 0.5]])  # tilted, above the floor
RADIANCE = (4.0, 4.0, 4.0)
ALBEDO = (0.7, 0.7, 0.7)


def _triangle_over_floor(workers: int = 1) -> Scene:
    description = SceneDescription()
    floor = description.material(ALBEDO)
    description.add_rectangle((-3, 0, -3), (0, 0, 6), (6, 0, 0), floor)
    # emitting downwards: (v1 - v0) x (v2 - v0) must point to -y
    triangle = TRIANGLE if np.cross(TRIANGLE[1] - TRIANGLE[0], TRIANGLE[2] - TRIANGLE[0])[1] < 0 else TRIANGLE[[0, 2, 1]]
    description.add_emissive_mesh(triangle[None], RADIANCE)
    camera = PinholeCamera(position=(0.0, 2.4, 3.4), look_at=(0.0, 0.0, -0.2), up=(0.0, 1.0, 0.0), vertical_fov=60.0,
                           width=24, height=18)
    return Scene(description, camera, workers=workers)


@pytest.mark.parametrize("point", ["uniform-area", "spherical", "parallel"])
def test_triangle_over_floor_matches_lamberts_formula(point):
    """f / p of one light technique matches albedo / pi * Le * (Lambert's cosine-weighted solid angle of
    the triangle) at every pixel: |z| < 4.5 everywhere (Bonferroni over ~400 pixels at 1e-3) and the
    pooled error within 4.5 standard errors."""
    scene = _triangle_over_floor()
    assert isinstance(scene.lights, TriangleLights) and scene.lights.count == 1
    hits = scene.shading_points()
    points = hits.points
    vertices = scene.lights.vertices[0]
    in_front = ((points.position - vertices[0]) * scene.lights.normal[0]).sum(-1) > 0  # one-sided emitter
    exact = torch.tensor(ALBEDO) / math.pi * RADIANCE[0] * torch.where(
        in_front, polygon_cosine_solid_angle(points.position, points.normal, vertices), 0.0)[:, None]
    generator = torch.Generator().manual_seed(5)
    techniques = make_scene_techniques(scene, [{"type": "light", "selection": "uniform", "point": point}], generator)
    iterations = 256
    f, pdf, _ = sample_direct_illumination(scene, points, techniques, [1], iterations, generator)
    density = pdf[..., 0, None]
    ratio = torch.where(density > 0, f / density.clamp(min=1e-300), torch.zeros((), dtype=f.dtype))[:, :, 0]
    estimate, standard_error = ratio.mean(1), ratio.std(1) / math.sqrt(iterations)
    lit = standard_error[:, 0] > 0
    assert int(lit.sum()) > 250
    error, standard_error = (estimate - exact)[lit, 0], standard_error[lit, 0]
    assert float((error / standard_error).abs().max()) < 4.5
    assert abs(float(error.sum() / standard_error.square().sum().sqrt())) < 4.5
    # points behind the triangle's plane get exactly zero, and so does the closed form
    assert torch.equal(estimate[~lit], torch.zeros_like(estimate[~lit])) and bool((exact[~lit] == 0).all())
    scene.close()


def _sphere_lights(subdivisions: int = 3) -> TriangleLights:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.4)
    mesh.apply_translation((0.0, 1.5, 0.0))
    triangles = torch.tensor(np.asarray(mesh.vertices)[np.asarray(mesh.faces)], dtype=torch.float64)
    radiance = torch.rand(len(triangles), 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) + 0.5
    return TriangleLights(triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0], radiance)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_many_triangle_emitters_crossings_equal_the_dense_test(dtype):
    """1,280 emissive triangles (an icosphere lamp, every ray that hits it crosses 2 of them, one from the
    front): the embree crossing query finds exactly the emitters the dense all-emitters ray test finds, for
    random directions and for light samples (which cross their own triangle), and the technique pdfs
    through the crossings equal the dense mixture sum_l w_l p_l."""
    lights = _sphere_lights().to(dtype)
    assert lights.count == 1280
    position = torch.tensor([[0.0, 0.0, 0.0], [0.9, 0.4, 0.3], [-0.5, 1.5, 0.2]], dtype=dtype)
    normal = torch.nn.functional.normalize(torch.tensor([[0.0, 1.0, 0.0], [-0.6, 1.0, 0.0], [1.0, 0.0, 0.0]],
                                                        dtype=dtype), dim=-1)
    from mislab.techniques.geometry import ShadingPoints

    points = ShadingPoints(position, normal, normal, torch.full((3, 3), 0.5, dtype=dtype), torch.zeros(3, dtype=dtype))
    generator = torch.Generator().manual_seed(2)
    towards = torch.nn.functional.normalize(torch.tensor([0.0, 1.5, 0.0], dtype=dtype) - position, dim=-1)
    random = torch.nn.functional.normalize(towards[:, None] + 0.3 * torch.randn(3, 400, 3, generator=generator,
                                                                              dtype=dtype), dim=-1)
    for spec in ("uniform-area", "spherical", "parallel"):
        technique = make_scene_techniques(type("S", (), {"lights": lights, "bounds": torch.tensor(
            [[-1.0, 0.0, -1.0], [1.0, 2.0, 1.0]], dtype=dtype)})(), [{"type": "light", "selection": "power",
                                                                      "point": spec}], generator, dtype=dtype)[0]
        own = technique.sample(points, 400, generator)
        for directions in (random, own):
            crossings = emitter_crossings(position, directions, lights)
            dense = intersect_triangle_lights(position, directions, lights)
            crossed = torch.zeros_like(dense.hit)
            crossed.scatter_(-1, crossings.emitter.clamp(min=0), crossings.hit)
            assert torch.equal(crossed, dense.hit), spec
            assert crossings.emitter.shape[-1] <= 2  # no [P, S, L] result: the crossed emitters only
            sampler = technique.point_sampler
            dense_pdf = torch.bmm(sampler.pdf_per_light(points, directions, dense),
                                  technique.light_weights(points)[:, :, None]).squeeze(-1)
            assert torch.allclose(technique.pdf(points, directions), dense_pdf, rtol=1e-4 if dtype == torch.float32
                                  else 1e-10, atol=0)
        assert bool((technique.pdf(points, own) > 0).all()), spec


def test_triangle_emitters_take_the_compiled_path_only_where_a_triangle_form_exists():
    """The compiled kernel has a triangle emitter row and a triangle branch of uniform-area sampling only:
    spherical sampling of triangle emitters declines the compiled path (the torch path renders it), the
    BSDF and uniform-area light sampling take it (tests/test_render_kernels.py checks their numbers); a
    quad-light scene keeps the compiled spherical sampler."""
    scene = _triangle_over_floor()
    techniques = make_scene_techniques(scene, [{"type": "light", "point": "spherical"}, {"type": "bsdf"},
                                               {"type": "light", "point": "uniform-area"}])
    from mislab.scenes import embree

    if embree.available():
        assert scene.kernel_scene() is not None
        assert compiled_plan(scene, techniques) is None and compiled_plan(scene, techniques[:1]) is None
        assert compiled_plan(scene, techniques[1:]) is not None
    assert techniques[0].kernel_form() is None and techniques[2].kernel_form() is not None
    quads = build_scene({"type": "quad-over-floor", "width": 8, "height": 6}, workers=1)
    if embree.available():
        assert compiled_plan(quads, make_scene_techniques(quads, [{"type": "light", "point": "spherical"}])) is not None
    quads.close()
    scene.close()


# ------------------------------------------------------------------------------------------ mesh scenes


def _write_meshes(folder: Path) -> None:
    room = trimesh.Trimesh([[-2, 0, -2], [2, 0, -2], [2, 0, 2], [-2, 0, 2]], [[0, 2, 1], [0, 3, 2]], process=False)
    room.export(folder / "floor.stl")
    lamp = trimesh.creation.icosahedron()
    lamp.apply_scale(0.2)
    lamp.apply_translation((0, 1.5, 0))
    lamp.export(folder / "lamp.ply")
    (folder / "broken.glb").write_bytes(b"not a glb file")
    (folder / "named.obj").write_text("mtllib named.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nusemtl marble\nf 1 2 3\n")
    (folder / "named.mtl").write_text("newmtl marble\nKd 0.5 0.5 0.5\n")
    flat = trimesh.Trimesh([[0, 1, 0], [1, 1, 0], [2, 1, 0], [0, 1, 1]], [[0, 1, 2], [0, 1, 3]], process=False)
    flat.export(folder / "degenerate.ply")


def _mesh_scene(**changes):
    scene = {"type": "mesh", "width": 16, "height": 12,
             "meshes": [{"file": "floor.stl", "material": {"albedo": [0.6, 0.6, 0.6]}},
                        {"file": "lamp.ply", "radiance": [5, 5, 5]}],
             "camera": {"position": [0, 1.2, 3], "look_at": [0, 0.5, 0]}}
    scene.update(changes)
    return scene


def test_mesh_scene_loads_files_relative_to_the_config_and_counts_triangle_emitters(tmp_path, monkeypatch):
    _write_meshes(tmp_path)
    import yaml

    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(_mesh_scene(lights=[
        {"center": [0, 2, 0], "normal": [0, -1, 0], "size": [0.3, 0.3], "radiance": [2, 2, 2]}])))
    monkeypatch.chdir(ROOT)  # not the config's directory
    raw = load_config(tmp_path / "scene.yaml")
    assert raw["meshes"][0]["file"] == str(tmp_path.resolve() / "floor.stl")  # made absolute by the loader
    model = parse_scene_config(raw)
    assert model.count_lights() == 2 + 20  # a rectangle is two triangle emitters, the lamp twenty
    scene = build_scene(model, workers=1)
    assert isinstance(scene.lights, TriangleLights) and scene.lights.count == 22
    hits = scene.shading_points()
    assert hits.points.count > 0 and bool(hits.emitter_mask.any())
    scene.close()
    # without an emissive mesh the rectangles stay quad lights (the compiled path takes them)
    quads = parse_scene_config(dict(_mesh_scene(meshes=[{"file": "floor.stl", "material": {"albedo": [0.5] * 3}}],
                                                lights=raw["lights"]), base_directory=str(tmp_path)))
    assert quads.count_lights() == 1 and build_scene(quads, workers=1).lights.__class__.__name__ == "QuadLights"


@pytest.mark.parametrize("change, key, message", [
    ({"meshes": [{"file": "missing.obj", "material": {"albedo": [0.5] * 3}}]}, "scene.meshes[0].file", "does not exist"),
    ({"meshes": [{"file": "broken.glb", "material": {"albedo": [0.5] * 3}}]}, "scene.meshes[0].file", "cannot load"),
    ({"meshes": [{"file": "named.obj", "materials": {"granite": {"albedo": [0.5] * 3}}},
                 {"file": "lamp.ply", "radiance": [1, 1, 1]}]}, "scene.meshes[0].materials", "'marble'"),
    ({"meshes": [{"file": "floor.stl", "material": {"albedo": [0.5] * 3}},
                 {"file": "degenerate.ply", "radiance": [1, 1, 1]}]}, "scene.meshes[1].radiance", "degenerate"),
    ({"meshes": [{"file": "floor.stl", "material": {"albedo": [0.5] * 3}}]}, "scene.lights", "no emitter"),
    ({"meshes": [{"file": "floor.stl", "material": {"albedo": [0.5] * 3}, "radiance": [1, 1, 1]}]},
     "scene.meshes[0].material", "exactly one"),
    ({"camera": {"look_at": [0, 0, 0]}}, "scene.camera.position", "required"),
])
def test_mesh_scene_errors_name_the_key_before_any_work(tmp_path, change, key, message):
    """Each error is one ConfigError naming the key (and the file), raised by `mislab run` before the run
    folder is created."""
    _write_meshes(tmp_path)
    scene = dict(_mesh_scene(**change), base_directory=str(tmp_path))
    with pytest.raises(ConfigError, match=rf"key '{re.escape(key)}'.*{message}"):
        parse_scene_config(scene)
    import yaml

    config = {"scene": _mesh_scene(**change), "budget": {"samples_per_technique": 1},
              "methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "weighting": {"method": "balance"}}]}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(config))
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "run.yaml"), "--out", str(out)]) != 0
    assert not out.exists()


def test_shipped_mesh_example_is_small_and_made_by_the_script(tmp_path):
    """The shipped example meshes are what scripts/make_mesh_example.py writes, well under 1 MB."""
    import subprocess
    import sys

    subprocess.run([sys.executable, str(ROOT / "scripts" / "make_mesh_example.py"), str(tmp_path)], check=True,
                   capture_output=True)
    shipped = ROOT / "mislab" / "scenes" / "data" / "mesh_example"
    for name in ("room.obj", "room.mtl", "lamp.ply"):
        assert (tmp_path / name).read_bytes() == (shipped / name).read_bytes(), name
    assert sum(p.stat().st_size for p in shipped.iterdir()) < 100_000
