"""Inputs that pass validation must give finite, right answers or a clear error (issue 8, estimator part).

* half precision (float16 / bfloat16) is rejected naming the argument;
* scale safety: subnormal pdfs, f and pdfs scaled by 1e-310, f near the dtype's maximum and pdfs whose
  pooled density overflows give the same answer as ordinary inputs (to rounding);
* one rule for an undrawable sample (its own technique's pdf is 0 while f != 0): every method treats
  its f as 0 -- it still counts as a drawn sample and enters <A>;
* control-variate alpha is validated like f and pdf;
* the streaming accumulators reject a change of dtype, batch shape or channels naming the argument.
Only the public API is used, so the same tests run against older versions of the package.
"""

from __future__ import annotations

import math
import re

import pytest
import torch

from mislab.estimators import (
    METHODS,
    OptimalMISAccumulator,
    ProgressiveMISAccumulator,
    estimate,
    technique_matrix_and_contributions,
    weights,
)

pytestmark = pytest.mark.usefixtures("single_torch_thread")

COUNTS = (1, 2, 1)


def problem(batch=6, iterations=6, seed=0, dtype=torch.float64, channels=None):
    """Three ramp techniques p_d(x) = d x^(d-1) on [0, 1], sampled by inversion; f = 0.2 + x^2 (+ channels)."""
    generator = torch.Generator().manual_seed(seed)
    degrees = (1, 2, 3)
    uniforms = torch.rand(batch, iterations, sum(COUNTS), generator=generator, dtype=dtype)
    exponent = torch.cat([torch.full((n,), 1.0 / d, dtype=dtype) for n, d in zip(COUNTS, degrees)])
    x = uniforms**exponent
    pdf = torch.stack([d * x ** (d - 1) for d in degrees], dim=-1)
    f = 0.2 + x**2
    if channels:
        f = f[..., None] * torch.linspace(0.5, 1.5, channels, dtype=dtype)
    return f, pdf


def options_for(method, batch=6, dtype=torch.float64, scale=1.0):
    if method == "technique":
        return {"index": 1}
    if method == "control-variate":
        return {"alpha": scale * torch.tensor([0.1, -0.05, 0.2], dtype=dtype).expand(batch, 3)}
    if method == "fan2006":
        return {"batch_size": 8}
    return {}


# ----------------------------------------------------------------------------------------------
# 1. half precision
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_rejected_naming_the_argument(dtype):
    f, pdf = problem()
    message = f"dtype {dtype} is not supported"
    for method in METHODS:
        with pytest.raises(ValueError, match=re.escape(f"pdf: {message}")):
            estimate(method, f.to(dtype), pdf.to(dtype), COUNTS, **options_for(method))
    with pytest.raises(ValueError, match=re.escape(f"f: {message}")):
        estimate("balance", f.to(dtype), pdf, COUNTS)
    with pytest.raises(ValueError, match=re.escape(f"matrix_pdf: {message}")):
        estimate("direct-uncorrelated", f, pdf, COUNTS, matrix_pdf=pdf.to(dtype))
    with pytest.raises(ValueError, match=re.escape(f"alpha: {message}")):
        estimate("control-variate", f, pdf, COUNTS, alpha=torch.zeros(6, 3, dtype=dtype))
    with pytest.raises(ValueError, match=re.escape(f"pdf: {message}")):
        weights("balance", pdf.to(dtype), COUNTS)
    with pytest.raises(ValueError, match=re.escape(f"pdf: {message}")):
        technique_matrix_and_contributions(f.to(dtype), pdf.to(dtype), COUNTS)
    for accumulator in (OptimalMISAccumulator(COUNTS), ProgressiveMISAccumulator(COUNTS)):
        with pytest.raises(ValueError, match=re.escape(f"pdf: {message}")):
            accumulator.update(f.to(dtype), pdf.to(dtype))
    for cls in (OptimalMISAccumulator, ProgressiveMISAccumulator):
        with pytest.raises(ValueError, match=re.escape(f"dtype: {message}")):
            cls(COUNTS, batch_shape=(6,), dtype=dtype)


