"""Optimal MIS weights (Theorem 5.2) and the practical estimators of Sec. 7.

* :func:`optimal_weights` -- Eq. (13) given ``alpha``.
* :func:`control_variate_estimate` -- Eq. (16) with a given ``alpha`` (the optimal estimator when
  ``alpha`` is the exact solution of Eq. 12).
* :func:`direct_estimate` -- Alg. 2: ``<A>, <b>`` from all iterations (Eq. 21-22), one solve,
  ``sum(alpha)`` (Eq. 24). Biased, consistent (bias ~ 1/K, Sec. 7.4).
* :func:`direct_safeguarded_estimate` -- Direct with ``safeguard: true`` (beyond the paper; see
  "Direct's safeguard" below).
* :func:`direct_uncorrelated_estimate` -- Sec. 7.4's *uncorrelated* Direct: ``<A>`` from a sample set
  independent of the one for ``<b>``.
* Alg. 1 (Progressive, its uncorrelated variant, their streaming accumulators) is in
  :mod:`mislab.estimators.progressive`.
* Registry entries ``control-variate``, ``direct``, ``direct-uncorrelated`` and their streaming
  combiners (:class:`DirectCombiner`, :class:`DirectUncorrelatedCombiner`).

Inside this module ``f`` always carries a channel dim ``[*batch, K, M, C]`` and ``alpha`` is
``[*batch, N, C]``; the public :func:`mislab.estimators.estimate` adds/removes it.

Useful identity (per iteration, ``g = sum_samples W`` and ``F^b = sum_samples f S``):
Eq. (16) = ``sum(alpha) + F^b - alpha . g = F^b + alpha . (1 - g)``, so every per-iteration
Eq. (16) evaluation needs only the N-vector ``g`` and the balance estimate ``F^b``.

Direct's safeguard (``{method: direct, safeguard: true}``, beyond the paper). ``<A>`` can be nearly
singular along a null vector v whose components do not sum to 0 although the exact A is well
conditioned (cond 10): two techniques proportional on most of the support, differing on a part that a
replica happened to sample rarely (scripts/progressive_tails.py, problem proportional-on-most). The
solve then puts a large alpha along v, and ``sum(alpha)`` (Eq. 24) explodes (measured at K = 20:
MSE 19 x V_opt/K, largest error 30 x balance's). The safeguard decides per problem and channel, by a
cross-validation over ``folds`` folds of the iterations (iteration j in fold ``j mod F``, the fold
sums of :func:`mislab.estimators.crossfit.fold_statistics`), whether the plain solve beats the balance
heuristic out of sample: for each fold l the plain solve of the other folds is scored on fold l by the
unbiased excess squared error over balance ``a^T Q_l a + 2 a . (r_l - d_l F_fit)`` (as the cross-fit
estimator's inner cross-validation; a sum within rounding of 0 -- a tie -- counts as not better). If the
summed excess is negative the estimate is Direct's ``sum(alpha)`` of the plain solve of all iterations
(Alg. 2 unchanged); otherwise it is Eq. 16 with the ridge alpha ``(<A> + lambda diag(1/n)) alpha = <b>``
of :mod:`mislab.estimators.progressive` on all iterations (lambda one average sample's diagonal;
``sum(alpha)`` of a shrunk alpha would shrink the estimate itself, Eq. 16 shrinks towards balance).
Still biased ~1/K like Direct (alpha and the decision see every sample). K = 1 (no fit set): the ridge
form. Cost: F + 2 solves of N x N per problem and memory ``F x 2 N (N + C)`` per problem when streaming.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from mislab.registry import Options, Spec

from . import exact, numba_kernels
from .accumulate import (OptimalMISAccumulator, fused_accumulation_enabled, per_iteration_sums, technique_matrix,
                         total_sums)
from .heuristics import balance_weights
from .pooled import balance_sum, counts_tensor, pooled_terms, sum_second_last
from .registry import (WEIGHTINGS, AlphaValue, BlockMeanCombiner, Index, Samples, SolverOptions, WeightingContext,
                       WeightingMethod, channel_alpha, checked_values)
from .solve import solve_alpha
from .validate import kernel_value_errors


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
    matrix, contributions, _, _ = total_sums(f, pdf, counts, with_vectors=False)
    iterations = pdf.shape[-3]
    alpha = solve_alpha(matrix / iterations, contributions / iterations, **solver_options)
    estimate = sum_second_last(alpha)
    return (estimate, alpha) if return_alpha else estimate


def direct_running_estimates(f: Tensor, pdf: Tensor, counts: Sequence[int], **solver_options: Any) -> Tensor:
    """Direct estimates after each number of iterations ``k = 1..K`` (cumulative ``<A>, <b>``, one batched
    solve): ``[*batch, K, C]``; entry ``k-1`` equals :func:`direct_estimate` on the first k iterations."""
    matrix_k, contributions_k, _, _ = per_iteration_sums(f, pdf, counts)
    iteration_numbers = torch.arange(1, pdf.shape[-3] + 1, dtype=pdf.dtype, device=pdf.device)
    matrix_cum = matrix_k.cumsum(-3) / iteration_numbers[:, None, None]
    contributions_cum = contributions_k.cumsum(-3) / iteration_numbers[:, None, None]
    return solve_alpha(matrix_cum, contributions_cum, **solver_options).sum(-2)


def _held_out_excess(sums: Any, fold_iterations: Tensor, counts: Sequence[int],
                     solver_options: dict[str, Any]) -> Tensor:
    """Direct's safeguard (module docstring): per channel, the summed held-out excess squared error over
    balance of the plain solve of the folds ``!= l`` on each fold l, up to a positive factor, plus its
    rounding bound: ``[*, C]`` (negative: the plain solve beats balance out of sample). ``sums``: fold
    sums ``[*, F, ...]`` (:class:`mislab.estimators.progressive.FoldSums`); ``fold_iterations [F]``."""
    counts_vector = counts_tensor(counts, sums.matrix)
    fit_matrix = sums.matrix.sum(-3, keepdim=True) - sums.matrix  # every fold but l, [*, F, N, N]
    fit_contributions = sums.contributions.sum(-3, keepdim=True) - sums.contributions
    alpha = solve_alpha(fit_matrix, fit_contributions, **solver_options)  # [*, F, N, C]
    fit_iterations = fold_iterations.sum() - fold_iterations  # [F]
    fit_balance = (counts_vector @ fit_contributions) / fit_iterations.clamp(min=1)[:, None]  # F_fit, [*, F, C]
    # the sign is all that is used: divide alpha and the f-proportional sums by max |alpha| per channel
    scale = alpha.detach().abs().amax((-3, -2))  # [*, C]
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    alpha = alpha / scale[..., None, None, :]
    fit_balance = fit_balance / scale[..., None, :]
    r = sums.deviation_balance / scale[..., None, None, :]
    deviation = (fold_iterations[:, None] - sums.matrix @ counts_vector)[..., None]  # d_l = K_l - A_l n, [*, F, N, 1]
    centred = r - deviation * fit_balance[..., None, :]
    excess = (alpha * (sums.deviation_outer @ alpha)).sum(-2) + 2.0 * (alpha * centred).sum(-2)  # [*, F, C]
    with torch.no_grad():  # rounding bound of the dot products: a tie goes to the ridge form
        size = alpha.detach().abs()
        magnitude = ((size * (sums.deviation_outer.detach().abs() @ size)).sum(-2)
                     + 2.0 * (size * (r.detach().abs() + deviation.detach().abs() * fit_balance.detach().abs()[..., None, :])).sum(-2))
    rounding = (len(counts) + 2 * fold_iterations.shape[0]) * torch.finfo(alpha.dtype).eps
    return (excess + rounding * magnitude).sum(-2)


def direct_safeguarded_from_folds(packed: Tensor, fold_iterations: Sequence[int], counts: Sequence[int], *,
                                  solver_options: dict[str, Any] | None = None) -> tuple[Tensor, Tensor]:
    """Direct with the safeguard (module docstring) from fold sums ``packed [*, F, 2 N (N + C)]``
    (:func:`mislab.estimators.crossfit.fold_statistics`) with ``fold_iterations`` (iterations per fold).

    Returns ``(estimate [*, C], alpha [*, N, C])``: per channel Direct's ``sum(alpha)`` of the plain solve
    of all iterations where it beats balance out of sample, else Eq. 16 with the ridge alpha (the alpha
    returned is the one used: Eq. 13's weights with it sum to the estimate)."""
    from .crossfit import unpack_fold_sums  # cross-fit and progressive register after optimal (api.py)
    from .progressive import ridge_regularized

    solver_options = solver_options or {}
    sums, iterations_per_fold, iterations, channels = unpack_fold_sums(packed, fold_iterations, counts)
    counts_vector = counts_tensor(counts, packed)
    matrix, contributions = sums.matrix.sum(-3), sums.contributions.sum(-3)  # K <A>, K <b> (Eq. 21-22)
    plain = _held_out_excess(sums, iterations_per_fold, counts, solver_options) < 0  # [*, C]
    systems = torch.stack([matrix / iterations, ridge_regularized(matrix, counts) / iterations], -3)
    both = solve_alpha(systems, (contributions / iterations)[..., None, :, :].expand(*systems.shape[:-1], channels),
                       **solver_options)  # [*, 2, N, C]: plain and ridge
    ridge_alpha = both[..., 1, :, :]
    # Eq. 16 with the ridge alpha: F^b + alpha . (1 - g), averaged over the iterations (g = A n)
    ridge_value = (counts_vector @ contributions + torch.einsum("...ic,...i->...c", ridge_alpha,
                                                                 iterations - matrix @ counts_vector)) / iterations
    alpha = torch.where(plain[..., None, :], both[..., 0, :, :], ridge_alpha)
    return torch.where(plain, both[..., 0, :, :].sum(-2), ridge_value), alpha  # Eq. 24 where plain


def _fold_iterations(iterations: int, folds: int) -> list[int]:
    """Iterations of each fold ``j mod folds`` among ``j = 0 .. iterations - 1``."""
    return [len(range(fold, iterations, folds)) for fold in range(folds)]


def direct_safeguarded_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], *, folds: int = 8,
                                return_alpha: bool = False, **solver_options: Any) -> Tensor | tuple[Tensor, Tensor]:
    """Direct with the safeguard (module docstring): ``f [*batch, K, M, C]``, ``pdf [*batch, K, M, N]`` ->
    ``[*batch, C]`` (and the alpha used, ``[*batch, N, C]``, if ``return_alpha``)."""
    from .crossfit import fold_statistics  # crossfit registers after optimal (api.py)

    packed = fold_statistics(f, pdf, counts, folds)
    estimate, alpha = direct_safeguarded_from_folds(packed, _fold_iterations(pdf.shape[-3], folds), counts,
                                                    solver_options=solver_options)
    return (estimate, alpha) if return_alpha else estimate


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
    _, contributions, _, _ = total_sums(f, pdf, counts, with_vectors=False)
    alpha = solve_alpha(matrix, contributions / pdf.shape[-3], **solver_options)
    return alpha.sum(-2)


