"""Estimators for multiple importance sampling (paper Sec. 3-7): heuristics, optimal weights, Direct,
Progressive, cross-fitting (beyond the paper), Fan et al. 2006, streaming A/b accumulators and a robust solve.

API
---
``estimate(method, f, pdf, counts, **options) -> Tensor``

* ``f``: ``[*batch, K, M]`` or ``[*batch, K, M, C]`` -- integrand at every sample; K iterations.
* ``pdf``: ``[*batch, K, M, N]`` -- every technique's pdf at every sample, all in ONE measure.
* ``counts``: ``(n_1, ..., n_N)`` samples per technique per iteration, ``M = sum(counts)``; within an
  iteration the samples are ordered technique by technique (first ``n_1`` from technique 1, ...).
* returns ``[*batch]`` or ``[*batch, C]``: the estimate of the integral (mean over the K iterations).
* option ``validate=True`` checks values (NaN/Inf, negative pdf; NaN/Inf in a given ``alpha``) and
  applies the undrawable-sample convention below; shapes, counts, dtypes and options are always
  checked. Bad input raises ``ValueError`` naming the argument. ``validate=False`` (a hot path whose
  inputs are known good) trusts the input to be consistent and skips both.
* dtypes: float32 or float64 only, and the same for ``f``, ``pdf``, ``alpha``, ``matrix_pdf`` (and the
  streaming accumulators' state). float16 / bfloat16 (and integer tensors) raise ``ValueError``
  naming the argument: half precision cannot resolve Eq. 21-22 and the solve (the README example gave
  Direct 0.2511 in float16, 0.0000 in bfloat16, truth 0.3333) -- convert with ``.float()``.

Every method is one entry of the registry :data:`mislab.estimators.registry.WEIGHTINGS`, declared beside
its code (options model with defaults and constraints, estimate, weights, streaming combiner, checks,
exact-variance hooks, flags); ``mislab list methods`` prints them all with every option. Configs write
a method as ``{method: NAME, <its options>}`` (1-D lab, rendering and design alike).

==================================  ======================================================================
method (options, defaults)          paper
==================================  ======================================================================
``balance``                         Eq. (1) with Eq. (5), beta = 1: each sample contributes ``f / sum_k n_k p_k``
``power`` (beta=2)                  Eq. (1) with Eq. (5)
``maximum``                         Veach's maximum heuristic (w = 1 for the largest ``n_i p_i``; ties: first)
``cutoff`` (alpha=0.1)              Veach's cutoff heuristic: ``n_i p_i < alpha max_k n_k p_k`` -> 0, rest balance
``technique`` (index, required)     one technique alone: ``(1/n_i) sum_j f(X_ij)/p_i(X_ij)`` over its own samples
``control-variate`` (alpha,         Eq. (16) with a given alpha: N numbers, N x C, a tensor ``[*batch, N]`` /
required)                           ``[*batch, N, C]``, or ``exact`` (the 1-D lab: the exact solution of Eq. 12)
``direct``                          Alg. 2: ``<A>, <b>`` by Eq. (21)-(22) over all K iterations, one solve of
                                    Eq. (12), ``sum(alpha)`` (Eq. 24). Biased, consistent (~1/K)
``direct-uncorrelated``             Sec. 7.4: ``<A>`` from an independent sample set -- keyword ``matrix_pdf``
                                    ``[*batch, K2, M, N]`` -- else even iterations -> ``<A>``, odd -> ``<b>``
                                    (needs K >= 2; then only the odd iterations' f is used). Streamed by the
                                    global iteration index.
``progressive`` (update_step=1)     Alg. 1: alpha = 0 (balance) at iteration 0, re-solved at ``it >= 1``,
                                    ``it % U == 0`` from the previous iterations' ``<A>, <b>``; Eq. (16) per
                                    iteration, averaged. Unbiased. Safe early solves: the plain solve only
                                    where it beats balance out of sample (two parity folds), else a ridge
                                    toward alpha = 0 that vanishes as 1/samples
                                    (:mod:`mislab.estimators.progressive`). Vectorized: one batched solve.
``progressive-uncorrelated``        Sec. 7.4, Alg. 1 with ``<A>`` at iteration t from the first ``min(t+1, K2)``
(update_step=1)                     iterations of ``matrix_pdf`` (or of the even iterations; the estimate
                                    then averages Eq. 16 over the odd iterations only); the same safe early
                                    solves (folds of the paired iterations). Unbiased.
``cross-fit`` (folds=8,              Beyond the paper: iteration j in fold ``j mod folds``; each fold's alpha
safeguard=true)                     solved (Eq. 12, 21-22) from the OTHER folds, Eq. (16) per iteration with it,
                                    averaged. Unbiased for every K, MSE -> V_opt / K. ``safeguard``: per fold
                                    the plain solve only where it beats balance in an inner cross-validation
                                    over the other folds, else the Progressive ridge
                                    (:mod:`mislab.estimators.crossfit`). Streamed by the global index.
``direct-block`` (block_size=8)     Beyond the paper: Direct with only the diagonal blocks of ``<A>`` (consecutive
                                    techniques, ``block_size`` each), Eq. (16) with that alpha: ``N B`` instead
                                    of ``N^2 / 2`` products per sample. Biased ~1/K like Direct; MSE ->
                                    ``V_cv(A_B^+ b) / K >= V_opt / K`` (:mod:`mislab.estimators.blockwise`).
``fan2006`` (skip=null,             Sec. 7.5 / 8.4: Owen-Zhou regression with regressor ``skip`` dropped (null:
batch_size=null,                    the last technique, N - 1), solved per batch of ``batch_size`` samples
regularization=0)                   (null: 8 rounded up to whole iterations dividing K), batch intercepts
                                    averaged (not consistent). ``regularization``: ridge on the control
                                    coefficients. With 0 and one batch == ``direct``.
==================================  ======================================================================

Optimal methods also accept solver options: ``solver`` (``"ldl"`` default, ``"pinv"``), ``rcond``
(relative cutoff, default ``1000 eps``), ``regularization`` (ridge, relative to ``mean(diag A)``);
see :mod:`mislab.estimators.solve`. An option a method does not have, a missing required option and
a value out of range are ``ValueError`` naming the option.

Conventions
-----------
* Pooled density: ``S = 1 / sum_k n_k p_k(x)`` (Eq. 21-22), ``W = S p(x)``. A sample where every pdf
  is 0 contributes nothing (``0/0 := 0``): its weights and its W vector are 0. Samples with
  ``f = 0`` are kept (Sec. 7.3): they contribute to ``<A>`` and, under Eq. (16), to the estimate.
* Undrawable sample (its own technique's pdf is 0 there while f != 0 -- an inconsistency between
  ``sample()`` and ``pdf()``): every method treats its f as 0 (Veach's ``w_t = 0`` where ``p_t = 0``;
  renderers drop such samples; applied with the value checks, i.e. unless ``validate=False``). It
  still counts as a drawn sample: like any ``f = 0`` sample it
  enters ``<A>`` and, under Eq. 16, the estimate; ``weights("optimal")`` gives it the balance weights.
  So balance, power at every beta (continuous at beta = 1), maximum, cutoff, technique,
  control-variate, direct, progressive, the uncorrelated variants and fan2006 all agree with the same
  input where that f is set to 0.
* Scale safety: finite input gives a finite answer whenever the answer is representable. Weights
  and per-sample factors use ``n_k p_k / max_j n_j p_j`` and divisions (never a reciprocal that
  overflows), so subnormal pdfs (one technique at 1e-320; all of f and pdf at 1e-310) and pooled
  densities that overflow (pdfs near 1e308) give the ordinary answer; where a result overflows in
  intermediate sums (f near the dtype's maximum) it is recomputed with f divided by a per-problem
  power of two (exact), and the accumulators keep their f-proportional state so divided. Ordinary
  inputs take the unchanged fast path (a few cheap reductions decide).
* Normalization: ``<A> = (1/K) sum_iterations sum_samples W W^T``, ``<b> = (1/K) sum f S W``, so
  ``A alpha = b`` is Eq. (12) for the per-iteration counts ``n_i`` and ``counts . <b>`` is the
  balance estimate of F.
* Singular/near-singular ``<A>`` (duplicated technique, convex combination, K = 1, a technique with
  pdf 0 everywhere): pivot-dropping LDL^T solve, finite; ``sum(alpha)`` unaffected because the
  null vectors of A sum to zero (Appendix C). ``f = 0`` everywhere gives exactly 0.
* Multichannel ``f [..., C]``: A shared across channels, b and alpha per channel ``[*batch, N, C]``.
* Differentiable (autograd into f and pdf), float32 and float64; no Python loops over samples,
  iterations or problems (only over the N techniques inside the small solve).

Other entry points
------------------
* ``weights(method, pdf, counts, f=None, alpha=None, **options) -> [*batch, K, M, N]`` -- w_i at every
  sample of every method with per-sample weights (the heuristics; Eq. 13 for ``control-variate``,
  ``direct`` and its alias ``optimal``); ``average_weights`` (mean over samples, for false-colour maps)
  and ``contribution_shares(alpha)`` (``alpha_i / sum alpha``).
* Streaming: every method's ``WEIGHTINGS`` entry has a streaming combiner (``entry.combiner(spec,
  context)``: blocks of iterations in, the estimate out; memory per problem independent of K).
* ``technique_matrix_and_contributions(f, pdf, counts)`` (Eq. 21-22), ``technique_matrix(pdf, counts)``,
  ``solve_alpha(A, b, ...)``.
* Streaming: ``OptimalMISAccumulator`` (Direct; state A, b per problem; pixel chunks via
  ``batch_index``), ``ProgressiveMISAccumulator`` (Alg. 1 across iteration chunks, honours U; equal to
  ``progressive_estimates`` for any chunking). dtype, batch shape and channels are fixed by the
  construction or the first update; a chunk that differs raises ``ValueError`` naming the argument.
* ``set_fused_accumulation(True)``: opt-in ``torch.compile`` fusion of Eq. 21-22 (no-grad inputs only).
* ``progressive_estimates`` / ``direct_running_estimates``: per-iteration / per-prefix values
  ``[*batch, K, C]`` for convergence plots.
"""

