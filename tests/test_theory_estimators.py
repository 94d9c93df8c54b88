"""mislab.estimators against the exact theory on 1-D problems (fixed seeds, replicas in one batch).

Statistical tolerances: 5 standard errors, with the standard error of a sample variance / MSE
taken from the empirical fourth moment (no normality assumption), and paired (delta-method)
standard errors for ratios of MSEs computed on the same samples.
"""

import math

import pytest
import torch

from mislab.estimators import estimate
from mislab.techniques.oned import TruncatedNormal
from mislab.theory import IntervalProblem

Z = 5.0


def _problem(p2_scale, dtype=torch.float64):
    """Our Sec. 4 problems (configs/1d/sec4-row*.yaml): p2_scale 0.0732 (row 1) or 0.3 (row 2)."""
    scale = 0.866 / (0.06 * math.sqrt(2 * math.pi))          # int f = 0.866 (the Gaussian is ~0 at 0 and 1)
    f = lambda x: scale * torch.exp(-0.5 * ((x - 0.5) / 0.06) ** 2)
    specs = [(0.25, 0.11), (0.5, p2_scale), (0.75, 0.11)]
    techniques = [TruncatedNormal(loc, s, 0.0, 1.0, dtype=dtype) for loc, s in specs]
    theory = IntervalProblem(f, [TruncatedNormal(loc, s, 0.0, 1.0, dtype=torch.float64) for loc, s in specs],
                             [1, 1, 1], low=0.0, high=1.0)
    return f, techniques, theory


def _draw(f, techniques, counts, replicas, iterations, seed):
    generator = torch.Generator().manual_seed(seed)
    x = torch.cat([t.sample((replicas, iterations, n), generator) for t, n in zip(techniques, counts)], -1)
    return f(x), torch.stack([t.pdf(x) for t in techniques], -1), x


def _variance_standard_error(values):
    centred = values - values.mean()
    fourth = (centred ** 4).mean()
    variance = centred.pow(2).mean()
    return float(torch.sqrt((fourth - variance ** 2) / values.numel()))


@pytest.mark.parametrize("p2_scale", [0.0732, 0.3])
def test_heuristic_variances_match_exact_theory(p2_scale):
    f, techniques, theory = _problem(p2_scale)
    counts, iterations, replicas = [1, 1, 1], 4, 40_000
    f_values, pdf, _ = _draw(f, techniques, counts, replicas, iterations, seed=11)
    reference = theory.integral()
    alpha = theory.optimal_alpha().expand(replicas, -1)
    cases = [("balance", {}, theory.variance("balance")),
             ("power", {"beta": 2.0}, theory.variance("power", beta=2.0)),
             ("maximum", {}, theory.variance("maximum")),
             ("cutoff", {"alpha": 0.1}, theory.variance("cutoff", alpha=0.1)),
             ("technique", {"index": 1}, theory.variance("technique", index=1)),
             ("control-variate", {"alpha": alpha}, theory.optimal_variance())]
    for method, options, exact in cases:
        values = estimate(method, f_values, pdf, counts, **options)
        assert values.shape == (replicas,)
        exact_k = exact / iterations
        standard_error = math.sqrt(exact_k / replicas)
        assert abs(float(values.mean()) - reference) < Z * standard_error, method        # unbiased
        sample_variance = float(values.var())
        assert abs(sample_variance - exact_k) < Z * _variance_standard_error(values), (method, sample_variance, exact_k)


def test_balance_and_power_equal_eq1_eq5_by_hand():
    f, techniques, _ = _problem(0.3)
    counts = [1, 2, 1]
    f_values, pdf, _ = _draw(f, techniques, counts, 7, 5, seed=3)
    n = torch.tensor(counts, dtype=torch.float64)
    own = torch.tensor([0, 1, 1, 2])                      # technique that drew each sample (ordered)
    for beta in (1.0, 2.0):
        q = (pdf * n) ** beta
        own_weight = q[..., torch.arange(4), own] / q.sum(-1)                        # w_i(X_ij), Eq. 5
        own_pdf = pdf[..., torch.arange(4), own]
        by_hand = (own_weight * f_values / (n[own] * own_pdf)).sum(-1).mean(-1)       # Eq. 1, averaged over K
        method = "balance" if beta == 1.0 else "power"
        options = {} if beta == 1.0 else {"beta": beta}
        assert torch.allclose(estimate(method, f_values, pdf, counts, **options), by_hand, rtol=1e-12, atol=1e-14)


