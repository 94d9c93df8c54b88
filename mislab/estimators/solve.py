"""Robust batched solve of the optimal-MIS system ``A alpha = b`` (Eq. 12), Sec. 7.2.

The estimated technique matrix ``<A>`` is symmetric positive semi-definite (a sum of ``W W^T``,
Eq. 21) and can be singular or nearly so: a duplicated technique, a technique that is a convex
combination of others (Appendix C), a technique whose pdf is 0 everywhere, or too few samples
(K = 1). The answer must still be finite and ``sum(alpha)`` well defined.

Two solvers, both batched over any leading dims, both differentiable:

``method="ldl"`` (default; fast, a loop over the N <= ~16 columns, vectorized over the batch)
    Symmetric Gaussian elimination ``A = L D L^T`` without pivoting, in technique order. A pivot
    ``d_j <= rcond * A_jj`` means technique j is (numerically) in the span of techniques ``< j``
    (or has ``A_jj = 0``); it is *dropped*: ``alpha_j = 0`` and column j eliminates nothing.
    The result solves the system restricted to the kept techniques exactly, so for a consistent
    system it is *a* solution of ``A alpha = b``. Any two solutions differ by a null vector of
    ``A``; for the singular cases above those null vectors sum to zero (Appendix C: a technique
    that is a convex combination ``p_i = sum c_j p_j``, ``sum c_j = 1``, gives the null vector
    ``e_i - c``), so ``sum(alpha)`` -- the Direct estimate -- is the same as for any other solution.
    A technique with pdf 0 everywhere has the null vector ``e_i`` (which does not sum to zero), but
    then ``b_i = 0`` too and both solvers return ``alpha_i = 0``: the technique is ignored.
    Gradients are those of this piecewise-smooth function (finite: dropped pivots contribute 0).
    For N >= 6 a batched LAPACK Cholesky runs first; problems whose Cholesky pivots ``R_jj^2``
    (= the LDL pivots) all pass the test use it -- the same solution -- and only the others go
    through the column loop (2-3x faster at N = 16).

``method="pinv"``
    Minimum-norm least-squares ``alpha = A^+ b`` from ``torch.linalg.eigh``, eigenvalues below
    ``rcond * max|eigenvalue|`` treated as 0. The backward pass is written from the pseudo-inverse
    itself (Golub & Pereyra's formula for the derivative of ``A^+``), not by differentiating
    eigh, so it stays finite when eigenvalues repeat (eigh's backward divides by eigenvalue gaps).
    About 10x slower than "ldl" for small N on CPU.

``regularization = lambda >= 0`` adds ``lambda * mean(diag A) * I`` (Tikhonov / ridge, relative to
the matrix scale) before solving; 0 by default.

``rcond`` default: ``1000 * eps`` of the dtype (2.2e-13 for float64, 1.2e-4 for float32).
"""

from __future__ import annotations

import torch
from torch import Tensor

from . import numba_kernels

SOLVERS = ("ldl", "pinv")


def default_rcond(dtype: torch.dtype) -> float:
    """Relative pivot / eigenvalue cutoff used when ``rcond`` is None: ``1000 * eps(dtype)``."""
    return 1000.0 * torch.finfo(dtype).eps


