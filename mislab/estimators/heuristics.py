"""Weighting heuristics of Veach & Guibas (1995) in the multi-sample MIS estimator, Eq. (1).

Shapes follow the package convention: ``pdf`` is ``[*batch, K, M, N]`` (every technique's
density at every sample, one measure), ``f`` is ``[*batch, K, M, C]`` (channel dim always
present here; the public API adds/removes it), ``counts`` are ``n_1..n_N`` with ``M = sum(counts)``
and the samples of one iteration ordered technique by technique.

Conventions (documented in the package docstring):

* ``n_i p_i(x)`` is the weighted density; ``q(x) = sum_k n_k p_k(x)`` the pooled density, and
  ``S = 1/q`` (Eq. 21-22) with ``0/0 := 0``: a sample where every pdf is 0 contributes nothing.
* A sample whose own technique has pdf 0 there (it could not have been drawn; only possible in
  hand-made data) contributes 0 to every heuristic estimate.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


def technique_of_sample(counts: Sequence[int], device: torch.device | None = None) -> Tensor:
    """Index of the technique that drew each sample of an iteration: ``[M]`` long tensor ``(0,..,0,1,..)``."""
    return torch.repeat_interleave(
        torch.arange(len(counts), device=device), torch.tensor(list(counts), device=device)
    )


def counts_tensor(counts: Sequence[int], like: Tensor) -> Tensor:
    """``counts`` as a float tensor ``[N]`` with the dtype/device of ``like``."""
    return torch.tensor(list(counts), dtype=like.dtype, device=like.device)


def safe_reciprocal(value: Tensor) -> Tensor:
    """``1/value`` where ``value > 0``, else 0 (the ``0/0 := 0`` convention; gradient-safe)."""
    positive = value > 0
    if not value.requires_grad:  # fast path: inf from 1/0 is masked, no gradient to poison
        return torch.where(positive, value.reciprocal(), 0.0)
    return torch.where(positive, 1.0 / torch.where(positive, value, torch.ones_like(value)), torch.zeros_like(value))


def pooled_density_reciprocal(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """``S = 1 / sum_k n_k p_k(x)`` at every sample (Eq. 21), ``[*batch, K, M]``; 0 where all pdfs are 0."""
    weighted = pdf @ counts_tensor(counts, pdf)  # [*batch, K, M]
    return safe_reciprocal(weighted)


def own_weighted_density(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """``n_t p_t(X)`` for the technique ``t`` that drew each sample: ``[*batch, K, M]``."""
    techniques = technique_of_sample(counts, pdf.device)
    own_pdf = pdf[..., torch.arange(pdf.shape[-2], device=pdf.device), techniques]
    return own_pdf * counts_tensor(counts, pdf)[techniques]


# --------------------------------------------------------------------------------------------
# weights w_i(x) at every sample for every technique: [*batch, K, M, N]
# --------------------------------------------------------------------------------------------

def power_weights(pdf: Tensor, counts: Sequence[int], beta: float = 2.0) -> Tensor:
    """Power heuristic, Eq. (5): ``w_i = (n_i p_i)^beta / sum_k (n_k p_k)^beta``; beta=1 is the balance heuristic.

    ``pdf [*batch, K, M, N] -> [*batch, K, M, N]``; all-zero rows get weights 0. Computed on
    ``n_i p_i / max_k n_k p_k`` so large ``beta`` does not overflow.
    """
    weighted = pdf * counts_tensor(counts, pdf)
    if beta == 1:
        return weighted * safe_reciprocal(weighted.sum(-1))[..., None]
    largest = weighted.amax(-1, keepdim=True)
    ratio = weighted * safe_reciprocal(largest)
    powered = ratio**beta
    return powered * safe_reciprocal(powered.sum(-1))[..., None]


def balance_weights(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Balance heuristic, Eq. (5) with beta = 1: ``w_i = n_i p_i / sum_k n_k p_k``. ``[*batch, K, M, N]``."""
    return power_weights(pdf, counts, 1.0)


