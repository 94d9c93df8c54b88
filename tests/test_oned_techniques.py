"""1-D techniques: batched parameters, dtypes, validation, spec building.

Normalisation, cdf consistency and chi-square of the samplers of every registered 1-D technique
(every example of TECHNIQUES_1D, float32 and float64) are the generated contract tests,
tests/test_technique_contracts.py (mislab.testing.check_technique_1d)."""

import math

import pytest
import torch

from mislab.techniques.oned import (LinearRamp, Mixture, PiecewiseConstant, TruncatedNormal, Uniform,
                                    make_technique)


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
    (lambda: make_technique({"type": "uniform", "width": 2}), r"^width: unknown option of 1-D technique 'uniform'; choose one of \['low', 'high'\]"),
    (lambda: make_technique({"type": "uniform", "low": 2.0}), "^high: must be greater than low"),
    (lambda: make_technique({"type": "mixture", "components": [{"type": "uniform", "hi": 1}]}, path="fixed.1"),
     r"key 'fixed\[1\]\.components\[0\]\.hi'"),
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