def solve_alpha(
    technique_matrix: Tensor,
    contributions: Tensor,
    *,
    method: str = "ldl",
    rcond: float | None = None,
    regularization: float = 0.0,
) -> Tensor:
    """Solve ``A alpha = b`` (Eq. 12) robustly for a batch of small symmetric PSD systems.

    Args:
        technique_matrix: ``A``, ``[*batch, N, N]`` symmetric (only its symmetric part is used).
        contributions: ``b``, ``[*batch, N]`` or ``[*batch, N, C]`` (one column per channel; A shared).
        method: ``"ldl"`` (default, pivot-dropping LDL^T) or ``"pinv"`` (minimum-norm, eigh based).
        rcond: relative cutoff (see module docstring); ``None`` -> ``1000 * eps``.
        regularization: ridge ``lambda >= 0``; solves ``(A + lambda * mean(diag A) I) alpha = b``.

    Returns:
        ``alpha`` with the shape of ``contributions``. Finite for every finite input; all-zero ``A``
        gives ``alpha = 0``.
    """
    if method not in SOLVERS:
        raise ValueError(f"solver: unknown method {method!r}; choose one of {SOLVERS}")
    if technique_matrix.dim() < 2 or technique_matrix.shape[-1] != technique_matrix.shape[-2]:
        raise ValueError(f"technique_matrix: expected [*batch, N, N], got {tuple(technique_matrix.shape)}")
    size = technique_matrix.shape[-1]
    vector = contributions.dim() == technique_matrix.dim() - 1
    columns = contributions.unsqueeze(-1) if vector else contributions
    if columns.shape[-2] != size or columns.dim() != technique_matrix.dim():
        raise ValueError(
            f"contributions: shape {tuple(contributions.shape)} does not match technique_matrix "
            f"{tuple(technique_matrix.shape)} ([*batch, N] or [*batch, N, C])"
        )
    if regularization < 0:
        raise ValueError(f"regularization: must be >= 0, got {regularization}")
    if rcond is None:
        rcond = default_rcond(technique_matrix.dtype)
    # both solvers read only the lower triangle; symmetrizing matters for the gradient w.r.t. A
    if technique_matrix.requires_grad:
        matrix = 0.5 * (technique_matrix + technique_matrix.transpose(-1, -2))
    else:
        matrix = technique_matrix
    if regularization > 0:
        scale = matrix.diagonal(dim1=-2, dim2=-1).mean(-1)
        matrix = matrix + (regularization * scale)[..., None, None] * torch.eye(
            size, dtype=matrix.dtype, device=matrix.device
        )
    batch_shape = torch.broadcast_shapes(matrix.shape[:-2], columns.shape[:-2])
    matrix = matrix.expand(*batch_shape, size, size)
    columns = columns.expand(*batch_shape, *columns.shape[-2:])
    if method == "ldl" and numba_kernels.usable(matrix, columns):  # same elimination, one fused pass per problem
        alpha = numba_kernels.ldl_solve(matrix, columns, rcond)
    elif method == "ldl":
        alpha = _cholesky_then_ldl(matrix, columns, rcond) if size >= _CHOLESKY_MIN_SIZE else _ldl_solve(matrix, columns, rcond)
    else:
        alpha = _PseudoInverseSolve.apply(matrix, columns, rcond)
    return alpha.squeeze(-1) if vector else alpha


def kept_dimensions(
    technique_matrix: Tensor, *, method: str = "ldl", rcond: float | None = None, regularization: float = 0.0
) -> Tensor:
    """How many dimensions :func:`solve_alpha` keeps: ``[*batch]`` integers in ``0..N``.

    ``"ldl"``: the pivots that pass the test ``d_j > rcond * A_jj`` (the others are dropped, module
    docstring) in the same elimination order; ``"pinv"``: the eigenvalues above ``rcond * max|lambda|``.
    alpha lies in a subspace of this dimension (the span of the kept techniques / eigenvectors). Same
    arguments as :func:`solve_alpha` (``regularization`` is added first, as there); no gradient."""
    if method not in SOLVERS:
        raise ValueError(f"solver: unknown method {method!r}; choose one of {SOLVERS}")
    matrix, rcond = _regularized_detached(technique_matrix, rcond, regularization)
    with torch.no_grad():
        if method == "pinv":
            eigenvalues = torch.linalg.eigvalsh(matrix)
            return (eigenvalues.abs() > rcond * eigenvalues.abs().amax(-1, keepdim=True)).sum(-1)
        return (_ldl_pivot_inverses(matrix, rcond)[1] != 0).sum(-1)


def has_weak_pivot(
    technique_matrix: Tensor, floor: Tensor, *, rcond: float | None = None, regularization: float = 0.0
) -> Tensor:
    """Does the LDL elimination of :func:`solve_alpha` (``"ldl"`` order and pivot test, ``regularization``
    added first) keep a pivot ``d_j <= floor_j``? ``technique_matrix [*, N, N]``, ``floor [*, N]`` (same
    measure as the diagonal of the matrix) -> ``[*]`` bool; no gradient. Tested as ``floor_j / d_j >= 1``
    (the compiled Progressive kernel does the same)."""
    matrix, rcond = _regularized_detached(technique_matrix, rcond, regularization)
    with torch.no_grad():
        pivot_inverses = _ldl_pivot_inverses(matrix, rcond)[1]
        return ((pivot_inverses != 0) & (pivot_inverses * floor.detach() >= 1)).any(-1)