# --------------------------------------------------------------------------------------------
# streaming combiners
# --------------------------------------------------------------------------------------------

class DirectCombiner:
    """Direct (Alg. 2) over a stream of blocks: ``<A>, <b>`` streamed by :class:`OptimalMISAccumulator`
    (``O(N^2 + N C)`` per problem), one solve of Eq. 12 after the last block, ``sum(alpha)`` (Eq. 24)."""

    def __init__(self, counts: Sequence[int], solver_options: dict[str, Any]):
        self.accumulator = OptimalMISAccumulator(counts)
        self.solver_options = solver_options
        self._alpha: Tensor | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        self.accumulator.update(f, pdf)

    def result(self) -> Tensor:
        self._alpha = self.accumulator.solve(**self.solver_options)  # Eq. 12 on the streamed <A>, <b> (Eq. 21)
        return self._alpha.sum(dim=-2 if self.accumulator.has_channels else -1)  # Eq. 24: sum_i alpha_i

    def alpha(self) -> Tensor | None:
        return self._alpha


class DirectSafeguardedCombiner:
    """Direct with the safeguard (module docstring) over a stream of blocks: the fold sums of the
    cross-fit estimator's streaming state (iterations in folds by their GLOBAL index, f rescaled near the
    dtype's maximum), ``O(F (N^2 + N C))`` per problem; after the last block the decision and the solves
    of :func:`direct_safeguarded_from_folds`."""

    def __init__(self, counts: Sequence[int], folds: int, solver_options: dict[str, Any]):
        from .crossfit import CrossFitCombiner  # crossfit registers after optimal (api.py)

        self.folds = CrossFitCombiner(counts, folds, True, solver_options)  # the fold sums only
        self.solver_options = solver_options
        self._alpha: Tensor | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        self.folds.update(f, pdf)

    def result(self) -> Tensor:
        state = self.folds
        if state.sums is None:
            raise ValueError("combiner: no samples were added (call update first)")
        value, alpha = direct_safeguarded_from_folds(state.sums, _fold_iterations(state.iterations, state.folds),
                                                     state.counts, solver_options=self.solver_options)
        scale = state.f_scale[..., None]  # the sums are of f / f_scale: alpha and the estimate scale with f
        value, self._alpha = value * scale, alpha * scale[..., None]
        if not state.has_channels:
            value, self._alpha = value.squeeze(-1), self._alpha.squeeze(-1)
        return value

    def alpha(self) -> Tensor | None:
        return self._alpha


