"""Exact theory against closed forms and the paper's identities (Eq. 6, 7, 10-13, 18, 4)."""

import math

import pytest
import torch

from mislab import theory
from mislab.techniques.oned import LinearRamp, TruncatedNormal, Uniform
from mislab.theory import IntervalProblem, gauss_legendre_rule


def _moments(k_max):
    """I_k = int_0^1 x^k / (1 + 2x) dx by the exact recursion I_k = 1/(2k) - I_{k-1}/2."""
    values = [math.log(3.0) / 2.0]
    for k in range(1, k_max + 1):
        values.append(1.0 / (2 * k) - values[-1] / 2.0)
    return values


def _uniform_ramp_problem(f=lambda x: 3 * x ** 2, **kwargs):
    # p1 = 1, p2 = 2x on [0, 1], one sample each: S = 1 + 2x
    return IntervalProblem(f, [Uniform(0.0, 1.0, dtype=torch.float64), LinearRamp(0.0, 1.0, 0.0, 1.0, dtype=torch.float64)],
                           [1, 1], **kwargs)


def test_quadrature_exact_for_polynomials_on_panels():
    nodes, weights = gauss_legendre_rule(-1.0, 2.0, [0.5], order=4, panels=3)
    assert nodes.dtype == torch.float64 and nodes.numel() == 4 * 3 * 2
    assert abs(float(nodes ** 7 @ weights) - (2.0 ** 8 - 1.0) / 8) < 1e-12


def test_technique_matrix_contribution_alpha_variances_closed_form():
    moments = _moments(6)
    problem = _uniform_ramp_problem()
    matrix_exact = torch.tensor([[moments[0], 2 * moments[1]], [2 * moments[1], 4 * moments[2]]], dtype=torch.float64)
    vector_exact = torch.tensor([3 * moments[2], 6 * moments[3]], dtype=torch.float64)
    assert torch.allclose(problem.technique_matrix(), matrix_exact, atol=1e-12, rtol=0)
    assert torch.allclose(problem.contribution_vector(), vector_exact, atol=1e-12, rtol=0)
    # A_22 = ln(3)/2 in closed form as well
    assert abs(float(problem.technique_matrix()[1, 1]) - math.log(3) / 2) < 1e-12
    alpha_exact = torch.linalg.solve(matrix_exact, vector_exact)
    assert torch.allclose(problem.optimal_alpha(), alpha_exact, atol=1e-10, rtol=0)
    # counts . b = F = 1
    assert abs(float(problem.contribution_vector().sum()) - 1.0) < 1e-12
    # balance variance: int f^2/S - sum b_i^2 = 9 I_4 - b1^2 - b2^2
    balance_exact = 9 * moments[4] - float((vector_exact ** 2).sum())
    assert abs(problem.variance("balance") - balance_exact) < 1e-12
    # optimal: int (3x^2 - a1 - 2 a2 x)^2 / (1 + 2x)
    a1, a2 = (float(v) for v in alpha_exact)
    coefficients = [a1 * a1, 4 * a1 * a2, 4 * a2 * a2 - 6 * a1, -12 * a2, 9.0]   # polynomial (f - g)^2 in x
    optimal_exact = sum(c * moments[k] for k, c in enumerate(coefficients))
    assert abs(problem.optimal_variance() - optimal_exact) < 1e-10
    assert abs(problem.variance("optimal") - optimal_exact) < 1e-10        # Eq. 7 with Eq. 13 weights
    # single techniques: uniform alone int 9x^4 - 1 = 0.8; ramp alone int 9x^4/(2x) - 1 = 9/8 - 1
    singles = problem.single_technique_variances()
    assert abs(singles[0] - 0.8) < 1e-12 and abs(singles[1] - 0.125) < 1e-12
    assert problem.best_technique()[0] == 1
    # Veach bound (Eq. 6) with n = (1, 1), F = 1: 1 - 1/2
    assert abs(problem.veach_bound() - 0.5) < 1e-12


def test_integrand_in_span_has_zero_optimal_variance():
    problem = _uniform_ramp_problem(f=lambda x: 0.3 + 1.4 * x)       # = 0.3 p1 + 0.7 p2
    assert torch.allclose(problem.optimal_alpha(), torch.tensor([0.3, 0.7], dtype=torch.float64), atol=1e-12)
    assert abs(problem.optimal_variance()) < 1e-14
    assert abs(problem.variance("optimal")) < 1e-14


def _lab_like_problem():
    f = lambda x: 5.0 * torch.exp(-0.5 * ((x - 0.5) / 0.06) ** 2)
    techniques = [TruncatedNormal(0.25, 0.11, 0.0, 1.0, dtype=torch.float64),
                  TruncatedNormal(0.5, 0.3, 0.0, 1.0, dtype=torch.float64),
                  TruncatedNormal(0.75, 0.11, 0.0, 1.0, dtype=torch.float64)]
    return IntervalProblem(f, techniques, [1, 1, 1], low=0.0, high=1.0)


