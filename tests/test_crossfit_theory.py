"""The cross-fit estimator's MSE to order 1/K^2 (mislab.theory.crossfit_mse) against Monte Carlo.

``MSE = V_opt / K + c / K^2 + O(K^-3)`` with ``c = c_same sum_k t_k + c_cross sum_{k != l} t_k t_l``
(:func:`mislab.theory.crossfit_mse`). The check is sharp because it is made on the difference
``D = cross-fit - (Eq. 16 with the exact alpha)`` on the SAME samples: by the derivation
``D = (1/K) sum_k d_k . U_k`` exactly, ``E[D^2] = c / K^2 + O(K^-3)`` and ``E[e D] = 0`` exactly
(e the known-alpha error), so ``MSE = V_opt / K + E[D^2]`` -- without the V_opt / K noise. Measured
(safeguard off, 4,000-10,000 replicas): K^2 E[D^2] / c = 1.24-1.65 at K = 16, 1.00-1.23 at K = 64,
0.94-1.01 (+- 4 %) at K = 256 on five problems -- the O(1/K) relative correction. Tolerances: 5
standard errors plus a 16 / K relative allowance for it.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from mislab.estimators import estimate
from mislab.theory import crossfit_mse

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from progressive_tails import build_problem, draw, load_problems  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_torch_thread")

PROBLEMS = load_problems(["sec4-row2", "near-duplicates-useful", "different-scales"])


def _fold_sizes(iterations: int, folds: int) -> list[int]:
    return [len(range(fold, iterations, folds)) for fold in range(folds)]


@pytest.mark.parametrize("name", list(PROBLEMS))
@pytest.mark.parametrize("folds", [2, 8])
def test_second_order_term_matches_monte_carlo(name, folds):
    lab = build_problem(PROBLEMS[name], torch.float64)
    theory = lab.theory
    integral, optimal, alpha = theory.integral(), theory.optimal_variance(), theory.optimal_alpha()
    iterations, replicas = 256, 3000
    f, pdf = draw(lab, replicas, iterations, torch.Generator().manual_seed(21 + folds))
    crossfit = estimate("cross-fit", f, pdf, lab.counts, folds=folds, safeguard=False)
    oracle = estimate("control-variate", f, pdf, lab.counts, alpha=alpha)
    difference = crossfit - oracle
    scale = iterations**2
    predicted = (crossfit_mse(optimal, theory.crossfit_coefficients(), _fold_sizes(iterations, folds))
                 - optimal / iterations) * scale
    measured = float((difference**2).mean()) * scale
    standard_error = float((difference**2).std()) / math.sqrt(replicas) * scale
    assert predicted > 0
    assert abs(measured - predicted) <= 5 * standard_error + 16 / iterations * predicted, \
        (name, folds, measured, standard_error, predicted)
    assert measured > 5 * standard_error  # the first-order theory alone (c = 0) is rejected
    # E[e D] = 0: the cross term between the known-alpha error and the folds' alpha errors vanishes
    product = (oracle - integral) * difference * scale
    assert abs(float(product.mean())) <= 5 * float(product.std()) / math.sqrt(replicas), name


def test_total_mse_matches_at_k64_and_the_method_reports_v_opt():
    lab = build_problem(PROBLEMS["near-duplicates-useful"], torch.float64)
    theory = lab.theory
    iterations, replicas = 64, 10_000
    f, pdf = draw(lab, replicas, iterations, torch.Generator().manual_seed(5))
    errors = estimate("cross-fit", f, pdf, lab.counts, folds=8, safeguard=False) - theory.integral()
    squared = errors**2
    measured, standard_error = float(squared.mean()), float(squared.std()) / math.sqrt(replicas)
    predicted = theory.crossfit_mse(iterations, 8)
    first_order = theory.optimal_variance() / iterations
    assert predicted > first_order * 1.03  # c / K^2 is 5 % of V_opt / K here
    assert abs(measured - predicted) <= 5 * standard_error + 16 / iterations * (predicted - first_order)


def test_expansion_needs_two_nonempty_folds():
    with pytest.raises(ValueError, match="fold_iterations"):
        crossfit_mse(1.0, (0.1, 0.1), [1, 0, 0])
    assert crossfit_mse(1.0, (0.5, 0.25), [8, 8]) == pytest.approx(1 / 16 + (0.5 * 2 + 0.25 * 2) / 256)


def test_the_cross_fold_term_is_needed():
    """Without ``c_cross`` (fold l's samples in d_k meeting U_l) the prediction is 25 % low here; the
    measurement sides with the full expansion (its standard error is ~2 %)."""
    lab = build_problem(PROBLEMS["near-duplicates-useful"], torch.float64)
    theory = lab.theory
    iterations, replicas, folds = 256, 12_000, 2
    f, pdf = draw(lab, replicas, iterations, torch.Generator().manual_seed(8))
    difference = (estimate("cross-fit", f, pdf, lab.counts, folds=folds, safeguard=False)
                  - estimate("control-variate", f, pdf, lab.counts, alpha=theory.optimal_alpha()))
    measured = float((difference**2).mean()) * iterations**2
    same, cross = theory.crossfit_coefficients()
    sizes = _fold_sizes(iterations, folds)
    optimal = theory.optimal_variance()
    full = (crossfit_mse(optimal, (same, cross), sizes) - optimal / iterations) * iterations**2
    without_cross = (crossfit_mse(optimal, (same, 0.0), sizes) - optimal / iterations) * iterations**2
    assert cross > 0.2 * (same + cross)
    assert abs(measured - full) < abs(measured - without_cross), (measured, full, without_cross)
