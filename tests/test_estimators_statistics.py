"""Statistical tests of mislab.estimators against exact 1-D theory (quadrature computed here).

Problem: techniques p_1 = 1, p_2 = 2x, p_3 = 3x^2 on [0, 1] (sampled by inversion, x = u^(1/d)),
integrand f(x) = x^2 + 0.5 x^4 (F = 1/3 + 1/10), not in the span of the pdfs, so V_opt > 0.
Exact technique matrix, contribution vector, alpha (Eq. 10-12) and variances (Eq. 7, 18) by scipy
quadrature. All tolerances are z-scores of 5 standard errors estimated from the replicas.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate

from mislab.estimators import estimate

DEGREES = (1, 2, 3)  # p_d(x) = d x^(d-1)
EXACT_F = 1.0 / 3.0 + 0.5 / 5.0
Z = 5.0


def integrand(x):
    return x**2 + 0.5 * x**4


def technique_pdf(x, degree):
    return degree * x ** (degree - 1)


def draw(counts, degrees, replicas, iterations, dtype=torch.float64, seed=0):
    """Samples ordered technique by technique: (f [R, K, M], pdf [R, K, M, N])."""
    generator = torch.Generator().manual_seed(seed)
    uniforms = torch.rand(replicas, iterations, sum(counts), generator=generator, dtype=dtype)
    exponent = torch.cat([torch.full((n,), 1.0 / d, dtype=dtype) for n, d in zip(counts, degrees)])
    x = uniforms**exponent
    pdf = torch.stack([technique_pdf(x, d) for d in degrees], dim=-1)
    return integrand(x), pdf


def exact_theory(counts, degrees):
    """Exact A, b, alpha, F, balance variance and optimal variance (per iteration) by quadrature."""
    def pooled(x):
        return sum(n * technique_pdf(x, d) for n, d in zip(counts, degrees))

    def quad(function):
        return integrate.quad(function, 0.0, 1.0, epsabs=1e-14, epsrel=1e-13, limit=200)[0]

    size = len(degrees)
    matrix = np.array([[quad(lambda x, i=i, k=k: technique_pdf(x, degrees[i]) * technique_pdf(x, degrees[k]) / pooled(x))
                        for k in range(size)] for i in range(size)])
    contributions = np.array([quad(lambda x, i=i: integrand(x) * technique_pdf(x, degrees[i]) / pooled(x)) for i in range(size)])
    alpha = np.linalg.lstsq(matrix, contributions, rcond=1e-12)[0]
    n = np.array(counts, dtype=float)
    balance_variance = quad(lambda x: integrand(x) ** 2 / pooled(x)) - float(n @ contributions**2)
    control = lambda x: sum(a * technique_pdf(x, d) for a, d in zip(alpha, degrees))  # noqa: E731
    optimal_variance = quad(lambda x: (integrand(x) - control(x)) ** 2 / pooled(x))
    return dict(matrix=matrix, contributions=contributions, alpha=alpha, F=float(n @ contributions),
                balance_variance=balance_variance, optimal_variance=optimal_variance)


def z_mean(values: torch.Tensor, target: float) -> float:
    values = values.double()
    return float((values.mean() - target) / (values.std() / math.sqrt(values.numel())))


def test_exact_theory_is_consistent():
    theory = exact_theory((1, 1), (1, 2))
    assert theory["F"] == pytest.approx(EXACT_F, rel=1e-10)  # (n . b) = F, Definition 5.1
    # Eq. (18): V_opt = V_b - alpha^T (A - A N A) alpha
    A, alpha = theory["matrix"], theory["alpha"]
    gap = alpha @ (A - A @ np.diag([1.0, 1.0]) @ A) @ alpha
    assert theory["optimal_variance"] == pytest.approx(theory["balance_variance"] - gap, rel=1e-8)
    assert theory["optimal_variance"] < 0.5 * theory["balance_variance"]


@pytest.mark.parametrize("method,options", [
    ("balance", {}), ("power", {}), ("power", {"beta": 3.5}), ("maximum", {}), ("cutoff", {"alpha": 0.3}),
    ("technique", {"index": 0}), ("technique", {"index": 2}), ("progressive", {"update_step": 1}),
    ("progressive", {"update_step": 2}), ("progressive-uncorrelated", {}),
])
def test_unbiased_methods(method, options):
    counts, degrees = (1, 2, 1), DEGREES
    f, pdf = draw(counts, degrees, replicas=20000, iterations=4, seed=1)
    estimates = estimate(method, f, pdf, counts, **options)
    assert estimates.shape == (20000,)
    assert abs(z_mean(estimates, EXACT_F)) < Z


def test_balance_variance_matches_theory():
    counts, degrees = (1, 1), (1, 2)
    theory = exact_theory(counts, degrees)
    f, pdf = draw(counts, degrees, replicas=40000, iterations=1, seed=2)
    estimates = estimate("balance", f, pdf, counts)
    _assert_variance(estimates, theory["balance_variance"])


def _assert_variance(estimates: torch.Tensor, expected: float) -> None:
    """Sample variance within 5 standard errors; SE(s^2) = sqrt((m4 - s^4) / R) (large-sample)."""
    centred = estimates.double() - estimates.double().mean()
    replicas = centred.numel()
    variance = float((centred**2).sum() / (replicas - 1))
    fourth = float((centred**4).mean())
    standard_error = math.sqrt(max(fourth - variance**2, 0.0) / replicas)
    assert abs(variance - expected) < Z * standard_error, (variance, expected, standard_error)


def test_control_variate_with_exact_alpha_has_optimal_variance():
    counts, degrees = (1, 1), (1, 2)
    theory = exact_theory(counts, degrees)
    f, pdf = draw(counts, degrees, replicas=40000, iterations=1, seed=3)
    alpha = torch.tensor(theory["alpha"]).expand(40000, 2)
    estimates = estimate("control-variate", f, pdf, counts, alpha=alpha)
    assert abs(z_mean(estimates, EXACT_F)) < Z
    _assert_variance(estimates, theory["optimal_variance"])
    # the full solution alpha + s n gives the same estimator (Appendix C) -- exactly, sample by sample
    shifted = estimate("control-variate", f, pdf, counts, alpha=alpha + 0.7 * torch.tensor([1.0, 1.0]))
    torch.testing.assert_close(shifted, estimates, rtol=0, atol=1e-12)


def test_direct_mse_approaches_optimal_variance():
    counts, degrees = (1, 1), (1, 2)
    theory = exact_theory(counts, degrees)
    iterations = 256
    f, pdf = draw(counts, degrees, replicas=4000, iterations=iterations, seed=4)
    squared_errors = (estimate("direct", f, pdf, counts) - EXACT_F) ** 2
    target = theory["optimal_variance"] / iterations
    balance_mse = theory["balance_variance"] / iterations
    mse = float(squared_errors.mean())
    standard_error = float(squared_errors.std()) / math.sqrt(squared_errors.numel())
    # MSE = V_opt / K + O(1/K^2); at K = 256 the O(1/K^2) part is far below 5 standard errors
    assert abs(mse - target) < Z * standard_error, (mse, target, standard_error)
    assert mse < 0.5 * balance_mse


def _direct_bias(iterations, replicas, seed, counts=(1, 1), degrees=(1, 2)):
    f, pdf = draw(counts, degrees, replicas=replicas, iterations=iterations, seed=seed)
    error = estimate("direct", f, pdf, counts) - EXACT_F
    return float(error.mean()), float(error.std()) / math.sqrt(replicas)


def test_direct_bias_decays_like_one_over_k():
    bias = {k: _direct_bias(k, replicas, seed=20 + k) for k, replicas in ((2, 50000), (16, 50000), (32, 50000), (64, 50000))}
    for k, (value, standard_error) in bias.items():
        assert abs(value) > Z * standard_error, (k, bias)  # biased at every K (Sec. 7.4) ...
    # ... and decaying: from K=2 to K=32 a 1/sqrt(K) decay would shrink it 4x, 1/K 16x
    assert abs(bias[2][0]) / abs(bias[32][0]) > 8, bias
    # O(1/K): K * bias tends to a constant. Between K=16 and K=64 a 1/sqrt(K) decay would double
    # K * bias, a 1/K^2 decay quarter it; require a ratio within (0.6, 1.6).
    ratio = 64 * bias[64][0] / (16 * bias[16][0])
    assert 0.6 < ratio < 1.6, bias


def test_direct_uncorrelated_is_consistent_and_worse_than_correlated():
    counts, degrees = (1, 1), (1, 2)
    median_errors = {}
    for iterations in (16, 128):
        f, pdf = draw(counts, degrees, replicas=4000, iterations=iterations, seed=9)
        _, matrix_pdf = draw(counts, degrees, replicas=4000, iterations=iterations, seed=10)
        given = estimate("direct-uncorrelated", f, pdf, counts, matrix_pdf=matrix_pdf)
        split = estimate("direct-uncorrelated", f, pdf, counts)
        correlated = estimate("direct", f, pdf, counts)
        median_errors[iterations] = [float((v - EXACT_F).abs().median()) for v in (given, split, correlated)]
    # consistent: 8x more iterations shrink the typical error (1/sqrt(K) would give 2.8x); median
    # absolute error because the uncorrelated variants have heavy tails at small K
    for variant in range(3):
        assert median_errors[128][variant] < median_errors[16][variant] / 2, median_errors
    # the correlated version is better (Fig. 5)
    assert median_errors[128][2] < median_errors[128][0], median_errors


def test_progressive_uncorrelated_with_matrix_pdf_is_unbiased():
    counts, degrees = (1, 1), (1, 2)
    f, pdf = draw(counts, degrees, replicas=20000, iterations=6, seed=11)
    _, matrix_pdf = draw(counts, degrees, replicas=20000, iterations=3, seed=12)
    values = estimate("progressive-uncorrelated", f, pdf, counts, matrix_pdf=matrix_pdf, update_step=2)
    assert abs(z_mean(values, EXACT_F)) < Z


def test_progressive_variance_drops_towards_optimal():
    counts, degrees = (1, 1), (1, 2)
    theory = exact_theory(counts, degrees)
    from mislab.estimators import progressive_estimates

    f, pdf = draw(counts, degrees, replicas=4000, iterations=64, seed=13)
    per_iteration = progressive_estimates(f.unsqueeze(-1), pdf, counts).squeeze(-1)  # [R, K]
    late = per_iteration[:, 48:]
    # iterations after 48 use an alpha from >= 48 iterations: variance near V_opt, far below V_b
    late_variance = float(late.var(dim=0).mean())
    assert late_variance < 1.5 * theory["optimal_variance"]
    assert late_variance < 0.5 * theory["balance_variance"]
    # iteration 0 is the balance heuristic
    _assert_variance(per_iteration[:, 0], theory["balance_variance"])


def test_fan_regularization_trades_variance_for_bias_towards_balance():
    counts, degrees = (1, 1), (1, 2)
    f, pdf = draw(counts, degrees, replicas=4000, iterations=32, seed=14)
    plain = estimate("fan2006", f, pdf, counts)
    huge = estimate("fan2006", f, pdf, counts, regularization=1e9)
    balance = estimate("balance", f, pdf, counts)
    torch.testing.assert_close(huge, balance, rtol=1e-6, atol=1e-8)
    assert plain.shape == (4000,)