def _regularized_detached(technique_matrix: Tensor, rcond: float | None,
                          regularization: float) -> tuple[Tensor, float]:
    """The checked ``[*, N, N]`` matrix, detached, with ``regularization * mean(diag)`` added to its diagonal
    as :func:`solve_alpha` does, and the rcond to use (None: the dtype's default)."""
    if technique_matrix.dim() < 2 or technique_matrix.shape[-1] != technique_matrix.shape[-2]:
        raise ValueError(f"technique_matrix: expected [*batch, N, N], got {tuple(technique_matrix.shape)}")
    if regularization < 0:
        raise ValueError(f"regularization: must be >= 0, got {regularization}")
    matrix = technique_matrix.detach()
    if regularization > 0:
        scale = matrix.diagonal(dim1=-2, dim2=-1).mean(-1)
        matrix = matrix + (regularization * scale)[..., None, None] * torch.eye(matrix.shape[-1], dtype=matrix.dtype,
                                                                              device=matrix.device)
    return matrix, default_rcond(technique_matrix.dtype) if rcond is None else rcond


def _ldl_pivot_inverses(matrix: Tensor, rcond: float) -> tuple[list[Tensor], Tensor]:
    """The elimination of :func:`_ldl_solve`: the columns of L below the diagonal (``[*, N - j - 1]`` each)
    and the pivot inverses ``[*, N]`` (0 for a dropped pivot)."""
    size = matrix.shape[-1]
    diagonal = matrix.diagonal(dim1=-2, dim2=-1)
    schur = matrix  # trailing Schur complement, [*, N - j, N - j] at step j
    lower_columns = []  # L[j+1:, j], [*, N - j - 1]
    pivot_inverses = []  # 1/d_j or 0 for a dropped pivot, [*]
    for j in range(size):
        pivot = schur[..., 0, 0]
        kept = pivot > rcond * diagonal[..., j]
        pivot_inverse = torch.where(kept, 1.0 / torch.where(kept, pivot, torch.ones_like(pivot)), torch.zeros_like(pivot))
        below = schur[..., 1:, 0]
        multipliers = below * pivot_inverse[..., None]
        lower_columns.append(multipliers)
        pivot_inverses.append(pivot_inverse)
        if j + 1 < size:
            schur = schur[..., 1:, 1:] - multipliers[..., :, None] * below[..., None, :]
    return lower_columns, torch.stack(pivot_inverses, dim=-1)


def _ldl_solve(matrix: Tensor, columns: Tensor, rcond: float) -> Tensor:
    """Pivot-dropping ``L D L^T`` solve; ``matrix [*, N, N]`` symmetric PSD, ``columns [*, N, C]``.

    Right-looking elimination on a shrinking Schur complement (``~N^3/3`` multiply-adds per
    problem, a loop over the N columns vectorized over the batch), then the substitutions
    ``L y = b``, ``z = D^+ y``, ``L^T alpha = z`` (unrolled for small N, LAPACK triangular solves above). Dropped pivots have ``1/d := 0``
    and a zero column of L, so ``alpha_j = 0`` for them.
    """
    size = matrix.shape[-1]
    lower_columns, pivot_inverse = _ldl_pivot_inverses(matrix, rcond)  # [*, N - j - 1] each, [*, N]
    if size <= _SUBSTITUTION_LOOP_MAX:
        return _substitute_small(lower_columns, pivot_inverse, columns)
    lower = torch.stack(
        [torch.nn.functional.pad(column, (j + 1, 0)) for j, column in enumerate(lower_columns)], dim=-1
    ) + torch.eye(size, dtype=matrix.dtype, device=matrix.device)
    forward = torch.linalg.solve_triangular(lower, columns, upper=False, unitriangular=True)
    return torch.linalg.solve_triangular(
        lower.transpose(-1, -2), forward * pivot_inverse[..., None], upper=True, unitriangular=True
    )


_SUBSTITUTION_LOOP_MAX = 8  # up to this N the substitutions are unrolled vector ops (LAPACK's
# per-matrix overhead dominates tiny triangular solves: ~7 ns vs ~120 ns per 2x2 problem, measured)


def _substitute_small(lower_columns: list[Tensor], pivot_inverse: Tensor, columns: Tensor) -> Tensor:
    """``L y = b``, ``z = D^+ y``, ``L^T alpha = z`` with L given by its columns below the diagonal."""
    size = columns.shape[-2]
    rows = list(columns.unbind(-2))  # each [*, C]
    for j in range(size):
        for k in range(j + 1, size):
            rows[k] = rows[k] - lower_columns[j][..., k - j - 1, None] * rows[j]
    scaled = [rows[j] * pivot_inverse[..., j, None] for j in range(size)]
    alpha_rows: list[Tensor] = list(scaled)
    for j in reversed(range(size)):
        value = scaled[j]
        for k in range(j + 1, size):
            value = value - lower_columns[j][..., k - j - 1, None] * alpha_rows[k]
        alpha_rows[j] = value
    return torch.stack(alpha_rows, dim=-2)


