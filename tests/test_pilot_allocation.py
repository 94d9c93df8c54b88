"""Per-pixel sample allocation from a pilot pass (mislab.experiments.allocation, issue 13 item 2, scenes).

The re-weighted pilot estimate of V(n) is checked against the exact 1-D theory
(mislab.allocation.continuous_optimal_variance / continuous_balance_variance); the allocated render
runs through the real runner on the synthetic 'scene' of test_experiments_runner (f_p = a_p 3 x^2 on
[0, 1], techniques uniform and 2x: integral a_p known exactly), where its unbiasedness is z-tested.
"""

from __future__ import annotations

import math

import pytest
import torch
from test_experiments_runner import _config, fake_backend  # noqa: F401  (fixture)

from mislab.allocation import continuous_balance_variance, continuous_optimal_variance
from mislab.config import ConfigError
from mislab.experiments import runner
from mislab.experiments.allocation import (AllocationOptions, candidate_counts, choose_counts, pilot_variances,
                                           region_index)
from mislab.theory import gauss_legendre_rule

CANDIDATES = [[1, 1], [1, 2], [2, 1], [1, 3], [3, 1], [1, 4]]


def _f(x):
    return 5 * x ** 4                                                   # int_0^1 = 1, not in span{1, 2x}


def _pilot_draws(replicas: int, iterations: int, seed: int, dtype=torch.float64):
    """n0 = (1, 1): one uniform and one linear (pdf 2x) sample per iteration: f [R, K, 2, 1], pdf [R, K, 2, 2]."""
    generator = torch.Generator().manual_seed(seed)
    u = torch.rand(replicas, iterations, 2, generator=generator, dtype=torch.float64)
    x = torch.stack([u[..., 0], u[..., 1].sqrt()], dim=-1)
    pdf = torch.stack([torch.ones_like(x), 2 * x], dim=-1)
    return _f(x)[..., None].to(dtype), pdf.to(dtype)


def _exact(function):
    nodes, weights = gauss_legendre_rule(0.0, 1.0, order=32, panels=8)
    pdf = torch.stack([torch.ones_like(nodes), 2 * nodes], dim=-1)
    return function(_f(nodes), pdf, torch.tensor(CANDIDATES, dtype=torch.float64), weights)


@pytest.mark.parametrize("rule, theory", [("optimal", continuous_optimal_variance),
                                          ("balance", continuous_balance_variance)])
def test_reweighted_pilot_variance_matches_exact_theory(rule, theory):
    """<V(n)> from n0 = (1, 1) samples, re-weighted to each candidate n, against the exact V(n): 40 replicas of
    K0 = 2000; the replica mean within 4 standard errors (plus the plug-in bias, O(N / K0) relative)."""
    exact = _exact(theory)
    f, pdf = _pilot_draws(40, 2000, seed=11)
    estimates = pilot_variances(f, pdf, [1, 1], CANDIDATES, rule)          # [40, G]
    mean, stderr = estimates.mean(0), estimates.std(0) / math.sqrt(40)
    assert torch.all((mean - exact).abs() <= 4 * stderr + 2e-3 * exact), (mean, exact, stderr)
    # the candidates differ by much more than the tolerance: the check can tell them apart
    assert float(exact.max() / exact.min()) > 2.0
    # the rule picks the exact optimum among the candidates (V x C, C = sum n)
    costs = torch.tensor(CANDIDATES, dtype=torch.float64).sum(-1)
    assert int(choose_counts(mean[None], costs)[0]) == int((exact * costs).argmin())


