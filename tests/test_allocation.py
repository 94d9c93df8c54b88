"""Optimal sample allocation (mislab.allocation) against exact theory, grid search and closed forms."""

from __future__ import annotations

import math

import pytest
import torch

from mislab.allocation import (allocation_objective, continuous_balance_variance, continuous_optimal_variance,
                               largest_remainder_counts, mixture_variance, optimal_counts)
from mislab.techniques.oned import TruncatedNormal, Uniform
from mislab.theory import IntervalProblem

pytestmark = pytest.mark.usefixtures("single_torch_thread")

F64 = torch.float64


def gaussian(loc=0.5, scale=0.06):
    return lambda x: torch.exp(-0.5 * ((x - loc) / scale) ** 2)


def sec4_like(broad=0.3, order=12, panels=8):
    techniques = [TruncatedNormal(0.25, 0.11, 0.0, 1.0, dtype=F64), TruncatedNormal(0.5, broad, 0.0, 1.0, dtype=F64),
                  TruncatedNormal(0.75, 0.11, 0.0, 1.0, dtype=F64)]
    return IntervalProblem(gaussian(), techniques, [1, 1, 1], 0.0, 1.0,
                           integrand_breakpoints=[0.5 + k * 0.06 for k in (-4, -2, -1, 0, 1, 2, 4)],
                           order=order, panels=panels)


def two_technique(order=12, panels=8):
    techniques = [Uniform(0.0, 1.0, dtype=F64), TruncatedNormal(0.35, 0.15, 0.0, 1.0, dtype=F64)]
    f = lambda x: torch.exp(-0.5 * ((x - 0.4) / 0.1) ** 2) + 0.3 * x
    return IntervalProblem(f, techniques, [1, 1], 0.0, 1.0, integrand_breakpoints=[0.2, 0.3, 0.4, 0.5, 0.6],
                           order=order, panels=panels)


def grid_minimum(problem, objective, costs=None):
    """Brute force over lambda_1 in (0, 1): a 2001-point grid, then a 2001-point grid around the best."""
    low, high = 1e-9, 1 - 1e-9
    for _ in range(2):
        lam = torch.linspace(low, high, 2001, dtype=F64)
        values = allocation_objective(problem, torch.stack([lam, 1 - lam], -1), costs, objective)
        best = int(values.argmin())
        step = float(lam[1] - lam[0])
        low, high = max(1e-12, float(lam[best]) - 2 * step), min(1 - 1e-12, float(lam[best]) + 2 * step)
    return float(lam[best]), float(values[best])


def test_continuous_variances_match_theory_at_integer_counts():
    problem = sec4_like()
    for counts in ([1, 1, 1], [2, 5, 1], [3, 1, 4]):
        problem.counts = counts
        n = torch.tensor(counts, dtype=F64)
        args = (problem.f_values, problem.pdf_values, n, problem.quadrature_weights)
        assert float(continuous_optimal_variance(*args)) == pytest.approx(problem.optimal_variance(), rel=1e-10)
        assert float(continuous_balance_variance(*args)) == pytest.approx(problem.variance("balance"), rel=1e-10)
        # He-Owen: one-sample model variance with c = n / M, divided by M (M i.i.d. samples)
        m = sum(counts)
        assert float(mixture_variance(*args)) == pytest.approx(problem.one_sample_variance("balance") / m, rel=1e-10)
    # batched over count vectors, and V(t n) = V(n) / t
    batch = torch.tensor([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [0.3, 2.2, 0.5]], dtype=F64)
    values = continuous_optimal_variance(problem.f_values, problem.pdf_values, batch, problem.quadrature_weights)
    assert values.shape == (3,)
    assert float(values[1]) == pytest.approx(float(values[0]) / 2, rel=1e-10)