def test_direct_mse_matches_optimal_variance_over_k():
    f, techniques, theory = _problem(0.3)
    counts, iterations, replicas = [1, 1, 1], 64, 4000
    f_values, pdf, _ = _draw(f, techniques, counts, replicas, iterations, seed=21)
    errors = estimate("direct", f_values, pdf, counts) - theory.integral()
    squared = errors ** 2
    mse, standard_error = float(squared.mean()), float(squared.std() / math.sqrt(replicas))
    # the O(1/K^2) excess of Direct over V_opt/K is below this resolution at K = 64 (measured in fig5 runs)
    assert abs(mse - theory.optimal_variance() / iterations) < Z * standard_error
    assert abs(float(errors.mean())) < Z * float(errors.std() / math.sqrt(replicas))


def _paired_ratio(heuristic_squared, optimal_squared):
    """MSE ratio on the same samples and its delta-method standard error Var(h - r d) / (R mean(d)^2)."""
    ratio = float(heuristic_squared.mean() / optimal_squared.mean())
    standard_error = float((heuristic_squared - ratio * optimal_squared).std()
                           / (math.sqrt(heuristic_squared.numel()) * optimal_squared.mean()))
    return ratio, standard_error


@pytest.mark.parametrize("p2_scale", [0.0732, 0.3])
@pytest.mark.parametrize("optimal_method, iterations, replicas", [("control-variate", 32, 8000), ("direct", 256, 3000)])
def test_optimal_beats_heuristics_by_the_predicted_ratio(p2_scale, optimal_method, iterations, replicas):
    """Known-alpha optimum (exact for any K) and Direct (asymptotically; its O(1/K^2) excess is ~10 %
    at K = 32 on row 2, measured, so Direct is checked at K = 256 where it is below the resolution)."""
    f, techniques, theory = _problem(p2_scale)
    counts = [1, 1, 1]
    f_values, pdf, _ = _draw(f, techniques, counts, replicas, iterations, seed=5)
    reference = theory.integral()
    options = {"alpha": theory.optimal_alpha().expand(replicas, -1)} if optimal_method == "control-variate" else {}
    optimal_squared = (estimate(optimal_method, f_values, pdf, counts, **options) - reference) ** 2
    for method, heuristic_options in (("balance", {}), ("power", {"beta": 2.0})):
        heuristic_squared = (estimate(method, f_values, pdf, counts, **heuristic_options) - reference) ** 2
        ratio, standard_error = _paired_ratio(heuristic_squared, optimal_squared)
        exact_ratio = theory.variance(method, **heuristic_options) / theory.optimal_variance()
        assert exact_ratio > 3.0                         # the lab problems are built to show a large gain
        assert abs(ratio - exact_ratio) < Z * standard_error, (method, ratio, exact_ratio, standard_error)


def test_float32_estimates_agree_with_theory():
    f, techniques, theory = _problem(0.3, dtype=torch.float32)
    replicas, iterations = 20_000, 8
    f_values, pdf, _ = _draw(f, techniques, [1, 1, 1], replicas, iterations, seed=8)
    assert f_values.dtype == torch.float32 and pdf.dtype == torch.float32
    alpha = theory.optimal_alpha().float().expand(replicas, -1)
    for method, options, exact in (("balance", {}, theory.variance("balance")),
                                   ("control-variate", {"alpha": alpha}, theory.optimal_variance())):
        values = estimate(method, f_values, pdf, [1, 1, 1], **options)
        assert values.dtype == torch.float32
        values = values.double()
        assert abs(float(values.mean()) - theory.integral()) < Z * math.sqrt(exact / iterations / replicas)
        assert abs(float(values.var()) - exact / iterations) < Z * _variance_standard_error(values)
    # Direct is biased at small K (Sec. 7.3); float32 must agree with float64 on the same samples
    direct32 = estimate("direct", f_values, pdf, [1, 1, 1]).double()
    direct64 = estimate("direct", f_values.double(), pdf.double(), [1, 1, 1])
    assert float((direct32 - direct64).abs().median()) < 1e-4


def test_uncorrelated_direct_approaches_twice_balance_minus_optimal():
    """Leading order of Direct with <A> from an independent set: MSE ~ (2 V_bal - V_opt) / K
    (mislab.theory.direct_asymptotic_variance); measured excess at K = 256 ~2 %, below 5 SE here."""
    f, techniques, theory = _problem(0.3)
    counts, iterations, replicas = [1, 1, 1], 256, 3000
    f_values, pdf, _ = _draw(f, techniques, counts, replicas, iterations, seed=17)
    matrix_pdf = _draw(f, techniques, counts, replicas, iterations, seed=18)[1]
    squared = (estimate("direct-uncorrelated", f_values, pdf, counts, matrix_pdf=matrix_pdf) - theory.integral()) ** 2
    from mislab.theory import direct_asymptotic_variance

    predicted = direct_asymptotic_variance(theory.variance("balance"), theory.optimal_variance(), correlated=False)
    assert predicted > theory.variance("balance")
    assert abs(float(squared.mean()) - predicted / iterations) < Z * float(squared.std() / math.sqrt(replicas))
