"""Tests of the design module (Sec. 8.3 generalized): objective vs exact theory, gradients, training, samplers."""

from __future__ import annotations

import math

import pytest
import torch
from scipy import stats

from mislab import theory
from mislab.design.objective import (balance_variance, importance_weighted_system, optimal_variance,
                                     power_variance)
from mislab.design.oned import BumpIntegrands, LearnedTruncatedNormalMixture
from mislab.techniques.oned import Mixture, TruncatedNormal, Uniform

DT = torch.float64


def _problem():
    integrand = BumpIntegrands([[0.25, 0.7]], [[1.0, 0.3]], [0.05, 0.07], offset=0.05)
    fixed = [Uniform(0.0, 1.0, dtype=DT),
             Mixture([TruncatedNormal(0.25, 0.06, 0, 1, dtype=DT), TruncatedNormal(0.7, 0.1, 0, 1, dtype=DT)],
                     [0.6, 0.4], dtype=DT)]
    learned = LearnedTruncatedNormalMixture([0.4, 0.65], [0.15, 0.1], [0.3, 0.7], 0.0, 1.0, 1e-3, DT)
    return integrand, fixed, learned


def _mc_terms(integrand, fixed, learned, samples, seed, counts):
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(samples, generator=generator, dtype=DT)
    f = integrand(x)                                                        # [1, S]
    pdf = torch.stack([t.pdf(x) for t in fixed] + [learned.pdf(x)], -1).unsqueeze(0)  # [1, S, N]
    q = torch.ones_like(f)
    return f, pdf, q


def _replicate_z(values: torch.Tensor, exact) -> torch.Tensor:
    """|mean over replicas - exact| in standard errors of that mean (replicas on dim 0)."""
    replicas = values.shape[0]
    return (values.mean(0) - exact).abs() / (values.std(0) / math.sqrt(replicas))


def test_objective_matches_exact_optimal_variance():
    """Every importance-weighted estimate of the objective module against the exact theory.

    R = 32 independent replica problems (the batch dim) of S = 8192 uniform training samples each;
    the mean over replicas must lie within 5 standard errors (t with 31 dof: two-sided p ~ 2e-5 per
    quantity, ~23 quantities) of the exact value. The nonlinear estimates (alpha solved from the
    same samples, squared means) carry an O(1/S) bias, measured below 0.3 of that standard error.
    """
    integrand, fixed, learned = _problem()
    counts = [1, 2, 1]
    exact = theory.IntervalProblem(lambda x: integrand(x)[0], fixed + [learned.to_technique()], counts,
                                   0.0, 1.0, integrand.breakpoints().tolist())
    replicas, samples = 32, 1 << 13
    generator = torch.Generator().manual_seed(3)
    x = torch.rand(replicas, samples, generator=generator, dtype=DT)
    f = integrand(x.reshape(-1))[0].reshape(replicas, samples)                   # [R, S]
    pdf = torch.stack([t.pdf(x) for t in fixed] + [learned.pdf(x)], -1)          # [R, S, N]
    q = torch.ones_like(f)
    with torch.no_grad():
        for name, values, exact_value in (
                ("optimal", optimal_variance(f, pdf, q, counts), exact.optimal_variance()),
                ("balance", balance_variance(f, pdf, q, counts), exact.variance("balance")),
                ("power", power_variance(f, pdf, q, counts), exact.variance("power"))):
            assert values.shape == (replicas,)
            assert float(_replicate_z(values, exact_value)) < 5.0, (name, float(values.mean()), exact_value)
        matrix, vector, _ = importance_weighted_system(f, pdf, q, counts)
        assert float(_replicate_z(matrix, exact.technique_matrix()).max()) < 5.0
        assert float(_replicate_z(vector, exact.contribution_vector()).max()) < 5.0


def test_objective_gradient_matches_finite_differences():
    integrand, fixed, learned = _problem()
    counts = [1, 1, 1]
    f, _, q = _mc_terms(integrand, fixed, learned, 2048, 5, counts)
    generator = torch.Generator().manual_seed(5)
    x = torch.rand(2048, generator=generator, dtype=DT)
    fixed_pdf = torch.stack([t.pdf(x) for t in fixed], -1)
    names = [name for name, _ in learned.named_parameters()]
    shapes = [p.shape for p in learned.parameters()]

    def objective(flat):
        offset, values = 0, {}
        for name, shape in zip(names, shapes):
            values[name] = flat[offset: offset + shape.numel()].reshape(shape)
            offset += shape.numel()
        result = torch.func.functional_call(learned, values, (x,))
        pdf = torch.cat([fixed_pdf, result.unsqueeze(-1)], -1).unsqueeze(0)
        return optimal_variance(f, pdf, q, counts).sum()

    flat = torch.cat([p.detach().reshape(-1) for p in learned.parameters()]).requires_grad_(True)
    assert torch.autograd.gradcheck(objective, (flat,), eps=1e-6, atol=1e-8, rtol=1e-5)