# ----------------------------------------------------------------------------------------------
# 2. scale safety: finite input -> finite (and right) answer
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("dtype, tiny, rtol", [(torch.float64, 1e-310, 1e-9), (torch.float32, 1e-41, 2e-3)])
def test_subnormal_f_and_pdf_give_the_unscaled_answer(dtype, tiny, rtol):
    """f and every pdf scaled by the same subnormal factor: every estimate is unchanged (f / pdf is)."""
    f, pdf = problem(dtype=dtype)
    for method in METHODS:
        options = options_for(method, dtype=dtype)
        scaled_options = dict(options)  # Eq. 16 depends on f / q and p / q only: alpha is unchanged
        if method.endswith("uncorrelated"):  # an independent set for <A>: scaled like pdf
            options["matrix_pdf"], scaled_options["matrix_pdf"] = pdf.flip(-3), pdf.flip(-3) * tiny
        reference = estimate(method, f, pdf, COUNTS, **options)
        value = estimate(method, f * tiny, pdf * tiny, COUNTS, **scaled_options)
        assert bool(torch.isfinite(value).all()), method
        torch.testing.assert_close(value, reference, rtol=rtol, atol=0, msg=method)


def test_one_technique_with_subnormal_pdf_gives_finite_right_answers():
    """Technique 0's pdf is 1e-320 everywhere (also at its own samples): it has weight ~1e-320, so the
    heuristics that give it no weight agree with p_0 := 0, and balance with its Eq. 1 by hand."""
    f, pdf = problem()
    tiny = pdf.clone()
    tiny[..., 0] = 1e-320
    zero = pdf.clone()
    zero[..., 0] = 0.0
    for method in METHODS:
        value = estimate(method, f, tiny, COUNTS, **options_for(method))
        assert bool(torch.isfinite(value).all()), method
    for method, options in (("power", {}), ("power", {"beta": 3.0}), ("maximum", {}), ("cutoff", {})):
        torch.testing.assert_close(estimate(method, f, tiny, COUNTS, **options), estimate(method, f, zero, COUNTS, **options),
                                   rtol=1e-12, atol=0)
    n = torch.tensor(COUNTS, dtype=torch.float64)
    by_hand = (f / (tiny[..., 1:] @ n[1:])).sum(-1).mean(-1)  # f / sum_k n_k p_k, the 1e-320 is below rounding
    torch.testing.assert_close(estimate("balance", f, tiny, COUNTS), by_hand, rtol=1e-13, atol=0)
    # gradients stay finite (the 1e-320 only enters through ratios and divisions)
    for method in ("balance", "power", "maximum", "cutoff", "direct", "progressive"):
        f_grad = f.clone().requires_grad_(True)
        pdf_grad = tiny.clone().requires_grad_(True)
        estimate(method, f_grad, pdf_grad, COUNTS).sum().backward()
        assert bool(torch.isfinite(f_grad.grad).all()) and bool(torch.isfinite(pdf_grad.grad).all()), method


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_f_near_the_dtype_maximum_gives_the_scaled_answer(dtype):
    """f scaled to max/4: the answer (about 0.5 max/4) is representable, so it must be (the unscaled answer) x scale."""
    f, pdf = problem(dtype=dtype)
    big = torch.finfo(dtype).max / 4
    for method in METHODS:
        options = options_for(method, dtype=dtype)
        big_options = options_for(method, dtype=dtype, scale=big)
        if method.endswith("uncorrelated"):
            options["matrix_pdf"] = big_options["matrix_pdf"] = pdf.flip(-3)
        value = estimate(method, f * big, pdf, COUNTS, **big_options)
        assert bool(torch.isfinite(value).all()), method
        torch.testing.assert_close(value / big, estimate(method, f, pdf, COUNTS, **options),
                                   rtol=1e-4 if dtype == torch.float32 else 1e-12, atol=0, msg=method)
    # the streaming accumulators too (their f-proportional state is kept divided by a power of two)
    for accumulator, method in ((OptimalMISAccumulator(COUNTS), "direct"), (ProgressiveMISAccumulator(COUNTS), "progressive")):
        accumulator.update(f[:, :3] * big, pdf[:, :3])
        accumulator.update(f[:, 3:] * big, pdf[:, 3:])
        value = accumulator.estimate()
        assert bool(torch.isfinite(value).all())
        torch.testing.assert_close(value / big, estimate(method, f, pdf, COUNTS),
                                   rtol=1e-4 if dtype == torch.float32 else 1e-10, atol=0)


