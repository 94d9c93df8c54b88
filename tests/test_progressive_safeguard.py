"""Progressive (Alg. 1) at K = 16, U = 1, 2, 4 against exact theory: the MSE itself and the largest error.

Problems: the Sec. 4 rows (configs/1d/sec4-row1.yaml, sec4-row2.yaml) and three three-technique
problems whose <A> from one or two iterations is nearly singular (scripts/progressive_tails.py:
near-duplicate techniques with a useful or a noisy difference, very different scales), and two
techniques proportional except on one rarely sampled bin (proportional-on-most; more checks in
tests/test_proportional_tails.py). With the plain solve the MSE was up to 3e6 x V_opt/K at U = 1 and the
largest error 3e4 x balance's; with the two-fold rule alone proportional-on-most still had 23 / 41 x
V_opt/K at U = 1 / 2 (largest errors 21 / 41 x balance's) until the rule also compared the fold solves'
kept dimensions with the full solve's.

Exact reference. Progressive's per-iteration errors are martingale differences (alpha_t depends on
iterations < t only and E[1 - g_t] = 0), so its MSE is ``(1/K^2) sum_t E[V(alpha_t)]``, and
``V(alpha) >= V_opt`` for every fixed alpha while iterations before the first update (t < U) use
the balance heuristic: ``MSE >= L_U = (U V_bal + (K - U) V_opt) / K^2`` exactly (L_U: Progressive
that knew the optimal alpha from its first update on). Checks, with 5 standard errors of the
replicate means (the MSE's standard error from the squared errors' spread):

* unbiased: |mean error| < 5 SE;
* ``L_U - 5 SE <= MSE <= 2 L_U + 5 SE`` (measured MSE / L_U: 1.0-1.8 on these problems);
* largest |error| over the replicas <= 3 x the balance heuristic's on the same samples (measured
  0.5-2.2x; the plain solve gave up to 3e4x).

The uncorrelated variant (Sec. 7.4: <A> from an independent sample set, consumed in lockstep) had
the same explosion with its plain solve (near-duplicates-noise, U = 1: MSE 3e11 x V_opt/K, largest
error 4e6 against balance's 0.3; sec4-row2 U = 1: 600 L_U) and now shares the safe rule. The same
lower bound L_U holds for it (alpha_t is independent of iteration t); its alpha is noisier (an
independent <A>), so ``MSE <= 3 L_U + 5 SE`` (measured 1.06-2.45 L_U) and the same largest-error bound
(measured 0.9-1.5x balance's).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from mislab.estimators import estimate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from progressive_tails import build_problem, draw, load_problems  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_torch_thread")

Z = 5.0
ITERATIONS = 16
REPLICAS = 10_000
PROBLEMS = load_problems(None)


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_progressive_mse_and_largest_error_at_k16(name):
    lab = build_problem(PROBLEMS[name], torch.float64)
    theory = lab.theory
    integral, optimal, balance = theory.integral(), theory.optimal_variance(), theory.variance("balance")
    f, pdf = draw(lab, REPLICAS, ITERATIONS, torch.Generator().manual_seed(11))
    balance_errors = estimate("balance", f, pdf, lab.counts) - integral
    largest_balance = float(balance_errors.abs().max())
    for update_step in (1, 2, 4):
        errors = estimate("progressive", f, pdf, lab.counts, update_step=update_step) - integral
        squared = errors**2
        mse, mse_error = float(squared.mean()), float(squared.std()) / math.sqrt(REPLICAS)
        bias_error = float(errors.std()) / math.sqrt(REPLICAS)
        bound = (update_step * balance + (ITERATIONS - update_step) * optimal) / ITERATIONS**2
        label = f"{name} U={update_step}: MSE/(V_opt/K) {mse / (optimal / ITERATIONS):.3g}, L_U {bound / (optimal / ITERATIONS):.3g}"
        assert abs(float(errors.mean())) < Z * bias_error, label
        assert bound - Z * mse_error <= mse <= 2.0 * bound + Z * mse_error, label
        largest = float(errors.abs().max())
        assert largest <= 3.0 * largest_balance, f"{label}, max |error| {largest:.3g} vs balance {largest_balance:.3g}"


def test_streaming_progressive_equals_batch_on_a_near_singular_problem():
    """The accumulator (any chunking, pixel chunks, channels) keeps Alg. 1's folds and updates."""
    from mislab.estimators import ProgressiveMISAccumulator, progressive_estimates

    lab = build_problem(PROBLEMS["near-duplicates-noise"], torch.float64)
    f, pdf = draw(lab, 40, 9, torch.Generator().manual_seed(3))
    f = f[..., None] * torch.tensor([1.0, 0.5], dtype=torch.float64)  # two channels
    for update_step in (1, 2, 3):
        batch = progressive_estimates(f, pdf, lab.counts, update_step=update_step)
        accumulator = ProgressiveMISAccumulator(lab.counts, update_step=update_step, batch_shape=(40,), channels=2,
                                                dtype=torch.float64)
        chunks = {}
        for start, stop in ((0, 1), (1, 2), (2, 5), (5, 9)):
            for pixels in (slice(20, 40), slice(0, 20)):
                chunks[(start, pixels.start)] = accumulator.update(f[pixels, start:stop], pdf[pixels, start:stop],
                                                                   batch_index=pixels)
        streamed = torch.cat([torch.cat([chunks[(start, 0)], chunks[(start, 20)]]) for start in (0, 1, 2, 5)], -2)
        torch.testing.assert_close(streamed, batch, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(accumulator.estimate(), batch.mean(-2), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_progressive_uncorrelated_mse_and_largest_error_at_k16(name):
    lab = build_problem(PROBLEMS[name], torch.float64)
    theory = lab.theory
    integral, optimal, balance = theory.integral(), theory.optimal_variance(), theory.variance("balance")
    generator = torch.Generator().manual_seed(11)
    f, pdf = draw(lab, REPLICAS, ITERATIONS, generator)
    _, matrix_pdf = draw(lab, REPLICAS, ITERATIONS, generator, with_f=False)   # the independent set for <A>
    largest_balance = float((estimate("balance", f, pdf, lab.counts) - integral).abs().max())
    for update_step in (1, 2, 4):
        errors = estimate("progressive-uncorrelated", f, pdf, lab.counts, matrix_pdf=matrix_pdf,
                          update_step=update_step) - integral
        squared = errors**2
        mse, mse_error = float(squared.mean()), float(squared.std()) / math.sqrt(REPLICAS)
        bias_error = float(errors.std()) / math.sqrt(REPLICAS)
        bound = (update_step * balance + (ITERATIONS - update_step) * optimal) / ITERATIONS**2
        label = f"{name} U={update_step}: MSE/L_U {mse / bound:.3g}, MSE/(V_opt/K) {mse / (optimal / ITERATIONS):.3g}"
        assert abs(float(errors.mean())) < Z * bias_error, label
        assert bound - Z * mse_error <= mse <= 3.0 * bound + Z * mse_error, label
        largest = float(errors.abs().max())
        assert largest <= 3.0 * largest_balance, f"{label}, max |error| {largest:.3g} vs balance {largest_balance:.3g}"


def test_progressive_uncorrelated_without_a_matrix_set_is_safe_too():
    """Without matrix_pdf the even iterations give <A> (how rendering streams it): K = 32 -> 16 pairs."""
    lab = build_problem(PROBLEMS["near-duplicates-noise"], torch.float64)
    theory = lab.theory
    integral, optimal, balance = theory.integral(), theory.optimal_variance(), theory.variance("balance")
    f, pdf = draw(lab, REPLICAS, 2 * ITERATIONS, torch.Generator().manual_seed(12))
    largest_balance = float((estimate("balance", f[:, 1::2], pdf[:, 1::2], lab.counts) - integral).abs().max())
    errors = estimate("progressive-uncorrelated", f, pdf, lab.counts) - integral
    mse, mse_error = float((errors**2).mean()), float((errors**2).std()) / math.sqrt(REPLICAS)
    bound = (balance + (ITERATIONS - 1) * optimal) / ITERATIONS**2
    assert bound - Z * mse_error <= mse <= 3.0 * bound + Z * mse_error, mse / bound
    assert float(errors.abs().max()) <= 3.0 * largest_balance
