"""Fan et al. 2006 / Owen & Zhou 2000 regression estimator, computed in batches (paper Sec. 7.5, 8.4).

Owen & Zhou regress ``Y = f / p_c`` on the control variates ``X_k = p_k / p_c - 1`` (mean 0; ``p_c =
sum_k (n_k/M) p_k``) with an intercept; the estimate is the intercept ``beta_0``. Because
``sum_k c_k X_k = 0`` the full design is singular, so one regressor ``X_skip`` is dropped (the
*truncated* system: row/column ``skip`` of the covariance system ``Sigma gamma = sigma`` of Eq. 15/20
is removed). Fan et al. do this on fixed-size batches of samples and average the per-batch
intercepts -- hence the estimator is not consistent -- and add a ridge regularization.

Implementation in terms of Eq. 21-22. Per batch (``L = batch_size`` samples = ``L/M`` iterations),
``Y_s = M f S`` and ``p_k/p_c = M W_k``. The regression function
``beta_0 + sum_{k != skip} beta_k X_k`` equals ``sum_k alpha_k p_k / p_c`` with
``alpha_skip = c_skip (beta_0 - sum beta)``, ``alpha_k = beta_k + c_k (beta_0 - sum beta)``, an invertible
change of variables with ``beta_0 = sum(alpha)`` and ``beta_k = alpha_k - (n_k / n_skip) alpha_skip``.
The objective ``(1/L) sum_s (Y_s - beta_0 - sum_{k != skip} beta_k X_k)^2 + lambda sum_k beta_k^2``
is therefore ``M (alpha^T <A> alpha - 2 alpha^T <b>) + lambda |D alpha|^2 + const`` with the batch means
``<A>, <b>`` and ``D = rows k != skip of (I - (n / n_skip) e_skip^T)``, minimized by

    (<A> + (lambda / M) D^T D) alpha = <b>,      estimate = beta_0 = sum(alpha).

With ``lambda = 0`` the batch estimate is exactly the Direct estimate (Alg. 2) of that batch, for
any skipped technique -- the paper's statement in Sec. 8.4 -- and degenerate inputs (e.g. a technique
with pdf 0 everywhere) get the same treatment as in Direct. ``skip`` matters only through the
regularization, as in the paper. (Deleting row/column ``skip`` of ``<A>`` itself would be wrong: it
drops the intercept.) Samples with all pdfs 0 have ``Y = 0``, ``p / p_c := 0`` and do not enter the fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from pydantic import Field
from torch import Tensor

from mislab.registry import Options

from .accumulate import total_sums
from .registry import (WEIGHTINGS, BlockMeanCombiner, Index, Real, Samples, SolverChoice, WeightingContext,
                       WeightingMethod)
from .solve import solve_alpha


def default_batch_size(counts: Sequence[int], iterations: int | None = None) -> int:
    """The paper's 8 samples per batch (Sec. 8.4) adapted to whole iterations: the smallest number of
    iterations d dividing K with ``d * M >= 8`` (all K iterations if none), times ``M = sum(counts)``.
    Without ``iterations``: 8 rounded up to a multiple of M."""
    total = sum(counts)
    per_batch = -(-8 // total)
    if iterations is None:
        return total * per_batch
    divisors = [d for d in range(per_batch, iterations + 1) if iterations % d == 0]
    return total * (divisors[0] if divisors else iterations)


def ridge_matrix(counts: Sequence[int], skip: int, *, dtype: torch.dtype, device: Any = None) -> Tensor:
    """``D^T D`` ``[N, N]`` for the penalty ``sum_{k != skip} beta_k^2``, ``beta_k = alpha_k - (n_k/n_skip) alpha_skip``."""
    size = len(counts)
    ratios = torch.tensor(list(counts), dtype=dtype, device=device) / counts[skip]
    difference = torch.eye(size, dtype=dtype, device=device)
    difference[:, skip] -= ratios  # row k: e_k - (n_k / n_skip) e_skip (row skip becomes 0)
    difference = difference[[k for k in range(size) if k != skip]]
    return difference.T @ difference


def fan2006_estimate(
    f: Tensor,
    pdf: Tensor,
    counts: Sequence[int],
    *,
    skip: int | None = None,
    batch_size: int | None = None,
    regularization: float = 0.0,
    return_batches: bool = False,
    **solver_options: Any,
) -> Tensor:
    """Batched Owen-Zhou / Fan et al. 2006 regression estimate (see module docstring).

    Args:
        f: ``[*batch, K, M, C]``; pdf: ``[*batch, K, M, N]``; counts: ``n_1..n_N``.
        skip: index of the dropped regressor (technique), default the last one.
        batch_size: samples per regression batch, a multiple of M dividing ``K * M``; default
            :func:`default_batch_size` (8 samples, adapted to whole iterations dividing K).
        regularization: ridge ``lambda >= 0`` on the control-variate coefficients (Fan et al.'s
            regularization; shrinks towards the balance heuristic).
        return_batches: also return the per-batch estimates ``[*batch, K*M/batch_size, C]``.

    Returns:
        ``[*batch, C]``: the mean of the per-batch intercepts.
    """
    size = pdf.shape[-1]
    total = sum(counts)
    skip = size - 1 if skip is None else skip
    batch_size = default_batch_size(counts, pdf.shape[-3]) if batch_size is None else batch_size
    iterations = pdf.shape[-3]
    per_batch = batch_size // total
    batches = iterations // per_batch
    batch_shape = pdf.shape[:-3]
    f_batched = f.reshape(*batch_shape, batches, per_batch, *f.shape[-2:])
    pdf_batched = pdf.reshape(*batch_shape, batches, per_batch, *pdf.shape[-2:])
    matrix, contributions, _, _ = total_sums(f_batched, pdf_batched, counts, with_vectors=False)
    matrix, contributions = matrix / per_batch, contributions / per_batch  # batch means <A>, <b>
    if regularization > 0:
        penalty = ridge_matrix(counts, skip, dtype=pdf.dtype, device=pdf.device)
        matrix = matrix + (regularization / total) * penalty
    alpha = solve_alpha(matrix, contributions, **solver_options)  # [*, batches, N, C]
    per_batch_estimates = alpha.sum(-2)  # beta_0 = sum(alpha), [*, batches, C]
    estimate = per_batch_estimates.mean(-2)
    return (estimate, per_batch_estimates) if return_batches else estimate


# --------------------------------------------------------------------------------------------
# registry entry (mislab.estimators.registry): fan2006
# --------------------------------------------------------------------------------------------

class _Fan2006Fields(Options):
    skip: Index | None = Field(None, ge=0, description="the dropped regressor (technique index < N); null: the last "
                                                       "technique, N - 1 (matters only with regularization > 0)")
    batch_size: Index | None = Field(None, ge=1, description="samples per regression batch, a multiple of M = "
                                                             "sum(counts) dividing K M; null: 8 samples adapted to "
                                                             "whole iterations dividing K (default_batch_size)")
    regularization: Real = Field(0.0, ge=0, description="Fan et al.'s ridge lambda on the control coefficients "
                                                        "(shrinks toward balance; 0: each batch is exactly Direct)")


class Fan2006Options(SolverChoice, _Fan2006Fields):
    """``skip``, ``batch_size``, ``regularization``, then the solve's ``solver`` and ``rcond``."""