def test_eq18_and_optimality_ordering():
    problem = _lab_like_problem()
    optimal = problem.optimal_variance()
    assert abs(problem.eq18_variance() - optimal) < 1e-10                 # Eq. 18
    assert abs(problem.variance("optimal") - optimal) < 1e-10             # Eq. 7 of Eq. 13 weights
    assert optimal <= problem.variance("balance") + 1e-12
    for method, options in [("power", {"beta": 2.0}), ("power", {"beta": 3.0}), ("maximum", {}),
                            ("cutoff", {"alpha": 0.2})]:
        assert optimal <= problem.variance(method, **options)
    for variance in problem.single_technique_variances():
        assert optimal <= variance
    # optimal weights beat Veach's floor here only because some alpha is negative (Eq. 9)
    summary = problem.summary()
    assert summary["variance"]["balance"] - summary["veach_bound"] > optimal
    assert min(summary["alpha"]) < 0


def test_perturbing_optimal_weights_increases_variance():
    problem = _lab_like_problem()
    base = problem.weighted_contributions("optimal")
    variance = problem.variance("optimal")
    generator = torch.Generator().manual_seed(0)
    for _ in range(5):
        # a perturbation delta with sum_i delta_i = 0 and delta_i = 0 where p_i = 0 keeps the estimator unbiased
        delta = torch.randn(base.shape, generator=generator, dtype=torch.float64) * problem.pdf_values
        delta = delta - delta.mean(-1, keepdim=True) * (problem.pdf_values > 0)
        perturbed = base + 0.05 * delta * problem.f_values[:, None]
        perturbed_variance = theory.mis_variance(perturbed, problem.pdf_values, problem.counts, problem.quadrature_weights)
        assert math.isfinite(perturbed_variance) and perturbed_variance > variance


def test_one_sample_balance_is_optimal():
    problem = _lab_like_problem()
    c = torch.tensor([0.2, 0.5, 0.3], dtype=torch.float64)
    q = problem.pdf_values * c
    balance = theory.weighted_contributions("balance", problem.f_values, q, [1, 1, 1])
    best = theory.one_sample_variance(balance, problem.pdf_values, c, problem.quadrature_weights)
    assert abs(best - problem.one_sample_variance("balance", c)) < 1e-14
    generator = torch.Generator().manual_seed(1)
    for _ in range(5):
        delta = torch.randn(balance.shape, generator=generator, dtype=torch.float64) * problem.pdf_values
        delta = delta - delta.mean(-1, keepdim=True)
        perturbed = balance + 0.05 * delta * problem.f_values[:, None]
        perturbed_variance = theory.one_sample_variance(perturbed, problem.pdf_values, c, problem.quadrature_weights)
        assert math.isfinite(perturbed_variance) and perturbed_variance > best
    assert problem.one_sample_variance("power", c, beta=2.0) > best
    # one-sample balance closed form: int f^2 / sum c p - F^2
    closed = float((problem.f_values ** 2 / (problem.pdf_values @ c)) @ problem.quadrature_weights) - problem.integral() ** 2
    assert abs(best - closed) < 1e-12


def test_singular_and_degenerate_inputs_are_finite():
    uniform = Uniform(0.0, 1.0, dtype=torch.float64)
    ramp = LinearRamp(0.0, 1.0, 0.0, 1.0, dtype=torch.float64)
    outside = Uniform(2.0, 3.0, dtype=torch.float64)        # pdf 0 everywhere on [0, 1]
    f = lambda x: 3 * x ** 2
    reference = _uniform_ramp_problem()
    for techniques in ([uniform, ramp, uniform], [uniform, ramp, outside]):
        problem = IntervalProblem(f, techniques, [1, 1, 1], low=0.0, high=1.0)
        summary = problem.summary()
        assert all(math.isfinite(a) for a in summary["alpha"])
        assert abs(summary["optimal_variance_eq18"] - summary["optimal_variance_control_form"]) < 1e-10
        assert summary["variance"]["optimal"] <= summary["variance"]["balance"] + 1e-12
    # with a dead technique the optimum equals that of the live pair (same samples of the other two)
    dead = IntervalProblem(f, [uniform, ramp, outside], [1, 1, 1], low=0.0, high=1.0)
    assert abs(dead.optimal_variance() - reference.optimal_variance()) < 1e-10
    assert dead.single_technique_variances()[2] == math.inf
    assert dead.optimal_alpha()[2] == 0.0
    zero = IntervalProblem(lambda x: torch.zeros_like(x), [uniform, ramp], [1, 1])
    assert torch.equal(zero.optimal_alpha(), torch.zeros(2, dtype=torch.float64))
    assert zero.variance("balance") == 0.0 and zero.optimal_variance() == 0.0
    single = IntervalProblem(f, [ramp], [3])
    assert abs(single.variance("balance") - 0.125 / 3) < 1e-12 and abs(single.optimal_variance() - 0.125 / 3) < 1e-12


