"""Block-diagonal Direct (``direct-block``, mislab.estimators.blockwise) against exact theory.

Problem: six truncated-normal techniques on [0, 1], two per bump of a three-bump integrand, ordered in
pairs (techniques 2k, 2k+1 sample bump k), so ``block_size: 2`` follows the structure and 3 cuts across
it. Exact references from mislab.theory: ``V_B = V_cv(A_B^+ b)`` (:meth:`block_direct_asymptotic_variance`,
MSE ~ V_B / K) -- measured V_B / V_opt = 4.07 (B = 1), 1.59 (B = 2), 2.25 (B = 3), 1 (B = 6 = N);
balance 4.72. At K = 256 the MC MSE K / V_B measured 0.995-1.035 +- 0.022 (4,000 replicas); the
tolerance is 5 standard errors plus a 16 / K relative allowance for the O(1/K^2) terms (bias^2 and the
alpha's own variance, both 1/K relative to V_B / K; measured +20 % at K = 16, +4 % at K = 64).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from mislab.estimators import estimate, numba_kernels, weights
from mislab.estimators.blockwise import BlockDirectCombiner, block_direct_estimate, block_sums
from mislab.lab1d.config import Problem
from mislab.theory import block_diagonal_alpha

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from progressive_tails import _normal, build_problem, draw  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_torch_thread")

PAIRED = dict(
    domain=[0.0, 1.0], counts=[1] * 6,
    integrand={"terms": [{"type": "gaussian", "loc": 0.2, "scale": 0.05}, {"type": "gaussian", "loc": 0.5, "scale": 0.04},
                         {"type": "gaussian", "loc": 0.8, "scale": 0.06}], "integral": 1.0},
    techniques=[_normal(0.2, 0.04), _normal(0.22, 0.12), _normal(0.5, 0.03), _normal(0.48, 0.1),
                _normal(0.8, 0.05), _normal(0.78, 0.15)])


@pytest.fixture(scope="module")
def lab():
    return build_problem(Problem.model_validate(PAIRED), torch.float64)


def test_theory_orders_the_block_sizes_and_block_n_is_the_optimum(lab):
    theory = lab.theory
    optimal = theory.optimal_variance()
    ratios = {size: theory.block_direct_asymptotic_variance(size) / optimal for size in (1, 2, 3, 6, 10)}
    assert ratios[6] == pytest.approx(1.0, rel=1e-9) and ratios[10] == pytest.approx(1.0, rel=1e-9)
    assert 1.5 < ratios[2] < 1.7 and 2.1 < ratios[3] < 2.4 and 3.9 < ratios[1] < 4.2, ratios
    assert ratios[1] < theory.variance("balance") / optimal  # the diagonal still beats balance here
    with pytest.raises(ValueError, match="block_size"):
        block_diagonal_alpha(theory.technique_matrix(), theory.contribution_vector(), 0)


@pytest.mark.parametrize("block_size", [1, 2, 3, 6])
def test_mse_matches_the_exact_asymptotic_variance(lab, block_size):
    theory = lab.theory
    integral, reference = theory.integral(), theory.block_direct_asymptotic_variance(block_size)
    iterations, replicas = 256, 4000
    f, pdf = draw(lab, replicas, iterations, torch.Generator().manual_seed(2))
    errors = estimate("direct-block", f, pdf, lab.counts, block_size=block_size) - integral
    squared = errors**2
    ratio = float(squared.mean()) * iterations / reference
    standard_error = float(squared.std()) / math.sqrt(replicas) * iterations / reference
    assert abs(ratio - 1.0) <= 5 * standard_error + 16 / iterations, (block_size, ratio, standard_error)
    if block_size in (1, 2, 3):  # and the loss against Direct's V_opt is real (it can fail: V_opt rejected)
        assert float(squared.mean()) * iterations / theory.optimal_variance() > 1.3


def test_block_of_all_techniques_is_direct_and_one_block_equals_direct_on_a_block_diagonal_problem(lab):
    generator = torch.Generator().manual_seed(4)
    f, pdf = draw(lab, 50, 8, generator)
    direct = estimate("direct", f, pdf, lab.counts)
    for size in (6, 7, 100):
        assert torch.allclose(estimate("direct-block", f, pdf, lab.counts, block_size=size), direct, rtol=1e-12, atol=1e-14)
    # two independent problems side by side (disjoint supports): <A> is block-diagonal, so B = 2 is exact
    pdf_pair = pdf[..., :2]
    block = torch.zeros(*pdf.shape[:-2], 4, 4, dtype=pdf.dtype)
    block[..., :2, :2] = pdf_pair[..., :2, :]
    block[..., 2:, 2:] = pdf_pair[..., :2, :] * 2.0
    values = torch.cat([f[..., :2], f[..., :2] * 3.0], -1)
    assert torch.allclose(estimate("direct-block", values, block, [1] * 4, block_size=2),
                          estimate("direct", values, block, [1] * 4), rtol=1e-10)


def test_weights_give_the_estimate_and_streaming_matches_one_shot(lab):
    f, pdf = draw(lab, 20, 12, torch.Generator().manual_seed(5))
    value, alpha = block_direct_estimate(f[..., None], pdf, lab.counts, block_size=2, return_alpha=True)
    per_sample = weights("direct-block", pdf, lab.counts, f=f, block_size=2)  # Eq. 13 with alpha_B
    owner = torch.arange(6)
    eq1 = (per_sample.gather(-1, owner.expand(*pdf.shape[:-1])[..., None])[..., 0] * f
           / pdf.gather(-1, owner.expand(*pdf.shape[:-1])[..., None])[..., 0]).sum((-2, -1)) / pdf.shape[-3]
    assert torch.allclose(eq1, value[..., 0], rtol=1e-9)
    combiner = BlockDirectCombiner(lab.counts, 2, {})
    for start, stop in ((0, 1), (1, 5), (5, 12)):
        combiner.update(f[:, start:stop], pdf[:, start:stop])
    assert torch.allclose(combiner.result(), value[..., 0], rtol=1e-12)
    assert torch.allclose(combiner.alpha(), alpha[..., 0], rtol=1e-12)


def test_degenerate_inputs_give_finite_documented_answers(lab):
    f, pdf = draw(lab, 10, 4, torch.Generator().manual_seed(6))
    counts = lab.counts
    for size in (1, 2, 4):
        assert torch.isfinite(estimate("direct-block", f[:, :1], pdf[:, :1], counts, block_size=size)).all()  # K = 1
        assert torch.equal(estimate("direct-block", torch.zeros_like(f), pdf, counts, block_size=size),
                           torch.zeros(10, dtype=f.dtype))  # f = 0 -> 0
        # technique 0 twice (one more sample per iteration, a copy of technique 0's): a singular block
        rows = torch.cat([pdf, pdf[..., :1, :]], -2)
        duplicated = torch.cat([rows, rows[..., :1]], -1)
        assert torch.isfinite(estimate("direct-block", torch.cat([f, f[..., :1]], -1), duplicated, counts + [1],
                                       block_size=size)).all()
        # a technique with pdf 0 everywhere (its sample is undrawable: f counted as 0): estimate unchanged
        silent = torch.nn.functional.pad(torch.nn.functional.pad(pdf, (0, 1)), (0, 0, 0, 1))
        silent_f = torch.cat([f, torch.ones_like(f[..., :1])], -1)
        with_silent = estimate("direct-block", silent_f, silent, counts + [1], block_size=size)
        without = estimate("direct-block", f, pdf, counts, block_size=size)
        assert torch.allclose(with_silent, without, rtol=1e-9), size


def test_many_techniques_run_and_block_n_is_direct_there_too():
    """N = 64 works for every block size, and block_size >= N is Direct."""
    generator = torch.Generator().manual_seed(7)
    pdf = torch.rand(4, 4, 64, 64, generator=generator, dtype=torch.float64) + 0.01
    f = torch.rand(4, 4, 64, 3, generator=generator, dtype=torch.float64)
    for size in (1, 8, 64):
        assert torch.isfinite(estimate("direct-block", f, pdf, [1] * 64, block_size=size)).all()
    assert torch.allclose(estimate("direct-block", f, pdf, [1] * 64, block_size=64), estimate("direct", f, pdf, [1] * 64),
                          rtol=1e-9)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_block_sums_equal_the_torch_path(dtype):
    """The numba kernel against the eager torch code: the 1/q path, a problem whose q is tiny (the ratio
    form), a sample whose pdfs are all 0, N not a multiple of B."""
    generator = torch.Generator().manual_seed(9)
    pdf = torch.rand(6, 5, 9, 9, generator=generator, dtype=dtype)
    pdf[0, 0, 0] = 0.0
    pdf[1] *= 1e-20 if dtype == torch.float32 else 1e-200
    f = torch.rand(6, 5, 9, 2, generator=generator, dtype=dtype)
    compiled = block_sums(f, pdf, [1] * 9, 4)
    with numba_kernels.compiled_kernels(False):
        eager = block_sums(f, pdf, [1] * 9, 4)
    tolerance = 1e-6 if dtype == torch.float32 else 1e-13
    for fast, slow in zip(compiled, eager):
        assert fast.shape == slow.shape and torch.isfinite(fast).all()
        per_problem = (fast - slow).reshape(6, -1).abs().amax(-1) / slow.reshape(6, -1).abs().amax(-1)
        assert float(per_problem.max()) < tolerance, per_problem