def test_autograd_gradient_matches_finite_differences():
    problem = sec4_like()
    n = torch.tensor([0.7, 1.9, 0.4], dtype=F64, requires_grad=True)
    value = continuous_optimal_variance(problem.f_values, problem.pdf_values, n, problem.quadrature_weights)
    (gradient,) = torch.autograd.grad(value, n)
    for j in range(3):
        step = torch.zeros(3, dtype=F64)
        step[j] = 1e-6
        up = continuous_optimal_variance(problem.f_values, problem.pdf_values, n.detach() + step, problem.quadrature_weights)
        down = continuous_optimal_variance(problem.f_values, problem.pdf_values, n.detach() - step, problem.quadrature_weights)
        assert float(gradient[j]) == pytest.approx(float(up - down) / 2e-6, rel=1e-5, abs=1e-10)


@pytest.mark.parametrize("objective", ["optimal", "balance"])
@pytest.mark.parametrize("costs", [None, [3.0, 1.0], [1.0, 3.0]])
def test_two_techniques_agree_with_grid_search(objective, costs):
    """Interior optima, and one on the boundary (optimal weights, p2 dear: all samples from the uniform p1,
    p2 still serves as a control function with zero samples)."""
    problem = two_technique()
    result = optimal_counts(problem, total=10, costs=costs, objective=objective)
    best_fraction, best_value = grid_minimum(problem, objective, costs)
    boundary = objective == "optimal" and costs == [1.0, 3.0]
    assert (best_fraction > 0.999) if boundary else (0.01 < best_fraction < 0.99)
    assert result.fractions[0] == pytest.approx(best_fraction, abs=1e-4)
    assert result.objective_value == pytest.approx(best_value, rel=1e-9)
    assert result.objective_value <= result.uniform_value
    assert sum(result.counts) == 10
    counts = torch.tensor(result.counts, dtype=F64)
    args = (problem.f_values, problem.pdf_values, counts, problem.quadrature_weights)
    assert result.optimal_variance == pytest.approx(float(continuous_optimal_variance(*args)), rel=1e-12)
    assert result.mixture_variance == pytest.approx(float(mixture_variance(*args)), rel=1e-12)


def test_costs_shift_the_optimum_neyman():
    """Disjoint techniques each covering half of f: V(n) = s1^2/n1 + s2^2/n2 exactly (optimal = balance weights
    there), so the optimum of V x (c . n) is n_i ~ s_i / sqrt(c_i) (Neyman allocation with costs)."""
    techniques = [Uniform(0.0, 0.5, dtype=F64), Uniform(0.5, 1.0, dtype=F64)]
    problem = IntervalProblem(lambda x: x ** 2 + 0.1, techniques, [1, 1], 0.0, 1.0, order=8, panels=2)
    # per-half IS variance with density 2: int f^2/2 - (int f)^2 over each half
    def half(a, b):
        mask = (problem.nodes >= a) & (problem.nodes < b)
        f, w = problem.f_values * mask, problem.quadrature_weights
        return float((f ** 2 / 2) @ w - (f @ w) ** 2)
    s1, s2 = math.sqrt(half(0.0, 0.5)), math.sqrt(half(0.5, 1.0))
    previous = None
    for c2 in (0.25, 1.0, 4.0, 16.0):
        result = optimal_counts(problem, total=20, costs=[1.0, c2])
        expected = (s1 / 1.0) / (s1 / 1.0 + s2 / math.sqrt(c2))
        assert result.fractions[0] == pytest.approx(expected, abs=1e-6)
        if previous is not None:
            assert result.fractions[1] < previous      # a dearer technique gets fewer samples
        previous = result.fractions[1]
        exact = (s1 ** 2 / expected + s2 ** 2 / (1 - expected)) * (expected + c2 * (1 - expected))
        assert result.objective_value == pytest.approx(exact, rel=1e-8)


