"""Exact (non-statistical) tests of mislab.estimators: hand-computed Eq. 1/5/13/16/21, identities,
degenerate inputs, validation errors, gradients, streaming == batch, RGB == per channel."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
import torch

from mislab.estimators import (
    METHODS,
    OptimalMISAccumulator,
    ProgressiveMISAccumulator,
    average_weights,
    contribution_shares,
    direct_running_estimates,
    estimate,
    progressive_estimates,
    solve_alpha,
    technique_matrix_and_contributions,
    weights,
)

DTYPE = torch.float64


def ramp_problem(counts=(1, 1), degrees=(1, 2), batch=(3,), iterations=5, seed=0, dtype=DTYPE, channels=None):
    """p_d(x) = d x^(d-1) on [0, 1], sampled by inversion; f = 0.2 + x^2 + 0.5 x^4 (per channel scaled)."""
    generator = torch.Generator().manual_seed(seed)
    uniforms = torch.rand(*batch, iterations, sum(counts), generator=generator, dtype=dtype)
    exponent = torch.cat([torch.full((n,), 1.0 / d, dtype=dtype) for n, d in zip(counts, degrees)])
    x = uniforms**exponent
    pdf = torch.stack([d * x ** (d - 1) for d in degrees], dim=-1)
    f = 0.2 + x**2 + 0.5 * x**4
    if channels is not None:
        f = f[..., None] * torch.linspace(0.5, 1.5, channels, dtype=dtype)
        f[..., -1] = torch.sin(3 * x)  # a channel with a different shape
    return f, pdf


def options_for(method, size, batch=(3,), channels=None, dtype=DTYPE):
    if method == "technique":
        return {"index": size - 1}
    if method == "control-variate":
        shape = (*batch, size) if channels is None else (*batch, size, channels)
        return {"alpha": torch.linspace(-0.3, 0.6, int(np.prod(shape)), dtype=dtype).reshape(shape)}
    return {}


# ----------------------------------------------------------------------------------------------
# heuristics against Eq. (1) / (5) computed by hand
# ----------------------------------------------------------------------------------------------

def hand_estimate(f, pdf, counts, weight_function):
    """Eq. (1) by explicit loops over (iteration, sample), averaged over K (float64 numpy)."""
    f, pdf = f.numpy(), pdf.numpy()
    iterations, samples, size = pdf.shape
    owner = np.repeat(np.arange(size), counts)
    total = 0.0
    for k, s in itertools.product(range(iterations), range(samples)):
        weighted = np.array(counts) * pdf[k, s]
        t = owner[s]
        total += weight_function(weighted)[t] * f[k, s] / weighted[t]
    return total / iterations


@pytest.mark.parametrize("method,options,weight_function", [
    ("balance", {}, lambda q: q / q.sum()),
    ("power", {}, lambda q: q**2 / (q**2).sum()),
    ("power", {"beta": 3.0}, lambda q: q**3 / (q**3).sum()),
    ("maximum", {}, lambda q: (np.arange(len(q)) == np.argmax(q)).astype(float)),
    ("cutoff", {"alpha": 0.4}, lambda q: np.where(q >= 0.4 * q.max(), q, 0) / np.where(q >= 0.4 * q.max(), q, 0).sum()),
])
def test_heuristics_equal_eq1_by_hand(method, options, weight_function):
    counts = (2, 1, 3)
    f, pdf = ramp_problem(counts, (1, 2, 3), batch=(), iterations=4, seed=1)
    expected = hand_estimate(f, pdf, counts, weight_function)
    assert float(estimate(method, f, pdf, counts, **options)) == pytest.approx(expected, rel=1e-13)


def test_technique_alone_is_plain_importance_sampling():
    counts = (2, 3)
    f, pdf = ramp_problem(counts, (1, 2), batch=(), iterations=3, seed=2)
    expected = float((f[:, 2:] / (3 * pdf[:, 2:, 1])).sum(-1).mean())
    assert float(estimate("technique", f, pdf, counts, index=1)) == pytest.approx(expected, rel=1e-14)


def test_weights_sum_to_one_and_match_estimates():
    counts = (1, 2)
    f, pdf = ramp_problem(counts, (1, 3), batch=(2,), iterations=3)
    for method, options in (("balance", {}), ("power", {"beta": 2}), ("maximum", {}), ("cutoff", {"alpha": 0.3})):
        w = weights(method, pdf, counts, **options)
        assert w.shape == pdf.shape
        torch.testing.assert_close(w.sum(-1), torch.ones_like(w[..., 0]), rtol=0, atol=1e-14)
        assert float(w.min()) >= 0
    with pytest.warns(DeprecationWarning, match=r"cutoff=\.\.\.\) is deprecated: write alpha="):
        deprecated = weights("cutoff", pdf, counts, cutoff=0.3)   # the old spelling of the threshold
    torch.testing.assert_close(weights("cutoff", pdf, counts, alpha=0.3), deprecated)
    # "optimal" without alpha uses the Direct alpha of the same samples ("direct" is an alias)
    from mislab.estimators import direct_estimate

    _, direct_alpha = direct_estimate(f[..., None], pdf, counts, return_alpha=True)
    torch.testing.assert_close(weights("direct", pdf, counts, f=f), weights("optimal", pdf, counts, f=f, alpha=direct_alpha[..., 0]))
    technique = weights("technique", pdf, counts, index=0)
    assert bool((technique[..., 0] == 1).all()) and bool((technique[..., 1] == 0).all())
    shares = average_weights("balance", pdf, counts)
    assert shares.shape == (2, 2)
    torch.testing.assert_close(shares.sum(-1), torch.ones(2, dtype=DTYPE))


# ----------------------------------------------------------------------------------------------
# optimal weights, Eq. (13), (16), (21)-(24)
# ----------------------------------------------------------------------------------------------

def test_technique_matrix_and_contributions_by_hand():
    counts = (1, 2)
    f, pdf = ramp_problem(counts, (1, 2), batch=(), iterations=3, seed=3)
    matrix, contributions = technique_matrix_and_contributions(f, pdf, counts)
    n = np.array(counts, float)
    expected_matrix = np.zeros((2, 2))
    expected_contributions = np.zeros(2)
    for k, s in itertools.product(range(3), range(3)):
        p = pdf[k, s].numpy()
        S = 1.0 / (n @ p)
        W = S * p  # Eq. 22
        expected_matrix += np.outer(W, W) / 3
        expected_contributions += float(f[k, s]) * S * W / 3
    np.testing.assert_allclose(matrix.numpy(), expected_matrix, rtol=1e-14)
    np.testing.assert_allclose(contributions.numpy(), expected_contributions, rtol=1e-14)
    # counts . <b> is the balance-heuristic estimate of F
    assert float(n @ contributions.numpy()) == pytest.approx(float(estimate("balance", f, pdf, counts)), rel=1e-14)


def test_optimal_weights_in_eq1_equal_eq16():
    counts = (1, 2, 1)
    f, pdf = ramp_problem(counts, (1, 2, 3), batch=(4,), iterations=3, seed=4)
    alpha = torch.tensor([[0.1, -0.2, 0.4]], dtype=DTYPE).expand(4, 3)
    w = weights("optimal", pdf, counts, f=f, alpha=alpha)
    torch.testing.assert_close(w.sum(-1), torch.ones_like(f), rtol=0, atol=1e-12)
    assert float(w.min()) < 0  # optimal weights can be negative
    from mislab.estimators.heuristics import weighted_estimate

    via_weights = weighted_estimate(f[..., None], pdf, counts, w).squeeze(-1)
    torch.testing.assert_close(via_weights, estimate("control-variate", f, pdf, counts, alpha=alpha), rtol=1e-12, atol=0)


def test_direct_equals_eq16_with_its_own_alpha_and_sum_of_alpha():
    counts = (1, 1, 2)
    f, pdf = ramp_problem(counts, (1, 2, 3), batch=(5,), iterations=6, seed=5)
    matrix, contributions = technique_matrix_and_contributions(f, pdf, counts)
    alpha = torch.linalg.solve(matrix, contributions)
    direct = estimate("direct", f, pdf, counts)
    torch.testing.assert_close(direct, alpha.sum(-1), rtol=1e-10, atol=0)
    # Eq. (16) evaluated on the same samples with the correlated alpha is sum(alpha) (g = <A> n)
    torch.testing.assert_close(estimate("control-variate", f, pdf, counts, alpha=alpha), direct, rtol=1e-10, atol=0)
    torch.testing.assert_close(estimate("direct", f, pdf, counts, solver="pinv"), direct, rtol=1e-10, atol=0)
    running = direct_running_estimates(f[..., None], pdf, counts).squeeze(-1)
    torch.testing.assert_close(running[:, -1], direct, rtol=1e-10, atol=0)
    torch.testing.assert_close(running[:, 2], estimate("direct", f[:, :3], pdf[:, :3], counts), rtol=1e-10, atol=0)


def test_progressive_by_explicit_loop():
    """Alg. 1 with the documented safe solve (mislab.estimators.progressive), written out literally."""
    counts = (1, 2)
    f, pdf = ramp_problem(counts, (1, 2), batch=(3,), iterations=9, seed=6)
    samples_per_iteration = sum(counts)

    def one(method, it, **options):  # estimate of iteration `it` alone
        return estimate(method, f[:, it : it + 1], pdf[:, it : it + 1], counts, **options)

    branches = set()
    grid = [2, 3, 4, 6, 8, 12, 16]  # decisions: the first update at or after each grid point
    for update_step in (1, 2, 4):
        expected = torch.zeros(3, dtype=DTYPE)
        alpha = torch.zeros(3, 2, dtype=DTYPE)
        plain = torch.zeros(3, dtype=torch.bool)  # before the first decision: the ridge solve
        for it in range(9):
            if it >= 1 and it % update_step == 0:
                matrix, contributions = technique_matrix_and_contributions(f[:, :it], pdf[:, :it], counts)
                if any(it - update_step < point <= it for point in grid):
                    folds = [list(range(0, it, 2)), list(range(1, it, 2))]
                    excess = torch.zeros(3, dtype=DTYPE)
                    for fit, held_out in ((folds[0], folds[1]), (folds[1], folds[0])):
                        a, b = technique_matrix_and_contributions(f[:, fit], pdf[:, fit], counts)
                        fold_alpha = torch.linalg.solve(a, b)
                        balance_mean = torch.stack([one("balance", j) for j in fit]).mean(0)
                        for j in held_out:  # D_j = Eq. 16 - balance on iteration j
                            deviation = one("control-variate", j, alpha=fold_alpha) - one("balance", j)
                            excess += deviation**2 + 2 * deviation * (one("balance", j) - balance_mean)
                    plain = excess < 0
                    branches.update(plain.tolist())
                n = torch.tensor(counts, dtype=DTYPE)
                ridge = (matrix.diagonal(dim1=-2, dim2=-1) @ n) / (n.sum() * it * samples_per_iteration)  # all live
                ridge = torch.where(plain, 0.0, ridge)
                alpha = torch.linalg.solve(matrix + torch.diag_embed(ridge[:, None] / n), contributions)
            expected += one("control-variate", it, alpha=alpha)
        expected /= 9
        actual = estimate("progressive", f, pdf, counts, update_step=update_step)
        torch.testing.assert_close(actual, expected, rtol=1e-10, atol=1e-12)
    assert branches == {True, False}  # both the plain and the ridge solve were exercised
    # iteration 0 alone is the balance heuristic
    torch.testing.assert_close(
        estimate("progressive", f[:, :1], pdf[:, :1], counts), estimate("balance", f[:, :1], pdf[:, :1], counts)
    )


def test_uncorrelated_variants_by_definition():
    counts = (1, 1)
    f, pdf = ramp_problem(counts, (1, 2), batch=(3,), iterations=8, seed=7)
    _, matrix_pdf = ramp_problem(counts, (1, 2), batch=(3,), iterations=5, seed=8)
    zero_f = torch.zeros_like(matrix_pdf[..., 0])
    matrix, _ = technique_matrix_and_contributions(zero_f, matrix_pdf, counts)
    _, contributions = technique_matrix_and_contributions(f, pdf, counts)
    expected = torch.linalg.solve(matrix, contributions).sum(-1)
    actual = estimate("direct-uncorrelated", f, pdf, counts, matrix_pdf=matrix_pdf)
    torch.testing.assert_close(actual, expected, rtol=1e-10, atol=0)
    # split: even iterations -> <A>, odd -> <b>
    split = estimate("direct-uncorrelated", f, pdf, counts)
    torch.testing.assert_close(
        split, estimate("direct-uncorrelated", f[:, 1::2], pdf[:, 1::2], counts, matrix_pdf=pdf[:, 0::2]), rtol=1e-12, atol=0
    )
    # progressive-uncorrelated with the safe solve, literally: at an update t, <A> from matrix iterations
    # 0..min(t, K2-1) (mean), <b> from iterations < t (mean); the plain solve where the cross-fit of the
    # two parity folds says it beats balance (fold q: its own iterations j and their paired matrix
    # iterations j < K2), else the ridge lambda = n . diag<A> / (sum n * m), m = samples in <A>
    def one(method, it, **options):  # estimate of iteration `it` alone
        return estimate(method, f[:, it : it + 1], pdf[:, it : it + 1], counts, **options)

    grid, branches = [2, 3, 4, 6, 8, 12, 16], set()
    n = torch.tensor(counts, dtype=DTYPE)
    for update_step in (1, 2):
        total = torch.zeros(3, dtype=DTYPE)
        alpha = torch.zeros(3, 2, dtype=DTYPE)
        plain = torch.zeros(3, dtype=torch.bool)
        for t in range(8):
            if t >= 1 and t % update_step == 0:
                paired = min(t + 1, 5)
                a, _ = technique_matrix_and_contributions(zero_f[:, :paired], matrix_pdf[:, :paired], counts)
                _, b = technique_matrix_and_contributions(f[:, :t], pdf[:, :t], counts)
                if any(t - update_step < point <= t for point in grid):
                    folds = [list(range(0, t, 2)), list(range(1, t, 2))]
                    excess = torch.zeros(3, dtype=DTYPE)
                    for fit, held_out in ((folds[0], folds[1]), (folds[1], folds[0])):
                        with_matrix = [j for j in fit if j < 5]
                        fold_a, _ = technique_matrix_and_contributions(zero_f[:, with_matrix], matrix_pdf[:, with_matrix],
                                                                       counts)
                        _, fold_b = technique_matrix_and_contributions(f[:, fit], pdf[:, fit], counts)
                        fold_alpha = torch.linalg.solve(fold_a, fold_b)
                        balance_mean = torch.stack([one("balance", j) for j in fit]).mean(0)
                        for j in held_out:
                            deviation = one("control-variate", j, alpha=fold_alpha) - one("balance", j)
                            excess += deviation**2 + 2 * deviation * (one("balance", j) - balance_mean)
                    plain = excess < 0
                    branches.update(plain.tolist())
                ridge = (a.diagonal(dim1=-2, dim2=-1) @ n) / (n.sum() * paired * sum(counts))
                ridge = torch.where(plain, 0.0, ridge)
                alpha = torch.linalg.solve(a + torch.diag_embed(ridge[:, None] / n), b)
            total += one("control-variate", t, alpha=alpha)
        torch.testing.assert_close(
            estimate("progressive-uncorrelated", f, pdf, counts, matrix_pdf=matrix_pdf, update_step=update_step),
            total / 8, rtol=1e-10, atol=1e-12)
    assert branches == {True, False}, branches  # both the plain and the ridge solve were exercised


@pytest.mark.parametrize("skip", [0, 1, 2])
def test_fan2006_equals_direct_for_one_batch(skip):
    counts = (1, 2, 1)
    f, pdf = ramp_problem(counts, (1, 2, 3), batch=(6,), iterations=4, seed=9)
    one_batch = estimate("fan2006", f, pdf, counts, skip=skip, batch_size=16)
    torch.testing.assert_close(one_batch, estimate("direct", f, pdf, counts), rtol=1e-9, atol=0)
    # several batches: the mean of per-batch Direct estimates (hence not consistent)
    two_batches = estimate("fan2006", f, pdf, counts, skip=skip, batch_size=8)
    expected = 0.5 * (estimate("direct", f[:, :2], pdf[:, :2], counts) + estimate("direct", f[:, 2:], pdf[:, 2:], counts))
    torch.testing.assert_close(two_batches, expected, rtol=1e-9, atol=0)
    # regularization changes the result (towards balance)
    regularized = estimate("fan2006", f, pdf, counts, skip=skip, batch_size=16, regularization=0.5)
    assert not torch.allclose(regularized, one_batch)


# ----------------------------------------------------------------------------------------------
# degenerate but legal inputs
# ----------------------------------------------------------------------------------------------

ALL = [m for m in METHODS]


@pytest.mark.parametrize("method", ALL)
def test_zero_integrand_gives_exactly_zero(method):
    counts = (1, 1)
    _, pdf = ramp_problem(counts, batch=(3,), iterations=4)
    f = torch.zeros_like(pdf[..., 0])
    options = options_for(method, 2)
    if method == "control-variate":
        options = {"alpha": torch.zeros(3, 2, dtype=DTYPE)}
    result = estimate(method, f, pdf, counts, **options)
    assert bool((result == 0).all()), result


@pytest.mark.parametrize("method", ALL)
def test_single_technique_reduces_to_importance_sampling(method):
    counts = (2,)
    f, pdf = ramp_problem(counts, (2,), batch=(4,), iterations=4)
    expected = (f / (2 * pdf[..., 0])).sum(-1).mean(-1)
    options = options_for(method, 1, batch=(4,))
    if method == "control-variate":
        options = {"alpha": torch.zeros(4, 1, dtype=DTYPE)}
    if method.endswith("uncorrelated"):
        expected = (f[:, 1::2] / (2 * pdf[:, 1::2, :, 0])).sum(-1).mean(-1)
    torch.testing.assert_close(estimate(method, f, pdf, counts, **options), expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("solver", ["ldl", "pinv"])
def test_duplicated_technique_gives_the_same_direct_estimate(solver):
    # technique 1 twice with counts (1, 1) == technique 1 with count 2: same samples, same pooled density
    f, pdf = ramp_problem((2, 1), (1, 2), batch=(8,), iterations=6, seed=10)
    duplicated = torch.cat([pdf[..., :1], pdf], dim=-1)  # [p1, p1, p2]
    for method in ("direct", "progressive", "fan2006", "balance", "direct-uncorrelated"):
        options = {} if method in ("balance",) else {"solver": solver}
        single = estimate(method, f, pdf, (2, 1), **options)
        double = estimate(method, f, duplicated, (1, 1, 1), **options)
        assert bool(torch.isfinite(double).all())
        torch.testing.assert_close(double, single, rtol=1e-8, atol=1e-10)


def test_convex_combination_technique_is_finite_and_consistent():
    counts = (1, 1, 1)
    f, pdf = ramp_problem((1, 1), (1, 2), batch=(200,), iterations=64, seed=11)
    mixed = 0.5 * (pdf[..., 0] + pdf[..., 1])
    # the third technique's "samples": reuse pooled draws as if from the mixture is not needed here;
    # every sample's pdf row includes the mixture pdf, so <A> is exactly singular (Appendix C)
    pdf3 = torch.cat([pdf, mixed[..., None]], -1)
    f3 = torch.cat([f, f[..., :1]], -1)
    pdf3 = torch.cat([pdf3, pdf3[..., :1, :]], -2)
    matrix, contributions = technique_matrix_and_contributions(f3, pdf3, counts)
    eigenvalues = torch.linalg.eigvalsh(matrix)
    assert float((eigenvalues[:, 0] / eigenvalues[:, -1]).abs().max()) < 1e-12  # singular
    ldl = estimate("direct", f3, pdf3, counts)
    pinv = estimate("direct", f3, pdf3, counts, solver="pinv")
    assert bool(torch.isfinite(ldl).all())
    torch.testing.assert_close(ldl, pinv, rtol=1e-7, atol=1e-9)  # sum(alpha) independent of the null space


def test_technique_with_zero_pdf_everywhere_is_ignored():
    f, pdf = ramp_problem((1, 1), (1, 2), batch=(5,), iterations=4, seed=12)
    # technique 3 cannot sample here: its sample has all pdfs 0 (and f = 0), its pdf is 0 at all samples
    pdf3 = torch.cat([pdf, torch.zeros_like(pdf[..., :1])], -1)
    pdf3 = torch.cat([pdf3, torch.zeros_like(pdf3[..., :1, :])], -2)
    f3 = torch.cat([f, torch.zeros_like(f[..., :1])], -1)
    for method in ("balance", "power", "maximum", "cutoff", "direct", "progressive", "fan2006"):
        options = {"batch_size": 12} if method == "fan2006" else {}
        with_zero = estimate(method, f3, pdf3, (1, 1, 1), **options)
        without = estimate(method, f, pdf, (1, 1), **({"batch_size": 8} if method == "fan2006" else {}))
        torch.testing.assert_close(with_zero, without, rtol=1e-10, atol=1e-12)
    assert bool((estimate("technique", f3, pdf3, (1, 1, 1), index=2) == 0).all())


def test_one_iteration_is_finite():
    for counts, degrees in (((1, 1), (1, 2)), ((1, 1, 1, 1), (1, 2, 3, 4))):
        f, pdf = ramp_problem(counts, degrees, batch=(50,), iterations=1, seed=13)
        for method in ("direct", "progressive", "fan2006"):
            assert bool(torch.isfinite(estimate(method, f, pdf, counts)).all())


def test_solve_alpha_singular_and_zero_matrix():
    matrix = torch.tensor([[[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]], dtype=DTYPE)
    contributions = torch.tensor([[2.0, 2.0], [0.0, 0.0]], dtype=DTYPE)
    for method in ("ldl", "pinv"):
        alpha = solve_alpha(matrix, contributions, method=method)
        torch.testing.assert_close(alpha.sum(-1), torch.tensor([2.0, 0.0], dtype=DTYPE))
        torch.testing.assert_close(matrix[0] @ alpha[0], contributions[0])
    torch.testing.assert_close(solve_alpha(matrix, contributions, method="pinv")[0], torch.tensor([1.0, 1.0], dtype=DTYPE))
    ridge = solve_alpha(matrix[:1], contributions[:1], regularization=1.0)
    torch.testing.assert_close(ridge, torch.tensor([[2.0 / 3.0, 2.0 / 3.0]], dtype=DTYPE))


# ----------------------------------------------------------------------------------------------
# channels, dtypes, gradients
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ALL)
def test_rgb_equals_per_channel(method):
    counts = (1, 2)
    f, pdf = ramp_problem(counts, (1, 2), batch=(4,), iterations=8, channels=3)
    options = options_for(method, 2, batch=(4,), channels=3)
    rgb = estimate(method, f, pdf, counts, **options)
    assert rgb.shape == (4, 3)
    for channel in range(3):
        channel_options = dict(options)
        if method == "control-variate":
            channel_options["alpha"] = options["alpha"][..., channel]
        single = estimate(method, f[..., channel], pdf, counts, **channel_options)
        torch.testing.assert_close(rgb[..., channel], single, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", ALL)
def test_float32_matches_float64(method):
    counts = (1, 1)
    f, pdf = ramp_problem(counts, batch=(64,), iterations=16)
    options = options_for(method, 2, batch=(64,))
    if method in ("direct", "progressive", "direct-uncorrelated", "progressive-uncorrelated", "fan2006"):
        options["rcond"] = 1e-3  # the same pivot cutoff in both dtypes (defaults are 1000 eps)
    result64 = estimate(method, f, pdf, counts, **options)
    options32 = {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in options.items()}
    result32 = estimate(method, f.float(), pdf.float(), counts, **options32)
    assert result32.dtype == torch.float32
    torch.testing.assert_close(result32.double(), result64, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("method,options", [
    ("balance", {}), ("power", {"beta": 2.0}), ("cutoff", {"alpha": 0.2}), ("direct", {}), ("direct", {"solver": "pinv"}),
    ("progressive", {"update_step": 2}), ("fan2006", {"batch_size": 4, "regularization": 0.1}),
    ("direct-uncorrelated", {}), ("control-variate", {"alpha": torch.tensor([[0.2, 0.3]], dtype=DTYPE)}),
])
def test_gradcheck(method, options):
    counts = (1, 1)
    f, pdf = ramp_problem(counts, batch=(1,), iterations=4, seed=14)
    f.requires_grad_(True)
    pdf.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f_, p_: estimate(method, f_, p_, counts, **options), (f, pdf), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("solver", ["ldl", "pinv"])
def test_gradients_finite_on_singular_case(solver):
    f, pdf = ramp_problem((2, 1), (1, 2), batch=(4,), iterations=3, seed=15)
    duplicated = torch.cat([pdf[..., :1], pdf], dim=-1).requires_grad_(True)
    f = f.clone().requires_grad_(True)
    estimate("direct", f, duplicated, (1, 1, 1), solver=solver).sum().backward()
    assert bool(torch.isfinite(f.grad).all()) and bool(torch.isfinite(duplicated.grad).all())
    # the pinv backward stays finite for repeated eigenvalues too (eigh's would not)
    matrix = torch.eye(3, dtype=DTYPE).requires_grad_(True)
    contributions = torch.ones(3, dtype=DTYPE, requires_grad=True)
    solve_alpha(matrix, contributions, method=solver).sum().backward()
    assert bool(torch.isfinite(matrix.grad).all())


def test_solve_alpha_gradcheck():
    generator = torch.Generator().manual_seed(16)
    factor = torch.rand(2, 5, 3, generator=generator, dtype=DTYPE)
    matrix = (factor.transpose(-1, -2) @ factor).requires_grad_(True)
    contributions = torch.rand(2, 3, 2, generator=generator, dtype=DTYPE, requires_grad=True)
    for method in ("ldl", "pinv"):
        assert torch.autograd.gradcheck(lambda a, b: solve_alpha(a, b, method=method), (matrix, contributions))
        torch.testing.assert_close(solve_alpha(matrix, contributions, method=method), torch.linalg.solve(matrix, contributions))


# ----------------------------------------------------------------------------------------------
# streaming
# ----------------------------------------------------------------------------------------------

def test_streaming_accumulator_equals_batch_direct():
    counts = (1, 2)
    f, pdf = ramp_problem(counts, (1, 3), batch=(6,), iterations=10, channels=3, seed=17)
    accumulator = OptimalMISAccumulator(counts)
    for start, stop in ((0, 3), (3, 4), (4, 10)):
        accumulator.update(f[:, start:stop], pdf[:, start:stop])
    torch.testing.assert_close(accumulator.estimate(), estimate("direct", f, pdf, counts), rtol=1e-10, atol=0)
    torch.testing.assert_close(accumulator.balance_estimate(), estimate("balance", f, pdf, counts), rtol=1e-12, atol=0)
    # pixel chunks x iteration chunks into a preallocated state
    tiled = OptimalMISAccumulator(counts, batch_shape=(6,), channels=3, dtype=DTYPE)
    for pixels in (slice(0, 4), slice(4, 6)):
        for start, stop in ((0, 5), (5, 10)):
            tiled.update(f[pixels, start:stop], pdf[pixels, start:stop], batch_index=pixels)
    torch.testing.assert_close(tiled.estimate(), accumulator.estimate(), rtol=1e-12, atol=0)
    matrix, contributions = technique_matrix_and_contributions(f, pdf, counts)
    torch.testing.assert_close(tiled.technique_matrix(), matrix)
    torch.testing.assert_close(tiled.contributions(), contributions)


@pytest.mark.parametrize("update_step", [1, 3])
def test_streaming_progressive_equals_batch_progressive(update_step):
    counts = (1, 1)
    f, pdf = ramp_problem(counts, batch=(5,), iterations=11, seed=18)
    accumulator = ProgressiveMISAccumulator(counts, update_step=update_step)
    chunks = []
    for start, stop in ((0, 1), (1, 4), (4, 5), (5, 11)):
        chunks.append(accumulator.update(f[:, start:stop], pdf[:, start:stop]))
    batch = estimate("progressive", f, pdf, counts, update_step=update_step)
    torch.testing.assert_close(accumulator.estimate(), batch, rtol=1e-10, atol=1e-12)
    per_iteration = progressive_estimates(f[..., None], pdf, counts, update_step=update_step).squeeze(-1)
    torch.testing.assert_close(torch.cat(chunks, -1), per_iteration, rtol=1e-10, atol=1e-12)
    # pixel chunks x iteration chunks, in any interleaving, into a preallocated state
    tiled = ProgressiveMISAccumulator(counts, update_step=update_step, batch_shape=(5,), dtype=DTYPE)
    for start, stop in ((0, 2), (2, 7), (7, 11)):
        for pixels in (slice(3, 5), slice(0, 3)):
            tiled.update(f[pixels, start:stop], pdf[pixels, start:stop], batch_index=pixels)
    torch.testing.assert_close(tiled.estimate(), batch, rtol=1e-10, atol=1e-12)
    assert tiled.iterations == 11
    with pytest.raises(ValueError, match="batch_index"):
        tiled.update(f[:2, :1], pdf[:2, :1], batch_index=slice(0, 2))
        tiled.update(f[1:3, :1], pdf[1:3, :1], batch_index=slice(1, 3))


def test_contribution_shares():
    alpha = torch.tensor([[1.0, 3.0], [0.0, 0.0], [-1.0, 3.0]], dtype=DTYPE)
    torch.testing.assert_close(contribution_shares(alpha), torch.tensor([[0.25, 0.75], [0, 0], [-0.5, 1.5]], dtype=DTYPE))


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------

def test_validation_errors_name_the_argument():
    counts = (1, 1)
    f, pdf = ramp_problem(counts, batch=(2,), iterations=3)
    cases = [
        (("balance", f.clone().index_fill_(0, torch.tensor([0]), float("nan")), pdf, counts), {}, "f: contains NaN"),
        (("balance", f.clone().fill_(float("inf")), pdf, counts), {}, "f: contains NaN or Inf"),
        (("balance", f, pdf.clone().fill_(float("nan")), counts), {}, "pdf: contains NaN"),
        (("balance", f, -pdf, counts), {}, "pdf: contains negative"),
        (("balance", f[:, :2], pdf, counts), {}, "f: shape"),
        (("balance", f[..., None, None], pdf, counts), {}, "f: 5 dimensions"),
        (("balance", f, pdf, (1, 1, 1)), {}, "pdf: last dimension"),
        (("balance", f, pdf, (2, 1)), {}, "counts: sum(counts)"),
        (("balance", f, pdf, (2, 0)), {}, "counts[1]"),
        (("balance", f, pdf, (1.5, 0.5)), {}, "counts[0]"),
        (("bogus", f, pdf, counts), {}, "method: unknown"),
        (("power", f, pdf, counts), {"alpha": 1}, "alpha: unknown option of weighting method 'power'; choose one of ['beta']"),
        (("power", f, pdf, counts), {"beta": "2"}, "beta: expected a real number, got '2'"),
        (("power", f, pdf, counts), {"beta": float("inf")}, "beta: Input should be a finite number"),
        (("technique", f, pdf, counts), {"index": True}, "index: expected an integer, got True"),
        (("technique", f, pdf, counts), {"index": 1.0}, "index: expected an integer, got 1.0"),
        (("balance", f, pdf, counts), {"matrix_pdf": pdf}, "matrix_pdf: unknown option of weighting method 'balance'"),
        (("power", f, pdf, counts), {"beta": -1}, "beta"),
        (("cutoff", f, pdf, counts), {"alpha": 2}, "alpha"),
        (("technique", f, pdf, counts), {}, "index"),
        (("technique", f, pdf, counts), {"index": 2}, "index"),
        (("control-variate", f, pdf, counts), {"alpha": torch.zeros(3, 2, dtype=DTYPE)}, "alpha: shape"),
        (("progressive", f, pdf, counts), {"update_step": 0}, "update_step"),
        (("direct", f, pdf, counts), {"solver": "qr"}, "solver"),
        (("direct", f, pdf, counts), {"regularization": -1.0}, "regularization"),
        (("direct-uncorrelated", f[:, :1], pdf[:, :1], counts), {}, "K >= 2"),
        (("direct-uncorrelated", f, pdf, counts), {"matrix_pdf": pdf[:1]}, "matrix_pdf: shape"),
        (("fan2006", f, pdf, counts), {"batch_size": 3}, "batch_size"),
        (("fan2006", f, pdf, counts), {"batch_size": 4}, "batch_size"),
        (("fan2006", f, pdf, counts), {"skip": 5}, "skip"),
        (("balance", f.float(), pdf, counts), {}, "f: dtype"),
        (("balance", f, pdf[0, 0], counts), {}, "pdf: expected shape"),
        (("balance", f, pdf.long(), counts), {}, "pdf: expected a floating-point"),
    ]
    for args, options, message in cases:
        with pytest.raises(ValueError, match=re.escape(message)):
            estimate(*args, **options)
    with pytest.raises(ValueError, match="f: method 'optimal' needs"):
        weights("optimal", pdf, counts)
    with pytest.raises(ValueError, match="method"):
        weights("progressive", pdf, counts)
    # validate=False skips the value checks only
    assert torch.isnan(estimate("balance", f.clone().fill_(float("nan")), pdf, counts, validate=False)).all()


def test_cholesky_fast_path_equals_ldl_loop():
    from mislab.estimators import solve as solve_module

    generator = torch.Generator().manual_seed(19)
    factor = torch.rand(6, 12, 7, generator=generator, dtype=DTYPE)
    matrix = factor.transpose(-1, -2) @ factor
    matrix[1, :, 3] = matrix[1, :, 2]  # problem 1: duplicated technique 2/3 (singular)
    matrix[1, 3, :] = matrix[1, 2, :]
    matrix[2, 5, :] = 0  # problem 2: a technique with zero pdf everywhere
    matrix[2, :, 5] = 0
    contributions = torch.rand(6, 7, 2, generator=generator, dtype=DTYPE)
    contributions[1, 3] = contributions[1, 2]
    contributions[2, 5] = 0
    fast = solve_module._cholesky_then_ldl(matrix, contributions, 1e-12)
    loop = solve_module._ldl_solve(matrix, contributions, 1e-12)
    torch.testing.assert_close(fast, loop, rtol=1e-9, atol=1e-9)
    assert bool(torch.isfinite(fast).all())
    torch.testing.assert_close(matrix[1] @ fast[1], contributions[1], rtol=1e-8, atol=1e-10)


def test_gradients_finite_through_cholesky_fast_path_on_singular_problems():
    generator = torch.Generator().manual_seed(20)
    factor = torch.rand(4, 12, 7, generator=generator, dtype=DTYPE)
    factor[1, :, 3] = factor[1, :, 2]  # duplicated technique
    factor[2, :, 5] = 0  # technique with zero pdf everywhere
    factor.requires_grad_(True)
    contributions = torch.rand(4, 7, generator=generator, dtype=DTYPE, requires_grad=True)
    solve_alpha(factor.transpose(-1, -2) @ factor, contributions).sum().backward()
    assert bool(torch.isfinite(factor.grad).all()) and bool(torch.isfinite(contributions.grad).all())
