"""1-D techniques: exact samplers (chi-square), normalised pdfs, cdf consistency, validation."""

import math

import pytest
import torch
from scipy import stats

from mislab.techniques.oned import (LinearRamp, Mixture, PiecewiseConstant, TruncatedNormal, Uniform,
                                    make_technique)
from mislab.theory import gauss_legendre_rule


def _techniques(dtype):
    return {
        "uniform": Uniform(-1.0, 2.0, dtype=dtype),
        "truncated_normal": TruncatedNormal(0.3, 0.1, 0.0, 1.0, dtype=dtype),
        "truncated_normal_tail": TruncatedNormal(-0.5, 0.3, 0.0, 1.0, dtype=dtype),
        "histogram": PiecewiseConstant([0.0, 0.2, 0.5, 0.6, 1.0], [1.0, 0.0, 3.0, 0.5], dtype=dtype),
        "ramp_up": LinearRamp(0.0, 2.0, 0.0, 1.0, dtype=dtype),
        "ramp_down": LinearRamp(0.0, 1.0, 3.0, 0.5, dtype=dtype),
        "ramp_flat": LinearRamp(0.0, 1.0, 1.0, 1.0, dtype=dtype),
        "mixture": Mixture([Uniform(0.0, 1.0, dtype=dtype), TruncatedNormal(0.7, 0.05, 0.0, 1.0, dtype=dtype)],
                           [0.3, 0.7]),
    }


@pytest.mark.parametrize("name", list(_techniques(torch.float64)))
def test_pdf_integrates_to_one_and_matches_cdf(name):
    technique = _techniques(torch.float64)[name]
    low, high = (float(v) for v in technique.support)
    nodes, weights = gauss_legendre_rule(low, high, technique.breakpoints(), order=20, panels=8)
    assert abs(float(technique.pdf(nodes) @ weights) - 1.0) < 1e-10
    # cdf(x) = int_low^x pdf: check at a few interior points with a rule on [low, x]
    for fraction in (0.13, 0.5, 0.77):
        x = low + fraction * (high - low)
        sub_nodes, sub_weights = gauss_legendre_rule(low, x, technique.breakpoints(), order=20, panels=8)
        assert abs(float(technique.pdf(sub_nodes) @ sub_weights) - float(technique.cdf(torch.tensor(x, dtype=torch.float64)))) < 1e-10
    assert float(technique.pdf(torch.tensor(high + 1.0, dtype=torch.float64))) == 0.0
    assert float(technique.pdf(torch.tensor(low - 1.0, dtype=torch.float64))) == 0.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", list(_techniques(torch.float64)))
def test_sampler_chi_square(name, dtype):
    technique = _techniques(dtype)[name]
    generator = torch.Generator().manual_seed(1234)
    samples = technique.sample((200_000,), generator)
    assert samples.dtype == dtype and samples.shape == (200_000,)
    low, high = (float(v) for v in technique.support)
    assert float(samples.min()) >= low and float(samples.max()) <= high
    # 40 bins of equal width; expected counts from the exact cdf
    edges = torch.linspace(low, high, 41, dtype=torch.float64)
    probabilities = technique.cdf(edges.to(dtype)).double().diff()
    keep = probabilities > 1e-6
    observed = torch.histogram(samples.double(), bins=edges).hist
    expected = probabilities * samples.numel()
    chi2 = float(((observed - expected)[keep] ** 2 / expected[keep]).sum())
    assert float(observed[~keep].sum()) <= 2  # bins of (almost) zero mass get (almost) nothing
    dof = int(keep.sum()) - 1
    assert stats.chi2.sf(chi2, dof) > 1e-5, (name, chi2, dof)


def test_batched_parameters_sample_each_member():
    locs = torch.tensor([0.2, 0.5, 0.8], dtype=torch.float64)
    technique = TruncatedNormal(locs, 0.05, 0.0, 1.0)
    samples = technique.sample((50_000,), torch.Generator().manual_seed(7))
    assert samples.shape == (50_000, 3)
    assert technique.pdf(samples).shape == (50_000, 3)
    standard_error = 0.05 / math.sqrt(50_000)
    assert torch.allclose(samples.mean(0), locs, atol=5 * standard_error)
    histogram = PiecewiseConstant(torch.tensor([[0.0, 0.5, 1.0], [0.0, 0.1, 1.0]]), torch.tensor([[1.0, 3.0], [1.0, 0.0]]))
    x = histogram.sample((40_000,), torch.Generator().manual_seed(3))
    assert x.shape == (40_000, 2)
    # member 0: P(x > 0.5) = 0.75; member 1: all mass in [0, 0.1]
    assert abs(float((x[:, 0] > 0.5).double().mean()) - 0.75) < 5 * math.sqrt(0.75 * 0.25 / 40_000)
    assert float(x[:, 1].max()) <= 0.1


def test_float32_pdf_dtype():
    technique = LinearRamp(0.0, 1.0, 0.5, 2.0, dtype=torch.float32)
    x = technique.sample((10,))
    assert technique.pdf(x).dtype == torch.float32


@pytest.mark.parametrize("build, argument", [
    (lambda: Uniform(1.0, 0.0), "high"),
    (lambda: TruncatedNormal(0.0, -1.0), "scale"),
    (lambda: TruncatedNormal(0.0, float("nan")), "scale"),
    (lambda: PiecewiseConstant([0.0, 1.0, 0.5], [1.0, 1.0]), "edges"),
    (lambda: PiecewiseConstant([0.0, 1.0], [1.0, 1.0]), "values"),
    (lambda: PiecewiseConstant([0.0, 1.0], [-1.0]), "values"),
    (lambda: LinearRamp(0.0, 1.0, -1.0, 1.0), "start"),
    (lambda: LinearRamp(0.0, 1.0, 0.0, 0.0), "start"),
    (lambda: Mixture([Uniform(0.0, 1.0)], [1.0, 2.0]), "weights"),
    (lambda: make_technique({"type": "gamma"}), "type"),
    (lambda: make_technique({"type": "uniform", "width": 2}), "spec"),
])
def test_validation_names_the_argument(build, argument):
    with pytest.raises(ValueError, match=argument):
        build()


def test_make_technique_mixture():
    technique = make_technique({"type": "mixture", "weights": [1, 3], "components": [
        {"type": "uniform", "low": 0, "high": 1}, {"type": "linear_ramp", "low": 0, "high": 1, "start": 0, "end": 1}]},
        dtype=torch.float64)
    x = torch.tensor([0.25, 0.75], dtype=torch.float64)
    assert torch.allclose(technique.pdf(x), 0.25 * 1.0 + 0.75 * 2 * x)
