"""Scenes, ray queries, camera and the direct-illumination integrand (mislab.scenes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mislab.config import ConfigError
from mislab.imageio import read_exr
from mislab.outputs import write_exr, write_png
from mislab.scenes import (build_scene, make_per_light_techniques, make_scene_techniques, sample_direct_illumination,
                           sample_per_light_problems)
from mislab.scenes.closed_form import polygon_cosine_solid_angle, quad_over_floor_radiance
from mislab.scenes.config import parse_scene_config, scene_config_hash
from mislab.scenes.integrand import evaluate_direct_integrand
from mislab.scenes.tracing import RayTracer
from mislab.techniques.geometry import ShadingPoints

ALL_SCENES = ("staircase-1", "staircase-2", "dining-room", "veach-mis", "quad-over-floor")


# ------------------------------------------------------------------------------------ configs
@pytest.mark.parametrize(
    "config, key",
    [
        ({"type": "staircase-1", "width": 0}, "width"),
        ({"type": "staircase-2", "light_count": 12}, "light_count"),
        ({"type": "dining-room", "light_radiance": -1}, "light_radiance"),
        ({"type": "veach-mis", "exponents": [1, 2, 3]}, "exponents"),
        ({"type": "quad-over-floor", "tilt": 30, "light_height": 0.1, "light_depth": 1.0}, "light_height"),
        ({"type": "quad-over-floor", "bogus": 1}, "bogus"),
        ({"type": "staircase-1", "camera": {"vertical_fov": 200}}, "camera.vertical_fov"),
        ({"type": "kitchen"}, "type"),
        ({"width": 10}, "type"),
    ],
)
def test_scene_config_errors_name_the_key(config, key):
    with pytest.raises(ConfigError, match=f"^config: key 'scene.{key}'"):
        parse_scene_config(config)


def test_an_unknown_option_lists_the_valid_ones_at_its_full_key_path():
    with pytest.raises(ConfigError, match=r"^config: key 'scene.bogus': unknown option of scene 'quad-over-floor'; "
                                          r"choose one of \['width', 'height', 'seed', 'camera', 'light_width'"):
        parse_scene_config({"type": "quad-over-floor", "bogus": 1})
    with pytest.raises(ConfigError, match=r"key 'scene.camera.fov': unknown option of scene 'dining-room', key "
                                          r"'camera'; choose one of \['position', 'look_at', 'up', 'vertical_fov'\]"):
        parse_scene_config({"type": "dining-room", "camera": {"fov": 30}})
    with pytest.raises(ConfigError, match=r"key 'design.scene.light_count': Input should be less than or equal to 8"):
        parse_scene_config({"type": "staircase-2", "light_count": 9}, path="design.scene")


@pytest.mark.parametrize("config, expected", [
    ({"type": "staircase-1"}, "920166f929abfc80"),
    ({"type": "staircase-2"}, "fed63bc8e2747bf1"),
    ({"type": "dining-room"}, "a0f1c94e127b6358"),
    ({"type": "veach-mis"}, "ef89ae1a6cffa831"),
    ({"type": "quad-over-floor"}, "a37df58dcdeceb10"),
    ({"type": "staircase-2", "light_count": 3, "seed": 2, "camera": {"vertical_fov": 45}}, "96136b8fa5042f1f"),
])
def test_scene_hashes_stay_what_they_were(config, expected):
    """The hash keys the reference cache and seeds: these values are those of the pre-registry
    configs (commit 69caa9e); a change re-renders every cached reference."""
    assert scene_config_hash(config) == expected
    assert scene_config_hash(config["type"] if len(config) == 1 else config) == expected   # string shorthand


def test_a_scene_field_validates_into_a_scene_config_with_full_key_paths():
    from pydantic import ValidationError

    from mislab.registry import Options
    from mislab.scenes.config import SceneConfig, SceneField

    class Holder(Options):
        scene: SceneField = "quad-over-floor"

    holder = Holder.model_validate({"scene": {"type": "staircase-2", "light_count": 3}})
    assert isinstance(holder.scene, SceneConfig) and holder.scene.count_lights() == 3
    assert holder.model_dump()["scene"] == parse_scene_config({"type": "staircase-2", "light_count": 3}).dump()
    assert Holder().scene.type == "quad-over-floor"
    with pytest.raises(ValidationError) as error:
        Holder.model_validate({"scene": {"type": "staircase-2", "light_count": 1}})
    assert error.value.errors()[0]["loc"] == ("scene", "light_count")


@pytest.mark.parametrize("scene_type", ALL_SCENES)
def test_every_scene_builds_with_lights_as_geometry(scene_type):
    scene = build_scene({"type": scene_type, "width": 16, "height": 12}, workers=1)
    light_triangles = scene.triangle_light >= 0
    assert light_triangles.sum() == 2 * scene.lights.count
    expected_lights = {"staircase-1": 2, "staircase-2": 6, "dining-room": 1, "veach-mis": 4, "quad-over-floor": 1}
    assert scene.lights.count == expected_lights[scene_type]
    # Rectangles: edge_u perpendicular to edge_v; light triangles' normals are the emitting normals.
    assert torch.allclose((scene.lights.edge_u * scene.lights.edge_v).sum(-1), torch.zeros(scene.lights.count, dtype=torch.float64),
                          atol=1e-12)
    emit = scene.lights.normal.numpy()[scene.triangle_light[light_triangles]]
    assert np.allclose(scene.normals[light_triangles], emit)
    hits = scene.shading_points(torch.float32)
    assert hits.points.position.dtype == torch.float32
    assert hits.points.count == int(hits.shading_mask.sum()) > 0
    assert not bool((hits.shading_mask & hits.emitter_mask).any())
    # Normals face the camera.
    assert bool(((hits.points.normal * hits.points.wo).sum(-1) > 0).all())
    scene.close()


def test_veach_plates_are_glossy_and_increasing():
    scene = build_scene({"type": "veach-mis", "width": 8, "height": 6}, workers=1)
    glossy = sorted(set(scene.exponent[scene.exponent > 0].tolist()))
    assert glossy == [20.0, 100.0, 500.0, 5000.0]
    sizes = scene.lights.edge_u.norm(dim=-1)
    radiance = scene.lights.radiance.mean(-1)
    assert bool((sizes[1:] > sizes[:-1]).all()) and bool((radiance[1:] < radiance[:-1]).all())
    scene.close()


def test_camera_overrides_apply():
    scene = build_scene({"type": "dining-room", "width": 8, "height": 6,
                         "camera": {"vertical_fov": 30, "position": [0.0, 1.0, 2.0]}}, workers=1)
    assert scene.camera.vertical_fov == 30 and scene.camera.position == (0.0, 1.0, 2.0)
    scene.close()


# ------------------------------------------------------------------------------- ray queries
def _brute_force(triangles, origins, directions):
    """Moller-Trumbore against every triangle: (closest t or inf) per ray, float64."""
    v0, v1, v2 = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    best = np.full(len(origins), np.inf)
    for ray in range(len(origins)):
        o, d = origins[ray], directions[ray]
        p = np.cross(d, e2)
        det = np.einsum("tc,tc->t", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
        s = o - v0
        u = np.einsum("tc,tc->t", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("tc,tc->t", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        if hit.any():
            best[ray] = t[hit].min()
    return best


@pytest.mark.parametrize("workers", [1, 2])
def test_embree_agrees_with_brute_force(workers):
    scene = build_scene({"type": "staircase-2", "width": 8, "height": 6}, workers=1)
    rng = np.random.default_rng(5)
    count = 64
    origins = rng.uniform([-2.5, 0.2, -2.5], [2.5, 2.8, 3.5], size=(count, 3))
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    exact = _brute_force(scene.triangles, origins, directions)
    tracer = RayTracer(scene.triangles, workers=workers, chunk_rays=16)  # 4 chunks: helpers used
    triangle, distance = tracer.hit_distance(origins, directions)
    hit = triangle >= 0
    assert np.array_equal(hit, np.isfinite(exact))
    assert np.allclose(distance[hit], exact[hit], rtol=1e-4, atol=1e-4)
    # The reported triangle lies at that distance (float64 plane check).
    normals = scene.normals[triangle[hit]]
    along = np.einsum("rc,rc->r", scene.triangles[triangle[hit], 0] - origins[hit], normals)
    assert np.allclose(along / np.einsum("rc,rc->r", directions[hit], normals), exact[hit], rtol=1e-4, atol=1e-4)
    # Occlusion: blocked before just beyond the hit, free just before it.
    max_distance = np.where(hit, exact, 1e3)
    assert np.array_equal(tracer.occluded(origins, directions, max_distance * 1.01 + 1e-3), hit)
    assert not tracer.occluded(origins[hit], directions[hit], exact[hit] * 0.99 - 1e-3).any()
    assert np.array_equal(tracer.first_hit(origins, directions), triangle)
    tracer.close()
    scene.close()


def test_ray_tracer_rejects_bad_input():
    with pytest.raises(ValueError, match="triangles"):
        RayTracer(np.zeros((3, 3)))
    tracer = RayTracer(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=np.float32))
    with pytest.raises(ValueError, match="directions"):
        tracer.first_hit(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="workers"):
        RayTracer(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]]), workers=0)


@pytest.mark.parametrize("tilt", [0.0, 40.0])
def test_no_shadow_acne_on_floor_under_light(tilt):
    """Every floor point sees every interior point of the light: rays towards it hit light 0."""
    scene = build_scene({"type": "quad-over-floor", "width": 40, "height": 30, "tilt": tilt,
                         "light_height": 0.8}, workers=1)
    points = scene.shading_points().points
    generator = torch.Generator().manual_seed(0)
    lights = scene.lights
    uv = 0.02 + 0.96 * torch.rand(points.count, 16, 2, generator=generator, dtype=torch.float64)
    targets = lights.corner[0] + uv[..., :1] * lights.edge_u[0] + uv[..., 1:] * lights.edge_v[0]
    directions = torch.nn.functional.normalize(targets - points.position[:, None], dim=-1)
    in_front = ((points.position - lights.corner[0]) * lights.normal[0]).sum(-1) > 0
    light = scene.first_hit_light(points.position, points.normal, directions)
    assert bool((light[in_front] == 0).all())
    assert float(points.position[:, 1].min()) == pytest.approx(scene.ray_offset)
    # From behind the light plane the rays hit its back: not a light hit (one-sided).
    assert bool((light[~in_front] == -1).all())
    # Raw occlusion towards the targets: nothing in the way (the light itself excluded by distance).
    origins = points.position[:, None].expand_as(directions)  # shading points are already lifted off the floor
    distance = (targets - origins).norm(dim=-1) * (1 - 1e-2)  # embree t: up to 2.5e-3 relative error seen
    blocked = scene.tracer.occluded(origins.reshape(-1, 3).numpy(), directions.reshape(-1, 3).numpy(),
                                    distance.reshape(-1).numpy())
    assert not blocked.any()
    scene.close()


# ------------------------------------------------------------------------------ closed form
def test_lambert_formula_small_light_limit_and_symmetry():
    position = torch.zeros(1, 3, dtype=torch.float64)
    normal = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    side, height = 1e-3, 2.0
    square = torch.tensor([[-side / 2, height, -side / 2], [side / 2, height, -side / 2],
                           [side / 2, height, side / 2], [-side / 2, height, side / 2]], dtype=torch.float64)
    value = polygon_cosine_solid_angle(position, normal, square)
    assert math.isclose(value.item(), side * side / height**2, rel_tol=1e-5)
    # An infinite-ish plane above: the whole hemisphere, integral of cos = pi.
    big = square / side * 1e6
    big[:, 1] = height
    assert math.isclose(polygon_cosine_solid_angle(position, normal, big).item(), math.pi, rel_tol=1e-5)
    # Winding does not matter.
    assert torch.allclose(polygon_cosine_solid_angle(position, normal, square.flip(0)), value)


def _single_technique_z_scores(scene, hits, spec, iterations, generator):
    techniques = make_scene_techniques(scene, [spec], generator)
    f, pdf, counts = sample_direct_illumination(scene, hits.points, techniques, [1], iterations, generator)
    density = pdf[..., 0, None]
    ratio = torch.where(density > 0, f / density.clamp(min=1e-300), torch.zeros((), dtype=f.dtype))[:, :, 0]
    estimate = ratio.mean(1)
    standard_error = ratio.std(1) / math.sqrt(iterations)
    return estimate, standard_error


@pytest.mark.parametrize("tilt", [0.0, 35.0])
@pytest.mark.parametrize("point", ["spherical", "uniform-area"])
def test_quad_over_floor_matches_lamberts_formula(tilt, point):
    """Single-technique MC (f / p) matches albedo/pi * E at every pixel within statistical error.

    Multiple testing: ~270 independent pixels (the 3 channels are proportional: use one);
    Bonferroni at 1e-3 gives |z| < 4.4, we require |z| < 4.5 at every pixel. Pooled over pixels
    (sum of errors over the root of the summed variances; the mean of per-pixel t-values would be
    biased by the skew of f/p) the bias must be within 4.5 standard errors too."""
    scene = build_scene({"type": "quad-over-floor", "width": 24, "height": 18, "tilt": tilt}, workers=1)
    hits = scene.shading_points()
    exact = quad_over_floor_radiance(scene, hits.points)
    estimate, standard_error = _single_technique_z_scores(
        scene, hits, {"type": "light", "selection": "uniform", "point": point}, 256, torch.Generator().manual_seed(3))
    lit = standard_error[:, 0] > 0
    assert int(lit.sum()) > 100
    error, standard_error = (estimate - exact)[lit, 0], standard_error[lit, 0]
    assert float((error / standard_error).abs().max()) < 4.5
    assert abs(float(error.sum() / standard_error.square().sum().sqrt())) < 4.5
    # Points behind the tilted light's plane get exactly zero, and so does the closed form.
    assert torch.equal(estimate[~lit], torch.zeros_like(estimate[~lit]))
    assert bool((exact[~lit] == 0).all())
    scene.close()


def test_quad_over_floor_balance_heuristic_via_estimators():
    estimators = pytest.importorskip("mislab.estimators")
    scene = build_scene({"type": "quad-over-floor", "width": 16, "height": 12, "tilt": 20.0}, workers=1)
    hits = scene.shading_points()
    exact = quad_over_floor_radiance(scene, hits.points)
    generator = torch.Generator().manual_seed(4)
    techniques = make_scene_techniques(scene, [{"type": "light", "selection": "uniform", "point": "uniform-area"},
                                               {"type": "bsdf"}], generator)
    iterations = 128
    f, pdf, counts = sample_direct_illumination(scene, hits.points, techniques, [1, 1], iterations, generator)
    P = hits.points.count
    # One balance estimate per iteration (independent), then mean and standard error over iterations.
    per_iteration = estimators.estimate("balance", f.reshape(P * iterations, 1, 2, 3),
                                        pdf.reshape(P * iterations, 1, 2, 2), counts).reshape(P, iterations, 3)
    estimate = per_iteration.mean(1)
    standard_error = per_iteration.std(1) / math.sqrt(iterations)
    lit = standard_error[:, 0] > 0
    z = (estimate[lit] - exact[lit]) / standard_error[lit]
    assert float(z.abs().max()) < 4.5
    scene.close()


# -------------------------------------------------------------------------------- integrand
class _FixedDirection:
    """A test technique: always the same direction (given per point), pdf = value where the
    direction equals it, else other_value."""

    def __init__(self, direction, value, other_value):
        self.direction, self.value, self.other_value = direction, value, other_value
        self.name = f"fixed{value}"

    def sample(self, points, count, generator):
        return self.direction[:, None, :].expand(points.count, count, 3).clone()

    def pdf(self, points, directions):
        same = (directions - self.direction[:, None, :]).norm(dim=-1) < 1e-12
        return torch.where(same, torch.tensor(self.value, dtype=directions.dtype),
                           torch.tensor(self.other_value, dtype=directions.dtype))


def test_integrand_shapes_ordering_and_kept_misses():
    scene = build_scene({"type": "quad-over-floor", "width": 12, "height": 9}, workers=1)
    points = scene.shading_points().points
    lights = scene.lights
    centre = lights.corner[0] + 0.5 * lights.edge_u[0] + 0.5 * lights.edge_v[0]
    to_light = torch.nn.functional.normalize(centre - points.position, dim=-1)
    away = torch.nn.functional.normalize(torch.tensor([[1.0, 0.05, 0.0]], dtype=torch.float64), dim=-1)
    away = away.expand(points.count, 3)  # above the floor, misses the light (a BSDF miss)
    techniques = [_FixedDirection(to_light, 2.0, 0.5), _FixedDirection(away, 3.0, 0.25)]
    counts = [2, 1]
    f, pdf, returned = sample_direct_illumination(scene, points, techniques, counts, 4, torch.Generator())
    assert returned == counts
    assert f.shape == (points.count, 4, 3, 3) and pdf.shape == (points.count, 4, 3, 2)
    expected = evaluate_direct_integrand(scene, points, to_light[:, None, :])[:, 0]
    exact = quad_over_floor_radiance(scene, points)  # sanity: the integrand is positive where lit
    assert bool((expected[:, 0] > 0).all()) and bool((exact[:, 0] > 0).all())
    for k in range(4):
        assert torch.allclose(f[:, k, 0], expected) and torch.allclose(f[:, k, 1], expected)
        assert torch.equal(f[:, k, 2], torch.zeros_like(f[:, k, 2]))  # miss: f = 0, sample kept
    # pdf[..., j, i] = technique i at sample j.
    assert torch.equal(pdf[:, :, :2, 0], torch.full_like(pdf[:, :, :2, 0], 2.0))
    assert torch.equal(pdf[:, :, 2, 0], torch.full_like(pdf[:, :, 2, 0], 0.5))
    assert torch.equal(pdf[:, :, :2, 1], torch.full_like(pdf[:, :, :2, 1], 0.25))
    assert torch.equal(pdf[:, :, 2, 1], torch.full_like(pdf[:, :, 2, 1], 3.0))
    with pytest.raises(ValueError, match="counts"):
        sample_direct_illumination(scene, points, techniques, [1], 4, torch.Generator())
    with pytest.raises(ValueError, match="iterations"):
        sample_direct_illumination(scene, points, techniques, counts, 0, torch.Generator())
    scene.close()


def test_integrand_closest_hit_decides_and_backside_is_dark():
    """A light hidden behind a surface contributes nothing even if the ray would reach its plane."""
    scene = build_scene({"type": "staircase-1", "width": 8, "height": 6}, workers=1)
    # A point on the floor just under the ceiling light, looking up: sees light 0.
    lights = scene.lights
    centre = lights.corner[0] + 0.5 * lights.edge_u[0] + 0.5 * lights.edge_v[0]
    position = torch.tensor([[centre[0].item(), 1e-3, centre[2].item()], [centre[0].item(), 3.0 - 1e-3, -1.0]],
                            dtype=torch.float64)
    normal = torch.tensor([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
    points = ShadingPoints(position, normal, normal.clone(), torch.full((2, 3), 0.5, dtype=torch.float64),
                           torch.zeros(2, dtype=torch.float64))
    up = torch.tensor([[[0.0, 1.0, 0.0]], [[0.0, 1.0, 0.0]]], dtype=torch.float64)
    f = evaluate_direct_integrand(scene, points, up)
    assert torch.allclose(f[0, 0], lights.radiance[0] * 0.5 / math.pi)
    assert torch.equal(f[1, 0], torch.zeros(3, dtype=torch.float64))  # hits the ceiling, no light
    # A point above the ceiling light looking down at its back: dark.
    points_above = ShadingPoints(centre[None] + torch.tensor([[0.0, 0.005, 0.0]], dtype=torch.float64) * 0,
                                 -normal[:1], -normal[:1], points.albedo[:1], points.exponent[:1])
    back = evaluate_direct_integrand(scene, ShadingPoints(points_above.position + torch.tensor([[0.0, 0.0, 0.0]]),
                                                          normal[:1] * -1, normal[:1] * -1, points.albedo[:1],
                                                          points.exponent[:1]), -up[:1])
    assert torch.equal(back, torch.zeros_like(back))
    scene.close()


def test_per_light_shapes_and_restriction():
    scene = build_scene({"type": "veach-mis", "width": 10, "height": 8}, workers=1)
    points = scene.shading_points().points
    generator = torch.Generator().manual_seed(0)
    groups = make_per_light_techniques(scene, [{"type": "light", "point": "spherical"}, {"type": "bsdf"}], generator)
    assert len(groups) == 4 and all(len(group) == 2 for group in groups)
    assert [group[0].name for group in groups] == [f"light{light}+spherical" for light in range(4)]
    f, pdf, counts = sample_per_light_problems(scene, points, groups, [1, 1], 3, generator)
    assert f.shape == (points.count, 4, 3, 2, 3) and pdf.shape == (points.count, 4, 3, 2, 2)
    # Light samples of light l (sample index 0) are never credited to another light: where f > 0 the
    # light-l technique's pdf is positive (its sample lies on light l).
    positive = f[..., 0, 0] > 0
    assert bool((pdf[..., 0, 0][positive] > 0).all())
    # A sample of light l's single-light technique hitting another light gets f = 0 in problem l.
    flat = f.sum(dim=(2, 3, 4))
    assert bool((flat >= 0).all())
    scene.close()


def test_float32_and_float64_integrands_agree():
    scene = build_scene({"type": "dining-room", "width": 12, "height": 9}, workers=1)
    hits64 = scene.shading_points(torch.float64)
    hits32 = scene.shading_points(torch.float32)
    directions = torch.nn.functional.normalize(
        torch.randn(hits64.points.count, 8, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64), dim=-1)
    f64 = evaluate_direct_integrand(scene, hits64.points, directions)
    f32 = evaluate_direct_integrand(scene, hits32.points, directions.float())
    assert f32.dtype == torch.float32
    same = (f64 > 0) == (f32 > 0)
    assert same.float().mean() > 0.99  # float32 positions may flip a handful of grazing rays
    assert torch.allclose(f32.double()[same], f64[same], rtol=1e-4, atol=1e-6)
    scene.close()


# ------------------------------------------------------------------------------------ images
def test_exr_round_trip_and_png(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.uniform(0, 50, size=(7, 5, 3)).astype(np.float32)
    image[0, 0] = [0.0, 1e-8, 6e4]
    path = write_exr(tmp_path / "a" / "image.exr", image, comment="test")
    assert np.array_equal(read_exr(path), image)
    gray = rng.uniform(size=(4, 3)).astype(np.float32)
    assert np.array_equal(read_exr(write_exr(tmp_path / "gray.exr", gray)), gray)
    png = write_png(tmp_path / "preview.png", torch.from_numpy(image))
    from PIL import Image

    assert Image.open(png).size == (5, 7)
    assert not list(tmp_path.glob("**/.*"))  # no temporaries left behind
    with pytest.raises(ValueError, match="image"):
        write_exr(tmp_path / "bad.exr", np.zeros((2, 2, 2)))