def test_pooled_density_overflow_gives_the_scaled_answer():
    """pdfs near 1e308: sum_k n_k p_k overflows; W = p / q must not silently become 0."""
    f, pdf = problem()
    factor = 1e308 / 3
    for method in ("balance", "power", "maximum", "cutoff", "technique", "direct", "progressive", "fan2006"):
        options = options_for(method)
        value = estimate(method, f, pdf * factor, COUNTS, **options)
        torch.testing.assert_close(value * factor, estimate(method, f, pdf, COUNTS, **options), rtol=1e-9, atol=0,
                                   msg=method)


# ----------------------------------------------------------------------------------------------
# 3. one rule for an undrawable sample: own technique's pdf 0, f != 0  ->  f treated as 0
# ----------------------------------------------------------------------------------------------

def undrawable_problem():
    f, pdf = problem(batch=5, iterations=6, seed=3)
    pdf = pdf.clone()
    pdf[:, ::2, 0, 0] = 0.0  # technique 0's own sample in every other iteration: p_0 = 0 there, f != 0
    pdf[:, 1, 2, 1] = 0.0  # the second sample of technique 1 in iteration 1: p_1 = 0 there
    f_zeroed = f.clone()
    f_zeroed[:, ::2, 0] = 0.0
    f_zeroed[:, 1, 2] = 0.0
    return f, f_zeroed, pdf


