"""The fast paths of the direct-illumination assembly give the same numbers as the plain ones.

* shared ray/light intersections + one bmm per point sampler (integrand._all_pdfs) == every
  technique's own ``pdf``;
* pixel blocks on 1 or 2 worker threads give identical (f, pdf);
* float32: a light sample aimed at its light is never given pdf 0 by its own technique
  (edge tolerance band of the parallelogram tests, geometry.parallelogram_tolerance).
"""

from __future__ import annotations

import pytest
import torch

from mislab.scenes import build_scene, make_scene_techniques, sample_direct_illumination
from mislab.scenes import integrand
from mislab.techniques.geometry import QuadLights, ShadingPoints, intersect_lights, intersect_parallelogram
from mislab.techniques.light_points import SphericalSampler, UniformAreaSampler
from mislab.techniques.light_selection import LightTechnique, UniformSelection


@pytest.fixture(scope="module")
def staircase():
    scene = build_scene({"type": "staircase-2"}, workers=2)
    yield scene
    scene.close()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_shared_intersections_equal_separate_pdfs(staircase, dtype):
    specs = [{"type": "light", "selection": {"type": "trained", "seed": 1}, "point": "spherical"},
             {"type": "light", "selection": "uniform", "point": "spherical"},
             {"type": "light", "selection": {"type": "nomax", "seed": 1}, "point": "uniform-area"},
             {"type": "single-light", "light": 2, "point": "spherical"},
             {"type": "bsdf"}]
    generator = torch.Generator().manual_seed(3)
    techniques = make_scene_techniques(staircase, specs, generator, dtype=dtype)
    points = staircase.shading_points(dtype).points.index(slice(0, 600))
    directions = integrand._draw(techniques, points, [1] * len(specs), 4, generator)  # [P, K, M, 3]
    fused = integrand._all_pdfs(techniques, points, directions)
    flat = directions.reshape(points.count, -1, 3)
    separate = torch.stack([t.pdf(points, flat).reshape(directions.shape[:3]) for t in techniques], dim=-1)
    assert fused.dtype == dtype
    assert float((separate > 0).double().mean()) > 0.3  # the comparison is not about zeros only
    torch.testing.assert_close(fused, separate, rtol=1e-12 if dtype == torch.float64 else 1e-6, atol=0)


def test_blocks_and_workers_give_identical_results(staircase):
    specs = [{"type": "light", "selection": {"type": "trained", "seed": 1}, "point": "spherical"},
             {"type": "light", "selection": "uniform", "point": "uniform-area"}]
    techniques = make_scene_techniques(staircase, specs, torch.Generator().manual_seed(1))
    points = staircase.shading_points(torch.float64).points.index(slice(0, 500))
    results = [sample_direct_illumination(staircase, points, techniques, [1, 1], 4, torch.Generator().manual_seed(7),
                                          block_samples=1000, workers=workers) for workers in (1, 2)]
    f1, pdf1, counts1 = results[0]
    f2, pdf2, counts2 = results[1]
    assert f1.shape == (500, 4, 2, 3) and pdf1.shape == (500, 4, 2, 2) and counts1 == counts2 == [1, 1]
    assert torch.equal(f1, f2) and torch.equal(pdf1, pdf2)
    assert float((f1 > 0).double().mean()) > 0.1
    # every block is a proper sample set: the technique that drew a sample with f > 0 has pdf > 0 there
    own = torch.tensor([0, 1])
    own_pdf = pdf1.gather(-1, own.expand(500, 4, 2)[..., None]).squeeze(-1)
    assert not bool(((f1.sum(-1) > 0) & (own_pdf == 0)).any())
    with pytest.raises(ValueError, match="block_samples"):
        sample_direct_illumination(staircase, points, techniques, [1, 1], 4, torch.Generator(), block_samples=0)
    with pytest.raises(ValueError, match="workers"):
        sample_direct_illumination(staircase, points, techniques, [1, 1], 4, torch.Generator(), workers=0)


def test_float32_light_samples_never_miss_their_own_light():
    """Tiny and large rectangles (0.003..3 m) at 0.1..30 m, seen from random points: in float32 every
    light sample of a samplable light gets a positive pdf from its own technique (before the edge
    tolerance, ~3 in 94,000 samples fell outside their light's (u, v) square by rounding)."""
    generator = torch.Generator().manual_seed(5)
    count, samples = 400, 256

    def rand(*shape):
        return torch.rand(*shape, generator=generator, dtype=torch.float64)

    normal = torch.nn.functional.normalize(torch.randn(count, 3, generator=generator, dtype=torch.float64), dim=-1)
    helper = torch.where(normal[:, 2:].abs() < 0.9, torch.tensor([0.0, 0, 1]).double(),
                         torch.tensor([1.0, 0, 0]).double())
    axis_u = torch.nn.functional.normalize(torch.linalg.cross(helper, normal), dim=-1)
    axis_v = torch.linalg.cross(normal, axis_u)
    edge_u, edge_v = axis_u * 10 ** (rand(count, 1) * 3 - 2.5), axis_v * 10 ** (rand(count, 1) * 3 - 2.5)
    # light centre at x + center: x lies on the emitting side, at 0.1..30 m
    center = -(10 ** (rand(count, 1) * 2.5 - 1)) * normal  # the light (normal = +normal) faces x
    position = torch.randn(count, 3, generator=generator, dtype=torch.float64) * 3
    corner = position + center - 0.5 * edge_u - 0.5 * edge_v
    shading = -normal  # the point looks at the light
    misses = {}
    for sampler_class in (UniformAreaSampler, SphericalSampler):
        total = 0
        for light in range(0, count, 100):  # 100 points x 1 light each, one light set per call
            rows = slice(light, light + 100)
            lights = QuadLights(corner[rows], edge_u[rows], edge_v[rows], torch.ones(100, 3)).to(torch.float32)
            points = ShadingPoints(position[rows].float(), shading[rows].float(), shading[rows].float(),
                                   torch.ones(100, 3), torch.zeros(100))
            technique = LightTechnique(UniformSelection(100), sampler_class(lights))
            own = torch.arange(100)[:, None].expand(100, samples)
            directions = technique.point_sampler.sample(points, own, rand(100, samples, 2).float())
            able = technique.point_sampler.can_sample(points)[torch.arange(100), torch.arange(100)]
            assert bool(able.all())
            hits = intersect_lights(points.position, directions, lights)
            own_pdf = technique.point_sampler.pdf(points, directions, hits)[torch.arange(100), :, torch.arange(100)]
            total += int((own_pdf <= 0).sum())
            single_hit = intersect_parallelogram(points.position[:, None], directions, lights.corner[:, None],
                                                 lights.edge_u[:, None], lights.edge_v[:, None])[0]
            total += int((~single_hit).sum())
        misses[sampler_class.name] = total
    assert misses == {"uniform-area": 0, "spherical": 0}, misses
