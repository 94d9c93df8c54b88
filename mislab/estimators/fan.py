"""Fan et al. 2006 / Owen & Zhou 2000 regression estimator, computed in batches (paper Sec. 7.5, 8.4).

Owen & Zhou regress ``Y = f / p_c`` on the control variates ``X_k = p_k / p_c - 1`` (mean 0; ``p_c =
sum_k (n_k/M) p_k``) with an intercept; the estimate is the intercept ``beta_0``. Because
``sum_k c_k X_k = 0`` the full design is singular, so one regressor ``X_skip`` is dropped (the
*truncated* system: row/column ``skip`` of the covariance system ``Sigma gamma = sigma`` of Eq. 15/20
is removed). Fan et al. do this on fixed-size batches of samples and average the per-batch
intercepts -- hence the estimator is not consistent -- and add a ridge regularization.

Implementation in terms of Eq. 21-22. Per batch (``L = batch_size`` samples = ``L/M`` iterations),
``Y_s = M f S`` and ``p_k/p_c = M W_k``, so the least-squares objective
``(1/L) sum_s (Y_s - beta_0 - sum_{k != skip} beta_k X_k)^2 + lambda sum_k beta_k^2`` equals, with
the batch means ``<A>, <b>`` and the reparametrization ``alpha = T theta``, ``theta = (beta_0,
beta_{k != skip})``, ``alpha_k = (beta_0 - sum beta) c_k + beta_k``:

    (T^T <A> T + (lambda / M) P) theta = T^T <b>,      P = diag(0, 1, ..., 1),

and ``beta_0 = sum(alpha)``. ``T`` is invertible, so with ``lambda = 0`` the batch estimate is
exactly the Direct estimate (Alg. 2) of that batch, for any skipped technique -- the paper's
statement in Sec. 8.4. (Simply deleting row/column ``skip`` of ``<A>`` would be wrong: it drops the
intercept.) Samples with all pdfs 0 have ``Y = 0`` and ``p/p_c := 0`` and do not enter the fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from .accumulate import _sums
from .solve import solve_alpha


def default_batch_size(counts: Sequence[int]) -> int:
    """8 samples (the paper's setting, Sec. 8.4), rounded up to a multiple of ``M = sum(counts)``."""
    total = sum(counts)
    return total * -(-8 // total)


def regression_basis(counts: Sequence[int], skip: int, *, dtype: torch.dtype, device: Any = None) -> Tensor:
    """``T [N, N]`` with ``alpha = T theta``, ``theta = (beta_0, beta_k for k != skip in order)``.

    Column 0 is ``c = n / M`` (the intercept, since ``sum_k c_k p_k / p_c = 1``); column m >= 1 is
    ``e_{r_m} - c`` for the m-th kept regressor ``r_m``. Columns sum to (1, 0, ..., 0), so
    ``sum(alpha) = beta_0``.
    """
    size = len(counts)
    mixture = torch.tensor(list(counts), dtype=dtype, device=device) / sum(counts)
    kept = [k for k in range(size) if k != skip]
    basis = torch.zeros(size, size, dtype=dtype, device=device)
    basis[:, 0] = mixture
    for column, regressor in enumerate(kept, start=1):
        basis[:, column] = -mixture
        basis[regressor, column] += 1.0
    return basis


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
            :func:`default_batch_size` (8 samples).
        regularization: ridge ``lambda >= 0`` on the control-variate coefficients (Fan et al.'s
            regularization; shrinks towards the balance heuristic).
        return_batches: also return the per-batch estimates ``[*batch, K*M/batch_size, C]``.

    Returns:
        ``[*batch, C]``: the mean of the per-batch intercepts.
    """
    size = pdf.shape[-1]
    total = sum(counts)
    skip = size - 1 if skip is None else skip
    batch_size = default_batch_size(counts) if batch_size is None else batch_size
    iterations = pdf.shape[-3]
    per_batch = batch_size // total
    batches = iterations // per_batch
    batch_shape = pdf.shape[:-3]
    f_batched = f.reshape(*batch_shape, batches, per_batch, *f.shape[-2:])
    pdf_batched = pdf.reshape(*batch_shape, batches, per_batch, *pdf.shape[-2:])
    matrix, contributions, _, _ = _sums(f_batched, pdf_batched, counts)
    matrix, contributions = matrix / per_batch, contributions / per_batch  # batch means <A>, <b>
    basis = regression_basis(counts, skip, dtype=pdf.dtype, device=pdf.device)
    system = basis.T @ matrix @ basis  # [*, batches, N, N]
    right = basis.T @ contributions  # [*, batches, N, C]
    if regularization > 0:
        penalty = torch.ones(size, dtype=pdf.dtype, device=pdf.device)
        penalty[0] = 0.0
        system = system + torch.diag(penalty * (regularization / total))
    theta = solve_alpha(system, right, **solver_options)
    per_batch_estimates = theta[..., 0, :]  # beta_0 = sum(alpha), [*, batches, C]
    estimate = per_batch_estimates.mean(-2)
    return (estimate, per_batch_estimates) if return_batches else estimate