@pytest.mark.parametrize("objective", ["optimal", "balance"])
def test_useless_technique_gets_no_samples(objective):
    """p3 lives where f and every other pdf are 0: V does not depend on n3, so its fraction -> 0."""
    techniques = [Uniform(0.0, 1.0, dtype=F64), TruncatedNormal(0.5, 0.1, 0.0, 1.0, dtype=F64),
                  Uniform(1.5, 2.0, dtype=F64)]
    f = lambda x: torch.exp(-0.5 * ((x - 0.5) / 0.08) ** 2) * (x <= 1.0)
    problem = IntervalProblem(f, techniques, [1, 1, 1], 0.0, 2.0, integrand_breakpoints=[1.0, 1.5], order=12, panels=8)
    result = optimal_counts(problem, total=12, objective=objective)
    assert result.fractions[2] < 1e-6
    reference = optimal_counts(IntervalProblem(f, techniques[:2], [1, 1], 0.0, 2.0, integrand_breakpoints=[1.0, 1.5],
                                               order=12, panels=8), total=12, objective=objective)
    assert result.fractions[:2] == pytest.approx(reference.fractions, abs=1e-5)
    assert result.objective_value == pytest.approx(reference.objective_value, rel=1e-7)
    assert result.counts[2] == 0 and sum(result.counts) == 12
    assert optimal_counts(problem, total=12, objective=objective, minimum=1).counts[2] == 1


def test_invariant_to_technique_order():
    problem = sec4_like(broad=0.15)
    result = optimal_counts(problem, total=9)
    order = [2, 0, 1]
    permuted = IntervalProblem(gaussian(), [problem.techniques[i] for i in order], [1, 1, 1], 0.0, 1.0,
                               integrand_breakpoints=[0.5 + k * 0.06 for k in (-4, -2, -1, 0, 1, 2, 4)],
                               order=12, panels=8)
    other = optimal_counts(permuted, total=9)
    assert other.fractions == pytest.approx([result.fractions[i] for i in order], abs=1e-5)
    assert other.objective_value == pytest.approx(result.objective_value, rel=1e-8)
    assert result.objective_value < result.uniform_value


def test_optimal_beats_balance_optimum_and_uniform():
    problem = sec4_like(broad=0.3)
    optimal = optimal_counts(problem, total=12)
    balance = optimal_counts(problem, total=12, objective="balance")
    at_balance = allocation_objective(problem, torch.tensor(balance.fractions), None, "optimal")
    assert optimal.objective_value <= float(at_balance) * (1 + 1e-9)
    assert optimal.objective_value < optimal.uniform_value
    # the multi-sample balance heuristic (Eq. 7) is never worse than He-Owen's mixture estimator
    assert balance.balance_variance <= balance.mixture_variance + 1e-12


def test_degenerate_inputs_are_finite():
    # N = 1
    single = IntervalProblem(gaussian(), [Uniform(0.0, 1.0, dtype=F64)], [1], order=8, panels=4)
    result = optimal_counts(single, total=5)
    assert result.fractions == [1.0] and result.counts == [5] and math.isfinite(result.variance)
    assert result.variance == pytest.approx(single.optimal_variance() / 5, rel=1e-10)
    # a technique with pdf 0 where f != 0 (p2 only on [0, 0.5]): finite, p1 keeps samples
    techniques = [Uniform(0.0, 1.0, dtype=F64), Uniform(0.0, 0.5, dtype=F64)]
    partial = IntervalProblem(lambda x: 1.0 + x, techniques, [1, 1], 0.0, 1.0, order=8, panels=4)
    result = optimal_counts(partial, total=4)
    assert all(math.isfinite(v) for v in (result.objective_value, result.variance, result.optimal_variance))
    assert result.fractions[0] > 0.01
    # f = 0: every allocation is optimal; uniform fractions, zero variance, a note
    zero = IntervalProblem(lambda x: 0.0 * x, techniques, [1, 1], 0.0, 1.0, order=8, panels=4)
    result = optimal_counts(zero, total=4)
    assert result.fractions == [0.5, 0.5] and result.variance == 0.0 and result.notes
    # a zero count that leaves f unsampled: inf, not NaN
    value = continuous_optimal_variance(partial.f_values, partial.pdf_values, torch.tensor([0.0, 1.0], dtype=F64),
                                        partial.quadrature_weights)
    assert float(value) == math.inf


def test_bad_arguments_name_themselves():
    problem = two_technique(order=4, panels=2)
    with pytest.raises(ValueError, match="total"):
        optimal_counts(problem, total=0)
    with pytest.raises(ValueError, match="costs"):
        optimal_counts(problem, total=4, costs=[1.0, -1.0])
    with pytest.raises(ValueError, match="costs"):
        optimal_counts(problem, total=4, costs=[1.0])
    with pytest.raises(ValueError, match="objective"):
        optimal_counts(problem, total=4, objective="power")
    with pytest.raises(ValueError, match="minimum"):
        optimal_counts(problem, total=1, minimum=1)
    with pytest.raises(ValueError, match="problem"):
        optimal_counts(object(), total=4)


