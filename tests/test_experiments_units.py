"""Unit tests of the experiment machinery on synthetic (f, pdf) tensors (no scene needed)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from mislab.config import ConfigError
from mislab.estimators.api import estimate
from mislab.estimators.optimal import direct_estimate
from mislab.experiments import metrics
from mislab.experiments.combine import Combiner, WeightMapAccumulator
from mislab.experiments.runner import _block_size, parse_config
from mislab.experiments.schema import Weighting


def _synthetic(problems=40, iterations=12, dtype=torch.float64, seed=0):
    """f [P, K, 2, 3] >= 0 with some exact zeros, pdf [P, K, 2, 2] > 0 (two techniques, n = (1, 1))."""
    generator = torch.Generator().manual_seed(seed)
    pdf = torch.rand(problems, iterations, 2, 2, generator=generator, dtype=dtype) + 0.05
    f = torch.rand(problems, iterations, 2, 3, generator=generator, dtype=dtype) * 2.0
    zero = torch.rand(problems, iterations, 2, 1, generator=generator, dtype=dtype) < 0.2
    return torch.where(zero, 0.0, f), pdf


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("weighting", [
    {"method": "balance"}, {"method": "power", "beta": 2}, {"method": "maximum"}, {"method": "cutoff", "alpha": 0.3},
    {"method": "technique", "index": 1}, {"method": "direct"}, {"method": "progressive", "update_step": 2},
    {"method": "fan2006", "skip": 0, "batch_size": 8}, {"method": "control-variate", "alpha": [0.3, -0.1]},
    {"method": "control-variate", "alpha": [[0.3, 0.2, 0.1], [-0.1, 0.0, 0.4]]},
    {"method": "direct-uncorrelated"}, {"method": "progressive-uncorrelated", "update_step": 2},
])
def test_streamed_blocks_equal_one_shot(weighting, dtype):
    """Feeding 3 blocks of 4 iterations gives the estimator's answer on all 12 iterations at once."""
    f, pdf = _synthetic(dtype=dtype)
    config = Weighting(**weighting)
    combiner = Combiner(config, [1, 1])
    for start in range(0, 12, 4):
        combiner.update(f[:, start:start + 4], pdf[:, start:start + 4])
    streamed = combiner.result()
    options = dict(config.options)
    if "alpha" in options and weighting["method"] == "control-variate":
        options["alpha"] = torch.tensor(options["alpha"], dtype=dtype)
    one_shot = estimate(config.name, f, pdf, [1, 1], **options)
    tolerance = 1e-4 if dtype == torch.float32 else 1e-10
    assert streamed.shape == (40, 3)
    torch.testing.assert_close(streamed, one_shot, rtol=tolerance, atol=tolerance)


def test_fan_block_must_hold_whole_batches():
    f, pdf = _synthetic()
    combiner = Combiner(Weighting(method="fan2006", batch_size=8), [1, 1])
    assert combiner.batch_iterations == 4
    with pytest.raises(ValueError, match="multiple"):
        combiner.update(f[:, :3], pdf[:, :3])
    assert _block_size(6, [4, 1]) == 8 and _block_size(8, [1]) == 8 and _block_size(3, [2, 3]) == 6


def test_heuristic_weight_map_is_a_share():
    """Balance/power maps lie in [0, 1] and sum to 1 over techniques wherever some f > 0."""
    f, pdf = _synthetic()
    for weighting in (Weighting(method="balance"), Weighting(method="power")):
        accumulator = WeightMapAccumulator(weighting, [1, 1])
        accumulator.update(f[:, :6], pdf[:, :6])
        accumulator.update(f[:, 6:], pdf[:, 6:])
        maps, valid = accumulator.result()
        assert valid.all()
        torch.testing.assert_close(maps.sum(-1), torch.ones(40, dtype=maps.dtype))
        assert (maps >= 0).all() and (maps <= 1).all()