def test_tiny_design_run_lowers_objective(tmp_path):
    from mislab.design.run import run_config

    raw = {"design": "oned", "seed": 2, "show_progress": False, "threads": 1,
           "integrands": {"type": "bumps", "centres": [0.25, 0.7], "widths": [0.05, 0.07],
                          "heights": [[1.0, 0.3], [0.0, 0.3]], "offset": 0.05},
           "fixed": [{"type": "uniform"}, {"type": "truncated_normal", "loc": 0.3, "scale": 0.08}],
           "learned": {"loc": [0.5], "scale": [0.3]}, "counts": [1, 1, 1], "objectives": ["optimal"],
           "training": {"samples": 2048, "steps": 40, "learning_rate": 0.15}}
    metrics = run_config(raw, tmp_path)
    trained = metrics["results"]["trained"]["optimal"]
    # the only shape missing from span{uniform, bump-at-0.3} is the second bump (0.7, width 0.07):
    # the learned technique must find it, and the exact optimal variance must drop (converged: 0.59x)
    assert trained["objective_last"] < 0.7 * trained["objective_first"]
    assert trained["exact"]["optimal"] < 0.7 * metrics["results"]["fixed_plus_initial"]["optimal"]
    assert abs(trained["technique"]["loc"][0] - 0.7) < 0.02
    assert abs(trained["technique"]["scale"][0] - 0.07) < 0.02
    for name in ("metrics.json", "learned.pt", "learned.json", "objective.png", "summary.md"):
        assert (tmp_path / name).is_file()


def test_config_error_names_key(tmp_path):
    from mislab.config import ConfigError
    from mislab.design.run import run_config

    with pytest.raises(ConfigError, match="training.steps"):
        run_config({"design": "oned", "training": {"steps": -1}}, tmp_path)
    with pytest.raises(ConfigError, match="design"):
        run_config({"design": "nope"}, tmp_path)


def test_learned_mixture_normalised_and_sampler_follows_pdf():
    _, _, learned = _problem()
    nodes, weights = theory.gauss_legendre_rule(0.0, 1.0, learned.to_technique().breakpoints())
    with torch.no_grad():
        assert abs(float(learned.pdf(nodes) @ weights) - 1.0) < 1e-10
        samples = learned.sample(40000, torch.Generator().manual_seed(7))
    assert float(samples.min()) >= 0.0 and float(samples.max()) <= 1.0
    edges = torch.linspace(0.0, 1.0, 41, dtype=DT)
    observed = torch.histc(samples, bins=40, min=0.0, max=1.0)
    technique = learned.to_technique()
    expected = (technique.cdf(edges[1:]) - technique.cdf(edges[:-1])) * samples.numel()
    keep = expected > 5
    statistic = float((((observed - expected) ** 2 / expected)[keep]).sum())
    assert stats.chi2.sf(statistic, int(keep.sum()) - 1) > 1e-4


def test_objectives_float32_and_degenerate_inputs():
    integrand, fixed, learned = _problem()
    counts = [1, 1, 1]
    f, pdf, q = _mc_terms(integrand, fixed, learned, 4096, 11, counts)
    pdf = pdf.detach()
    for objective in (optimal_variance, balance_variance, power_variance):
        double = objective(f, pdf, q, counts)
        single = objective(f.float(), pdf.float(), q.float(), counts)
        assert single.dtype == torch.float32
        assert torch.allclose(single.double(), double, rtol=2e-3)
    # f = 0 everywhere: every variance is exactly 0
    for objective in (optimal_variance, balance_variance, power_variance):
        assert float(objective(torch.zeros_like(f), pdf, q, counts).abs().max()) == 0.0
    # a technique whose pdf is 0 everywhere: finite, and the optimal variance equals that of the others
    dead = torch.cat([pdf[..., :2], torch.zeros_like(pdf[..., :1])], -1)
    value = optimal_variance(f, dead, q, counts)
    assert bool(torch.isfinite(value).all())
    assert torch.allclose(value, optimal_variance(f, pdf[..., :2], q, counts[:2]), rtol=1e-9)