def test_pilot_variance_float32_and_shapes():
    f, pdf = _pilot_draws(3, 64, seed=2, dtype=torch.float32)
    pixels = pilot_variances(f.expand(-1, -1, -1, 3), pdf, [1, 1], CANDIDATES)
    assert pixels.shape == (3, len(CANDIDATES)) and pixels.dtype == torch.float64
    assert torch.allclose(pixels, 3 * pilot_variances(f, pdf, [1, 1], CANDIDATES), rtol=1e-5)   # channels summed


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_pilot_sums_match_the_torch_path(dtype):
    from mislab.estimators.numba_kernels import compiled_kernels
    f, pdf = _pilot_draws(5, 7, seed=4, dtype=dtype)
    f = torch.cat([f, 2 * f, f * 0], dim=-1)
    pdf[0, 0, 0] = 0.0                                                      # a sample no candidate reaches
    rows = torch.cat([pdf, pdf[..., :1, :]], dim=-2)                      # a third sample: a copy of the first ...
    pdf3 = torch.cat([rows, rows[..., :1]], dim=-1)                         # ... from a duplicated technique: A singular
    f3_all = torch.cat([f, f[..., :1, :]], dim=-2)
    three = [c + [1] for c in CANDIDATES]
    for rule in ("optimal", "balance"):
        for f3, draws, counts, candidates in ((f, pdf, [1, 1], CANDIDATES), (f3_all, pdf3, [1, 1, 1], three)):
            with compiled_kernels(False):
                eager = pilot_variances(f3, draws, counts, candidates, rule)
            with compiled_kernels(True):
                compiled = pilot_variances(f3, draws, counts, candidates, rule)
            assert torch.allclose(compiled, eager, rtol=1e-4 if dtype == torch.float32 else 1e-8,
                                  atol=1e-9 * float(eager.abs().max())), (rule, counts)


def test_degenerate_pilot_is_finite_and_keeps_the_pilot_counts():
    """f = 0 at a pixel (every <V> is 0: a tie, n0 kept); K0 = 1 (A from 2 samples: singular, still finite)."""
    f, pdf = _pilot_draws(4, 1, seed=3)
    f[0] = 0.0
    variances = pilot_variances(f, pdf, [1, 1], CANDIDATES)
    assert torch.isfinite(variances).all() and (variances >= 0).all()
    assert torch.equal(variances[0], torch.zeros(len(CANDIDATES), dtype=torch.float64))
    choice = choose_counts(variances, torch.tensor(CANDIDATES, dtype=torch.float64).sum(-1))
    assert int(choice[0]) == 0
    pdf[1, ..., 1] = 0.0                                                    # a technique with pdf 0 at every sample
    assert torch.isfinite(pilot_variances(f, pdf, [1, 1], CANDIDATES)).all()


def test_regions_share_one_choice():
    regions = region_index(torch.arange(16), width=4, region=2)
    assert regions.tolist() == [0, 0, 1, 1, 0, 0, 1, 1, 2, 2, 3, 3, 2, 2, 3, 3]
    variances = torch.tensor([[1.0, 2.0]] * 16)
    variances[[0, 1, 4]] = torch.tensor([1.0, 0.5])                         # region 0: three pixels prefer 1 ...
    variances[5] = torch.tensor([1.0, 5.0])                                 # ... but their sum prefers 0 (4 < 6.5)
    variances[[2, 3, 6, 7]] = torch.tensor([1.0, 0.5])                      # region 1: all prefer 1
    costs = torch.ones(2, dtype=torch.float64)
    assert choose_counts(variances, costs)[[0, 1, 4, 5]].tolist() == [1, 1, 1, 0]
    by_region = choose_counts(variances, costs, regions)
    assert by_region[[0, 1, 4, 5]].tolist() == [0, 0, 0, 0]
    assert by_region[[2, 3, 6, 7]].tolist() == [1, 1, 1, 1]
    assert by_region[8:].tolist() == [0] * 8


def test_default_candidates_are_directions_with_the_pilot_counts_first():
    options = AllocationOptions(max_count=3)
    candidates = candidate_counts(options, [1, 1])
    assert candidates[0] == [1, 1] and [2, 2] not in candidates and [3, 3] not in candidates
    assert sorted(candidates) == sorted([[1, 1], [1, 2], [1, 3], [2, 1], [2, 3], [3, 1], [3, 2]])


def _allocated_config(weighting: dict, seed: int = 3, **options) -> dict:
    config = _config()
    techniques = config["methods"][0]["techniques"]
    config.update(seed=seed, comparisons=[], budget={"samples_per_technique": 8, "equal_time": False})
    config["methods"] = [{"label": "allocated", "techniques": techniques, "weighting": weighting,
                          "allocation": {"pilot_iterations": 2, "max_count": 3} | options}]
    return config


@pytest.mark.parametrize("weighting, reuse", [({"method": "balance"}, True), ({"method": "balance"}, False),
                                              ({"method": "power"}, True)])
