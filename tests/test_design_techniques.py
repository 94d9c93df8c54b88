"""Learned direct-illumination techniques (mislab.techniques.learned): normalisation, sampler vs pdf, gradients."""

from __future__ import annotations

import math

import torch

from mislab.techniques.learned import LearnedGridSelection, LearnedPlaneSampler, slerp_towards
from mislab.techniques.geometry import QuadLights, ShadingPoints
from mislab.techniques.light_points import (ParallelSampler, SphericalSampler, UniformAreaSampler,
                                            spherical_rectangle_solid_angle)
from mislab.techniques.light_selection import GridLightSelection, LightTechnique, UniformSelection

DT = torch.float64


def _light() -> QuadLights:
    # a 1 x 1 light at height 2 facing down (normal -z): edge_u x edge_v = -z
    return QuadLights(corner=torch.tensor([[-0.5, -0.5, 2.0]], dtype=DT), edge_u=torch.tensor([[0.0, 1.0, 0.0]], dtype=DT),
                      edge_v=torch.tensor([[1.0, 0.0, 0.0]], dtype=DT), radiance=torch.ones(1, 3, dtype=DT))


def _points() -> ShadingPoints:
    # a floor point (parallel to the light) and a wall point tilted 60 degrees
    tilt = math.radians(60.0)
    position = torch.tensor([[0.3, 0.1, 0.0], [1.2, 0.0, 0.5]], dtype=DT)
    normal = torch.tensor([[0.0, 0.0, 1.0], [-math.sin(tilt), 0.0, math.cos(tilt)]], dtype=DT)
    wo = normal.clone()
    return ShadingPoints(position, normal, wo, torch.full((2, 3), 0.5, dtype=DT), torch.zeros(2, dtype=DT))


def test_slerp_endpoints_are_uniform_area_and_parallel():
    lights, points = _light(), _points()
    generator = torch.Generator().manual_seed(1)
    directions = SphericalSampler(lights).sample(points, torch.zeros(2, 256, dtype=torch.long),
                                                 torch.rand(2, 256, 2, generator=generator, dtype=DT))
    at_zero = LearnedPlaneSampler(lights, 0.0).pdf(points, directions)
    assert torch.allclose(at_zero, UniformAreaSampler(lights).pdf(points, directions), rtol=1e-9)
    at_one = LearnedPlaneSampler(lights, 1.0).pdf(points, directions)
    assert torch.allclose(at_one, ParallelSampler(lights).pdf(points, directions), rtol=1e-9)
    unit = slerp_towards(points.normal, points.normal.flip(0), torch.tensor([0.3, 0.7], dtype=DT))
    assert torch.allclose(unit.norm(dim=-1), torch.ones(2, dtype=DT))


def test_learned_plane_pdf_integrates_to_one_and_sampler_follows_it():
    lights, points = _light(), _points()
    sampler = LearnedPlaneSampler(lights, 0.45)
    samples = 200_000
    generator = torch.Generator().manual_seed(2)
    omega = spherical_rectangle_solid_angle(points.position[:, None], lights.corner[None], lights.edge_u[None],
                                            lights.edge_v[None])[:, 0]                      # [P] exact sr
    with torch.no_grad():
        # (1) int p dw = Omega * E_{w ~ uniform in the light's solid angle}[p(w)] = 1
        uniform_dirs = SphericalSampler(lights).sample(points, torch.zeros(2, samples, dtype=torch.long),
                                                       torch.rand(2, samples, 2, generator=generator, dtype=DT))
        values = sampler.pdf(points, uniform_dirs)[..., 0] * omega[:, None]
        mean, stderr = values.mean(-1), values.std(-1) / math.sqrt(samples)
        assert bool(((mean - 1).abs() < 5 * stderr).all()), (mean, stderr)
        # (2) samples of the learned sampler: E[1 / p(w)] = Omega (exact), checks sampler == pdf
        own = sampler.sample(points, torch.zeros(2, samples, dtype=torch.long),
                             torch.rand(2, samples, 2, generator=generator, dtype=DT))
        inverse = 1.0 / sampler.pdf(points, own)[..., 0]
        mean, stderr = inverse.mean(-1), inverse.std(-1) / math.sqrt(samples)
        assert bool(((mean - omega).abs() < 5 * stderr).all()), (mean, omega, stderr)


def test_plane_pdf_gradient_matches_finite_differences():
    lights, points = _light(), _points()
    generator = torch.Generator().manual_seed(3)
    directions = SphericalSampler(lights).sample(points, torch.zeros(2, 64, dtype=torch.long),
                                                 torch.rand(2, 64, 2, generator=generator, dtype=DT))
    sampler = LearnedPlaneSampler(lights, 0.3)

    fraction = sampler.fraction
    value = torch.log(sampler.pdf(points, directions)[..., 0]).sum()
    value.backward()
    analytic = float(fraction.grad)
    step = 1e-6
    with torch.no_grad():
        fraction += step
        up = float(torch.log(sampler.pdf(points, directions)[..., 0]).sum())
        fraction -= 2 * step
        down = float(torch.log(sampler.pdf(points, directions)[..., 0]).sum())
    numeric = (up - down) / (2 * step)
    assert abs(analytic - numeric) < 1e-6 * max(1.0, abs(numeric)), (analytic, numeric)


def test_learned_selection_initialisation_and_normalisation():
    bounds = torch.tensor([[-2.0, -2.0, -1.0], [2.0, 2.0, 3.0]], dtype=DT)
    table = torch.softmax(torch.randn(8, 3, generator=torch.Generator().manual_seed(4), dtype=DT), -1)
    base = GridLightSelection(bounds, 2, table)
    assert torch.allclose(LearnedGridSelection(bounds, 2, 3).table, torch.full((8, 3), 1 / 3, dtype=DT))
    trained_start = LearnedGridSelection(bounds, 2, 3)
    trained_start.start_from(table)
    assert torch.allclose(trained_start.table, table)
    positions = torch.rand(50, 3, generator=torch.Generator().manual_seed(6), dtype=DT) * 4 - 2
    assert torch.equal(trained_start.cell_index(positions), base.cell_index(positions))   # the same cells
    # inside a LightTechnique the pdf is differentiable in the logits
    lights = QuadLights(corner=torch.tensor([[-0.5, -0.5, 2.0], [0.8, -0.5, 2.0], [-1.5, 0.5, 2.0]], dtype=DT),
                        edge_u=torch.tensor([[0.0, 0.5, 0.0]] * 3, dtype=DT),
                        edge_v=torch.tensor([[0.5, 0.0, 0.0]] * 3, dtype=DT), radiance=torch.ones(3, 3, dtype=DT))
    technique = LightTechnique(trained_start, SphericalSampler(lights))
    points = _points()
    directions = technique.sample(points, 32, torch.Generator().manual_seed(5))
    technique.pdf(points, directions).sum().backward()
    assert trained_start.logits.grad is not None and bool(torch.isfinite(trained_start.logits.grad).all())
    assert float(trained_start.logits.grad.abs().sum()) > 0
