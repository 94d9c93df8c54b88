"""Optimal MIS weights (Theorem 5.2) and the practical estimators of Sec. 7.

* :func:`optimal_weights` -- Eq. (13) given ``alpha``.
* :func:`control_variate_estimate` -- Eq. (16) with a given ``alpha`` (the optimal estimator when
  ``alpha`` is the exact solution of Eq. 12).
* :func:`direct_estimate` -- Alg. 2: ``<A>, <b>`` from all iterations (Eq. 21-22), one solve,
  ``sum(alpha)`` (Eq. 24). Biased, consistent (bias ~ 1/K, Sec. 7.4).
* :func:`progressive_estimates` -- Alg. 1, vectorized, with safe early solves (in
  :mod:`mislab.estimators.progressive`, re-exported here).
* :func:`direct_uncorrelated_estimate`, :func:`progressive_uncorrelated_estimates` -- Sec. 7.4's
  *uncorrelated* variants: ``<A>`` from a sample set independent of the one for ``<b>``.
* :class:`ProgressiveMISAccumulator` -- Alg. 1 in streaming form over iteration chunks (same module).

Inside this module ``f`` always carries a channel dim ``[*batch, K, M, C]`` and ``alpha`` is
``[*batch, N, C]``; the public :func:`mislab.estimators.estimate` adds/removes it.

Useful identity (per iteration, ``g = sum_samples W`` and ``F^b = sum_samples f S``):
Eq. (16) = ``sum(alpha) + F^b - alpha . g = F^b + alpha . (1 - g)``, so every per-iteration
Eq. (16) evaluation needs only the N-vector ``g`` and the balance estimate ``F^b``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from .accumulate import _sums, per_iteration_sums, per_iteration_technique_matrix, technique_matrix
from .heuristics import balance_weights
from .pooled import balance_sum, pooled_terms
from .progressive import ProgressiveMISAccumulator, progressive_estimate, progressive_estimates  # noqa: F401 (Alg. 1)
from .solve import solve_alpha
from .validate import check_counts, check_sample_arrays


def optimal_weights(pdf: Tensor, counts: Sequence[int], f: Tensor, alpha: Tensor) -> Tensor:
    """Optimal weights Eq. (13): ``w_i = alpha_i p_i / f + n_i p_i S (1 - sum_j alpha_j p_j / f)``.

    Args:
        pdf: ``[*batch, K, M, N]``; counts: ``n_1..n_N``.
        f: ``[*batch, K, M, C]`` (channel dim present); alpha: ``[*batch, N, C]``.

    Returns:
        ``[*batch, K, M, N, C]``. The weights sum to 1 over techniques and may be negative.
        Convention where ``f = 0`` (Eq. 13 divides by f): the weights are set to the balance
        weights ``n_i p_i S`` there. (The estimator Eq. 16 never needs this: its per-sample term
        ``w_i f / (n_i p_i)`` is finite and is generally non-zero at ``f = 0``, Sec. 7.3.)
        (:func:`mislab.estimators.weights` sets f of an undrawable sample -- own technique's pdf 0 --
        to 0 first, so it gets the balance weights too.) Where all pdfs are 0, every weight is 0.
    """
    balance = balance_weights(pdf, counts)[..., None]  # n_i p_i S, [*, K, M, N, 1]
    # alpha_i p_i at every sample: [*, K, M, N, C]
    alpha_pdf = pdf[..., None] * alpha[..., None, None, :, :]
    nonzero = f != 0
    f_safe = torch.where(nonzero, f, torch.ones_like(f))[..., None, :]  # [*, K, M, 1, C]
    control = alpha_pdf.sum(-2, keepdim=True)  # sum_j alpha_j p_j, [*, K, M, 1, C]
    optimal = alpha_pdf / f_safe + balance * (1.0 - control / f_safe)
    return torch.where(nonzero[..., None, :], optimal, balance.expand_as(optimal))


def control_variate_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], alpha: Tensor) -> Tensor:
    """Eq. (16) with a given ``alpha``: ``sum(alpha) + (1/M) sum_ij (f - sum_k alpha_k p_k) / p_c``.

    ``p_c = sum_k (n_k/M) p_k``, so each sample contributes ``(f - alpha . p) S``; averaged over the
    K iterations. Unbiased for any fixed ``alpha``; variance Eq. (42), minimal (= V[<F>^o], Eq. 18)
    at the solution of Eq. (12).

    ``f [*batch, K, M, C]``, ``pdf [*batch, K, M, N]``, ``alpha [*batch, N, C]`` -> ``[*batch, C]``.
    """
    terms = pooled_terms(pdf, counts)
    scaled_sum = terms.scaled.sum((-3, -2))  # sum W, [*, N]
    iterations = pdf.shape[-3]
    mean_scaled = scaled_sum / iterations  # (1/K) sum W, [*, N]
    # sum f S: [*, C]
    return balance_sum(f, terms) / iterations + torch.einsum("...ic,...i->...c", alpha, 1.0 - mean_scaled)


def direct_estimate(
    f: Tensor, pdf: Tensor, counts: Sequence[int], *, return_alpha: bool = False, **solver_options: Any
) -> Tensor | tuple[Tensor, Tensor]:
    """Direct estimator, Alg. 2: ``<A>, <b>`` (Eq. 21-22) over all K iterations, solve Eq. (12), ``sum(alpha)``.

    ``f [*batch, K, M, C]``, ``pdf [*batch, K, M, N]`` -> ``[*batch, C]`` (and ``alpha [*batch, N, C]``
    if ``return_alpha``). ``solver_options`` go to :func:`solve_alpha`.
    """
    matrix, contributions, _, _ = _sums(f, pdf, counts, with_vectors=False)
    iterations = pdf.shape[-3]
    alpha = solve_alpha(matrix / iterations, contributions / iterations, **solver_options)
    estimate = alpha.sum(-2)
    return (estimate, alpha) if return_alpha else estimate


def direct_running_estimates(f: Tensor, pdf: Tensor, counts: Sequence[int], **solver_options: Any) -> Tensor:
    """Direct estimates after each number of iterations ``k = 1..K`` (cumulative ``<A>, <b>``, one batched
    solve): ``[*batch, K, C]``; entry ``k-1`` equals :func:`direct_estimate` on the first k iterations."""
    matrix_k, contributions_k, _, _ = per_iteration_sums(f, pdf, counts)
    iteration_numbers = torch.arange(1, pdf.shape[-3] + 1, dtype=pdf.dtype, device=pdf.device)
    matrix_cum = matrix_k.cumsum(-3) / iteration_numbers[:, None, None]
    contributions_cum = contributions_k.cumsum(-3) / iteration_numbers[:, None, None]
    return solve_alpha(matrix_cum, contributions_cum, **solver_options).sum(-2)


def _progressive_chunk(
    matrix_k: Tensor,
    contributions_k: Tensor,
    scaled_sum_k: Tensor,
    balance_k: Tensor,
    *,
    start: int,
    update_step: int,
    matrix_before: Tensor,
    contributions_before: Tensor,
    matrix_count_before: float,
    contribution_count_before: float,
    alpha_before: Tensor,
    matrix_increments: Tensor | None = None,
    solver_options: dict[str, Any],
) -> tuple[Tensor, Tensor, Tensor, float, float, Tensor]:
    """Alg. 1 over a chunk of k iterations starting at global iteration ``start`` (vectorized).

    Inputs per iteration t of the chunk: ``matrix_k [*, k, N, N]`` (added to <A> *after* iteration t),
    ``contributions_k [*, k, N, C]``, ``scaled_sum_k = sum_s W [*, k, N]``, ``balance_k = sum_s f S
    [*, k, C]``. State before the chunk: sums and counts of <A>, <b>, current ``alpha [*, N, C]``.
    ``matrix_increments [k]``: how many iterations each ``matrix_k`` entry counts for (default 1).

    At global iteration ``it >= 1`` with ``it % U == 0``, ``alpha`` = solve(<A>, <b>) from all
    iterations ``< it``; each iteration's estimate is Eq. (16) with the current alpha.
    Returns ``(estimates [*, k, C], matrix_sum, contribution_sum, matrix_count, contribution_count, alpha)``.
    """
    chunk = matrix_k.shape[-3]
    dtype, device = matrix_k.dtype, matrix_k.device
    global_iteration = torch.arange(start, start + chunk, device=device)
    is_update = (global_iteration >= 1) & (global_iteration % update_step == 0)
    update_positions = torch.nonzero(is_update).flatten()
    if matrix_increments is None:
        matrix_increments = torch.ones(chunk, dtype=dtype, device=device)
    # inclusive cumulative sums over the chunk (the state before the chunk is added only where used);
    # "before t" = state + inclusive sum up to t-1
    matrix_inclusive = matrix_k.cumsum(-3)
    contributions_inclusive = contributions_k.cumsum(-3)
    matrix_count_inclusive = matrix_count_before + matrix_increments.cumsum(0)
    contribution_count_inclusive = contribution_count_before + torch.arange(1, chunk + 1, dtype=dtype, device=device)
    if update_positions.numel() > 0:
        # update positions are >= 1 globally; a position 0 of the chunk uses the state before it
        previous = update_positions - 1
        first_is_start = previous < 0
        previous_clamped = previous.clamp(min=0)
        matrix_at = matrix_before[..., None, :, :] + matrix_inclusive.index_select(-3, previous_clamped)
        contributions_at = contributions_before[..., None, :, :] + contributions_inclusive.index_select(-3, previous_clamped)
        matrix_count_at = matrix_count_inclusive.index_select(0, previous_clamped)
        contribution_count_at = contribution_count_inclusive.index_select(0, previous_clamped)
        if bool(first_is_start.any()):
            matrix_at = torch.where(first_is_start[:, None, None], matrix_before[..., None, :, :], matrix_at)
            contributions_at = torch.where(
                first_is_start[:, None, None], contributions_before[..., None, :, :], contributions_at
            )
            matrix_count_at = torch.where(first_is_start, torch.full_like(matrix_count_at, matrix_count_before), matrix_count_at)
            contribution_count_at = torch.where(
                first_is_start, torch.full_like(contribution_count_at, contribution_count_before), contribution_count_at
            )
        # solve(<A>/count_A, <b>/count_b) = solve(<A>, <b> count_A/count_b): scale only the small b
        scale = matrix_count_at.clamp(min=1) / contribution_count_at.clamp(min=1)
        alpha_updates = solve_alpha(matrix_at, contributions_at * scale[:, None, None], **solver_options)  # [*, updates, N, C]
        alpha_table = torch.cat([alpha_before[..., None, :, :], alpha_updates], dim=-3)
    else:
        alpha_table = alpha_before[..., None, :, :]
    which_alpha = is_update.long().cumsum(0)  # 0 -> alpha before the chunk, j -> j-th update
    alpha_per_iteration = alpha_table.index_select(-3, which_alpha)  # [*, k, N, C]
    # Eq. (16) per iteration: F^b + alpha . (1 - g)
    estimates = balance_k + torch.einsum("...kic,...ki->...kc", alpha_per_iteration, 1.0 - scaled_sum_k)
    return (
        estimates,
        matrix_before + matrix_inclusive[..., -1, :, :],
        contributions_before + contributions_inclusive[..., -1, :, :],
        float(matrix_count_inclusive[-1]),
        float(contribution_count_inclusive[-1]),
        alpha_table[..., -1, :, :],
    )


def split_iterations(f: Tensor, pdf: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Split for the uncorrelated variants: even iterations -> ``matrix_pdf`` (for <A>),
    odd iterations -> ``(f, pdf)`` (for <b> and the estimate). Needs K >= 2."""
    iterations = pdf.shape[-3]
    if iterations < 2:
        raise ValueError(
            f"pdf: the uncorrelated variants without matrix_pdf split the iterations (even -> <A>, odd -> <b>) "
            f"and need K >= 2, got K = {iterations}"
        )
    return pdf[..., 0::2, :, :], f[..., 1::2, :, :], pdf[..., 1::2, :, :]