def test_allocated_render_is_unbiased(fake_backend, weighting, reuse):  # noqa: F811
    """z-test of the mean signed error over 6 seeds x 316 independent pixels (exact integral a_p): the chosen
    counts depend on the pilot's samples, the render's samples must not (else selection bias)."""
    errors, chosen = [], set()
    for seed in range(6):
        config = runner.parse_config(_allocated_config(weighting, seed=seed, reuse_pilot=reuse))
        experiment = runner.Experiment(config, show_progress=False)
        rendered = experiment.render([(config.methods[0], 8)], "test")[("allocated", 8)]
        valid = experiment.view.valid.numpy()
        errors.append(torch.as_tensor(rendered.image - experiment.reference)[torch.as_tensor(valid)][:, 0])
        chosen.update(tuple(group["counts"]) for group in rendered.allocation["groups"])
        assert rendered.time_s > 0 and rendered.allocation["pilot_iterations"] == 2
    error = torch.cat(errors)
    z = float(error.mean() / (error.std() / math.sqrt(error.numel())))
    assert abs(z) < 4.0, z
    assert len(chosen) >= 2          # the choice varies over pixels: the test exercises the grouping


def test_allocation_beats_fixed_counts_at_equal_samples(fake_backend):  # noqa: F811
    """f = 3x^2 is matched far better by the linear technique: the rule moves samples to it, and over 3 seeds
    x 316 pixels the squared error of balance with allocation is below balance at n = (1, 1) by > 4 standard
    errors (same K = 16 budget; measured ratio about 1.5)."""
    allocated_errors, fixed_errors, moved, pixels = [], [], 0, 0
    for seed in range(3):
        config = _allocated_config({"method": "balance"}, seed=seed, rule="balance", region=4, pilot_iterations=4)
        fixed = dict(config["methods"][0], label="fixed")
        fixed.pop("allocation")
        config["methods"].append(fixed)
        parsed = runner.parse_config(config)
        experiment = runner.Experiment(parsed, show_progress=False)
        rendered = experiment.render([(m, 16) for m in parsed.methods], "test")
        valid = torch.as_tensor(experiment.view.valid.numpy())
        for label, store in (("allocated", allocated_errors), ("fixed", fixed_errors)):
            store.append((torch.as_tensor(rendered[(label, 16)].image - experiment.reference)[valid] ** 2).mean(-1))
        groups = rendered[("allocated", 16)].allocation["groups"]
        moved += sum(g["pixels"] for g in groups if g["counts"][1] > g["counts"][0])
        pixels += sum(g["pixels"] for g in groups)
    difference = torch.cat(fixed_errors) - torch.cat(allocated_errors)       # pixels are independent problems
    assert float(difference.mean()) > 4 * float(difference.std() / math.sqrt(difference.numel()))
    assert moved > 0.8 * pixels


def test_single_iteration_budget_is_the_pilot(fake_backend):  # noqa: F811
    """K = 1 (warm-up, a ladder of 1): the pilot is the whole render, finite, no groups."""
    config = runner.parse_config(_allocated_config({"method": "direct"}))
    experiment = runner.Experiment(config, show_progress=False)
    rendered = experiment.render([(config.methods[0], 1)], "test")[("allocated", 1)]
    assert rendered.allocation["groups"] == [] and rendered.allocation["pilot_iterations"] == 1
    assert (rendered.image == rendered.image).all() and abs(rendered.image).max() < math.inf


@pytest.mark.parametrize("options, key", [({"candidates": [[1, 2, 3]]}, "allocation.candidates[0]"),
                                          ({"candidates": [[0, 2]]}, "allocation.candidates[0]"),
                                          ({"cost": [1.0]}, "allocation.cost"),
                                          ({"cost": [1.0, -1.0]}, "cost"),
                                          ({"rule": "best"}, "rule")])
def test_bad_allocation_options_name_the_key(fake_backend, options, key):  # noqa: F811
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        runner.parse_config(_allocated_config({"method": "direct"}, **options))


def test_measured_costs_and_image_region(fake_backend):  # noqa: F811
    """cost: measured times each technique on the first pilot chunk (positive seconds per sample, reported);
    region: image makes one choice for every pixel (one group)."""
    config = runner.parse_config(_allocated_config({"method": "balance"}, cost="measured", region="image"))
    experiment = runner.Experiment(config, show_progress=False)
    rendered = experiment.render([(config.methods[0], 8)], "test")[("allocated", 8)]
    info = rendered.allocation
    assert info["cost"] == "measured" and len(info["technique_costs"]) == 2
    assert all(c > 0 and math.isfinite(c) for c in info["technique_costs"])
    assert len(info["groups"]) == 1 and info["groups"][0]["pixels"] == experiment.view.points.count