def maximum_weights(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Maximum heuristic (Veach 1997, Sec. 9.2.3): ``w_i = 1`` for the technique with the largest
    ``n_i p_i`` (ties: the first such technique), else 0; all-zero rows get weights 0. ``[*batch, K, M, N]``."""
    weighted = pdf * counts_tensor(counts, pdf)
    winner = weighted.argmax(-1, keepdim=True)
    one_hot = torch.zeros_like(weighted).scatter_(-1, winner, 1.0)
    return one_hot * (weighted.amax(-1, keepdim=True) > 0)


def cutoff_weights(pdf: Tensor, counts: Sequence[int], alpha: float = 0.1) -> Tensor:
    """Cutoff heuristic (Veach 1997, Sec. 9.2.3): techniques with ``n_i p_i < alpha max_k n_k p_k`` get
    weight 0, the others share balance-style: ``w_i = n_i p_i / sum_{k kept} n_k p_k``.

    ``alpha`` in [0, 1]: 0 is the balance heuristic; 1 keeps only the techniques tied at the maximum and
    shares among them (unlike ``maximum_weights``, which gives a tie to the first technique).
    ``[*batch, K, M, N]``.
    """
    weighted = pdf * counts_tensor(counts, pdf)
    kept = weighted >= alpha * weighted.amax(-1, keepdim=True)
    kept_weighted = weighted * kept
    return kept_weighted * safe_reciprocal(kept_weighted.sum(-1))[..., None]


def single_technique_weights(pdf: Tensor, counts: Sequence[int], index: int) -> Tensor:
    """One technique alone: ``w_index = 1`` where ``p_index > 0``, every other weight 0. ``[*batch, K, M, N]``."""
    one_hot = torch.zeros(pdf.shape[-1], dtype=pdf.dtype, device=pdf.device)
    one_hot[index] = 1.0
    return one_hot * (pdf[..., index : index + 1] > 0)


# --------------------------------------------------------------------------------------------
# estimates, Eq. (1): sum_i sum_j w_i(X_ij) f(X_ij) / (n_i p_i(X_ij)), averaged over K iterations
# --------------------------------------------------------------------------------------------

def balance_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Balance-heuristic MIS estimate (Eq. 1 + Eq. 5, beta = 1), averaged over K iterations.

    Each sample contributes ``f S = f / sum_k n_k p_k`` (Eq. 17, ``<F>^b``).
    ``f [*batch, K, M, C], pdf [*batch, K, M, N] -> [*batch, C]``.
    """
    sample_density_reciprocal = pooled_density_reciprocal(pdf, counts)
    iterations = pdf.shape[-3]
    # sum over K and M of f*S, as one contraction: [*batch, C]
    return torch.einsum("...km,...kmc->...c", sample_density_reciprocal, f) / iterations


def weighted_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], weights: Tensor) -> Tensor:
    """Multi-sample MIS estimate Eq. (1) for given weights ``[*batch, K, M, N]`` (of the drawing technique
    at each sample), averaged over K iterations. ``-> [*batch, C]``. Samples whose own ``n_t p_t`` is 0
    contribute 0."""
    techniques = technique_of_sample(counts, pdf.device)
    own_weight = weights[..., torch.arange(pdf.shape[-2], device=pdf.device), techniques]
    factor = own_weight * safe_reciprocal(own_weighted_density(pdf, counts))  # w_t / (n_t p_t)
    return torch.einsum("...km,...kmc->...c", factor, f) / pdf.shape[-3]


def power_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], beta: float = 2.0) -> Tensor:
    """Power-heuristic estimate (Eq. 1 + Eq. 5). ``-> [*batch, C]``."""
    if beta == 1:
        return balance_estimate(f, pdf, counts)
    return weighted_estimate(f, pdf, counts, power_weights(pdf, counts, beta))


def maximum_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Maximum-heuristic estimate. ``-> [*batch, C]``."""
    return weighted_estimate(f, pdf, counts, maximum_weights(pdf, counts))


def cutoff_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], alpha: float = 0.1) -> Tensor:
    """Cutoff-heuristic estimate. ``-> [*batch, C]``."""
    return weighted_estimate(f, pdf, counts, cutoff_weights(pdf, counts, alpha))


def single_technique_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], index: int) -> Tensor:
    """Technique ``index`` alone: ``(1/K) sum_k (1/n_i) sum_j f(X_ij)/p_i(X_ij)`` over its own samples only.

    ``-> [*batch, C]``. The other techniques' samples are ignored (their weight for technique
    ``index`` is irrelevant since only the drawing technique's weight enters Eq. 1).
    """
    start = sum(counts[:index])
    stop = start + counts[index]
    own_pdf = pdf[..., start:stop, index]  # [*batch, K, n_i]
    factor = safe_reciprocal(own_pdf * counts[index])
    return torch.einsum("...km,...kmc->...c", factor, f[..., start:stop, :]) / pdf.shape[-3]