class DirectUncorrelatedCombiner:
    """The uncorrelated Direct estimator (Sec. 7.4) over a stream, iterations split by their GLOBAL
    index: even iterations -> ``<A>``, odd -> ``<b>`` (as :func:`mislab.estimators.estimate` without
    ``matrix_pdf``, for any split into blocks). Two :class:`OptimalMISAccumulator` (``O(N^2 + N C)`` per
    problem); after the last block one solve of ``<A>_even alpha = <b>_odd``, ``sum(alpha)``."""

    def __init__(self, counts: Sequence[int], solver_options: dict[str, Any]):
        self.matrix_set = OptimalMISAccumulator(counts)
        self.contribution_set = OptimalMISAccumulator(counts)
        self.solver_options = solver_options
        self.iterations = 0

    def update(self, f: Tensor, pdf: Tensor) -> None:
        first = self.iterations % 2  # position in this block of the first even global iteration
        even, odd = slice(first, None, 2), slice(1 - first, None, 2)
        if pdf[..., even, :, :].shape[-3]:
            self.matrix_set.update(f[..., even, :, :], pdf[..., even, :, :])
        if pdf[..., odd, :, :].shape[-3]:
            self.contribution_set.update(f[..., odd, :, :], pdf[..., odd, :, :])
        self.iterations += pdf.shape[-3]

    def result(self) -> Tensor:
        if self.iterations < 2:
            raise ValueError(f"combiner: the uncorrelated Direct estimator needs K >= 2 iterations (even -> <A>, "
                             f"odd -> <b>), got {self.iterations}")
        alpha = self.contribution_set.solve_with(self.matrix_set.technique_matrix(), **self.solver_options)
        return alpha.sum(dim=-2 if self.contribution_set.has_channels else -1)

    def alpha(self) -> Tensor | None:
        return None


