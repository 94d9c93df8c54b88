"""The cross-fitted optimal estimator (beyond the paper): Eq. 16 per fold with alpha from the OTHER folds.

Direct (Alg. 2) solves alpha from the same samples it weights (bias ~1/K); Progressive (Alg. 1) is
unbiased but its early iterations use an alpha from very few samples. Cross-fitting keeps the
unbiasedness and uses an alpha from most of the samples for every iteration:

* iteration j (its GLOBAL index in the stream) belongs to fold ``j mod F`` (``F = folds``);
* per fold k the sums ``A_k = sum_j sum_s W W^T``, ``b_k = sum_j sum_s f S W`` (Eq. 21-22) and, for
  the safeguard, ``Q_k = sum_j (1 - g_j)(1 - g_j)^T``, ``r_k = sum_j (1 - g_j) F^b_j`` (``g_j = sum_s W``,
  ``F^b_j = sum_s f S``; ``sum_j g_j = A_k n`` and ``sum_j F^b_j = n . b_k`` follow exactly);
* ``alpha_k`` is solved from the sums of the folds ``!= k`` only (Eq. 12 with ``<A>, <b>`` of
  Eq. 21-22), and fold k is estimated by the control-variate form Eq. 16 per iteration,
  ``F^b_j + alpha_k . (1 - g_j)``;
* the estimate is the mean of those K per-iteration values:
  ``(1/K) [sum_k n . b_k + sum_k alpha_k . (K_k - A_k n)]``.

alpha_k depends on the other folds' samples only and ``E[1 - g_j] = 0`` (Eq. 17), so every term is
unbiased: the estimate is unbiased for every K and every rule that computes alpha_k from the other
folds (Sec. 6.2's control-variate argument). As K grows alpha_k -> alpha* and the MSE -> V_opt / K
(first order; the excess of an alpha from ``K (F-1)/F`` iterations is ``O(1/K^2)``).

Safeguard (``safeguard: true``, default). From one or two iterations ``<A>`` nearly interpolates
and alpha_k explodes (measured: MSE 1e3-1e9 x V_opt/K at K = 2-4 on near-singular three-technique
problems). Per fold k and channel, alpha_k is the plain solve only if the plain solve beats the
balance heuristic in an inner cross-validation over the other folds: for each other fold l the
plain solve of the folds ``!= k, l`` is scored on fold l by the unbiased excess squared error over
balance ``a^T Q_l a + 2 a . (r_l - d_l F_fit)`` (``d_l = K_l - A_l n``, ``F_fit`` the fitting folds'
balance mean; as in :mod:`mislab.estimators.progressive`), summed over l; if the sum is below minus its
rounding bound (a tie within rounding goes to the ridge, whatever the order of the sums)
the plain solve is used, else the ridge solve of :mod:`mislab.estimators.progressive`
(``(<A> + lambda diag(1/n)) alpha = <b>``, lambda one average sample's diagonal, vanishing as
1/samples; it shrinks alpha towards 0 = balance). The decision reads only folds ``!= k``, so the
estimate stays unbiased. Fewer than two non-empty other folds (K < 3): the ridge solve;
K = 1: alpha = 0, the balance heuristic.

Cost: per problem ``F (F - 1) / 2 + 2 F`` solves of N x N after the last block (one per inner pair of
folds -- the pairs (k, l) and (l, k) share their fit set -- plus plain and ridge per fold);
memory ``F x 2 N (N + C)`` numbers per problem (the fold sums), independent of K. Without gradients on
the CPU (``ldl`` solver) both the fold sums and the final stage run as compiled kernels
(:mod:`mislab.estimators.crossfit_kernels`, equal to this module's torch code to rounding).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from pydantic import Field
from torch import Tensor

from mislab.registry import Spec

from . import crossfit_kernels, numba_kernels
from .accumulate import per_iteration_sums
from .pooled import counts_tensor, large_value_scale
from .progressive import FoldLayout, FoldSums, ridge_regularized
from .registry import WEIGHTINGS, Index, Samples, SolverOptions, WeightingContext, WeightingMethod
from .solve import SOLVERS, default_rcond, solve_alpha
from .validate import check_counts, check_sample_arrays

__all__ = ["CrossFitOptions", "CrossFitCombiner", "crossfit_estimate", "fold_statistics", "crossfit_from_folds"]


def fold_statistics(f: Tensor, pdf: Tensor, counts: Sequence[int], folds: int, start: int = 0) -> Tensor:
    """Per-fold sums of a block of iterations, packed by :class:`~mislab.estimators.progressive.FoldLayout`.

    ``f [*, k, M, C]``, ``pdf [*, k, M, N]``; the block's iteration p has global index ``start + p`` and
    belongs to fold ``(start + p) mod folds``. Returns ``[*, folds, 2 N (N + C)]``: per fold
    ``[A | b]`` and ``[Q | r]`` (module docstring)."""
    if numba_kernels.usable(f, pdf):  # the same sums, one pass per problem
        return crossfit_kernels.fold_statistics(f, pdf, counts, folds, start)
    matrix, contributions, scaled_sum, balance = per_iteration_sums(f, pdf, counts)  # Eq. 21-22 per iteration
    deviation = 1.0 - scaled_sum  # 1 - g_j, [*, k, N]
    index = (torch.arange(pdf.shape[-3], device=pdf.device) + start) % folds
    membership = torch.nn.functional.one_hot(index, folds).to(pdf.dtype)  # [k, F]
    fields = (torch.einsum("...kij,kf->...fij", matrix, membership),
              torch.einsum("...kic,kf->...fic", contributions, membership),
              torch.einsum("...ki,...kj,kf->...fij", deviation, deviation, membership),
              torch.einsum("...ki,...kc,kf->...fic", deviation, balance, membership))
    return FoldLayout(pdf.shape[-1], f.shape[-1]).pack(fields)


def _safe_solve(matrix: Tensor, contributions: Tensor, counts: Sequence[int], solver_options: dict[str, Any],
                ridge: bool) -> Tensor:
    """Eq. 12 on summed ``matrix [..., N, N]``, ``contributions [..., N, C]`` (plain, or with the ridge)."""
    if ridge:
        matrix = ridge_regularized(matrix, counts)
    return solve_alpha(matrix, contributions, **solver_options)


def _inner_excess(sums: FoldSums, fold_iterations: Tensor, counts: Sequence[int],
                  solver_options: dict[str, Any]) -> Tensor:
    """Per fold k and channel, the summed inner cross-validated excess over balance of the plain solve
    (module docstring), up to a positive factor, minus its rounding bound: ``[*, F, C]`` (negative: the
    plain solve wins). The bound is ``(N + 2 F) eps`` times the same sum with every product replaced by its
    absolute value (the error bound of the dot products): an excess within rounding of 0 -- a tie, e.g.
    a plain alpha that is balance in every held-out direction -- goes to the ridge, whatever the order
    of the sums (streaming, compiled). ``sums``: fold sums ``[*, F, ...]``; ``fold_iterations [F]``."""
    counts_vector = counts_tensor(counts, sums.matrix)
    folds = fold_iterations.shape[0]
    device = sums.matrix.device
    # the fit set of the pairs (k, l) and (l, k) is the same -- every fold but k and l: one solve per pair k < l
    first, second = torch.triu_indices(folds, folds, 1, device=device)  # [P], P = F (F - 1) / 2
    fold = torch.arange(folds, device=device)
    excluded = ((first[:, None] == fold) | (second[:, None] == fold)).to(sums.matrix.dtype)  # [P, F]
    fit_matrix = sums.matrix.sum(-3, keepdim=True) - torch.einsum("pm,...mij->...pij", excluded, sums.matrix)
    fit_contributions = (sums.contributions.sum(-3, keepdim=True)
                         - torch.einsum("pm,...mic->...pic", excluded, sums.contributions))
    alpha = _safe_solve(fit_matrix, fit_contributions, counts, solver_options, ridge=False)  # [*, P, N, C]
    fit_iterations = fold_iterations.sum() - excluded @ fold_iterations  # [P]
    fit_balance = (counts_vector @ fit_contributions) / fit_iterations.clamp(min=1)[:, None]  # [*, P, C]
    # the sign is all that is used: divide alpha and the f-proportional sums by max |alpha| per channel
    scale = alpha.detach().abs().amax((-3, -2))  # [*, C]
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    alpha = alpha / scale[..., None, None, :]
    fit_balance = fit_balance / scale[..., None, :]
    deviation = fold_iterations[:, None] - sums.matrix @ counts_vector  # d_l = K_l - A_l n, [*, F, N]
    rounding = (len(counts) + 2 * folds) * torch.finfo(alpha.dtype).eps

    def held_out(index: Tensor) -> Tensor:
        """excess of each pair's alpha on fold ``index[p]`` (one member of pair p) minus its rounding bound:
        ``[*, P, C]``."""
        r = sums.deviation_balance.index_select(-3, index) / scale[..., None, None, :]
        held_deviation = deviation.index_select(-2, index)[..., None]
        centred = r - held_deviation * fit_balance[..., None, :]
        outer = sums.deviation_outer.index_select(-3, index)
        quadratic = (alpha * (outer @ alpha)).sum(-2)
        with torch.no_grad():  # |a|^T |Q| |a| + 2 |a| . (|r| + |d| |F_fit|)
            size = alpha.detach().abs()
            magnitude = ((size * (outer.detach().abs() @ size)).sum(-2)
                         + 2.0 * (size * (r.detach().abs() + held_deviation.detach().abs()
                                          * fit_balance.detach().abs()[..., None, :])).sum(-2))
        return quadratic + 2.0 * (alpha * centred).sum(-2) + rounding * magnitude

    # fold k collects its pairs' excess on the OTHER member: on `second` for k = first, on `first` for k = second
    membership_first = torch.nn.functional.one_hot(first, folds).to(alpha.dtype)  # [P, F]
    membership_second = torch.nn.functional.one_hot(second, folds).to(alpha.dtype)
    return (torch.einsum("...pc,pk->...kc", held_out(second), membership_first)
            + torch.einsum("...pc,pk->...kc", held_out(first), membership_second))  # [*, F, C]


_CHUNK_NUMBERS = 1 << 22  # numbers of the inner-pair systems solved at once (memory bound of the final solves)


def crossfit_from_folds(packed: Tensor, fold_iterations: Sequence[int], counts: Sequence[int], *,
                        safeguard: bool = True, solver_options: dict[str, Any] | None = None) -> Tensor:
    """The cross-fitted estimate from fold sums ``packed [*, F, 2 N (N + C)]`` (:func:`fold_statistics`)
    with ``fold_iterations`` (K_k, the iterations of each fold): ``[*, C]`` (module docstring). The
    problems are processed in chunks so the ``F (F - 1) / 2`` inner systems use bounded memory. Without
    gradients on the CPU with the ``ldl`` solver, one compiled pass per problem
    (:func:`mislab.estimators.crossfit_kernels.crossfit_final`, the same math to rounding)."""
    solver_options = solver_options or {}
    method = solver_options.get("method", "ldl")
    if method not in SOLVERS:
        raise ValueError(f"solver: unknown method {method!r}; choose one of {SOLVERS}")
    regularization = float(solver_options.get("regularization", 0.0))
    if regularization < 0:
        raise ValueError(f"regularization: must be >= 0, got {regularization}")
    if method == "ldl" and numba_kernels.usable(packed):
        if int(sum(fold_iterations)) < 1:
            raise ValueError("folds: no iterations were added (K = 0)")
        rcond = solver_options.get("rcond")
        return crossfit_kernels.crossfit_final(packed, fold_iterations, counts, safeguard,
                                               default_rcond(packed.dtype) if rcond is None else float(rcond),
                                               regularization)
    batch, width = tuple(packed.shape[:-2]), packed.shape[-2:]
    per_problem = width[0] * width[0] * width[1]  # the inner systems of one problem (with the ridge pair)
    chunk = max(1, _CHUNK_NUMBERS // per_problem)
    flat = packed.reshape(-1, *width)
    if flat.shape[0] <= chunk:
        return _from_folds(packed, fold_iterations, counts, safeguard, solver_options)
    parts = [_from_folds(flat[i:i + chunk], fold_iterations, counts, safeguard, solver_options)
             for i in range(0, flat.shape[0], chunk)]
    return torch.cat(parts).reshape(*batch, -1)


def unpack_fold_sums(packed: Tensor, fold_iterations: Sequence[int],
                     counts: Sequence[int]) -> tuple[FoldSums, Tensor, int, int]:
    """Fold sums ``packed [*, F, 2 N (N + C)]`` (:func:`fold_statistics`) with ``fold_iterations`` iterations per
    fold -> ``(sums, iterations_per_fold [F], K, C)``; K = 0 is a ``ValueError``."""
    size = len(counts)
    channels = packed.shape[-1] // (2 * size) - size
    sums = FoldLayout(size, channels).unpack(packed)
    iterations_per_fold = torch.tensor(list(fold_iterations), dtype=packed.dtype, device=packed.device)  # [F]
    iterations = int(sum(fold_iterations))
    if iterations < 1:
        raise ValueError("folds: no iterations were added (K = 0)")
    return sums, iterations_per_fold, iterations, channels


def _from_folds(packed: Tensor, fold_iterations: Sequence[int], counts: Sequence[int], safeguard: bool,
                solver_options: dict[str, Any]) -> Tensor:
    """:func:`crossfit_from_folds` on one chunk of problems."""
    sums, iterations_per_fold, iterations, channels = unpack_fold_sums(packed, fold_iterations, counts)
    counts_vector = counts_tensor(counts, packed)
    other_matrix = sums.matrix.sum(-3, keepdim=True) - sums.matrix  # sums over the folds != k, [*, F, N, N]
    other_contributions = sums.contributions.sum(-3, keepdim=True) - sums.contributions
    if safeguard:
        systems = torch.stack([other_matrix, ridge_regularized(other_matrix, counts)], -3)
        both = solve_alpha(systems, other_contributions[..., None, :, :].expand(*systems.shape[:-1], channels),
                           **solver_options)  # [*, F, 2, N, C]
        plain = _inner_excess(sums, iterations_per_fold, counts, solver_options) < 0  # [*, F, C]
        alpha = torch.where(plain[..., None, :], both[..., 0, :, :], both[..., 1, :, :])
    else:
        alpha = solve_alpha(other_matrix, other_contributions, **solver_options)  # [*, F, N, C]
    deviation = iterations_per_fold[:, None] - sums.matrix @ counts_vector  # sum_j (1 - g_j) per fold, [*, F, N]
    balance = (counts_vector @ sums.contributions).sum(-2)  # sum_j F^b_j, [*, C]
    return (balance + torch.einsum("...fic,...fi->...c", alpha, deviation)) / iterations  # Eq. 16, averaged


def _fold_sizes(iterations: int, folds: int, start: int = 0) -> list[int]:
    """Iterations of each fold among global indices ``start .. start + iterations - 1``."""
    return [len(range((fold - start) % folds, iterations, folds)) for fold in range(folds)]


def crossfit_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], *, folds: int = 8, safeguard: bool = True,
                      **solver_options: Any) -> Tensor:
    """The cross-fitted estimator (module docstring): ``f [*batch, K, M, C]``, ``pdf [*batch, K, M, N]``
    -> ``[*batch, C]``; ``solver_options`` go to :func:`mislab.estimators.solve_alpha`."""
    packed = fold_statistics(f, pdf, counts, folds)
    return crossfit_from_folds(packed, _fold_sizes(pdf.shape[-3], folds), counts, safeguard=safeguard,
                               solver_options=solver_options)


class CrossFitCombiner:
    """The cross-fitted estimator over a stream of blocks, iterations assigned to folds by their GLOBAL
    index (so any split into blocks gives the one-shot estimate, to rounding). State per problem: the
    fold sums ``[*batch, F, 2 N (N + C)]`` and a power-of-two scale of f (1 unless f comes near the
    dtype's maximum; the f-proportional sums are kept divided by it, exactly): ``O(F (N^2 + N C))``."""

    def __init__(self, counts: Sequence[int], folds: int, safeguard: bool, solver_options: dict[str, Any]):
        self.counts = check_counts(counts)
        self.folds, self.safeguard, self.solver_options = folds, safeguard, solver_options
        self.iterations = 0
        self.has_channels = True
        self.sums: Tensor | None = None
        self.f_scale: Tensor | None = None
        self.layout: FoldLayout | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        f_channels, has_channels, _ = check_sample_arrays(f, pdf, self.counts, check_values=False)
        if self.sums is None:
            self.has_channels = has_channels
            self.layout = FoldLayout(pdf.shape[-1], f_channels.shape[-1])
            self.f_scale = pdf.new_ones(pdf.shape[:-3])
        new_scale = torch.maximum(self.f_scale, large_value_scale(f_channels))  # type: ignore[arg-type]
        if self.sums is not None and not bool((new_scale == self.f_scale).all()):
            shrink = (self.f_scale / new_scale)[..., None, None]  # type: ignore[operator]
            self.sums = self.sums * torch.where(self.layout.f_proportional(pdf), shrink, torch.ones((), dtype=pdf.dtype))  # type: ignore[union-attr]
        self.f_scale = new_scale
        block = fold_statistics(f_channels / new_scale[..., None, None, None], pdf, self.counts, self.folds,
                                start=self.iterations)
        self.sums = block if self.sums is None else self.sums + block
        self.iterations += pdf.shape[-3]

    def result(self) -> Tensor:
        if self.sums is None:
            raise ValueError("combiner: no samples were added (call update first)")
        value = crossfit_from_folds(self.sums, _fold_sizes(self.iterations, self.folds), self.counts,
                                    safeguard=self.safeguard, solver_options=self.solver_options)
        value = value * self.f_scale[..., None]  # type: ignore[index]
        return value if self.has_channels else value.squeeze(-1)

    def alpha(self) -> Tensor | None:
        return None  # one alpha per fold: no one set of weights


# --------------------------------------------------------------------------------------------
# registry entry (mislab.estimators.registry): cross-fit
# --------------------------------------------------------------------------------------------

class CrossFitOptions(SolverOptions):
    """``folds``, ``safeguard`` and the solver options."""

    folds: Index = Field(8, ge=2, description="F: iteration j belongs to fold j mod F; each fold's alpha is solved "
                                              "from the other folds (memory F x 2N(N+C) per problem)")
    safeguard: bool = Field(True, description="per fold, the plain solve only where it beats balance in an inner "
                                              "cross-validation over the other folds, else a ridge towards balance")


def _crossfit(options: CrossFitOptions, samples: Samples) -> Tensor:
    return crossfit_estimate(samples.f, samples.pdf, samples.counts, folds=options.folds,
                             safeguard=options.safeguard, **options.solver_options())


def _crossfit_combiner(spec: Spec[Any], context: WeightingContext) -> CrossFitCombiner:
    options = spec.options
    return CrossFitCombiner(context.counts or (1,) * context.techniques, options.folds, options.safeguard,
                            options.solver_options())


def _optimal_variance(options: Any, problem: Any) -> float:
    return problem.optimal_variance()


WEIGHTINGS.register(WeightingMethod(
    name="cross-fit", options=CrossFitOptions,
    summary="Eq. 16 per fold of iterations (j mod F) with alpha solved from the other folds (safeguarded); unbiased",
    examples=({}, {"folds": 3}, {"folds": 2, "safeguard": False}, {"folds": 4, "solver": "pinv"}),
    estimate=_crossfit, combiner=_crossfit_combiner, asymptotic_variance=_optimal_variance,
    optimal=True, estimates_alpha=True,
))
