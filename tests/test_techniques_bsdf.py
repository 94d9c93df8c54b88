"""BSDF techniques: Lambertian and normalized Phong values, energy, pdf normalization, sampling.

Sphere quadrature: Gauss-Legendre in z = cos(theta) times the midpoint rule in phi (world frame, not
the lobe frame); tolerance 10 x the difference to the half-resolution rule. Monte Carlo: 5 standard
errors. Chi-square: bins in world (z, phi), expected masses by per-bin Gauss rules, reject at p < 1e-4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
import torch

from mislab.techniques import BSDFTechnique, ShadingPoints, bsdf_pdf, evaluate_brdf, make_technique
from mislab.testing.techniques import fixture_points as make_points


pytestmark = pytest.mark.usefixtures("single_torch_thread")  # tests/conftest.py


def sphere_rule(z_order: int, phi_order: int, z_range=(-1.0, 1.0), phi_range=(0.0, 2 * math.pi)):
    """Directions [n, 3] and weights [n] (d omega = dz dphi) over a (z, phi) box."""
    x, w = np.polynomial.legendre.leggauss(z_order)
    z0, z1 = z_range
    z = z0 + (z1 - z0) * 0.5 * (x + 1)
    wz = (z1 - z0) * 0.5 * w
    p0, p1 = phi_range
    phi = p0 + (p1 - p0) * (np.arange(phi_order) + 0.5) / phi_order
    wphi = np.full(phi_order, (p1 - p0) / phi_order)
    Z, PHI = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(np.clip(1 - Z**2, 0, None))
    directions = np.stack([r * np.cos(PHI), r * np.sin(PHI), Z], axis=-1).reshape(-1, 3)
    return directions, np.outer(wz, wphi).reshape(-1)


def sphere_integral(fn, points: ShadingPoints, z_order=300, phi_order=600):
    """Per point, the sphere integral of fn(points, directions [P, n, 3]) -> [P, n] at two resolutions."""
    values = []
    for zo, po in ((z_order, phi_order), (z_order // 2, phi_order // 2)):
        directions, weights = sphere_rule(zo, po)
        d = torch.tensor(directions, dtype=points.position.dtype)[None].expand(points.count, -1, -1)
        values.append((fn(points, d).double() * torch.tensor(weights)).sum(-1))
    return values


def test_pdf_integrates_to_one_on_mixed_batch():
    points = make_points()  # exponents 0, 30, 0, 5 in one batch
    high, low = sphere_integral(bsdf_pdf, points)
    tolerance = 10 * (high - low).abs() + 1e-9
    assert bool(((high - 1).abs() <= tolerance).all()), (high, low)


def test_phong_energy_at_most_albedo():
    """Directional albedo integral f cos over the hemisphere <= albedo; = albedo at normal incidence."""
    normal = torch.tensor([[0.0, 0.0, 1.0]] * 4, dtype=torch.float64)
    angles = torch.tensor([0.0, 0.5, 1.0, 1.4], dtype=torch.float64)
    wo = torch.stack([torch.sin(angles), torch.zeros(4, dtype=torch.float64), torch.cos(angles)], -1)
    for exponent in (0.0, 1.0, 10.0, 200.0):
        points = ShadingPoints(torch.zeros(4, 3, dtype=torch.float64), normal, wo,
                               torch.ones(4, 3, dtype=torch.float64), torch.full((4,), exponent, dtype=torch.float64))
        def reflected(p, d):
            return evaluate_brdf(p, d)[..., 0] * (d * p.normal[:, None]).sum(-1).clamp(min=0)
        high, low = sphere_integral(reflected, points, 240, 480)
        error = 10 * (high - low).abs() + 1e-9
        assert bool((high <= 1 + error).all()), (exponent, high)
        assert abs(float(high[0]) - 1) <= float(error[0]), (exponent, high[0])
        assert bool((high[1:] < high[0] + error[0]).all())  # energy lost to the horizon at grazing wo
        # Monte Carlo with the BSDF sampler agrees (f cos / pdf; zero variance for Lambertian)
        technique = BSDFTechnique()
        directions = technique.sample(points, 40000, torch.Generator().manual_seed(1))
        pdf = technique.pdf(points, directions)
        ratio = torch.where(pdf > 0, reflected(points, directions) / pdf.clamp(min=1e-300), torch.zeros_like(pdf))
        mean = ratio.mean(-1)
        standard_error = ratio.std(-1) / math.sqrt(ratio.shape[-1])
        assert bool(((mean - high).abs() <= 5 * standard_error + error).all()), (exponent, mean, high)


def test_brdf_values():
    points = make_points()
    mirror = 2 * (points.wo * points.normal).sum(-1, keepdim=True) * points.normal - points.wo
    below = -points.normal
    values = evaluate_brdf(points, torch.stack([mirror, below], 1))
    exponent = points.exponent
    peak = torch.where(exponent > 0, (exponent + 2) / (2 * math.pi), torch.full_like(exponent, 1 / math.pi))
    assert torch.allclose(values[:, 0], points.albedo * peak[:, None])
    assert bool((values[:, 1] == 0).all())
    # reciprocity of the modified Phong BRDF: f(wo, wi) = f(wi, wo)
    wi = torch.nn.functional.normalize(points.normal + torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64), dim=-1)
    swapped = ShadingPoints(points.position, points.normal, wi, points.albedo, points.exponent)
    forward = evaluate_brdf(points, wi[:, None])
    backward = evaluate_brdf(swapped, points.wo[:, None])
    assert torch.allclose(forward, backward)


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_samples_follow_pdf(index):
    """Chi-square of BSDF samples in world (z, phi) bins for each point of a MIXED batch."""
    points = make_points()
    count, z_bins, phi_bins = 40000, 10, 12
    directions = BSDFTechnique().sample(points, count, torch.Generator().manual_seed(index))[index]
    z = directions[:, 2].clamp(-1, 1 - 1e-12).numpy()
    phi = np.mod(np.arctan2(directions[:, 1].numpy(), directions[:, 0].numpy()), 2 * math.pi)
    observed, _, _ = np.histogram2d(z, phi, bins=[z_bins, phi_bins], range=[[-1, 1], [0, 2 * math.pi]])
    one = points.index(slice(index, index + 1))
    expected = np.zeros((z_bins, phi_bins))
    for a in range(z_bins):
        for b in range(phi_bins):
            d, w = sphere_rule(16, 16, (-1 + 2 * a / z_bins, -1 + 2 * (a + 1) / z_bins),
                               (2 * math.pi * b / phi_bins, 2 * math.pi * (b + 1) / phi_bins))
            expected[a, b] = float((bsdf_pdf(one, torch.tensor(d)[None])[0].numpy() * w).sum()) * count
    observed, expected = observed.reshape(-1), expected.reshape(-1)
    assert abs(expected.sum() - count) < 1e-3 * count
    small = expected < 5
    assert observed[expected == 0].sum() == 0
    observed = np.append(observed[~small], observed[small].sum())
    expected = np.append(expected[~small], expected[small].sum())
    keep = expected > 0
    statistic = ((observed[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    pvalue = scipy.stats.chi2.sf(statistic, keep.sum() - 1)
    assert pvalue > 1e-4, pvalue


def test_pdf_positive_at_samples_and_float32():
    points64 = make_points()
    technique = make_technique({"type": "bsdf"}, lights=None)
    directions = technique.sample(points64, 5000, torch.Generator().manual_seed(0))
    pdf = technique.pdf(points64, directions)
    assert bool((pdf > 0).all()) and bool(torch.isfinite(pdf).all())
    assert torch.allclose(directions.norm(dim=-1), torch.ones((), dtype=torch.float64))
    points32 = make_points(torch.float32)
    pdf32 = technique.pdf(points32, directions.float())
    assert pdf32.dtype == torch.float32
    assert torch.allclose(pdf32.double(), pdf, rtol=1e-3, atol=1e-6)
    samples32 = technique.sample(points32, 100, torch.Generator().manual_seed(0))
    assert samples32.dtype == torch.float32 and bool(torch.isfinite(samples32).all())
    # lobe directions below the surface are legal samples with f = 0 (glossy point 1, grazing lobe)
    below = (directions * points64.normal[:, None]).sum(-1) <= 0
    values = evaluate_brdf(points64, directions)
    assert bool((values[below] == 0).all())


def test_bsdf_errors():
    points = make_points()
    bad = ShadingPoints(points.position, points.normal, points.wo, points.albedo, -points.exponent - 1)
    with pytest.raises(ValueError, match="exponent"):
        bsdf_pdf(bad, torch.zeros(4, 2, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="directions"):
        evaluate_brdf(points, torch.zeros(3, 2, 3, dtype=torch.float64))