_CHOLESKY_MIN_SIZE = 6  # from this N on, LAPACK Cholesky first (faster than the column loop)


def _cholesky_then_ldl(matrix: Tensor, columns: Tensor, rcond: float) -> Tensor:
    """Same result as :func:`_ldl_solve`, faster for larger N: batched Cholesky ``A = R R^T``; where no
    pivot would be dropped (``R_jj^2 > rcond * A_jj`` for all j, i.e. the LDL pivots ``d_j = R_jj^2``
    pass the test) the Cholesky solution is used -- mathematically identical to the LDL one -- and
    only the remaining problems go through the pivot-dropping loop."""
    identity = torch.eye(matrix.shape[-1], dtype=matrix.dtype, device=matrix.device)
    with torch.no_grad():
        factor, info = torch.linalg.cholesky_ex(matrix)
        pivots = factor.diagonal(dim1=-2, dim2=-1) ** 2
        good = (info == 0) & (pivots > rcond * matrix.diagonal(dim1=-2, dim2=-1)).all(-1)
        good = good & torch.isfinite(pivots).all(-1)
    all_good = bool(good.all())
    if all_good:
        if matrix.requires_grad:
            factor = torch.linalg.cholesky(matrix)
        return torch.cholesky_solve(columns, factor)
    if matrix.requires_grad:
        # refactor with gradients on a matrix that is positive definite everywhere (a failed
        # factorization's garbage would otherwise leak NaN into the backward pass)
        factor = torch.linalg.cholesky(torch.where(good[..., None, None], matrix, identity))
    safe_factor = torch.where(good[..., None, None], factor, identity)
    alpha = torch.cholesky_solve(columns, safe_factor)
    alpha = torch.where(good[..., None, None], alpha, torch.zeros_like(alpha))
    bad = ~good
    fallback = _ldl_solve(matrix[bad], columns[bad], rcond)
    return alpha.index_put((bad,), fallback) if alpha.requires_grad or fallback.requires_grad else alpha.index_put_((bad,), fallback)


def _pseudo_inverse(matrix: Tensor, rcond: float) -> Tensor:
    """Symmetric truncated pseudo-inverse via eigh: eigenvalues ``<= rcond * max|lambda|`` -> 0."""
    eigenvalues, eigenvectors = torch.linalg.eigh(matrix)
    cutoff = rcond * eigenvalues.abs().amax(-1, keepdim=True)
    kept = eigenvalues.abs() > cutoff
    inverse_values = torch.where(kept, 1.0 / torch.where(kept, eigenvalues, torch.ones_like(eigenvalues)), torch.zeros_like(eigenvalues))
    return (eigenvectors * inverse_values[..., None, :]) @ eigenvectors.transpose(-1, -2)


class _PseudoInverseSolve(torch.autograd.Function):
    """``alpha = A^+ b`` with a backward from the pseudo-inverse derivative (no eigenvalue gaps)."""

    @staticmethod
    def forward(ctx, matrix: Tensor, columns: Tensor, rcond: float) -> Tensor:  # type: ignore[override]
        pinv = _pseudo_inverse(matrix, rcond)
        alpha = pinv @ columns
        ctx.save_for_backward(matrix, columns, pinv, alpha)
        return alpha

    @staticmethod
    def backward(ctx, grad_alpha: Tensor):  # type: ignore[override]
        matrix, columns, pinv, alpha = ctx.saved_tensors
        # d(A^+) = -A^+ dA A^+ + A^+ A^+ dA (I - A A^+) + (I - A^+ A) dA A^+ A^+   (A symmetric)
        projector = pinv @ matrix
        identity = torch.eye(matrix.shape[-1], dtype=matrix.dtype, device=matrix.device)
        residual = columns - matrix @ alpha  # (I - A A^+) b
        grad_columns = pinv @ grad_alpha
        grad_matrix = (
            -grad_columns @ alpha.transpose(-1, -2)
            + (pinv @ grad_columns) @ residual.transpose(-1, -2)
            + ((identity - projector) @ grad_alpha) @ (pinv @ alpha).transpose(-1, -2)
        )
        grad_matrix = 0.5 * (grad_matrix + grad_matrix.transpose(-1, -2))
        return grad_matrix, grad_columns, None
