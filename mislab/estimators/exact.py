"""Exact weights of the weighting methods at the nodes of a quadrature rule (for :mod:`mislab.theory`).

Each function maps ``(options, f_values [Q], pdf_values [Q, N], counts [N] float64)`` to ``w_i(x) f(x)``
``[Q, N]`` (float64), the input of the exact one-iteration variance Eq. 7
(:func:`mislab.theory.mis_variance`); a weighting method declares it as its ``exact_weights``.
Working with ``w_i f`` instead of ``w_i`` keeps the optimal weights (Eq. 13, which divide by f)
finite where ``f = 0``. With ``q_i = n_i p_i``:

- balance: ``w_i = q_i / sum_k q_k`` (Eq. 5, beta = 1);
- power: ``w_i = q_i^beta / sum_k q_k^beta`` (Eq. 5), computed on ``q_i / q_max`` (no underflow);
- maximum: unit weight to the largest ``q_i`` (ties: the first, as in the estimators) [Veach 1997];
- cutoff: ``w_i = q_i / sum_{q_k >= alpha q_max} q_k`` if ``q_i >= alpha q_max`` else 0 [Veach 1997];
- technique: unit weight to one technique (the best-technique heuristic);
- control variate: Eq. 13 times f, ``w_i f = alpha_i p_i + (q_i / sum_k q_k) (f - sum_k alpha_k p_k)``.

Where every pdf is 0 all weights are 0. These are written straight from the formulas, independently
of the estimators' scale-safe code, so that :mod:`mislab.theory` checks the estimators.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

__all__ = ["safe_ratio", "balance", "power", "maximum", "cutoff", "technique", "control_variate"]


def safe_ratio(numerator: Tensor, denominator: Tensor) -> Tensor:
    """numerator / denominator where denominator > 0, else 0 -- by division, so a subnormal denominator
    (a narrow density far from its centre) does not turn ``0 * (1/denominator) = 0 * inf`` into NaN."""
    positive = denominator > 0
    return torch.where(positive, numerator / torch.where(positive, denominator, 1.0), torch.zeros((), dtype=numerator.dtype))


def _weighted(pdf_values: Tensor, counts: Tensor) -> Tensor:
    return pdf_values * counts  # q_i = n_i p_i, [Q, N]


def balance(options: Any, f_values: Tensor, pdf_values: Tensor, counts: Tensor) -> Tensor:
    q = _weighted(pdf_values, counts)
    return safe_ratio(q, q.sum(-1)[:, None]) * f_values[:, None]


def power(options: Any, f_values: Tensor, pdf_values: Tensor, counts: Tensor) -> Tensor:
    q = _weighted(pdf_values, counts)
    powered = safe_ratio(q, q.max(-1, keepdim=True).values) ** float(options.beta)   # (q_i / q_max)^beta
    return safe_ratio(powered, powered.sum(-1)[:, None]) * f_values[:, None]


def maximum(options: Any, f_values: Tensor, pdf_values: Tensor, counts: Tensor) -> Tensor:
    # ties go to the FIRST largest technique, as in mislab.estimators (a duplicated technique
    # ties everywhere; sharing ties would be a different, lower-variance strategy)
    q = _weighted(pdf_values, counts)
    largest = q.max(-1, keepdim=True).values
    first = torch.nn.functional.one_hot(q.argmax(-1), q.shape[-1]).double()
    return first * (largest > 0).double() * f_values[:, None]


def cutoff(options: Any, f_values: Tensor, pdf_values: Tensor, counts: Tensor) -> Tensor:
    q = _weighted(pdf_values, counts)
    largest = q.max(-1, keepdim=True).values
    kept = torch.where((q >= float(options.alpha) * largest) & (q > 0), q, torch.zeros((), dtype=q.dtype))
    return safe_ratio(kept, kept.sum(-1)[:, None]) * f_values[:, None]


def technique(options: Any, f_values: Tensor, pdf_values: Tensor, counts: Tensor) -> Tensor:
    weights = torch.zeros_like(pdf_values)
    weights[:, int(options.index)] = 1.0
    return weights * f_values[:, None]


def control_variate(options: Any, f_values: Tensor, pdf_values: Tensor, counts: Tensor) -> Tensor:
    """Eq. 13 times f with the option ``alpha`` (N numbers; the theory resolves ``exact``)."""
    alpha = torch.as_tensor(options.alpha, dtype=torch.float64).reshape(-1)
    if alpha.numel() != pdf_values.shape[-1]:
        raise ValueError(f"alpha: expected {pdf_values.shape[-1]} values, got {alpha.numel()}")
    q = _weighted(pdf_values, counts)
    control = pdf_values @ alpha                                                     # g(x)
    balance_weights = safe_ratio(q, q.sum(-1)[:, None])
    return alpha * pdf_values + balance_weights * (f_values - control)[:, None]      # Eq. 13 times f