def _batch_size(options: Fan2006Options, counts: Sequence[int], iterations: int | None) -> int:
    return options.batch_size if options.batch_size is not None else default_batch_size(counts, iterations)


def _check_fan(options: Fan2006Options, context: WeightingContext) -> None:
    if options.skip is not None and options.skip >= context.techniques:
        raise ValueError(f"skip: {options.skip} is not a technique index (there are {context.techniques} techniques)")
    if options.batch_size is None or context.counts is None:
        return
    total = sum(context.counts)
    if options.batch_size % total:
        raise ValueError(f"batch_size: {options.batch_size} is not a multiple of M = sum(counts) = {total} (the "
                         f"samples per iteration)")
    if context.iterations is not None and (context.iterations * total) % options.batch_size:
        raise ValueError(f"batch_size: K = {context.iterations} is not a multiple of the fan2006 batch "
                         f"({options.batch_size // total} iterations)")


def _fan_multiple(options: Fan2006Options, counts: Sequence[int], iterations: int | None) -> int:
    return max(1, _batch_size(options, counts, iterations) // sum(counts))


def _fan(options: Fan2006Options, samples: Samples) -> Tensor:
    return fan2006_estimate(samples.f, samples.pdf, samples.counts, skip=options.skip,
                            batch_size=_batch_size(options, samples.counts, samples.iterations),
                            regularization=options.regularization, method=options.solver, rcond=options.rcond)


def _fan_combiner(spec: Any, context: WeightingContext) -> BlockMeanCombiner:
    """Blocks of whole batches; a default batch size is fixed from the stream's K (the same as the
    one-shot estimate over all K iterations)."""
    counts = context.counts or (1,) * context.techniques
    size = _batch_size(spec.options, counts, context.iterations)
    fixed = type(spec)(spec.entry, spec.options.model_copy(update={"batch_size": size}), spec.key)
    return BlockMeanCombiner(fixed, counts, max(1, size // sum(counts)))


WEIGHTINGS.register(WeightingMethod(
    name="fan2006", options=Fan2006Options,
    summary="Sec. 7.5 / 8.4: Owen-Zhou regression per batch of samples, batch intercepts averaged (not consistent)",
    examples=({}, {"batch_size": 8}, {"skip": 0, "regularization": 0.5}),
    estimate=_fan, combiner=_fan_combiner, check=_check_fan, iteration_multiple=_fan_multiple,
    optimal=True, unbiased=False, consistent=False, estimates_alpha=True,
))