from .accumulate import (
    OptimalMISAccumulator,
    set_fused_accumulation,
    technique_matrix,
    technique_matrix_and_contributions,
)
from . import api as _api
from .api import average_weights, contribution_shares, estimate, weights
from .crossfit import crossfit_estimate
from .fan import fan2006_estimate
from .optimal import (
    control_variate_estimate,
    direct_estimate,
    direct_running_estimates,
    optimal_weights,
)
from .progressive import ProgressiveMISAccumulator, ProgressiveUncorrelatedAccumulator, progressive_estimates
from .registry import WEIGHTINGS, WeightingContext, WeightingMethod
from .solve import solve_alpha


def __getattr__(name: str):
    """``METHODS`` (every registered method) and ``WEIGHT_METHODS`` (those with per-sample weights, and
    the alias ``optimal``): read from the registry each time, so plugins registered later are included."""
    if name in ("METHODS", "WEIGHT_METHODS"):
        return getattr(_api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "METHODS",
    "WEIGHT_METHODS",
    "OptimalMISAccumulator",
    "ProgressiveMISAccumulator",
    "ProgressiveUncorrelatedAccumulator",
    "WEIGHTINGS",
    "WeightingContext",
    "WeightingMethod",
    "average_weights",
    "contribution_shares",
    "control_variate_estimate",
    "crossfit_estimate",
    "direct_estimate",
    "direct_running_estimates",
    "estimate",
    "fan2006_estimate",
    "optimal_weights",
    "progressive_estimates",
    "set_fused_accumulation",
    "solve_alpha",
    "technique_matrix",
    "technique_matrix_and_contributions",
    "weights",
]