# --------------------------------------------------------------------------------------------
# registry entries (mislab.estimators.registry): control-variate, direct, direct-uncorrelated
# --------------------------------------------------------------------------------------------

class ControlVariateOptions(Options):
    alpha: AlphaValue = Field(description="the alpha of Eq. 16: N numbers (one per technique), N x C (per channel), "
                                          "'exact' (1-D lab: the exact solution of Eq. 12) or, from Python, a "
                                          "tensor [*batch, N] / [*batch, N, C]")


def _check_control_variate(options: ControlVariateOptions, context: WeightingContext) -> None:
    alpha = options.alpha
    if isinstance(alpha, str):
        if not context.exact_alpha:
            raise ValueError("alpha: 'exact' is the exact alpha of mislab.theory, known only in the 1-D lab; give "
                             f"{context.techniques} numbers (one per technique)")
        return
    if isinstance(alpha, Tensor) or context.batch is not None:
        return  # a Python call: checked against the batch shape by the estimate (channel_alpha)
    shape = tuple(torch.as_tensor(alpha, dtype=torch.float64).shape)
    channels = context.channels
    if shape != (context.techniques,) and not (len(shape) == 2 and shape[0] == context.techniques
                                               and (channels is None or shape[1] == channels)):
        expected = f"{context.techniques}" + (f" or {context.techniques} x {channels}" if channels else " (or N x C)")
        raise ValueError(f"alpha: {'x'.join(map(str, shape))} numbers, expected {expected} (one per technique"
                         f"{'' if channels == 1 else ', optionally per channel'})")


def _control_variate(options: ControlVariateOptions, samples: Samples) -> Tensor:
    return control_variate_estimate(samples.f, samples.pdf, samples.counts, channel_alpha(options.alpha, samples))


def _control_variate_alpha(options: ControlVariateOptions, samples: Samples) -> Tensor:
    return channel_alpha(options.alpha, samples)


def _control_variate_combiner(spec: Spec[Any], context: WeightingContext) -> BlockMeanCombiner:
    counts = context.counts if context.counts is not None else (1,) * context.techniques
    return BlockMeanCombiner(spec, counts, alpha=spec.options.alpha)


class DirectOptions(SolverOptions):
    """The solver options plus Direct's safeguard (module docstring)."""

    safeguard: bool = Field(False, description="per problem and channel, the plain solve only where it beats balance "
                                               "in a cross-validation over folds of the iterations, else Eq. 16 with "
                                               "a ridge alpha (towards balance)")
    folds: Index = Field(8, ge=2, description="folds of the safeguard's cross-validation (iteration j in fold j mod F; "
                                              "streaming memory F x 2N(N+C) per problem)")


