"""The Progressive estimator (Alg. 1) with safe early solves: batch form and streaming accumulator.

Alg. 1 estimates iteration ``t`` by Eq. (16), ``F^b_t + alpha_t . (1 - g_t)`` (``g_t = sum_s W``,
``F^b_t = sum_s f S``), with ``alpha_t`` solved from the ``<A>, <b>`` of iterations ``< t`` at the
update iterations (``t >= 1``, ``t % U == 0``; ``alpha_0 = 0`` is the balance heuristic). It is
unbiased for *any* rule that computes ``alpha_t`` from iterations ``< t`` only.

Why the plain solve is not enough. ``<A> alpha = <b>`` is the least-squares fit of ``f S`` by
``alpha . W`` over the samples so far. After one iteration of one sample per technique it
*interpolates* N points, and with near-duplicate techniques or very different scales ``<A>`` is
nearly singular: ``alpha`` becomes huge and the next iteration's error explodes (measured on
three-technique 1-D problems at K = 16: MSE up to 3e6 x V_opt/K with U = 1, 300x with U = 2,
largest errors 1e3-1e4 times the balance heuristic's). The MSE of a Progressive estimate is
then dominated by rare replicas, while its median looks fine.

The rule used here (documented, deterministic given iterations ``< t``, hence unbiased):

* The iterations are split by parity into two folds; per fold the accumulator keeps ``<A>``,
  ``<b>`` and the iteration statistics ``sum (1-g)(1-g)^T``, ``sum (1-g) F^b`` (fixed size, so
  streaming memory stays ``O(N^2 + N C)`` per problem).
* At a decision update (the first update at or after t = 2, 3, 4, 6, 8, 12, 16, 24, ...: each time
  the data has grown by 4/3 to 3/2; the last decision is kept in between), the plain solve of each fold (the *aggressive* candidate) is evaluated on the other
  fold by an unbiased estimate of its excess squared error over the balance heuristic (per channel),
  ``sum_j D_j^2 + 2 D_j (F^b_j - F_other)`` with ``D_j = alpha . (1 - g_j)`` (``E[1 - g_j] = 0`` and
  ``alpha`` is independent of iteration j, so ``F`` cancels; ``F_other`` is the fitting fold's balance
  mean, a variance reduction). Summed over both folds; decided per channel (RGB = per channel).
* The fold solves stand in for the plain solve of both folds only if they keep as many dimensions
  (:func:`mislab.estimators.solve.kept_dimensions`: the LDL pivots not dropped) as it does; else the
  cross-validation has not tested a direction the full solve uses. Example (problem
  proportional-on-most of scripts/progressive_tails.py): two techniques proportional except on one
  rarely sampled bin; at t = 2 each fold's two samples lie in one bin (W equal: one pivot dropped, a
  harmless fold alpha that passes), but the four samples of both folds span two bins whose pdf ratios
  differ by 1%, and the full solve puts a huge alpha along a near-null vector whose components do not
  sum to 0 (measured at K = 20 before this test: MSE 20 / 39 x V_opt/K for U = 1 / 2, largest errors
  20-40 x balance's).
  The test vetoes the plain solve only if the full solve also keeps a *weak* pivot,
  ``d_k <= lambda / (n_k m^2)`` (the ridge's diagonal below divided by ``m^2``; for counts 1 about
  ``d_k / A_kk <= 1 / m^3``, :func:`mislab.estimators.solve.has_weak_pivot`): a strong direction the
  folds lack (staircase-1: two lights, a fold of two samples from one light has rank 1, but the two
  techniques' light probabilities differ a lot) is kept. Measured on staircase-1 (96x72, Train+Uni,
  seed 1, equal-sample improvement over power, U = 1 / 2 / 4): 5.49 / 4.86 / 3.38 without the
  dimension test, 4.57 / 4.03 / 3.20 with the unconditional one, 5.44 / 4.79 / 3.38 with the weak-pivot
  condition (floor lambda / n_k: 5.00 / 4.38 / 3.32; lambda / (n_k m): 5.34 / 4.68 / 3.36; the power of m
  is chosen by these measurements, not derived);
  proportional-on-most is unchanged (1.11 / 1.12 / 1.16 x V_opt/K at K = 20).
* If that cross-fitted excess is negative (the plain solve beats balance out of sample) and the fold
  solves kept as many dimensions as the full one (or the full one keeps no weak pivot), ``alpha_t``
  is the plain solve of all iterations ``< t``; otherwise (or while a fold is empty, i.e. at t = 1)
  it is the ridge solve ``(<A> + lambda diag(1/n_k)) alpha = <b>`` with
  ``lambda = sum_k n_k <A>_kk / (sum_live n_k m)``, m the number of samples in ``<A>`` with some
  pdf > 0 and the live techniques those with ``<A>_kk > 0`` (for
  counts 1: ``lambda I`` with ``lambda = mean(diag <A>) / m``, one average sample's worth of
  diagonal). The ridge shrinks alpha toward 0, i.e. toward the balance heuristic, vanishes as
  ``1/m``, and gives the same estimate when a technique is split into duplicates or a technique
  with pdf 0 everywhere is added.

Cost: two extra (fold) solves per decision (about 2 log2 K of them), one more solve per update
with several channels (plain and ridge, chosen per channel), and per iteration a second
``[N, N + C]`` product and lag-two cumulative sums: measured by ``scripts/bench_estimators.py``
(2^16 problems, K = 16, one thread, CPU time, interleaved with the plain-solve version on a shared
machine) 2.0-3.0x the plain-solve Progressive's time for N = 2-8, U = 1 and 4.
The dimension test costs, per decision, the pivot counts of the three solves (eager path: one more
elimination of each; compiled: the plain solve of both folds is always done at a decision).
Measured (20,000 replicas, K = 16, exact V_opt from :mod:`mislab.theory`): the tails disappear
(largest errors at or below the balance heuristic's on every test problem) and the MSE is at or
below the plain solve's on every problem where the plain solve had no tail; the dimension test
changes no estimate of the five other problems of ``scripts/progressive_tails.py`` (identical
tables at K = 16 and 256) and takes proportional-on-most at K = 16 from 23.3 / 41.1 / 1.22 to
1.14 / 1.16 / 1.20 x V_opt/K (U = 1 / 2 / 4; largest errors 51.7 / 102 / 9.7 -> 2.4-2.5, balance's 2.5);
see ``tests/test_progressive_safeguard.py``, ``tests/test_proportional_tails.py`` and
``scripts/progressive_tails.py``.

Known limit: between decisions the last decision is kept although the full solve may gain a
dimension since (a pivot dropped at the decision and kept at a later update, e.g. every sample so far
in one bin of proportional-on-most and then one in another bin); rare, since the decisions are dense
early (t = 2, 3, 4, 6, 8, ...): deciding at every update instead changes proportional-on-most's MSE at
K = 20 and 64 by <= 0.1 % (20,000 replicas, U = 1, 2, 4).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from mislab.registry import Options

from . import numba_kernels
from .accumulate import per_iteration_technique_matrix
from .pooled import counts_tensor, f_over_pooled, large_value_scale, pooled_terms, zero_undrawable
from .registry import WEIGHTINGS, Index, Samples, SolverOptions, WeightingContext, WeightingMethod, checked_values
from .solve import default_rcond, has_weak_pivot, kept_dimensions, solve_alpha
from .validate import (check_chunk_against_state, check_counts, check_estimator_dtype, check_sample_arrays,
                       kernel_value_errors)


class FoldSums(NamedTuple):
    """Sums over the iterations of one parity fold (or both), per problem; views of the packed state.

    ``matrix [..., N, N]`` (sum of ``A_j = sum_s W W^T``), ``contributions [..., N, C]`` (sum of
    ``b_j = sum_s f S W``), ``deviation_outer [..., N, N]`` (sum of ``(1-g_j)(1-g_j)^T``) and
    ``deviation_balance [..., N, C]`` (sum of ``(1-g_j) F^b_j``). The other sums the rule needs follow
    exactly: ``A_j n = g_j`` and ``n . b_j = F^b_j`` (``n . W = 1`` at every sample with some pdf > 0),
    and ``n^T A n`` counts those samples.
    """

    matrix: Tensor
    contributions: Tensor
    deviation_outer: Tensor
    deviation_balance: Tensor
    deviation_sum: Tensor | None = None

    # Uncorrelated variant (Sec. 7.4): ``matrix`` sums the ``A_j`` of the paired iterations of the
    # independent set, so ``A_j n = g_j`` no longer holds and ``deviation_sum [..., 1, N]`` (sum of
    # ``1 - g_j``) is kept too.


class FoldLayout:
    """The packed state: ``[..., 2, D]`` with ``D = 2 N (N + C)``: per fold ``[A | b]`` and ``[Q | r]``
    (uncorrelated: ``D = 2 N (N + C) + N``, then the sum of ``1 - g``)."""

    def __init__(self, size: int, channels: int, uncorrelated: bool = False):
        self.size, self.channels, self.uncorrelated = size, channels, uncorrelated
        self.paired_width = 2 * size * (size + channels)
        self.width = self.paired_width + (size if uncorrelated else 0)
        self.field_count = 5 if uncorrelated else 4

    def pack(self, fields: Sequence[Tensor]) -> Tensor:
        """:class:`FoldSums` fields ``[..., N, N]`` / ``[..., N, C]`` (/ ``[..., 1, N]``) -> ``[..., D]``
        (inverse of :meth:`unpack`)."""
        matrix, contributions, outer, deviation_balance = fields[:4]
        pair = torch.stack([torch.cat([matrix, contributions], -1), torch.cat([outer, deviation_balance], -1)], -3)
        if not self.uncorrelated:
            return pair.flatten(-3)
        return torch.cat([pair.flatten(-3), fields[4].flatten(-2)], -1)

    def unpack(self, flat: Tensor) -> FoldSums:
        """``[..., D]`` -> :class:`FoldSums` of views ``[..., N, N]`` / ``[..., N, C]`` (/ ``[..., 1, N]``)."""
        size = self.size
        deviation_sum = None
        if self.uncorrelated:
            deviation_sum = flat[..., self.paired_width:].unflatten(-1, (1, size))
            flat = flat[..., :self.paired_width]
        pair = flat.unflatten(-1, (2, size, size + self.channels))
        return FoldSums(pair[..., 0, :, :size], pair[..., 0, :, size:], pair[..., 1, :, :size], pair[..., 1, :, size:],
                        deviation_sum)

    def f_proportional(self, like: Tensor) -> Tensor:
        """Mask ``[D]``: the entries that scale with f (the b and r columns)."""
        columns = torch.arange(self.size + self.channels, device=like.device) >= self.size
        mask = columns.expand(2, self.size, -1).flatten()
        if self.uncorrelated:
            mask = torch.cat([mask, torch.zeros(self.size, dtype=torch.bool, device=like.device)])
        return mask


def _chunk_statistics(f: Tensor, pdf: Tensor, counts: Sequence[int],
                      paired_matrix: Tensor | None = None) -> tuple[FoldSums, Tensor, Tensor]:
    """Per-iteration :class:`FoldSums` fields of a chunk (``[*, k, N, N]`` / ``[*, k, N, C]``), plus
    ``g_k [*, k, N]`` and ``F^b_k [*, k, C]``. With ``paired_matrix [*, k, N, N]`` (uncorrelated) that
    is the matrix field, and the field ``deviation_sum`` (``1 - g_k``, ``[*, k, 1, N]``) is added."""
    terms = pooled_terms(pdf, counts)
    scaled = terms.scaled  # W, [*, k, M, N]
    f_scaled = f_over_pooled(f, terms)  # f S, [*, k, M, C]
    scaled_sum, balance = scaled.sum(-2), f_scaled.sum(-2)  # g, F^b
    deviation = 1.0 - scaled_sum  # 1 - g, [*, k, N]
    fields = FoldSums(
        torch.einsum("...kmi,...kmj->...kij", scaled, scaled) if paired_matrix is None else paired_matrix,
        torch.einsum("...kmi,...kmc->...kic", scaled, f_scaled),
        deviation[..., :, None] * deviation[..., None, :],
        deviation[..., :, None] * balance[..., None, :],
        None if paired_matrix is None else deviation[..., None, :],
    )
    return fields, scaled_sum, balance


def _cross_fitted_excess(alpha_folds: Tensor, sums: FoldSums, fold_iterations: Tensor, counts: Sequence[int]) -> Tensor:
    """Unbiased estimate, per channel and up to a positive factor, of the summed excess squared error over
    balance of each fold's plain-solve alpha on the other fold. ``alpha_folds [*, 2, N, C]``, fold sums
    ``[*, 2, ...]``, ``fold_iterations [..., 2]`` (> 0, broadcasting against ``*``) -> ``[*, C]``."""
    counts_vector = counts_tensor(counts, alpha_folds)
    # only the sign is used: divide alpha and the f-proportional sums by max |alpha| (per channel) so that
    # the quadratic neither overflows (f near the dtype's maximum) nor underflows (f S near the smallest
    # normal number); alpha and those sums both scale with f, so their ratio is bounded
    scale = alpha_folds.detach().abs().amax((-3, -2))  # [*, C]
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    alpha_folds = alpha_folds / scale[..., None, None, :]
    contributions = sums.contributions / scale[..., None, None, :]
    deviation_balance = sums.deviation_balance / scale[..., None, None, :]
    # per fold: sum (1 - g) (A_j n = g_j; uncorrelated: kept) and the balance mean (n . b_j = F^b_j)
    if sums.deviation_sum is None:
        deviation = fold_iterations[..., None] - sums.matrix @ counts_vector  # [*, 2, N]
    else:
        deviation = sums.deviation_sum.squeeze(-2)
    balance_mean = (counts_vector @ contributions) / fold_iterations[..., None]  # [*, 2, C]

    def excess(alpha: Tensor, fit: int, held_out: int) -> Tensor:
        # sum_j D_j^2 + 2 D_j (F^b_j - F_fit) over the held-out fold, D_j = alpha . (1 - g_j)
        centred = (deviation_balance.select(-3, held_out)
                   - deviation.select(-2, held_out)[..., :, None] * balance_mean.select(-2, fit)[..., None, :])
        quadratic = (alpha * (sums.deviation_outer.select(-3, held_out) @ alpha)).sum(-2)
        return quadratic + 2.0 * (alpha * centred).sum(-2)

    return excess(alpha_folds.select(-3, 0), 0, 1) + excess(alpha_folds.select(-3, 1), 1, 0)  # [*, C]


def decision_iterations(iterations: Sequence[int], update_step: int) -> list[bool]:
    """Which update iterations re-decide between the plain and the ridge solve: those ``t >= 2`` that are
    the first update at or after a point of the grid 2, 3, 4, 6, 8, 12, 16, 24, ... (``2^j`` and
    ``3 2^(j-1)``), i.e. whenever the data has grown by a factor 4/3 to 3/2 since the last decision.
    In between, the last decision is kept (the fold solves cost two extra solves per decision)."""
    decisions = []
    for t in iterations:
        if t < 2:
            decisions.append(False)
            continue
        power = 1 << (t.bit_length() - 1)  # largest 2^e <= t
        grid = 3 * power // 2 if 3 * power // 2 <= t else power  # largest grid point <= t
        decisions.append(grid > t - update_step)
    return decisions


def ridge_strength(matrix: Tensor, counts: Sequence[int]) -> Tensor:
    """``lambda = sum_k n_k <A>_kk / (sum_live n_k m)`` ``[*]`` for ``matrix [*, N, N]`` (module docstring;
    ``m = n^T <A> n`` samples with some pdf > 0, live: techniques with ``<A>_kk > 0``)."""
    counts_vector = counts_tensor(counts, matrix)
    diagonal = matrix.diagonal(dim1=-2, dim2=-1)
    samples = (matrix * (counts_vector[:, None] * counts_vector)).sum((-2, -1))
    live_counts = ((diagonal > 0) * counts_vector).sum(-1)
    return (diagonal * counts_vector).sum(-1) / (live_counts.clamp(min=1.0) * samples.clamp(min=1.0))


def with_ridge(matrix: Tensor, ridge: Tensor, counts: Sequence[int]) -> Tensor:
    """``matrix + ridge diag(1/n_k)`` (penalty ``ridge sum_k alpha_k^2 / n_k``: for counts 1 ``mean(diag <A>) / m``
    times ``|alpha|^2``; unchanged when a technique is split into duplicates or one with pdf 0 everywhere
    is added)."""
    regularized = matrix.clone()
    regularized.diagonal(dim1=-2, dim2=-1).add_(ridge[..., None] / counts_tensor(counts, matrix))
    return regularized


def ridge_regularized(matrix: Tensor, counts: Sequence[int]) -> Tensor:
    """The safe rule's ridge system ``matrix + ridge_strength(matrix) diag(1/n_k)`` for ``matrix [*, N, N]`` (the
    fallback of Progressive, cross-fit and Direct's safeguard)."""
    return with_ridge(matrix, ridge_strength(matrix, counts), counts)


