"""Two techniques proportional on most of the support but not all of it: Direct and Progressive tails.

Problem proportional-on-most (scripts/progressive_tails.py, configs/1d/proportional-on-most.yaml): six
bins, p1 = 1.3 (1 + eps_i) p0 on bins 1-5, the rest of p1's mass on bin 6 where f = 0. The exact A is
well conditioned (cond 10, V_bal/V_opt = 1.56), but in replicas whose bin-6 samples are few <A> is nearly
singular along a null vector whose components do not sum to 0: the plain solve's sum(alpha) (Eq. 24)
and Eq. 16 explode. Measured with the plain rules (20,000 replicas, seed 7, K = 20): Direct MSE 19.3 x
V_opt/K (largest error 68 against balance's 2.1), Progressive U = 1 / 2 20.5 / 39.4 x (largest errors
41 / 82), progressive-uncorrelated U = 1 / 2 85 / 311 x. Progressive's failure: at t = 2 each parity
fold's two samples lie in one bin (a pivot dropped, a harmless fold alpha that passes the two-fold
cross-validation), the full solve keeps both pivots and explodes; the rule now also requires the fold
solves to keep as many dimensions as the full one.

Checks at K = 20, fixed seed, 10,000 replicas (exact V_opt from mislab.theory; 5 standard errors):

* Direct with ``safeguard: true``: MSE <= 1.2 V_opt/K + 5 SE (measured 1.01; Direct's bias is O(1/K))
  and largest |error| <= 1.5 x balance's (measured 0.86 x); on the same samples plain Direct exceeds
  both bounds (the test can fail);
* Progressive and progressive-uncorrelated, U = 1, 2, 4: unbiased (|z| < 5), ``L_U - 5 SE <= MSE <=
  1.5 V_opt/K + 5 SE`` (L_U the exact lower bound of tests/test_progressive_safeguard.py; measured
  1.10-1.16 V_opt/K) and largest |error| <= 1.5 x balance's (measured 0.89-0.92 x);
* :func:`mislab.estimators.solve.kept_dimensions` counts the solve's kept pivots / eigenvalues;
* the safeguarded Direct streams (any split into blocks equals the one-shot estimate, alpha included)
  and its estimate is Eq. 16 with the alpha it reports (the alpha of weights());
* degenerate input: K = 1 and 2, f = 0, a duplicated technique, a technique with pdf 0 everywhere give
  finite answers (f = 0: exactly 0).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from mislab.estimators import estimate
from mislab.estimators.optimal import control_variate_estimate, direct_safeguarded_estimate
from mislab.estimators.solve import has_weak_pivot, kept_dimensions
from mislab.estimators.registry import WEIGHTINGS, WeightingContext

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from progressive_tails import build_problem, draw, load_problems  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_torch_thread")

Z = 5.0
ITERATIONS = 20
REPLICAS = 10_000
PROBLEM = load_problems(["proportional-on-most"])["proportional-on-most"]


@pytest.fixture(scope="module")
def replicas():
    lab = build_problem(PROBLEM, torch.float64)
    f, pdf = draw(lab, REPLICAS, ITERATIONS, torch.Generator().manual_seed(7))
    integral, optimal = lab.theory.integral(), lab.theory.optimal_variance()
    largest_balance = float((estimate("balance", f, pdf, lab.counts) - integral).abs().max())
    return lab, f, pdf, integral, optimal / ITERATIONS, largest_balance


def _mse(errors: torch.Tensor, unit: float) -> tuple[float, float]:
    squared = errors**2
    return float(squared.mean()) / unit, float(squared.std()) / math.sqrt(errors.numel()) / unit


def test_safeguarded_direct_has_no_tail(replicas):
    lab, f, pdf, integral, unit, largest_balance = replicas
    errors = estimate("direct", f, pdf, lab.counts, safeguard=True) - integral
    ratio, standard_error = _mse(errors, unit)
    assert ratio <= 1.2 + Z * standard_error, (ratio, standard_error)
    assert float(errors.abs().max()) <= 1.5 * largest_balance, (float(errors.abs().max()), largest_balance)
    plain = estimate("direct", f, pdf, lab.counts, safeguard=False) - integral
    plain_ratio, _ = _mse(plain, unit)
    assert plain_ratio > 1.2 + Z * standard_error and float(plain.abs().max()) > 1.5 * largest_balance


@pytest.mark.parametrize("method", ["progressive", "progressive-uncorrelated"])
def test_progressive_has_no_tail(replicas, method):
    lab, f, pdf, integral, unit, largest_balance = replicas
    balance = lab.theory.variance("balance")
    options = {}
    if method == "progressive-uncorrelated":
        _, matrix_pdf = draw(lab, REPLICAS, ITERATIONS, torch.Generator().manual_seed(8), with_f=False)
        options["matrix_pdf"] = matrix_pdf
    for update_step in (1, 2, 4):
        errors = estimate(method, f, pdf, lab.counts, update_step=update_step, **options) - integral
        ratio, standard_error = _mse(errors, unit)
        bound = (update_step * balance + (ITERATIONS - update_step) * unit * ITERATIONS) / ITERATIONS**2 / unit
        label = f"{method} U={update_step}: MSE/(V_opt/K) {ratio:.3g} +- {standard_error:.2g}, L_U {bound:.3g}"
        assert abs(float(errors.mean())) < Z * float(errors.std()) / math.sqrt(REPLICAS), label
        assert bound - Z * standard_error <= ratio <= 1.5 + Z * standard_error, label
        largest = float(errors.abs().max())
        assert largest <= 1.5 * largest_balance, f"{label}, max |error| {largest:.3g} vs balance {largest_balance:.3g}"


def test_kept_dimensions():
    generator = torch.Generator().manual_seed(0)
    rows = torch.rand(4, 6, 3, generator=generator, dtype=torch.float64)
    matrix = rows.transpose(-1, -2) @ rows  # [4, 3, 3], full rank
    duplicated = torch.cat([rows, rows[..., :1]], -1)
    duplicated = duplicated.transpose(-1, -2) @ duplicated  # [4, 4, 4], rank 3
    for method in ("ldl", "pinv"):
        assert kept_dimensions(matrix, method=method).tolist() == [3] * 4
        assert kept_dimensions(duplicated, method=method).tolist() == [3] * 4
        assert kept_dimensions(torch.zeros(2, 3, 3, dtype=torch.float64), method=method).tolist() == [0, 0]
        assert kept_dimensions(duplicated, method=method, regularization=0.1).tolist() == [4] * 4


def test_safeguarded_direct_streams_and_is_eq16_with_its_alpha(replicas):
    lab, f, pdf, _, _, _ = replicas
    f, pdf = f[:400, :13, :, None], pdf[:400, :13]  # with a channel dim
    one_shot, alpha = direct_safeguarded_estimate(f, pdf, lab.counts, folds=4, return_alpha=True)
    spec = WEIGHTINGS.parse({"method": "direct", "safeguard": True, "folds": 4})
    combiner = spec.entry.combiner(spec, WeightingContext(techniques=2, counts=lab.counts))
    for start, stop in ((0, 3), (3, 4), (4, 13)):
        combiner.update(f[:, start:stop], pdf[:, start:stop])
    torch.testing.assert_close(combiner.result(), one_shot, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(combiner.alpha(), alpha, rtol=1e-10, atol=1e-12)
    # plain (Eq. 24) or ridge (Eq. 16): the estimate is Eq. 16 with the alpha it reports (weights() uses it)
    torch.testing.assert_close(control_variate_estimate(f, pdf, lab.counts, alpha), one_shot, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(estimate("direct", f, pdf, lab.counts, safeguard=True, folds=4), one_shot)
    # both branches occur in these replicas
    plain = estimate("direct", f, pdf, lab.counts, folds=4)
    same = torch.isclose(plain, one_shot, rtol=1e-10, atol=1e-12)
    assert bool(same.any()) and not bool(same.all())


def _samples(size: int, replicas: int, iterations: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """N normal techniques on the line (one sample each per iteration), f a bump: f [R, K, N], pdf [R, K, N, N]."""
    generator = torch.Generator().manual_seed(seed)
    centres = torch.linspace(-1.0, 1.0, size, dtype=torch.float64)
    x = centres + 0.5 * torch.randn(replicas, iterations, size, generator=generator, dtype=torch.float64)
    pdf = torch.exp(-0.5 * ((x[..., None] - centres) / 0.5) ** 2) / (0.5 * math.sqrt(2 * math.pi))
    return torch.exp(-x**2), pdf


def test_safeguarded_direct_degenerate_input():
    f, pdf = _samples(2, 200, 8, seed=4)
    counts = (1, 1)
    for iterations in (1, 2):
        assert bool(torch.isfinite(estimate("direct", f[:, :iterations], pdf[:, :iterations], counts,
                                            safeguard=True)).all())
    assert bool((estimate("direct", torch.zeros_like(f), pdf, counts, safeguard=True) == 0).all())
    reference = estimate("direct", f, pdf, counts, safeguard=True)
    # a duplicated technique (<A> exactly singular; the null vector e_0 - e_2 sums to 0)
    duplicated = estimate("direct", torch.cat([f, f[..., :1]], -1),
                          torch.cat([pdf, pdf[..., :1, :]], -2)[..., [0, 1, 0]], (1, 1, 1), safeguard=True)
    assert bool(torch.isfinite(duplicated).all())
    # a technique with pdf 0 everywhere (its sample has f = 0 and every pdf 0): ignored
    zero_pdf = torch.cat([pdf, torch.zeros_like(pdf[..., :1])], -1)
    zero_pdf = torch.cat([zero_pdf, torch.zeros_like(zero_pdf[..., :1, :])], -2)
    with_empty = estimate("direct", torch.cat([f, torch.zeros_like(f[..., :1])], -1), zero_pdf, (1, 1, 1),
                          safeguard=True)
    torch.testing.assert_close(with_empty, reference, rtol=1e-9, atol=1e-12)


def test_has_weak_pivot():
    # 2x2: pivots d_0 = A_00, d_1 = A_11 - A_01^2 / A_00; a dropped pivot (duplicate) is never weak
    matrix = torch.tensor([[4.0, 2.0], [2.0, 3.0]], dtype=torch.float64)  # d = (4, 2)
    floors = torch.tensor([[0.0, 2.02], [0.0, 1.98], [4.0, 0.0], [3.9, 1.9]], dtype=torch.float64)
    assert has_weak_pivot(matrix.expand(4, 2, 2), floors).tolist() == [True, False, True, False]
    duplicated = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=torch.float64)  # d = (1, dropped)
    assert has_weak_pivot(duplicated, torch.tensor([0.0, 1e9], dtype=torch.float64)).item() is False
    assert has_weak_pivot(duplicated, torch.tensor([1.0, 0.0], dtype=torch.float64)).item() is True
    with pytest.raises(ValueError, match="technique_matrix"):
        has_weak_pivot(torch.zeros(3), torch.zeros(3))
