"""The cross-fit estimator (mislab.estimators.crossfit) against exact theory on 1-D problems.

Problems: the Sec. 4 rows (configs/1d/sec4-row1.yaml, sec4-row2.yaml), the three near-singular
three-technique problems of scripts/progressive_tails.py and its proportional-on-most (two techniques
proportional except on one rarely sampled bin; configs/1d/proportional-on-most.yaml). Exact V_opt from
mislab.theory. Checks, with fixed seeds:

* unbiased at K = 2, 4, 16: |mean error| < 5 standard errors of the replicate mean (every K: the
  estimate is unbiased by construction, so a bias is a bug -- e.g. a fold's alpha that saw its own
  samples; the last test shows that such a leak is detected);
* MSE <= 1.5 V_opt / K at K = 16 (the target of issue 13; measured with these seeds, 10,000
  replicas: 1.01-1.38 +- 0.02, largest on near-duplicates-useful) and <= 1.1 V_opt / K at K = 256
  (measured 0.96-1.07 +- 0.05, 1,000 replicas), and at least ``V_opt / K`` within 5 standard errors
  (to first order cross-fitting cannot beat the known-alpha optimum: every fold's alpha is
  independent of its samples, so each term has variance V(alpha_k) >= V_opt; the cross terms between
  folds are O(1/K) relative);
* largest |error| at K = 2, 4, 16 <= 2 x the balance heuristic's on the same samples (measured
  0.33-1.48 x; the safeguard: the plain cross-fit gives up to 1e5 x at K = 2);
* degenerate input: K = 1 is the balance heuristic, f = 0 gives 0, a duplicated technique and a
  technique with pdf 0 everywhere leave the estimate finite (the latter: equal to the estimate
  without it), N = 32 / 64 work, gradients are finite.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from mislab.estimators import estimate
from mislab.estimators.registry import WEIGHTINGS, WeightingContext

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from progressive_tails import build_problem, draw, load_problems  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_torch_thread")

Z = 5.0
PROBLEMS = load_problems(None)


def _moments(errors: torch.Tensor, optimal: float, iterations: int) -> tuple[float, float, float]:
    """(bias z, MSE / (V_opt / K), its standard error)."""
    replicas = errors.numel()
    unit = optimal / iterations
    squared = errors**2
    return (float(errors.mean() / (errors.std() / math.sqrt(replicas))), float(squared.mean()) / unit,
            float(squared.std()) / math.sqrt(replicas) / unit)


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_crossfit_is_unbiased_and_near_the_optimum_at_k16(name):
    lab = build_problem(PROBLEMS[name], torch.float64)
    integral, optimal = lab.theory.integral(), lab.theory.optimal_variance()
    generator = torch.Generator().manual_seed(11)
    for iterations, replicas in ((2, 10_000), (4, 10_000), (16, 10_000)):
        f, pdf = draw(lab, replicas, iterations, generator)
        errors = estimate("cross-fit", f, pdf, lab.counts) - integral
        bias_z, ratio, standard_error = _moments(errors, optimal, iterations)
        assert abs(bias_z) < Z, (name, iterations, bias_z)
        largest_balance = float((estimate("balance", f, pdf, lab.counts) - integral).abs().max())
        assert float(errors.abs().max()) <= 2.0 * largest_balance, (name, iterations)
        if iterations == 16:
            assert ratio <= 1.5, (name, ratio, standard_error)
            assert ratio >= 1.0 - Z * standard_error, (name, ratio, standard_error)


@pytest.mark.parametrize("name", ["sec4-row1", "sec4-row2", "near-duplicates-useful"])
def test_crossfit_reaches_the_optimum_at_k256(name):
    lab = build_problem(PROBLEMS[name], torch.float64)
    integral, optimal = lab.theory.integral(), lab.theory.optimal_variance()
    f, pdf = draw(lab, 1000, 256, torch.Generator().manual_seed(3))
    errors = estimate("cross-fit", f, pdf, lab.counts) - integral
    bias_z, ratio, standard_error = _moments(errors, optimal, 256)
    assert abs(bias_z) < Z, (name, bias_z)
    assert 1.0 - Z * standard_error <= ratio <= 1.1, (name, ratio, standard_error)


def test_a_fold_alpha_that_sees_its_own_samples_is_detected_as_biased():
    """The z-test above can fail: Direct's alpha (from all samples, its own included) at K = 4 on
    near-duplicates-useful is biased by many standard errors on the same replicas."""
    lab = build_problem(PROBLEMS["near-duplicates-useful"], torch.float64)
    f, pdf = draw(lab, 10_000, 4, torch.Generator().manual_seed(11))
    bias_z, _, _ = _moments(estimate("direct", f, pdf, lab.counts) - lab.theory.integral(), 1.0, 4)
    assert abs(bias_z) > Z


def test_the_safeguard_removes_the_tails_of_the_plain_crossfit():
    lab = build_problem(PROBLEMS["near-duplicates-noise"], torch.float64)
    integral = lab.theory.integral()
    f, pdf = draw(lab, 4000, 2, torch.Generator().manual_seed(2))
    plain = (estimate("cross-fit", f, pdf, lab.counts, safeguard=False) - integral).abs().max()
    safe = (estimate("cross-fit", f, pdf, lab.counts) - integral).abs().max()
    balance = (estimate("balance", f, pdf, lab.counts) - integral).abs().max()
    assert float(plain) > 100 * float(balance)   # measured ~1e5 x
    assert float(safe) <= 2 * float(balance)


def _problem_samples(size: int, replicas: int, iterations: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """N normal techniques on the line (one sample each per iteration), f a bump: f [R, K, N], pdf [R, K, N, N]."""
    generator = torch.Generator().manual_seed(seed)
    centres = torch.linspace(-1.0, 1.0, size, dtype=torch.float64)
    x = centres + 0.5 * torch.randn(replicas, iterations, size, generator=generator, dtype=torch.float64)
    pdf = torch.exp(-0.5 * ((x[..., None] - centres) / 0.5) ** 2) / (0.5 * math.sqrt(2 * math.pi))
    return torch.exp(-x**2), pdf


def test_k1_is_the_balance_heuristic_and_k2_is_finite():
    f, pdf = _problem_samples(3, 50, 2)
    counts = (1, 1, 1)
    one = estimate("cross-fit", f[:, :1], pdf[:, :1], counts)
    assert torch.allclose(one, estimate("balance", f[:, :1], pdf[:, :1], counts), rtol=1e-12, atol=0)
    two = estimate("cross-fit", f, pdf, counts)
    assert bool(torch.isfinite(two).all())


def test_zero_integrand_gives_zero():
    f, pdf = _problem_samples(3, 20, 8)
    assert bool((estimate("cross-fit", torch.zeros_like(f), pdf, (1, 1, 1)) == 0).all())


def test_duplicated_and_empty_techniques():
    f, pdf = _problem_samples(2, 4000, 16, seed=5)
    counts = (1, 1)
    reference = estimate("cross-fit", f, pdf, counts)
    # a technique with pdf 0 everywhere (never drawn: count 1, its sample has f = 0 and every pdf 0)
    zero_pdf = torch.cat([pdf, torch.zeros_like(pdf[..., :1])], -1)
    zero_pdf = torch.cat([zero_pdf, torch.zeros_like(zero_pdf[..., :1, :])], -2)
    zero_f = torch.cat([f, torch.zeros_like(f[..., :1])], -1)
    with_empty = estimate("cross-fit", zero_f, zero_pdf, (1, 1, 1))
    assert torch.allclose(with_empty, reference, rtol=1e-9, atol=1e-12)
    # technique 0 duplicated (its sample drawn twice as often): finite, unbiased against the exact mean
    duplicated = estimate("cross-fit", torch.cat([f[..., :1], f], -1),
                          torch.cat([pdf[..., :1, :], pdf], -2)[..., [0, 0, 1]], (1, 1, 1))
    assert bool(torch.isfinite(duplicated).all())
    exact = math.sqrt(math.pi) * 1.0  # int exp(-x^2) dx over the line
    errors = duplicated - exact
    assert abs(float(errors.mean())) < Z * float(errors.std()) / math.sqrt(errors.numel())


@pytest.mark.parametrize("size", [32, 64])
def test_many_techniques_work_and_stream(size):
    f, pdf = _problem_samples(size, 6, 8, seed=size)
    counts = (1,) * size
    value = estimate("cross-fit", f, pdf, counts, folds=4)
    assert value.shape == (6,) and bool(torch.isfinite(value).all())
    spec = WEIGHTINGS.parse({"method": "cross-fit", "folds": 4})
    combiner = spec.entry.combiner(spec, WeightingContext(techniques=size, counts=counts))
    for start in (0, 3, 5):
        stop = {0: 3, 3: 5, 5: 8}[start]
        combiner.update(f[:, start:stop, :, None], pdf[:, start:stop])
    assert torch.allclose(combiner.result()[..., 0], value, rtol=1e-9, atol=1e-12)


def test_gradients_are_finite():
    f, pdf = _problem_samples(3, 10, 4)
    f = f.clone().requires_grad_(True)
    pdf = pdf.clone().requires_grad_(True)
    estimate("cross-fit", f, pdf, (1, 1, 1)).sum().backward()
    assert bool(torch.isfinite(f.grad).all()) and bool(torch.isfinite(pdf.grad).all())


# --------------------------------------------------------------------------------------------
# the compiled kernels (mislab.estimators.crossfit_kernels) against the eager torch path
# --------------------------------------------------------------------------------------------

def _three_channels(f: torch.Tensor) -> torch.Tensor:
    """[R, K, M] -> [R, K, M, 3]: f, f^2 and a signed channel (C = 3, as in a renderer)."""
    return torch.stack([f, f**2, f - 0.5], -1)


def _compiled_and_eager(f, pdf, counts, **options):
    """The estimate by the compiled kernels (checked to have run) and by the eager torch code."""
    from mislab.estimators import crossfit_kernels, numba_kernels
    calls = []
    kernel = crossfit_kernels.crossfit_final

    def spy(*arguments):
        calls.append(1)
        return kernel(*arguments)

    crossfit_kernels.crossfit_final = spy
    try:
        compiled = estimate("cross-fit", f, pdf, counts, **options)
    finally:
        crossfit_kernels.crossfit_final = kernel
    assert calls, "the compiled final stage did not run"
    with numba_kernels.compiled_kernels(False):
        eager = estimate("cross-fit", f, pdf, counts, **options)
    return compiled, eager


def _assert_close(compiled, eager, dtype, label):
    """Equal to rounding (relative to the channel's largest |estimate|). float32: a fold's plain-or-ridge
    decision whose excess is within rounding of 0 may go the other way (measured: 6 of 300 problems at
    N = 5, K = 3, where a fit set has one or two iterations; every entry at K = 16), so at most 3 % of the
    entries may differ more; float64: every entry."""
    tolerance = 1e-10 if dtype == torch.float64 else 2e-4
    scale = eager.abs().amax(0, keepdim=True).clamp(min=torch.finfo(dtype).tiny)
    error = (compiled - eager).abs() / scale
    assert bool(torch.isfinite(compiled).all()), label
    if dtype == torch.float64:
        assert float(error.max()) <= tolerance, (label, float(error.max()))
    else:
        assert float((error > tolerance).double().mean()) <= 0.03, (label, float((error > tolerance).double().mean()))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("size", [2, 3, 5])
def test_compiled_kernels_equal_the_eager_path(dtype, size):
    for iterations in (1, 2, 3, 16):
        f, pdf = _problem_samples(size, 300, iterations, seed=10 * size + iterations)
        f, pdf = _three_channels(f).to(dtype), pdf.to(dtype)
        counts = (1,) * size
        for options in ({}, {"safeguard": False}, {"folds": 3}, {"regularization": 0.01}, {"rcond": 1e-3}):
            if iterations == 2 and options.get("safeguard") is False:
                continue  # the plain solve of one iteration: rounding amplified by cond(A) (compared below in float64)
            compiled, eager = _compiled_and_eager(f, pdf, counts, **options)
            _assert_close(compiled, eager, dtype, (size, iterations, options))


def test_compiled_kernels_equal_the_eager_path_on_the_plain_k2_solve():
    f, pdf = _problem_samples(3, 300, 2, seed=4)
    compiled, eager = _compiled_and_eager(_three_channels(f), pdf, (1, 1, 1), safeguard=False)
    assert torch.allclose(compiled, eager, rtol=1e-7, atol=1e-9 * float(eager.abs().max()))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_kernels_on_degenerate_input(dtype):
    f, pdf = _problem_samples(2, 200, 16, seed=8)
    f, pdf = _three_channels(f).to(dtype), pdf.to(dtype)
    # a duplicated technique (singular A): technique 0's pdf twice, its sample drawn twice
    duplicated_f = torch.cat([f[..., :1, :], f], -2)
    duplicated_pdf = torch.cat([pdf[..., :1, :], pdf], -2)[..., [0, 0, 1]]
    for options in ({}, {"safeguard": False}):
        compiled, eager = _compiled_and_eager(duplicated_f, duplicated_pdf, (1, 1, 1), **options)
        _assert_close(compiled, eager, dtype, ("duplicated", options))
    # a technique with pdf 0 everywhere; counts (2, 1); f = 0
    zero_pdf = torch.cat([pdf, torch.zeros_like(pdf[..., :1])], -1)
    zero_pdf = torch.cat([zero_pdf, torch.zeros_like(zero_pdf[..., :1, :])], -2)
    zero_f = torch.cat([f, torch.zeros_like(f[..., :1, :])], -2)
    compiled, eager = _compiled_and_eager(zero_f, zero_pdf, (1, 1, 1))
    _assert_close(compiled, eager, dtype, "pdf 0")
    compiled, eager = _compiled_and_eager(duplicated_f, duplicated_pdf[..., 1:], (2, 1))
    _assert_close(compiled, eager, dtype, "counts (2, 1)")
    compiled, _ = _compiled_and_eager(torch.zeros_like(f), pdf, (1, 1))
    assert bool((compiled == 0).all())


def test_compiled_streaming_equals_one_shot():
    f, pdf = _problem_samples(3, 50, 13, seed=12)
    f = _three_channels(f)
    value = estimate("cross-fit", f, pdf, (1, 1, 1))
    spec = WEIGHTINGS.parse({"method": "cross-fit"})
    combiner = spec.entry.combiner(spec, WeightingContext(techniques=3, counts=(1, 1, 1)))
    for start, stop in ((0, 5), (5, 6), (6, 13)):
        combiner.update(f[:, start:stop], pdf[:, start:stop])
    assert torch.allclose(combiner.result(), value, rtol=1e-12, atol=1e-14)