def _decide(sums: FoldSums, iteration: Tensor, counts: Sequence[int], solver_options: dict[str, Any],
            matrix_limit: int | None = None, full_matrix: Tensor | None = None) -> Tensor:
    """Per channel: does the plain solve beat balance out of sample (two-fold cross-fit, module docstring),
    with fold solves that keep as many dimensions as the full solve, or a full solve without weak pivots
    (LDL pivots whatever the method)? Fold sums ``[*, D, 2, ...]`` at decision iterations ``iteration [D]`` (all >= 2) -> ``[*, D, C]`` bool. matrix_limit: (uncorrelated) only
    iterations ``< matrix_limit`` have a paired matrix iteration. full_matrix ``[*, D, N, N]``: the matrix of
    the full solve at those updates (None: the sum of the folds'; uncorrelated: with the update's own pair)."""
    fold_iterations = torch.stack([(iteration + 1) // 2, iteration // 2], -1).to(sums.matrix.dtype)  # [D, 2]
    contributions = sums.contributions
    if matrix_limit is not None:  # solve(<A>/count_A, <b>/count_b) per fold: scale the small b
        paired = torch.clamp(iteration, max=matrix_limit)
        matrix_folds = torch.stack([(paired + 1) // 2, paired // 2], -1).to(sums.matrix.dtype)
        contributions = contributions * (matrix_folds / fold_iterations)[..., None, None]
    alpha_folds = solve_alpha(sums.matrix, contributions, **solver_options)  # [*, D, 2, N, C]
    beats_balance = _cross_fitted_excess(alpha_folds, sums, fold_iterations, counts) < 0  # [*, D, C]
    # the cross-validation tested only the directions the fold solves kept: the full solve must keep no more
    rank_options = {key: solver_options[key] for key in ("method", "rcond", "regularization") if key in solver_options}
    fold_dimensions = kept_dimensions(sums.matrix, **rank_options)  # [*, D, 2]
    full_matrix = sums.matrix.sum(-3) if full_matrix is None else full_matrix
    full_dimensions = kept_dimensions(full_matrix, **rank_options)  # [*, D]
    # an untested direction matters only if the full solve keeps a weak pivot: d_k <= lambda / (n_k m^2), the
    # ridge's diagonal over m^2 (m samples; for counts 1 about d_k / A_kk <= 1 / m^3; module docstring)
    counts_vector = counts_tensor(counts, full_matrix)
    samples = (full_matrix * (counts_vector[:, None] * counts_vector)).sum((-2, -1)).clamp(min=1.0)
    floor = (ridge_strength(full_matrix, counts) / samples**2)[..., None] / counts_vector  # [*, D, N]
    weak_options = {key: rank_options[key] for key in ("rcond", "regularization") if key in rank_options}
    weak = has_weak_pivot(full_matrix, floor, **weak_options)  # [*, D]
    tested = (fold_dimensions >= full_dimensions[..., None]).all(-1) | ~weak
    return beats_balance & tested[..., None]


def _update_alpha(matrix: Tensor, contributions: Tensor, plain: Tensor, counts: Sequence[int],
                  solver_options: dict[str, Any]) -> Tensor:
    """alpha at updates from the full sums ``matrix [*, U, N, N]``, ``contributions [*, U, N, C]``: per
    channel the plain solve where ``plain [*, U, C]``, else the ridge solve. ``-> [*, U, N, C]``."""
    ridge = ridge_strength(matrix, counts)
    if contributions.shape[-1] == 1:  # one channel: one system per update, ridge 0 for the plain solve
        chosen = torch.where(plain[..., 0], torch.zeros_like(ridge), ridge)
        return solve_alpha(with_ridge(matrix, chosen, counts), contributions, **solver_options)
    systems = torch.stack([matrix, with_ridge(matrix, ridge, counts)], -3)  # [*, U, 2, N, N]
    both = solve_alpha(systems, contributions[..., None, :, :].expand(*contributions.shape[:-2], 2, *contributions.shape[-2:]),
                       **solver_options)  # [*, U, 2, N, C]
    return torch.where(plain[..., None, :], both[..., 0, :, :], both[..., 1, :, :])


def _lag_two_cumsum(values: Tensor) -> Tensor:
    """``out[..., 2j + q, :, :] = sum_{j' <= j} values[..., 2j' + q, :, :]`` over dim -3 (padded to an even
    length): for each parity of the position, the running sum up to each position."""
    if values.shape[-3] % 2:
        values = torch.cat([values, torch.zeros_like(values[..., :1, :, :])], -3)
    paired = values.unflatten(-3, (values.shape[-3] // 2, 2))
    return paired.cumsum(-4).flatten(-4, -3)


def _parity_totals(values: Tensor) -> Tensor:
    """Sums over the even and the odd positions of dim -3: ``[*, k, a, b] -> [*, 2, a, b]``."""
    if values.shape[-3] % 2:
        values = torch.cat([values, torch.zeros_like(values[..., :1, :, :])], -3)
    return values.unflatten(-3, (values.shape[-3] // 2, 2)).sum(-4)


def _before(running: Tensor, parity: int, at: Tensor) -> Tensor:
    """From a lag-two running sum ``[*, k, a, b]``: the sum over the positions of ``parity`` before each
    position in ``at [P]``: ``[*, P, a, b]``."""
    done = torch.div(at - parity + 1, 2, rounding_mode="floor")  # such positions before p
    gathered = running.index_select(-3, (2 * (done - 1) + parity).clamp(min=0))
    if bool((done <= 0).any()):
        gathered = torch.where((done <= 0)[:, None, None], 0.0, gathered)
    return gathered


def progressive_chunk(
    f: Tensor,
    pdf: Tensor,
    counts: Sequence[int],
    *,
    start: int,
    update_step: int,
    sums_before: Tensor,
    alpha_before: Tensor,
    plain_before: Tensor,
    solver_options: dict[str, Any],
    paired_matrix: Tensor | None = None,
    matrix_limit: int | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Alg. 1 with the safe solve over a chunk of k iterations starting at global iteration ``start``.

    ``f [*, k, M, C]``, ``pdf [*, k, M, N]``; state before the chunk: ``sums_before [*, 2, D]`` (fold sums
    packed by :class:`FoldLayout`), ``alpha_before [*, N, C]``, ``plain_before [*, C]`` (the last decision).
    Returns ``(estimates [*, k, C], sums after, alpha after, plain after)``. Vectorized: lag-two
    cumulative sums over the chunk give the folds' sums before every update, one batched solve for all
    the chunk's updates.

    Uncorrelated variant (Sec. 7.4): ``paired_matrix [*, k, N, N]`` holds per iteration j of the chunk
    ``A_j = sum_s W W^T`` of the PAIRED iteration j of an independent sample set (zeros where it has
    none: ``j >= matrix_limit``). alpha at update t then comes from the paired ``A`` of iterations
    ``<= t`` (iteration t's own pair included: independent of iteration t's samples) and ``<b>`` of
    iterations ``< t``; the folds and the decision rule are the same (the excess is evaluated on the
    held-out fold's own samples), so the estimate stays unbiased.
    """
    uncorrelated = paired_matrix is not None
    layout = FoldLayout(pdf.shape[-1], f.shape[-1], uncorrelated)
    if (not uncorrelated and solver_options.get("method", "ldl") == "ldl"
            and numba_kernels.usable(f, pdf, sums_before, alpha_before)):  # same rule, one pass per problem
        return _compiled_chunk(f, pdf, counts, start, update_step, sums_before, alpha_before, plain_before,
                               solver_options)
    fields, scaled_sum_k, balance_k = _chunk_statistics(f, pdf, counts, paired_matrix)  # [*, k, N, N | C]
    before = layout.unpack(sums_before)  # [*, 2, N, N | C]
    chunk = pdf.shape[-3]
    device = pdf.device
    parity = [(fold - start) % 2 for fold in (0, 1)]  # chunk-position parity of each (global-parity) fold
    active = layout.field_count
    sums_after = layout.pack([state + _parity_totals(field)[..., parity, :, :]
                              for state, field in zip(before[:active], fields[:active])])
    updates = [p for p in range(chunk) if start + p >= 1 and (start + p) % update_step == 0]  # chunk positions
    if not updates:
        alpha_per_iteration = alpha_before[..., None, :, :].expand(*alpha_before.shape[:-2], chunk, *alpha_before.shape[-2:])
        estimates = balance_k + torch.einsum("...kic,...ki->...kc", alpha_per_iteration, 1.0 - scaled_sum_k)
        return estimates, sums_after, alpha_before, plain_before
    positions = torch.tensor(updates, dtype=torch.long, device=device)
    running = {index: _lag_two_cumsum(fields[index]) for index in (0, 1)}  # <A>, <b>: needed at every update

    def full_before(index: int, at: Tensor) -> Tensor:
        """Both folds' sum of field ``index`` (0: <A>, 1: <b>) before each position in ``at``: ``[*, P, ...]``."""
        return (before[index].sum(-3, keepdim=True) + _before(running[index], 0, at) + _before(running[index], 1, at))

    matrix, contributions = full_before(0, positions), full_before(1, positions)  # [*, U, N, N | C]
    if uncorrelated:  # the update's own pair joins <A>; solve(<A>/count_A, <b>/count_b): scale the small b
        matrix = matrix + paired_matrix.index_select(-3, positions)
        at = positions + start
        matrix_count = at + 1 if matrix_limit is None else torch.clamp(at + 1, max=matrix_limit)
        contributions = contributions * (matrix_count.to(contributions.dtype) / at.to(contributions.dtype))[:, None, None]
    decisions = decision_iterations([start + p for p in updates], update_step)
    plain_table = plain_before[..., None, :]  # [*, 1 + decisions, C]
    if any(decisions):
        decision_index = torch.tensor([j for j, d in enumerate(decisions) if d], dtype=torch.long, device=device)
        chosen = positions[decision_index]
        running.update({index: _lag_two_cumsum(fields[index]) for index in range(2, active)})
        folds_at = FoldSums(*[  # [*, decisions, 2, N, N | C]
            torch.stack([before[index][..., None, fold, :, :] + _before(running[index], parity[fold], chosen)
                         for fold in (0, 1)], -3)
            for index in range(active)
        ])
        decided = _decide(folds_at, start + chosen, counts, solver_options, matrix_limit,
                          full_matrix=matrix.index_select(-3, decision_index))  # [*, decisions, C]
        plain_table = torch.cat([plain_table, decided], -2)
    which = torch.tensor(decisions, dtype=torch.long, device=device).cumsum(0)  # latest decision per update
    plain = plain_table.index_select(-2, which)  # [*, U, C]
    alpha_updates = _update_alpha(matrix, contributions, plain, counts, solver_options)  # [*, U, N, C]
    alpha_table = torch.cat([alpha_before[..., None, :, :], alpha_updates], dim=-3)
    is_update = torch.zeros(chunk, dtype=torch.long, device=device)
    is_update[positions] = 1
    alpha_per_iteration = alpha_table.index_select(-3, is_update.cumsum(0))  # [*, k, N, C]
    # Eq. (16) per iteration: F^b + alpha . (1 - g)
    estimates = balance_k + torch.einsum("...kic,...ki->...kc", alpha_per_iteration, 1.0 - scaled_sum_k)
    return estimates, sums_after, alpha_table[..., -1, :, :], plain_table[..., -1, :]


def _compiled_chunk(f: Tensor, pdf: Tensor, counts: Sequence[int], start: int, update_step: int,
                    sums_before: Tensor | None, alpha_before: Tensor | None, plain_before: Tensor | None,
                    solver_options: dict[str, Any], averaged: bool = False, checked: bool = False
                    ) -> tuple[Tensor, Tensor | None, Tensor | None, Tensor | None]:
    """:func:`progressive_chunk` (correlated) by the numba kernel: the same updates, decisions and solves. The
    state before all None: from zero state (``start`` 0), and the state after is not returned (None).
    ``averaged``: the mean of the chunk's estimates ``[*, C]`` instead of the estimates; ``checked``: the value
    checks made in the kernel (:func:`mislab.estimators.numba_kernels.progressive_chunk`)."""
    chunk = pdf.shape[-3]
    is_update = [start + p >= 1 and (start + p) % update_step == 0 for p in range(chunk)]
    updates = [p for p in range(chunk) if is_update[p]]
    decisions = dict(zip(updates, decision_iterations([start + p for p in updates], update_step)))
    is_decision = [decisions.get(p, False) for p in range(chunk)]
    rcond = solver_options.get("rcond")
    regularization = solver_options.get("regularization") or 0.0
    if regularization < 0:
        raise ValueError(f"regularization: must be >= 0, got {regularization}")
    check_sums = np.zeros(3) if checked else None
    result = numba_kernels.progressive_chunk(  # on the packed fold sums: no unpacking
        f, pdf, counts, start, is_update, is_decision, sums_before, alpha_before, plain_before,
        default_rcond(pdf.dtype) if rcond is None else rcond, regularization, averaged=averaged, check_sums=check_sums)
    if checked:
        kernel_value_errors(check_sums)
    return result


def progressive_estimates(
    f: Tensor, pdf: Tensor, counts: Sequence[int], *, update_step: int = 1, **solver_options: Any
) -> Tensor:
    """Per-iteration estimates of the Progressive estimator, Alg. 1 with the safe solve: ``[*batch, K, C]``.

    Iteration 0 uses ``alpha = 0`` (balance heuristic); at iterations ``it >= 1`` with
    ``it % update_step == 0``, alpha is re-solved from iterations ``< it`` by the rule of the module
    docstring. The Progressive estimate is the mean over K; the mean of the first k entries is the
    Progressive estimate with k iterations (alpha never looks ahead). ``f [*batch, K, M, C]``.
    """
    batch = tuple(pdf.shape[:-3])
    size, channels = pdf.shape[-1], f.shape[-1]
    if solver_options.get("method", "ldl") == "ldl" and numba_kernels.usable(f, pdf):  # from zero state, none kept
        return _compiled_chunk(f, pdf, counts, 0, update_step, None, None, None, solver_options)[0]
    estimates, _, _, _ = progressive_chunk(
        f, pdf, counts, start=0, update_step=update_step,
        sums_before=pdf.new_zeros(*batch, 2, FoldLayout(size, channels).width),
        alpha_before=pdf.new_zeros(*batch, size, channels),
        plain_before=torch.zeros(*batch, channels, dtype=torch.bool, device=pdf.device), solver_options=solver_options,
    )
    return estimates


def progressive_uncorrelated_estimates(
    f: Tensor, pdf: Tensor, counts: Sequence[int], matrix_pdf: Tensor, *, update_step: int = 1, **solver_options: Any
) -> Tensor:
    """Uncorrelated Progressive estimator (Sec. 7.4) with the safe solve, per-iteration estimates
    ``[*batch, K, C]``.

    At iteration t of ``(f, pdf)``, ``<b>`` comes from iterations ``< t`` of ``(f, pdf)`` (as in Alg. 1)
    and ``<A>`` from the first ``min(t + 1, K2)`` iterations of ``matrix_pdf [*batch, K2, M, N]`` (an
    independent set, consumed in lockstep: iteration j is paired with matrix iteration j). alpha is
    independent of iteration t's samples, so the estimate is unbiased; the early solves are made safe
    by the rule of the module docstring (folds of the paired iterations), as for :func:`progressive_estimates`.
    """
    iterations, matrix_iterations = pdf.shape[-3], matrix_pdf.shape[-3]
    paired = per_iteration_technique_matrix(matrix_pdf[..., :iterations, :, :], counts)  # [*, min(K, K2), N, N]
    if matrix_iterations < iterations:
        paired = torch.cat([paired, paired.new_zeros(*paired.shape[:-3], iterations - matrix_iterations,
                                                     *paired.shape[-2:])], -3)
    batch = tuple(pdf.shape[:-3])
    size, channels = pdf.shape[-1], f.shape[-1]
    estimates, _, _, _ = progressive_chunk(
        f, pdf, counts, start=0, update_step=update_step,
        sums_before=pdf.new_zeros(*batch, 2, FoldLayout(size, channels, uncorrelated=True).width),
        alpha_before=pdf.new_zeros(*batch, size, channels),
        plain_before=torch.zeros(*batch, channels, dtype=torch.bool, device=pdf.device), solver_options=solver_options,
        paired_matrix=paired, matrix_limit=matrix_iterations,
    )
    return estimates


def progressive_estimate(
    f: Tensor, pdf: Tensor, counts: Sequence[int], *, update_step: int = 1, **solver_options: Any
) -> Tensor:
    """Progressive estimator, Alg. 1 (mean of :func:`progressive_estimates` over K): ``[*batch, C]``. Where the
    kernels apply, the kernel averages the estimates itself (veach-mis's per-light outputs: the [*, K, C]
    estimates and their pass were ~5% of the estimator's time)."""
    if solver_options.get("method", "ldl") == "ldl" and numba_kernels.usable(f, pdf):
        return _compiled_chunk(f, pdf, counts, 0, update_step, None, None, None, solver_options, averaged=True)[0]
    return _mean_over_iterations(progressive_estimates(f, pdf, counts, update_step=update_step, **solver_options))


def _mean_over_iterations(estimates: Tensor) -> Tensor:
    """``estimates [*, K, C]`` averaged over K (Alg. 1's mean of the per-iteration estimates); one compiled pass
    where the kernels apply (:func:`~mislab.estimators.numba_kernels.mean_second_last`)."""
    return numba_kernels.mean_second_last(estimates) if numba_kernels.usable(estimates) else estimates.mean(-2)


class ProgressiveMISAccumulator:
    """Streaming Progressive estimator (Alg. 1 with the safe solve) over chunks of iterations, honouring U.

    Keeps per problem the :class:`FoldSums` (``<A>``, ``<b>`` and the iteration statistics of each parity
    fold, packed by :class:`FoldLayout` into ``[*batch, 2, D]``), the current ``alpha [*batch, N, C]``, the running sum of
    per-iteration estimates ``[*batch, C]``, the iteration count ``[*batch]`` and a per-problem
    power-of-two scale of f (1 unless f comes near the dtype's maximum; the f-proportional state is
    kept divided by it, which is exact). The global iteration index of each problem decides folds
    and updates, so any chunking gives the same result as :func:`progressive_estimates` on all
    iterations at once (up to float rounding).

    ``update(f_chunk [*b, k, M(, C)], pdf_chunk [*b, k, M, N], batch_index=None)`` returns the chunk's
    per-iteration estimates; ``estimate()`` -> ``[*batch(, C)]``. For pixel chunks give
    ``batch_shape`` (and ``channels``) at construction and pass ``batch_index`` (indexing the
    leading batch dims); all problems of one chunk must have done the same number of iterations.
    dtype, batch shape and channels are fixed by the construction or the first update; a chunk
    that differs raises ValueError naming the argument.
    """

    def __init__(
        self,
        counts: Sequence[int],
        *,
        update_step: int = 1,
        batch_shape: Sequence[int] | None = None,
        channels: int | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
        validate: bool = True,
        **solver_options: Any,
    ):
        if isinstance(update_step, bool) or not isinstance(update_step, int) or update_step < 1:
            raise ValueError(f"update_step: must be an int >= 1, got {update_step!r}")
        if dtype is not None:
            check_estimator_dtype(dtype, "dtype")
        if channels is not None and (isinstance(channels, bool) or not isinstance(channels, int) or channels < 1):
            raise ValueError(f"channels: must be an int >= 1, got {channels!r}")
        self.counts = check_counts(counts)
        self.update_step = update_step
        self.validate = validate
        self.solver_options = solver_options
        self.has_channels = channels is not None
        self.sums: Tensor | None = None  # [*batch, 2, D], FoldLayout(N, C)
        self.alpha: Tensor | None = None
        self.plain: Tensor | None = None
        self.estimate_sum: Tensor | None = None
        self.iteration_count: Tensor | None = None
        self.f_scale: Tensor | None = None
        if batch_shape is not None:
            self._allocate(tuple(batch_shape), channels or 1, dtype or torch.get_default_dtype(), device)

    def _allocate(self, batch: tuple[int, ...], channels: int, dtype: torch.dtype, device: Any) -> None:
        size = len(self.counts)
        self.layout = FoldLayout(size, channels)
        self.sums = torch.zeros(*batch, 2, self.layout.width, dtype=dtype, device=device)
        self.alpha = torch.zeros(*batch, size, channels, dtype=dtype, device=device)
        self.plain = torch.zeros(*batch, channels, dtype=torch.bool, device=device)  # the last decision
        self.estimate_sum = torch.zeros(*batch, channels, dtype=dtype, device=device)
        self.iteration_count = torch.zeros(batch, dtype=torch.long, device=device)
        self.f_scale = torch.ones(batch, dtype=dtype, device=device)

    @property
    def iterations(self) -> int:
        """Iterations done (all problems must agree; raises otherwise)."""
        if self.iteration_count is None:
            return 0
        low, high = int(self.iteration_count.min()), int(self.iteration_count.max())
        if low != high:
            raise ValueError(f"accumulator: problems have done different numbers of iterations ({low}..{high})")
        return low

    def update(self, f: Tensor, pdf: Tensor, batch_index: Any = None) -> Tensor:
        """Process a chunk of k iterations; returns that chunk's per-iteration estimates ``[*b, k(, C)]``."""
        f_channels, has_channels, _ = check_sample_arrays(f, pdf, self.counts, check_values=self.validate)
        if self.sums is None:
            self.has_channels = has_channels
            self._allocate(tuple(pdf.shape[:-3]), f_channels.shape[-1], pdf.dtype, pdf.device)
        check_chunk_against_state(f_channels, pdf, has_channels, self.has_channels, self.estimate_sum, batch_index)
        if self.validate:
            f_channels = zero_undrawable(f_channels, pdf, self.counts)

        def part(state: Tensor) -> Tensor:
            return state if batch_index is None else state[batch_index]

        counts_done = part(self.iteration_count)  # type: ignore[arg-type]
        start = int(counts_done.min()) if counts_done.numel() else 0
        if counts_done.numel() and int(counts_done.max()) != start:
            raise ValueError("batch_index: the selected problems have done different numbers of iterations")
        # per-problem power-of-two scale of f (exact); the f-proportional state follows it
        old_scale = part(self.f_scale)  # type: ignore[arg-type]
        new_scale = torch.maximum(old_scale, large_value_scale(f_channels))
        sums_before, alpha_before, estimate_before = part(self.sums), part(self.alpha), part(self.estimate_sum)  # type: ignore[arg-type]
        if not bool((new_scale == 1).all()):  # f near the dtype's maximum somewhere: rescale (exact)
            shrink = old_scale / new_scale  # powers of two <= 1
            sums_before = sums_before * torch.where(self.layout.f_proportional(pdf), shrink[..., None, None],
                                                    torch.ones((), dtype=pdf.dtype))
            alpha_before = alpha_before * shrink[..., None, None]
            estimate_before = estimate_before * shrink[..., None]
            f_channels = f_channels / new_scale[..., None, None, None]
        estimates, sums_after, alpha, plain = progressive_chunk(
            f_channels, pdf, self.counts, start=start,
            update_step=self.update_step, sums_before=sums_before, alpha_before=alpha_before,
            plain_before=part(self.plain), solver_options=self.solver_options,
        )
        estimate_sum = estimate_before + estimates.sum(-2)
        if batch_index is None:
            self.sums, self.alpha, self.estimate_sum, self.f_scale = sums_after, alpha, estimate_sum, new_scale
            self.plain = plain
            self.iteration_count = self.iteration_count + pdf.shape[-3]  # type: ignore[operator]
        else:
            self.sums = _put(self.sums, batch_index, sums_after)  # type: ignore[arg-type]
            self.alpha = _put(self.alpha, batch_index, alpha)
            self.plain = _put(self.plain, batch_index, plain)
            self.estimate_sum = _put(self.estimate_sum, batch_index, estimate_sum)
            self.f_scale = _put(self.f_scale, batch_index, new_scale)
            self.iteration_count[batch_index] = start + pdf.shape[-3]  # type: ignore[index]
        estimates = estimates * new_scale[..., None, None]
        return estimates if has_channels else estimates.squeeze(-1)

    def estimate(self) -> Tensor:
        """Progressive estimate so far: mean of the per-iteration Eq. (16) estimates, ``[*batch(, C)]``."""
        if self.estimate_sum is None or not bool((self.iteration_count > 0).all()):  # type: ignore[operator]
            raise ValueError("accumulator: some problems have no iterations yet (call update first)")
        count = self.iteration_count[..., None].to(self.estimate_sum.dtype)  # type: ignore[index]
        value = self.estimate_sum / count * self.f_scale[..., None]  # type: ignore[index]
        return value if self.has_channels else value.squeeze(-1)

    def current_alpha(self) -> Tensor:
        """alpha used by the most recent iteration, ``[*batch, N(, C)]`` (zeros before the first update)."""
        if self.alpha is None:
            raise ValueError("accumulator: no iterations recorded yet (call update first)")
        alpha = self.alpha * self.f_scale[..., None, None]  # type: ignore[index]
        return alpha if self.has_channels else alpha.squeeze(-1)


def _put(state: Tensor, batch_index: Any, value: Tensor) -> Tensor:
    """``state[batch_index] = value`` (on a copy when autograd is involved)."""
    if state.requires_grad or value.requires_grad:
        state = state.clone()
    state[batch_index] = value
    return state


class ProgressiveUncorrelatedAccumulator:
    """Streaming uncorrelated Progressive estimator (Sec. 7.4, the safe solve) with the iterations split by
    their GLOBAL index -- even iterations -> the independent set for ``<A>``, odd iterations -> ``<b>``
    and the estimate -- exactly as :func:`mislab.estimators.estimate` without ``matrix_pdf``, for any
    split of the stream into blocks (a block may start or end in the middle of an even/odd pair).

    State per problem: the :class:`FoldSums` of the pairs (``[*batch, 2, D]``), alpha ``[*batch, N, C]``,
    the last decision ``[*batch, C]``, the running sum of estimates ``[*batch, C]``, the power-of-two
    scale of f and, between blocks, the ``<A>`` term of an even iteration whose odd partner has not come
    yet ``[*batch, N, N]``: ``O(N^2 + N C)``, independent of K. Whole-batch updates only.
    ``update(f [*batch, k, M(, C)], pdf [*batch, k, M, N])``; ``estimate() -> [*batch(, C)]`` (needs K >= 2).
    """

    def __init__(self, counts: Sequence[int], *, update_step: int = 1, validate: bool = True, **solver_options: Any):
        if isinstance(update_step, bool) or not isinstance(update_step, int) or update_step < 1:
            raise ValueError(f"update_step: must be an int >= 1, got {update_step!r}")
        self.counts = check_counts(counts)
        self.update_step = update_step
        self.validate = validate
        self.solver_options = solver_options
        self.iterations = 0          # global iterations seen
        self.pairs = 0               # odd (estimating) iterations seen
        self.has_channels = True
        self.sums: Tensor | None = None
        self.alpha: Tensor | None = None
        self.plain: Tensor | None = None
        self.estimate_sum: Tensor | None = None
        self.f_scale: Tensor | None = None
        self.pending_matrix: Tensor | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        f_channels, has_channels, _ = check_sample_arrays(f, pdf, self.counts, check_values=self.validate)
        batch, size, channels = tuple(pdf.shape[:-3]), pdf.shape[-1], f_channels.shape[-1]
        if self.sums is None:
            self.has_channels = has_channels
            self.layout = FoldLayout(size, channels, uncorrelated=True)
            self.sums = pdf.new_zeros(*batch, 2, self.layout.width)
            self.alpha = pdf.new_zeros(*batch, size, channels)
            self.plain = torch.zeros(*batch, channels, dtype=torch.bool, device=pdf.device)
            self.estimate_sum = pdf.new_zeros(*batch, channels)
            self.f_scale = pdf.new_ones(batch)
        check_chunk_against_state(f_channels, pdf, has_channels, self.has_channels, self.estimate_sum, None)
        if self.validate:
            f_channels = zero_undrawable(f_channels, pdf, self.counts)
        first_even = self.iterations % 2  # chunk position of the first even global iteration
        even, odd = slice(first_even, None, 2), slice(1 - first_even, None, 2)
        matrix_k = per_iteration_technique_matrix(pdf[..., even, :, :], self.counts)  # [*, k_even, N, N]
        if self.pending_matrix is not None:
            matrix_k = torch.cat([self.pending_matrix[..., None, :, :], matrix_k], -3)
        f_main, pdf_main = f_channels[..., odd, :, :], pdf[..., odd, :, :]
        pairs = pdf_main.shape[-3]
        self.pending_matrix = matrix_k[..., pairs, :, :] if matrix_k.shape[-3] > pairs else None
        self.iterations += pdf.shape[-3]
        if pairs == 0:
            return
        # per-problem power-of-two scale of f (exact); the f-proportional state follows it
        new_scale = torch.maximum(self.f_scale, large_value_scale(f_main))
        if not bool((new_scale == self.f_scale).all()):
            shrink = self.f_scale / new_scale
            self.sums = self.sums * torch.where(self.layout.f_proportional(pdf), shrink[..., None, None],
                                                torch.ones((), dtype=pdf.dtype))
            self.alpha = self.alpha * shrink[..., None, None]
            self.estimate_sum = self.estimate_sum * shrink[..., None]
            self.f_scale = new_scale
        estimates, self.sums, self.alpha, self.plain = progressive_chunk(
            f_main / self.f_scale[..., None, None, None], pdf_main, self.counts, start=self.pairs,
            update_step=self.update_step, sums_before=self.sums, alpha_before=self.alpha, plain_before=self.plain,
            solver_options=self.solver_options, paired_matrix=matrix_k[..., :pairs, :, :],
        )
        self.estimate_sum = self.estimate_sum + estimates.sum(-2)
        self.pairs += pairs

    def estimate(self) -> Tensor:
        """Mean of the per-iteration Eq. (16) estimates of the odd iterations: ``[*batch(, C)]``."""
        if self.pairs == 0:
            raise ValueError(f"accumulator: the uncorrelated Progressive estimator needs K >= 2 iterations (even -> "
                             f"<A>, odd -> <b>), got {self.iterations}")
        value = self.estimate_sum / self.pairs * self.f_scale[..., None]  # type: ignore[operator, index]
        return value if self.has_channels else value.squeeze(-1)


# --------------------------------------------------------------------------------------------
# registry entries (mislab.estimators.registry): progressive, progressive-uncorrelated
# --------------------------------------------------------------------------------------------

class _UpdateStep(Options):
    update_step: Index = Field(1, ge=1, description="U of Alg. 1: alpha is re-solved at iterations t >= 1 with "
                                                    "t % U == 0")


class ProgressiveOptions(SolverOptions, _UpdateStep):
    """``update_step`` and the solver options (in that order)."""


class _ProgressiveCombiner:
    """Alg. 1 over a stream of blocks (:class:`ProgressiveMISAccumulator` or the uncorrelated accumulator)."""

    def __init__(self, accumulator: Any):
        self.accumulator = accumulator

    def update(self, f: Tensor, pdf: Tensor) -> None:
        self.accumulator.update(f, pdf)

    def result(self) -> Tensor:
        return self.accumulator.estimate()

    def alpha(self) -> Tensor | None:
        return None  # alpha changes over the iterations: no one set of weights


def _progressive(options: ProgressiveOptions, samples: Samples) -> Tensor:
    solver_options = options.solver_options()
    if not samples.values_checked:  # checks_values: in the kernel's pass where it adds the sums per iteration
        if (solver_options.get("method", "ldl") == "ldl" and numba_kernels.usable(samples.f, samples.pdf)
                and samples.techniques < numba_kernels.FOLD_GRAM_FROM):
            return _compiled_chunk(samples.f, samples.pdf, samples.counts, 0, options.update_step, None, None, None,
                                   solver_options, averaged=True, checked=True)[0]
        samples = checked_values(samples)
    return progressive_estimate(samples.f, samples.pdf, samples.counts, update_step=options.update_step,
                                **solver_options)


def _progressive_combiner(spec: Any, context: WeightingContext) -> _ProgressiveCombiner:
    counts = context.counts or (1,) * context.techniques
    return _ProgressiveCombiner(ProgressiveMISAccumulator(counts, update_step=spec.options.update_step,
                                                          **spec.options.solver_options()))


def _progressive_uncorrelated(options: ProgressiveOptions, samples: Samples) -> Tensor:
    if samples.matrix_pdf is not None:
        f, pdf, matrix_pdf = samples.f, samples.pdf, samples.matrix_pdf
    else:  # even iterations -> <A>, odd -> <b> and the estimate
        if samples.iterations < 2:
            raise ValueError(f"pdf: the uncorrelated variants without matrix_pdf split the iterations (even -> <A>, "
                             f"odd -> <b>) and need K >= 2, got K = {samples.iterations}")
        f, pdf, matrix_pdf = samples.f[..., 1::2, :, :], samples.pdf[..., 1::2, :, :], samples.pdf[..., 0::2, :, :]
    return progressive_uncorrelated_estimates(f, pdf, samples.counts, matrix_pdf, update_step=options.update_step,
                                              **options.solver_options()).mean(-2)


def _progressive_uncorrelated_combiner(spec: Any, context: WeightingContext) -> _ProgressiveCombiner:
    counts = context.counts or (1,) * context.techniques
    return _ProgressiveCombiner(ProgressiveUncorrelatedAccumulator(counts, update_step=spec.options.update_step,
                                                                   **spec.options.solver_options()))


def _optimal_variance(options: Any, problem: Any) -> float:
    return problem.optimal_variance()


WEIGHTINGS.register(WeightingMethod(
    name="progressive", options=ProgressiveOptions,
    summary="Alg. 1: alpha re-solved every U iterations from the previous ones (safe early solves); unbiased",
    examples=({}, {"update_step": 2}, {"update_step": 3, "solver": "pinv"}),
    estimate=_progressive, combiner=_progressive_combiner, asymptotic_variance=_optimal_variance,
    checks_values=True, optimal=True, estimates_alpha=True,
))
WEIGHTINGS.register(WeightingMethod(
    name="progressive-uncorrelated", options=ProgressiveOptions,
    summary="Sec. 7.4: Alg. 1 with <A> from an independent set (matrix_pdf, else the even iterations); unbiased",
    examples=({}, {"update_step": 2}),
    estimate=_progressive_uncorrelated, combiner=_progressive_uncorrelated_combiner,
    asymptotic_variance=_optimal_variance, optimal=True, estimates_alpha=True, independent_matrix=True,
    min_iterations=2,
))