def direct_uncorrelated_estimate(
    f: Tensor, pdf: Tensor, counts: Sequence[int], matrix_pdf: Tensor, **solver_options: Any
) -> Tensor:
    """Uncorrelated Direct estimator (Sec. 7.4): ``<A>`` from ``matrix_pdf [*batch, K2, M, N]`` (an
    independent sample set), ``<b>`` from ``(f, pdf)``; ``sum(alpha)``. ``-> [*batch, C]``."""
    matrix = technique_matrix(matrix_pdf, counts, validate=False)
    _, contributions, _, _ = _sums(f, pdf, counts, with_vectors=False)
    alpha = solve_alpha(matrix, contributions / pdf.shape[-3], **solver_options)
    return alpha.sum(-2)


def progressive_uncorrelated_estimates(
    f: Tensor, pdf: Tensor, counts: Sequence[int], matrix_pdf: Tensor, *, update_step: int = 1, **solver_options: Any
) -> Tensor:
    """Uncorrelated Progressive estimator (Sec. 7.4), per-iteration estimates ``[*batch, K, C]``.

    At iteration t of ``(f, pdf)``, ``<b>`` comes from iterations ``< t`` of ``(f, pdf)`` (as in Alg. 1)
    and ``<A>`` from the first ``min(t + 1, K2)`` iterations of ``matrix_pdf`` (an independent set,
    consumed in lockstep). alpha is independent of iteration t's samples, so the estimate is unbiased.
    """
    iterations = pdf.shape[-3]
    matrix_k_all = per_iteration_technique_matrix(matrix_pdf, counts)  # [*, K2, N, N]
    _, contributions_k, scaled_sum_k, balance_k = per_iteration_sums(f, pdf, counts)
    # lockstep: state "before t" holds matrix iterations 0..t  ->  before = matrix[0], increment t = matrix[t+1]
    matrix_before = matrix_k_all[..., 0, :, :]
    shifted = matrix_k_all[..., 1:iterations, :, :]
    missing = iterations - shifted.shape[-3]
    increments = torch.ones(iterations, dtype=pdf.dtype, device=pdf.device)
    if missing > 0:
        shifted = torch.cat([shifted, shifted.new_zeros(*shifted.shape[:-3], missing, *shifted.shape[-2:])], dim=-3)
        increments[iterations - missing :] = 0
    batch = pdf.shape[:-3]
    size, channels = pdf.shape[-1], f.shape[-1]
    estimates, *_ = _progressive_chunk(
        shifted,
        contributions_k,
        scaled_sum_k,
        balance_k,
        start=0,
        update_step=update_step,
        matrix_before=matrix_before,
        contributions_before=pdf.new_zeros(*batch, size, channels),
        matrix_count_before=1.0,
        contribution_count_before=0.0,
        alpha_before=pdf.new_zeros(*batch, size, channels),
        matrix_increments=increments,
        solver_options=solver_options,
    )
    return estimates