def _direct(options: DirectOptions, samples: Samples) -> Tensor:
    if not samples.values_checked:  # checks_values: in the sums' pass (the compiled one), else before
        if not options.safeguard and numba_kernels.usable(samples.f, samples.pdf) and not fused_accumulation_enabled():
            check_sums = np.zeros(3)
            matrix, contributions, _, _ = numba_kernels.group_sums(samples.f, samples.pdf, samples.counts, 2,
                                                                   check_sums=check_sums)
            kernel_value_errors(check_sums)
            iterations = samples.iterations
            return sum_second_last(solve_alpha(matrix / iterations, contributions / iterations,
                                               **options.solver_options()))  # direct_estimate's solve and sum
        samples = checked_values(samples)
    if options.safeguard:
        return direct_safeguarded_estimate(samples.f, samples.pdf, samples.counts, folds=options.folds,
                                           **options.solver_options())
    return direct_estimate(samples.f, samples.pdf, samples.counts, **options.solver_options())


def _direct_alpha(options: DirectOptions, samples: Samples) -> Tensor:
    samples = checked_values(samples)
    if options.safeguard:
        return direct_safeguarded_estimate(samples.f, samples.pdf, samples.counts, folds=options.folds,
                                           return_alpha=True, **options.solver_options())[1]
    return direct_estimate(samples.f, samples.pdf, samples.counts, return_alpha=True, **options.solver_options())[1]


def _direct_combiner(spec: Spec[Any], context: WeightingContext) -> DirectCombiner | DirectSafeguardedCombiner:
    counts = context.counts or (1,) * context.techniques
    if spec.options.safeguard:
        return DirectSafeguardedCombiner(counts, spec.options.folds, spec.options.solver_options())
    return DirectCombiner(counts, spec.options.solver_options())


def uncorrelated_sets(samples: Samples) -> tuple[Tensor, Tensor, Tensor]:
    """``(matrix_pdf, f, pdf)`` of the uncorrelated variants: the given ``matrix_pdf`` with all of
    ``(f, pdf)``, or the split of :func:`split_iterations` (even iterations -> ``<A>``, odd -> the rest)."""
    if samples.matrix_pdf is not None:
        return samples.matrix_pdf, samples.f, samples.pdf
    return split_iterations(samples.f, samples.pdf)


def _direct_uncorrelated(options: SolverOptions, samples: Samples) -> Tensor:
    matrix_pdf, f, pdf = uncorrelated_sets(samples)
    return direct_uncorrelated_estimate(f, pdf, samples.counts, matrix_pdf, **options.solver_options())


def _direct_uncorrelated_combiner(spec: Spec[Any], context: WeightingContext) -> DirectUncorrelatedCombiner:
    return DirectUncorrelatedCombiner(context.counts or (1,) * context.techniques, spec.options.solver_options())


def _control_variate_variance(options: ControlVariateOptions, problem: Any) -> float:
    return problem.control_variate_variance(options.alpha)


def _optimal_variance(options: Any, problem: Any) -> float:
    return problem.optimal_variance()


def _uncorrelated_direct_variance(options: Any, problem: Any) -> float:
    return problem.direct_asymptotic_variance(correlated=False)


WEIGHTINGS.register(WeightingMethod(
    name="control-variate", options=ControlVariateOptions,
    summary="Eq. 16 with a given alpha: sum(alpha) + (1/M) sum (f - alpha . p) / p_c (the optimum at the exact alpha)",
    examples=({"alpha": [0.1, -0.05, 0.2]}, {"alpha": [0.0, 0.0, 0.0]}),
    estimate=_control_variate, alpha=_control_variate_alpha, combiner=_control_variate_combiner,
    check=_check_control_variate, exact_weights=exact.control_variate, exact_variance=_control_variate_variance,
    optimal=True,
))
WEIGHTINGS.register(WeightingMethod(
    name="direct", options=DirectOptions,
    summary="Alg. 2: <A>, <b> (Eq. 21-22) over all K iterations, one solve of Eq. 12, sum(alpha); bias ~1/K",
    examples=({}, {"solver": "pinv"}, {"regularization": 0.01}, {"safeguard": True}, {"safeguard": True, "folds": 3},
              {"safeguard": False}),
    estimate=_direct, alpha=_direct_alpha, combiner=_direct_combiner, asymptotic_variance=_optimal_variance,
    checks_values=True, optimal=True, unbiased=False, estimates_alpha=True,
))
WEIGHTINGS.register(WeightingMethod(
    name="direct-uncorrelated", options=SolverOptions,
    summary="Sec. 7.4: Direct with <A> from an independent sample set (matrix_pdf, else the even iterations)",
    estimate=_direct_uncorrelated, combiner=_direct_uncorrelated_combiner,
    asymptotic_variance=_uncorrelated_direct_variance, optimal=True, unbiased=False, estimates_alpha=True,
    independent_matrix=True, min_iterations=2,
))