@pytest.mark.parametrize("call, argument", [
    (lambda: theory.technique_matrix(torch.ones(4, 2), [1], torch.ones(4)), "counts"),
    (lambda: theory.technique_matrix(torch.ones(4, 2), [1, 0], torch.ones(4)), "counts"),
    (lambda: theory.technique_matrix(torch.ones(4, 2), [1, 1], torch.ones(3)), "quadrature_weights"),
    (lambda: theory.optimal_alpha(torch.ones(2, 3), torch.ones(2)), "matrix"),
    (lambda: theory.weighted_contributions("bogus", torch.ones(3), torch.ones(3, 2), [1, 1]), "method"),
    (lambda: theory.weighted_contributions("technique", torch.ones(3), torch.ones(3, 2), [1, 1], index=5), "index"),
    (lambda: gauss_legendre_rule(1.0, 0.0), "low"),
    (lambda: IntervalProblem(3.0, [Uniform(0.0, 1.0)], [1]), "integrand"),
    (lambda: IntervalProblem(lambda x: x, [TruncatedNormal(torch.tensor([0.1, 0.2]), 0.1)], [1]), "techniques"),
])
def test_bad_input_names_the_argument(call, argument):
    with pytest.raises(ValueError, match=argument):
        call()


def test_quadrature_is_converged_on_the_lab_problem():
    coarse = _lab_like_problem()
    f = lambda x: 5.0 * torch.exp(-0.5 * ((x - 0.5) / 0.06) ** 2)
    fine = IntervalProblem(f, coarse.techniques, coarse.counts, low=0.0, high=1.0, order=32, panels=48)
    assert torch.allclose(coarse.technique_matrix(), fine.technique_matrix(), atol=1e-11, rtol=0)
    assert torch.allclose(coarse.optimal_alpha(), fine.optimal_alpha(), atol=1e-10, rtol=0)
    for method in ("balance", "power", "optimal"):
        assert abs(coarse.variance(method) - fine.variance(method)) < 1e-10


def test_weight_functions_agree_with_the_estimator_package():
    """theory.weighted_contributions / f equals mislab.estimators.weights at the same points."""
    from mislab.estimators import weights

    problem = _lab_like_problem()
    keep = problem.f_values > 1e-3 * float(problem.f_values.max())
    nodes_pdf = problem.pdf_values[keep]
    nodes_f = problem.f_values[keep]
    usable = (nodes_pdf.shape[0] // 3) * 3
    pdf = nodes_pdf[:usable].reshape(-1, 1, 3, 3)            # treat nodes as [batch, K=1, M=3] samples
    f = nodes_f[:usable].reshape(-1, 1, 3)
    alpha = problem.optimal_alpha()
    for method, ours_options, theirs_options in [("balance", {}, {}), ("power", {"beta": 2.0}, {"beta": 2.0}),
                                                 ("cutoff", {"alpha": 0.2}, {"alpha": 0.2}),
                                                 ("optimal", {"alpha": alpha}, {"alpha": alpha.expand(pdf.shape[0], -1)})]:
        ours = theory.weighted_contributions(method, nodes_f[:usable], nodes_pdf[:usable], problem.counts, **ours_options)
        ours = (ours / nodes_f[:usable, None]).reshape(-1, 1, 3, 3)
        theirs = weights(method, pdf, problem.counts, f=f, **theirs_options)
        assert torch.allclose(ours, theirs, atol=1e-9, rtol=1e-9), method


def test_maximum_heuristic_ties_follow_the_estimators():
    """A duplicated technique ties everywhere: the maximum heuristic gives unit weight to the first
    one (mislab.estimators' convention), so its variance is that of technique 0 alone: 9/5 - 1."""
    from mislab.estimators import weights

    uniform = Uniform(0.0, 1.0, dtype=torch.float64)
    problem = IntervalProblem(lambda x: 3 * x ** 2, [uniform, uniform], [1, 1])
    assert abs(problem.variance("maximum") - 0.8) < 1e-12
    ours = problem.weighted_contributions("maximum") / problem.f_values[:, None]
    pdf = problem.pdf_values[: (problem.nodes.numel() // 2) * 2].reshape(-1, 1, 2, 2)
    theirs = weights("maximum", pdf, [1, 1]).reshape(-1, 2)
    assert torch.equal(ours[: theirs.shape[0]], theirs)