def test_optimal_weight_map_identity():
    """With alpha solved from the same samples, map_i = alpha_i g_i / F^b exactly (module docstring)."""
    f, pdf = _synthetic()
    luminance = f.mean(-1, keepdim=True)
    _, alpha = direct_estimate(luminance, pdf, [1, 1], return_alpha=True)      # [P, N, 1]
    accumulator = WeightMapAccumulator(Weighting(method="direct"), [1, 1], alpha=alpha)
    accumulator.update(f, pdf)
    maps, valid = accumulator.result()
    sample_density_reciprocal = 1.0 / pdf.sum(-1)                                 # S with n = (1, 1)
    scaled_mean = (pdf * sample_density_reciprocal[..., None]).sum(-2).mean(-2)    # g [P, N]
    balance = (luminance[..., 0] * sample_density_reciprocal).sum(-1).mean(-1)     # F^b [P]
    expected = alpha[..., 0] * scaled_mean / balance[:, None]
    torch.testing.assert_close(maps, expected, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(maps.sum(-1), torch.ones(40, dtype=maps.dtype), rtol=0.2, atol=0.2)


def test_weight_map_all_zero_problem_is_invalid_not_nan():
    f, pdf = _synthetic(problems=3)
    f[1] = 0.0
    _, alpha = direct_estimate(f.mean(-1, keepdim=True), pdf, [1, 1], return_alpha=True)
    for weighting, a in ((Weighting(method="balance"), None), (Weighting(method="direct"), alpha)):
        accumulator = WeightMapAccumulator(weighting, [1, 1], alpha=a)
        accumulator.update(f, pdf)
        maps, valid = accumulator.result()
        assert valid.tolist() == [True, False, True]
        assert torch.isfinite(maps).all() and (maps[1] == 0).all()


def test_image_metrics_closed_form():
    reference = np.zeros((4, 5, 3)) + 1.0
    estimate_image = reference.copy()
    estimate_image[0, 0] = [3.0, 3.0, 3.0]            # error 2 in one pixel
    estimate_image[1, 1, 0] = np.nan                   # one non-finite pixel
    valid = np.ones((4, 5), dtype=bool)
    valid[3, 4] = False
    result = metrics.image_metrics(estimate_image, reference, valid, reference_stderr=np.full((4, 5, 3), 0.1))
    assert result["nonfinite_pixels"] == 1 and result["pixels"] == 18
    assert result["mse"] == pytest.approx(4.0 / 18)
    assert result["rel_mse"] == pytest.approx(4.0 / 1.01 / 18)
    assert result["bias"] == pytest.approx(2.0 / 18)
    assert result["reference_noise_mse"] == pytest.approx(0.01)
    assert result["relative_bias"] == pytest.approx(2.0 / 18)


def test_equal_time_and_ratios():
    assert metrics.equal_time_samples(20, 2.0, 20, 4.0) == 10
    assert metrics.equal_time_samples(20, 2.0, 20, 1.0) == 40
    assert metrics.equal_time_samples(20, 2.0, 20, 1000.0) == 1
    with pytest.raises(ValueError, match="baseline_time"):
        metrics.equal_time_samples(20, 0.0, 20, 1.0)
    assert metrics.overhead(1.1, 1.0) == pytest.approx(0.1)
    assert metrics.ratio(1.0, 0.0) is None
    low, high = metrics.ratio_interval(10.0, 1.0, 1.0, 0.1)
    assert low < 10.0 < high and math.isclose(low * high, 100.0)


def _raw(**changes):
    spec = [{"type": "light", "selection": "uniform", "point": "spherical"}, {"type": "bsdf"}]
    raw = {"scene": {"type": "quad-over-floor"}, "budget": {"samples_per_technique": 2},
           "methods": [{"label": "a", "techniques": spec, "weighting": {"method": "balance"}},
                       {"label": "b", "techniques": spec, "weighting": {"method": "direct"}}],
           "comparisons": [{"name": "b vs a", "method": "b", "baseline": "a"}]}
    raw.update(changes)
    return raw


@pytest.mark.parametrize("changes, key", [
    ({"budget": {"samples_per_technique": 0}}, "budget.samples_per_technique"),
    ({"seeed": 1}, "seeed"),
    ({"comparisons": [{"name": "x", "method": "zzz", "baseline": "a"}]}, "comparisons[0].method"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "counts": [1, 1],
                   "weighting": {"method": "balance"}}], "comparisons": []}, "methods[0]"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "weighting": {"method": "optimalish"}}],
      "comparisons": []}, "methods[0].weighting.method"),
    ({"methods": [{"label": "a", "techniques": [{"type": "light", "selection": "best"}],
                   "weighting": {"method": "balance"}}], "comparisons": []}, "methods[0].techniques[0]"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "weighting": {"method": "balance"}}] * 2,
      "comparisons": []}, "methods[1].label"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}, {"type": "bsdf"}],
                   "weighting": {"method": "fan2006", "batch_size": 8}}], "comparisons": []},
     "methods[0].weighting.batch_size': K = 2 is not a multiple of the fan2006 batch (4 iterations)"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "weighting": {"method": "balance", "beta": 5}}],
      "comparisons": []}, "methods[0].weighting.beta': unknown option of weighting method 'balance'; choose one of []"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "weighting": {"method": "power", "beta": -1}}],
      "comparisons": []}, "methods[0].weighting.beta': Input should be greater than 0"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}], "weighting": {"method": "technique", "index": 1}}],
      "comparisons": []}, "methods[0].weighting.index': 1 is not a technique index (there are 1 techniques)"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}, {"type": "bsdf"}],
                   "weighting": {"method": "control-variate", "alpha": [1, 2, 3]}}], "comparisons": []},
     "methods[0].weighting.alpha': 3 numbers, expected 2 or 2 x 3"),
    ({"methods": [{"label": "a", "techniques": [{"type": "bsdf"}],
                   "weighting": {"method": "control-variate", "alpha": "exact"}}], "comparisons": []},
     "methods[0].weighting.alpha': 'exact' is the exact alpha of mislab.theory, known only in the 1-D lab"),
    ({"budget": {"samples_per_technique": 1}, "methods": [{"label": "a", "techniques": [{"type": "bsdf"}],
                   "weighting": {"method": "direct-uncorrelated"}}], "comparisons": []},
     "methods[0].weighting': iterations: method 'direct-uncorrelated' needs K >= 2"),
])
def test_invalid_configs_name_the_key(changes, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        parse_config(_raw(**changes))


def test_the_weighting_schema_rejects_options_the_method_does_not_have():
    """Issue 9: {method: balance, beta: 5, ...} was accepted and the options dropped silently."""
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="unknown option of weighting method 'balance'"):
        Weighting.model_validate({"method": "balance", "beta": 5, "skip": 1, "update_step": 7})
    assert Weighting(method="power", beta=3).dump() == {"method": "power", "beta": 3.0}
    assert Weighting("fan2006").dump()["skip"] is None     # one default everywhere: the last technique


def test_nomax_is_the_paired_trained_table_without_its_strongest_light():
    """NoMax (Sec. 8.3) is built from the SAME training run as the Trained technique it is paired with."""
    from mislab.experiments.runner import technique_seed
    from mislab.scenes import build_scene, make_scene_techniques
    from mislab.techniques.light_selection import nomax_table

    scene = build_scene({"type": "staircase-2", "width": 8, "height": 6}, workers=1)
    try:
        tables = []
        for selection in ("trained", "nomax"):
            spec = {"type": "light", "selection": {"type": selection, "grid": 4, "training_samples": 16},
                    "point": "spherical"}
            generator = torch.Generator().manual_seed(technique_seed(5, spec))
            tables.append(make_scene_techniques(scene, [spec], generator)[0].selection.table)
        assert torch.equal(tables[1], nomax_table(tables[0]))
        # other specs keep their own seeds
        uniform = {"type": "light", "selection": "uniform"}
        assert technique_seed(5, uniform) != technique_seed(5, dict(uniform, point="parallel"))
    finally:
        scene.close()