def test_undrawable_sample_counts_as_f_zero_in_every_method():
    f, f_zeroed, pdf = undrawable_problem()
    assert bool((f != f_zeroed).any())
    cases = [(method, options_for(method, batch=5)) for method in METHODS]
    cases += [("power", {"beta": beta}) for beta in (0.5, 1.0, 1.0001, 3.0)] + [("cutoff", {"alpha": 0.0})]
    cases += [("direct", {"solver": "pinv"}), ("progressive", {"update_step": 2})]
    for method, options in cases:
        torch.testing.assert_close(estimate(method, f, pdf, COUNTS, **options),
                                   estimate(method, f_zeroed, pdf, COUNTS, **options), rtol=1e-12, atol=1e-14,
                                   msg=f"{method} {options}")
    # the sample still enters <A> (its W) and only its f is dropped from <b>
    matrix, contributions = technique_matrix_and_contributions(f, pdf, COUNTS)
    matrix_zeroed, contributions_zeroed = technique_matrix_and_contributions(f_zeroed, pdf, COUNTS)
    torch.testing.assert_close(matrix, matrix_zeroed, rtol=0, atol=0)
    torch.testing.assert_close(contributions, contributions_zeroed, rtol=1e-12, atol=1e-14)
    without = pdf.clone()
    without[:, ::2, 0] = 0.0  # all pdfs 0: the sample would contribute nothing to <A>
    assert not torch.allclose(technique_matrix_and_contributions(f, without, COUNTS)[0], matrix)
    # the streaming accumulators follow the same rule
    for accumulator, method in ((OptimalMISAccumulator(COUNTS), "direct"), (ProgressiveMISAccumulator(COUNTS), "progressive")):
        accumulator.update(f, pdf)
        torch.testing.assert_close(accumulator.estimate(), estimate(method, f_zeroed, pdf, COUNTS), rtol=1e-10, atol=1e-12)
    # optimal weights there are the balance weights (as at f = 0); heuristic weights are weights of x
    optimal = weights("optimal", pdf, COUNTS, f=f)
    torch.testing.assert_close(optimal[:, ::2, 0], weights("balance", pdf, COUNTS)[:, ::2, 0], rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(optimal, weights("optimal", pdf, COUNTS, f=f_zeroed), rtol=1e-12, atol=1e-14)
    # validate=False trusts the input (documented): the convention is part of the value checks
    assert not torch.allclose(estimate("balance", f, pdf, COUNTS, validate=False), estimate("balance", f, pdf, COUNTS))


def test_power_heuristic_is_continuous_in_beta_at_one_with_undrawable_samples():
    f, _, pdf = undrawable_problem()
    balance = estimate("balance", f, pdf, COUNTS)
    for beta in (1.0 - 1e-6, 1.0 + 1e-6):
        torch.testing.assert_close(estimate("power", f, pdf, COUNTS, beta=beta), balance, rtol=1e-5, atol=0)
    assert torch.equal(estimate("power", f, pdf, COUNTS, beta=1.0), balance)


# ----------------------------------------------------------------------------------------------
# 4. control-variate alpha is validated like f and pdf
# ----------------------------------------------------------------------------------------------

def test_control_variate_alpha_values_and_dtype_are_validated():
    f, pdf = problem()
    for bad in (float("nan"), float("inf"), -float("inf")):
        alpha = torch.zeros(6, 3, dtype=torch.float64)
        alpha[2, 1] = bad
        with pytest.raises(ValueError, match=re.escape("alpha: contains NaN or Inf")):
            estimate("control-variate", f, pdf, COUNTS, alpha=alpha)
        with pytest.raises(ValueError, match=re.escape("alpha: contains NaN or Inf")):
            weights("optimal", pdf, COUNTS, f=f, alpha=alpha)
    with pytest.raises(ValueError, match=re.escape("alpha: dtype torch.float32 differs")):
        estimate("control-variate", f, pdf, COUNTS, alpha=torch.zeros(6, 3))
    with pytest.raises(ValueError, match=re.escape("alpha: dtype torch.int64 is not supported")):
        estimate("control-variate", f, pdf, COUNTS, alpha=torch.zeros(6, 3, dtype=torch.long))
    # a Python list is accepted (converted to pdf's dtype); validate=False skips the value check only
    listed = estimate("control-variate", f[:1], pdf[:1], COUNTS, alpha=[[0.1, 0.2, 0.3]])
    assert bool(torch.isfinite(listed).all())
    nan_alpha = torch.full((6, 3), float("nan"), dtype=torch.float64)
    assert bool(torch.isnan(estimate("control-variate", f, pdf, COUNTS, alpha=nan_alpha, validate=False)).all())


# ----------------------------------------------------------------------------------------------
# 5. the streaming accumulators reject a change of dtype, batch shape or channels
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", [OptimalMISAccumulator, ProgressiveMISAccumulator])
def test_accumulators_reject_a_change_of_dtype_shape_or_channels(cls):
    f, pdf = problem(channels=3)
    cases = [
        ((f[:, 2:4].float(), pdf[:, 2:4].float()), {}, "pdf: dtype torch.float32 differs from the accumulator's dtype torch.float64"),
        ((f[:3, 2:4], pdf[:3, 2:4]), {}, "pdf: chunk batch shape (3,) does not match the accumulator's (6,)"),
        ((f[:, 2:4, :, :2], pdf[:, 2:4]), {}, "f: 2 channels, but the accumulator's state has 3"),
        ((f[:, 2:4, :, 0], pdf[:, 2:4]), {}, "f: has no channel dimension"),
        ((f[:2, 2:4], pdf[:2, 2:4]), {"batch_index": slice(0, 3)}, "pdf: chunk batch shape (2,) does not match the accumulator's (3,) (selected by batch_index)"),
        ((f[:2, 2:4], pdf[:2, 2:4]), {"batch_index": torch.tensor([0, 9])}, "batch_index:"),
    ]
    for (f_chunk, pdf_chunk), options, message in cases:
        accumulator = cls(COUNTS)
        accumulator.update(f[:, :2], pdf[:, :2])
        with pytest.raises(ValueError, match=re.escape(message)):
            accumulator.update(f_chunk, pdf_chunk, **options)
    # preallocated state: dtype and channels fixed at construction
    accumulator = cls(COUNTS, batch_shape=(6,), channels=3, dtype=torch.float64)
    with pytest.raises(ValueError, match=re.escape("pdf: dtype torch.float32 differs")):
        accumulator.update(f[:, :2].float(), pdf[:, :2].float())
    with pytest.raises(ValueError, match=re.escape("channels: must be an int >= 1")):
        cls(COUNTS, batch_shape=(6,), channels=0)


# ----------------------------------------------------------------------------------------------
# exact theory with subnormal densities (a narrow technique far from its centre)
# ----------------------------------------------------------------------------------------------

def test_theory_is_finite_with_subnormal_densities():
    from mislab.techniques.oned import TruncatedNormal, Uniform
    from mislab.theory import IntervalProblem

    scale = 0.866 / (0.05 * math.sqrt(2 * math.pi))
    integrand = lambda x: scale * torch.exp(-0.5 * ((x - 0.55) / 0.05) ** 2)  # noqa: E731
    techniques = [TruncatedNormal(0.5, 0.01, 0.0, 1.0, dtype=torch.float64),
                  TruncatedNormal(0.5, 0.3, 0.0, 1.0, dtype=torch.float64), Uniform(0.0, 1.0, dtype=torch.float64)]
    theory = IntervalProblem(integrand, techniques, [1, 1, 1], low=0.0, high=1.0)
    narrow = theory.pdf_values[:, 0]
    assert bool(((narrow > 0) & (narrow < torch.finfo(torch.float64).tiny)).any())  # subnormal pdfs occur
    summary = theory.summary()
    for key in ("optimal_variance_control_form", "optimal_variance_eq18", "one_sample_balance", "one_sample_power"):
        assert math.isfinite(summary[key]), key
    # (technique 0 alone is infinite legitimately: its pdf underflows to exactly 0 where f != 0)
    assert all(math.isfinite(value) for key, value in summary["variance"].items() if key != "technique-0"), summary
    assert summary["variance"]["technique-0"] == math.inf
    # the subnormal values are far below rounding: flushing them to 0 gives the same numbers
    flushed = IntervalProblem(integrand, techniques, [1, 1, 1], low=0.0, high=1.0)
    flushed.pdf_values = torch.where(flushed.pdf_values < 1e-300, 0.0, flushed.pdf_values)
    for method, options in (("balance", {}), ("power", {"beta": 2.0}), ("cutoff", {"alpha": 0.1})):
        assert theory.variance(method, **options) == pytest.approx(flushed.variance(method, **options), rel=1e-12)
    assert theory.optimal_variance() == pytest.approx(theory.eq18_variance(), rel=1e-9)


def test_fused_accumulation_formula_follows_the_same_rules():
    """The opt-in torch.compile path (run eagerly here: same formula) gives the eager Eq. 21-22 sums,
    subnormal pdfs included."""
    from mislab.estimators import accumulate
    from mislab.estimators.pooled import counts_tensor

    f, _, pdf = undrawable_problem()
    for factor in (1.0, 1e-310):
        scaled_pdf = pdf * factor
        fused = accumulate._fusable_sums(f[..., None] * factor, scaled_pdf, counts_tensor(COUNTS, pdf))
        eager = accumulate.total_sums(f[..., None] * factor, scaled_pdf, COUNTS, with_vectors=False)[:2]
        for fused_value, eager_value in zip(fused, eager):
            torch.testing.assert_close(fused_value, eager_value, rtol=1e-9, atol=1e-12)