def test_largest_remainder_rounding():
    assert largest_remainder_counts([0.5, 0.3, 0.2], 10) == [5, 3, 2]
    assert largest_remainder_counts([0.34, 0.33, 0.33], 10) == [4, 3, 3]
    assert largest_remainder_counts([0.999, 0.0005, 0.0005], 10, minimum=1) == [8, 1, 1]
    assert largest_remainder_counts([0.999, 0.0005, 0.0005], 10) == [10, 0, 0]
    assert largest_remainder_counts([0.6, 0.25, 0.15], 7, minimum=2) == [3, 2, 2]
    for fractions, total in (([0.1, 0.2, 0.7], 13), ([1 / 3] * 3, 7), ([0.05, 0.95], 3)):
        counts = largest_remainder_counts(fractions, total)
        assert sum(counts) == total
        assert all(abs(n - total * p) < 1 for n, p in zip(counts, fractions))


# ---------------------------------------------------------------------------------------------- 1-D lab
def lab_raw(**allocation):
    import yaml
    from pathlib import Path
    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "1d" / "allocation.yaml").read_text())
    raw.update(replicas=200, iterations=[1, 4], charts=False)
    raw["problem"]["quadrature"] = {"order": 12, "panels": 8}
    raw["allocation"] = allocation
    return raw


def test_lab_allocation_block_reports_and_runs_the_optimal_counts():
    from mislab.lab1d import parse_config, run_experiment
    config = parse_config(lab_raw(total=12, costs=[1.0, 2.0, 1.0]))
    metrics = run_experiment(config, show_progress=False)
    block = metrics["allocation"]
    assert block["costs_source"] == "given" and block["costs"] == [1.0, 2.0, 1.0]
    assert sum(block["optimal"]["counts"]) == 12 and min(block["optimal"]["counts"]) >= 1
    assert block["run_counts"] == block["optimal"]["counts"]
    assert set(block["methods"]) == set(metrics["methods"])
    row = block["methods"]["optimal"]["by_iterations"][-1]
    assert row["samples_per_technique"] == [n * 4 for n in block["run_counts"]]
    # the optimal method's exact variance at the run counts is the allocation's V_opt of the rounded counts
    assert block["methods"]["optimal"]["exact_variance_per_iteration"] == pytest.approx(
        block["optimal"]["optimal_variance"], rel=1e-9)
    assert block["configured"]["optimal_variance"] == pytest.approx(metrics["theory"]["variance"]["optimal"], rel=1e-12)
    assert block["optimal"]["objective_value"] <= block["optimal"]["uniform_value"]
    assert block["optimal"]["objective_value"] <= block["optimal_objective_at_balance_optimum"] * (1 + 1e-9)


def test_lab_allocation_errors_name_the_key():
    from mislab.config import ConfigError
    from mislab.lab1d import parse_config
    with pytest.raises(ConfigError, match=r"allocation\.costs"):
        parse_config(lab_raw(costs=[1.0, 2.0]))
    with pytest.raises(ConfigError, match=r"allocation\.costs"):
        parse_config(lab_raw(costs=[1.0, 0.0, 1.0]))
    with pytest.raises(ConfigError, match=r"allocation\.total"):
        parse_config(lab_raw(total=2))
    with pytest.raises(ConfigError, match=r"allocation\.budget"):
        parse_config(lab_raw(budget=3))


def test_lab_measured_costs_are_positive_and_used():
    from mislab.lab1d import parse_config, run_experiment
    config = parse_config(lab_raw(total=6, costs="measured", run=False))
    block = run_experiment(config, show_progress=False)["allocation"]
    assert block["costs_source"] == "measured" and "methods" not in block
    assert len(block["costs"]) == 3 and all(0 < c < 1e-3 for c in block["costs"])   # seconds per sample
    assert sum(block["optimal"]["counts"]) == 6
