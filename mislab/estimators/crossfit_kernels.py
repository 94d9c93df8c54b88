"""Fused per-problem kernels (numba) for the cross-fitted estimator (:mod:`mislab.estimators.crossfit`).

Two kernels, one pass per problem each, the same math as the eager torch code of the cross-fit module:

* :func:`fold_statistics` -- a block's Eq. 21-22 sums per iteration, added into the fold sums
  ``[A | b]``, ``[Q | r]`` of the fold ``j mod F`` of each iteration (the eager code: the per-iteration
  sums, then four one-hot einsums);
* :func:`crossfit_final` -- the final stage after the last block: the other-fold sums, the
  safeguard's ``F (F - 1) / 2`` inner plain solves and their held-out excess over balance, per fold
  the plain and / or the ridge solve (``(<A> + lambda diag(1/n)) alpha = <b>``, the ridge of
  :mod:`mislab.estimators.progressive`), and the Eq. 16 estimate. The eager code spends ~30 torch
  operations on tensors with trailing dims ``N x C`` (``N = 2``, ``C = 1-3``: overhead and strided
  reductions, ~15-30 us per problem); here it is a few hundred FLOPs per solve.

The solves are the pivot-dropping ``L D L^T`` of :func:`mislab.estimators.solve._ldl_solve` (same
order, same pivot test ``d_j > rcond A_jj``, ``solve_alpha``'s ``regularization`` added as
``lambda mean(diag) I`` first) -- the elimination of ``numba_kernels``' LDL kernel, restated here so
that this module reads only public names of the others. Results equal the eager path to rounding
(the sums are reassociated). The plain-or-ridge decision subtracts the rounding bound of the excess
(ties go to the ridge, as in the eager code); a decision whose excess lies just outside that bound can
still go either way in float32 (a choice between two unbiased alphas either way).

The final stage runs ``LANES`` problems side by side (the lane index last in every scratch array,
innermost in every loop, so the loops are SIMD; the batch is padded with zero sums to a multiple):
one problem's small solves are a chain of dependent divisions, independent across problems.

Used only where :func:`mislab.estimators.numba_kernels.usable` holds (CPU float32 / float64, no
gradients, the compiled-kernel switch on) and the solver is ``ldl``; everything else runs the eager
torch code. The kernels compute in the input dtype, release the GIL (``nogil``: render threads run
them concurrently) and are cached on disk (``cache=True``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

try:  # numba is a dependency; without it numba_kernels.usable is False and this module is not called
    import numba
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None

__all__ = ["fold_statistics", "crossfit_final"]


def _constants(dtype: torch.dtype) -> np.ndarray:
    """``[1, eps]`` in the kernel dtype (numba literals would be float64)."""
    numpy_dtype = np.float32 if dtype == torch.float32 else np.float64
    return np.array([1.0, np.finfo(numpy_dtype).eps], dtype=numpy_dtype)


if numba is not None:
    from mislab import numba_cache
    from mislab.estimators import numba_kernels
    from mislab.estimators.numba_kernels import ldl_solve_lanes

    # the final stage inlines numba_kernels' compiled solver: an edit there must invalidate this module's cache
    numba_cache.refresh_dependent_cache(__file__, [numba_kernels.__file__])
    _kernel = numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy", nogil=True)

    @_kernel
    def _fold_statistics_kernel(pdf, f, counts, constants, start, state):  # pragma: no cover - compiled
        """Eq. 21-22 per iteration into the fold sums, from the samples: ``pdf [B, k, M, N]``, ``f [B, k, M, C]``
        -> ``state [B, F, 2, N, N + C]`` (+=). Per sample ``S = 1/q`` (``q = sum_k n_k p_k``) where q is a
        normal finite number, else the ratio form ``W = (p / l) / sum_k n_k (p_k / l)``, ``l = max_k n_k p_k``
        (0 where every pdf is 0), as :mod:`mislab.estimators.pooled`; ``W = S p``, ``f S``; iteration p of
        the block (global index ``start + p``) adds ``sum_s W W^T``, ``sum_s W (f S)^T`` to fold
        ``(start + p) mod F``'s ``[A | b]`` and ``(1 - g)(1 - g)^T``, ``(1 - g) F^b`` to its ``[Q | r]``."""
        problems, iterations, samples, size = pdf.shape
        channels = f.shape[3]
        folds = state.shape[1]
        one, tiny, infinity = constants[0], constants[1], constants[2]
        zero = one - one
        weights = np.empty(size, dtype=pdf.dtype)
        f_scaled = np.empty(channels, dtype=pdf.dtype)
        matrix = np.empty((size, size), dtype=pdf.dtype)
        contributions = np.empty((size, channels), dtype=pdf.dtype)
        deviation = np.empty(size, dtype=pdf.dtype)
        balance = np.empty(channels, dtype=pdf.dtype)
        for b in range(problems):
            for p in range(iterations):
                fold = (start + p) % folds
                for i in range(size):
                    deviation[i] = one
                    for j in range(size):
                        matrix[i, j] = zero
                    for c in range(channels):
                        contributions[i, c] = zero
                for c in range(channels):
                    balance[c] = zero
                for s in range(samples):
                    pooled = zero
                    for k in range(size):
                        pooled += counts[k] * pdf[b, p, s, k]
                    if pooled >= tiny and pooled < infinity:
                        reciprocal = one / pooled
                        for k in range(size):
                            weights[k] = pdf[b, p, s, k] * reciprocal
                        for c in range(channels):
                            f_scaled[c] = f[b, p, s, c] * reciprocal
                    else:
                        largest = counts[0] * pdf[b, p, s, 0]
                        for k in range(1, size):
                            largest = max(largest, counts[k] * pdf[b, p, s, k])
                        if not largest > 0:  # every pdf 0: the sample contributes nothing
                            continue
                        ratio_sum = zero
                        for k in range(size):
                            ratio_sum += counts[k] * (pdf[b, p, s, k] / largest)
                        reciprocal = one / ratio_sum
                        for k in range(size):
                            weights[k] = (pdf[b, p, s, k] / largest) * reciprocal
                        for c in range(channels):
                            f_scaled[c] = (f[b, p, s, c] / largest) * reciprocal
                    for i in range(size):
                        w_i = weights[i]
                        deviation[i] -= w_i
                        for j in range(size):
                            matrix[i, j] += w_i * weights[j]
                        for c in range(channels):
                            contributions[i, c] += w_i * f_scaled[c]
                    for c in range(channels):
                        balance[c] += f_scaled[c]
                for i in range(size):
                    for j in range(size):
                        state[b, fold, 0, i, j] += matrix[i, j]
                        state[b, fold, 1, i, j] += deviation[i] * deviation[j]
                    for c in range(channels):
                        state[b, fold, 0, i, size + c] += contributions[i, c]
                        state[b, fold, 1, i, size + c] += deviation[i] * balance[c]

LANES = 32
"""Problems the final-stage kernel processes side by side (one SIMD lane each): the small solves of one
problem are a chain of dependent divisions and short loops; across problems they are independent. The kernel
reads the count at run time (``lane_count``; as :data:`mislab.estimators.numba_kernels.LANES`: a compile-time
count is unrolled and not vectorized). Measured (one thread, CPU time, K = 16, 8 folds, whole cross-fit estimate
per problem, shared machine), compile-time 8 lanes -> run-time 32: float32 N = 2 3.85 -> 2.47 us, N = 4
5.66 -> 3.45 us, N = 8 19.5 -> 13.3 us."""

if numba is not None:

    @_kernel
    def _final_lanes_kernel(state, fold_iterations, counts, constants, safeguard, rcond, regularization, out, lane_count):  # pragma: no cover
        """The cross-fitted estimate (:func:`mislab.estimators.crossfit._from_folds`, same rule), ``lane_count``
        problems at a time: ``state [B, F, 2, N, N + C]`` fold sums (``[A | b]``, ``[Q | r]``, full symmetric
        blocks; B a multiple of ``lane_count``), ``fold_iterations [F]`` (K_k), ``counts [N]`` -> ``out [B, C]``.
        Per problem: the sums over all folds; the safeguard's plain solve per inner pair k < l (of the folds
        != k, l) and its held-out excess over balance minus the rounding bound; per fold the plain and the
        ridge solve of the folds != k, selected per channel; Eq. 16 on fold k."""
        problems, folds, size = state.shape[0], state.shape[1], state.shape[3]
        width = state.shape[4]
        channels = width - size
        one = constants[0]
        zero = one - one
        two = one + one
        pairs = folds * (folds - 1) // 2
        rounding = (size + 2 * folds) * constants[1]  # the tie tolerance of the decision (crossfit._inner_excess)
        iterations = zero
        for k in range(folds):
            iterations += fold_iterations[k]
        dtype = state.dtype
        sums = np.empty((folds, 2, size, width, lane_count), dtype=dtype)  # this block's fold sums, lane last
        total = np.empty((size, width, lane_count), dtype=dtype)
        system = np.empty((2, size, size, lane_count), dtype=dtype)  # [plain, ridge]
        right = np.empty((1, size, channels, lane_count), dtype=dtype)
        solution = np.empty((2, size, channels, lane_count), dtype=dtype)
        pair_alpha = np.empty((pairs, size, channels, lane_count), dtype=dtype)
        pair_balance = np.empty((pairs, channels, lane_count), dtype=dtype)
        deviation = np.empty((folds, size, lane_count), dtype=dtype)
        excess = np.zeros((folds, channels, lane_count), dtype=dtype)
        held_balance = np.empty((folds, size, channels, lane_count), dtype=dtype)
        scale = np.empty((channels, lane_count), dtype=dtype)
        product = np.empty(lane_count, dtype=dtype)
        quadratic = np.empty(lane_count, dtype=dtype)
        linear = np.empty(lane_count, dtype=dtype)
        bound = np.empty(lane_count, dtype=dtype)
        product_bound = np.empty(lane_count, dtype=dtype)
        work = np.empty((size, size, lane_count), dtype=dtype)
        pivot_inverse = np.empty((size, lane_count), dtype=dtype)
        column = np.empty((size, lane_count), dtype=dtype)
        ridge = np.empty(lane_count, dtype=dtype)
        estimate = np.empty((channels, lane_count), dtype=dtype)
        for block in range(problems // lane_count):
            first = block * lane_count
            for lane in range(lane_count):  # transpose the block: lane last
                for k in range(folds):
                    for pair in range(2):
                        for i in range(size):
                            for j in range(width):
                                sums[k, pair, i, j, lane] = state[first + lane, k, pair, i, j]
            for i in range(size):
                for j in range(width):
                    for lane in range(lane_count):
                        total[i, j, lane] = sums[0, 0, i, j, lane]
                    for k in range(1, folds):
                        for lane in range(lane_count):
                            total[i, j, lane] += sums[k, 0, i, j, lane]
            for k in range(folds):  # d_k = K_k - A_k n
                for i in range(size):
                    for lane in range(lane_count):
                        deviation[k, i, lane] = fold_iterations[k]
                    for j in range(size):
                        for lane in range(lane_count):
                            deviation[k, i, lane] -= sums[k, 0, i, j, lane] * counts[j]
            for c in range(channels):
                for lane in range(lane_count):
                    estimate[c, lane] = zero
                for i in range(size):
                    for lane in range(lane_count):
                        estimate[c, lane] += counts[i] * total[i, size + c, lane]
            if safeguard:
                p = 0
                for k in range(folds):
                    for l in range(k + 1, folds):
                        for i in range(size):
                            for j in range(i + 1):
                                for lane in range(lane_count):
                                    system[0, i, j, lane] = total[i, j, lane] - (sums[k, 0, i, j, lane] + sums[l, 0, i, j, lane])
                            for c in range(channels):
                                for lane in range(lane_count):
                                    right[0, i, c, lane] = total[i, size + c, lane] - (sums[k, 0, i, size + c, lane]
                                                                                       + sums[l, 0, i, size + c, lane])
                        ldl_solve_lanes(system, 0, right, 0, rcond, regularization, work, pivot_inverse, column, pair_alpha, p)
                        fit_iterations = max(iterations - (fold_iterations[k] + fold_iterations[l]), one)
                        for c in range(channels):
                            for lane in range(lane_count):
                                pair_balance[p, c, lane] = zero
                            for i in range(size):
                                for lane in range(lane_count):
                                    pair_balance[p, c, lane] += counts[i] * right[0, i, c, lane]
                            for lane in range(lane_count):
                                pair_balance[p, c, lane] = pair_balance[p, c, lane] / fit_iterations
                        p += 1
                for c in range(channels):
                    for lane in range(lane_count):
                        scale[c, lane] = zero
                    for q in range(pairs):
                        for i in range(size):
                            for lane in range(lane_count):
                                scale[c, lane] = max(scale[c, lane], abs(pair_alpha[q, i, c, lane]))
                    for lane in range(lane_count):
                        scale[c, lane] = scale[c, lane] if scale[c, lane] > 0 else one
                for q in range(pairs):
                    for c in range(channels):
                        for i in range(size):
                            for lane in range(lane_count):
                                pair_alpha[q, i, c, lane] = pair_alpha[q, i, c, lane] / scale[c, lane]
                        for lane in range(lane_count):
                            pair_balance[q, c, lane] = pair_balance[q, c, lane] / scale[c, lane]
                for k in range(folds):
                    for c in range(channels):
                        for lane in range(lane_count):
                            excess[k, c, lane] = zero
                        for i in range(size):
                            for lane in range(lane_count):
                                held_balance[k, i, c, lane] = sums[k, 1, i, size + c, lane] / scale[c, lane]
                p = 0
                for k in range(folds):
                    for l in range(k + 1, folds):
                        for side in range(2):  # pair (k, l) scored on l for fold k, on k for fold l
                            held = l if side == 0 else k
                            owner = k if side == 0 else l
                            for c in range(channels):
                                for lane in range(lane_count):
                                    quadratic[lane] = zero
                                    linear[lane] = zero
                                    bound[lane] = zero
                                for i in range(size):
                                    for lane in range(lane_count):
                                        product[lane] = zero
                                        product_bound[lane] = zero
                                    for j in range(size):
                                        for lane in range(lane_count):
                                            product[lane] += sums[held, 1, i, j, lane] * pair_alpha[p, j, c, lane]
                                            product_bound[lane] += abs(sums[held, 1, i, j, lane]) * abs(pair_alpha[p, j, c, lane])
                                    for lane in range(lane_count):
                                        a_i = pair_alpha[p, i, c, lane]
                                        quadratic[lane] += a_i * product[lane]
                                        linear[lane] += a_i * (held_balance[held, i, c, lane]
                                                               - deviation[held, i, lane] * pair_balance[p, c, lane])
                                        bound[lane] += abs(a_i) * (product_bound[lane] + two * (
                                            abs(held_balance[held, i, c, lane])
                                            + abs(deviation[held, i, lane]) * abs(pair_balance[p, c, lane])))
                                for lane in range(lane_count):
                                    excess[owner, c, lane] += quadratic[lane] + two * linear[lane] + rounding * bound[lane]
                        p += 1
            for k in range(folds):  # alpha_k from the folds != k (plain and ridge); Eq. 16 on fold k
                for i in range(size):
                    for j in range(size):
                        for lane in range(lane_count):
                            value = total[i, j, lane] - sums[k, 0, i, j, lane]
                            system[0, i, j, lane] = value
                            system[1, i, j, lane] = value
                    for c in range(channels):
                        for lane in range(lane_count):
                            right[0, i, c, lane] = total[i, size + c, lane] - sums[k, 0, i, size + c, lane]
                for lane in range(lane_count):  # ridge lambda = sum n_k A_kk / (sum_live n_k * n^T A n) (progressive.ridge_strength)
                    quadratic[lane] = zero  # sum n_k A_kk
                    linear[lane] = zero  # sum_live n_k
                    ridge[lane] = zero  # n^T A n
                for i in range(size):
                    for j in range(size):
                        for lane in range(lane_count):
                            ridge[lane] += system[0, i, j, lane] * (counts[i] * counts[j])
                    for lane in range(lane_count):
                        quadratic[lane] += system[0, i, i, lane] * counts[i]
                        linear[lane] += counts[i] if system[0, i, i, lane] > 0 else zero
                for lane in range(lane_count):
                    ridge[lane] = quadratic[lane] / (max(linear[lane], one) * max(ridge[lane], one))
                for which in range(2 if safeguard else 1):  # the plain solve, then the ridge one (one call site)
                    if which == 1:
                        for i in range(size):
                            for lane in range(lane_count):
                                system[1, i, i, lane] = system[1, i, i, lane] + ridge[lane] / counts[i]
                    ldl_solve_lanes(system, which, right, 0, rcond, regularization, work, pivot_inverse, column,
                                    solution, which)
                for c in range(channels):
                    for lane in range(lane_count):
                        product[lane] = zero
                    for i in range(size):
                        for lane in range(lane_count):
                            plain = (not safeguard) or excess[k, c, lane] < 0
                            product[lane] += (solution[0, i, c, lane] if plain else solution[1, i, c, lane]) * deviation[k, i, lane]
                    for lane in range(lane_count):
                        estimate[c, lane] += product[lane]
            for lane in range(lane_count):
                for c in range(channels):
                    out[first + lane, c] = estimate[c, lane] / iterations


def fold_statistics(f: Tensor, pdf: Tensor, counts: Sequence[int], folds: int, start: int) -> Tensor:
    """:func:`mislab.estimators.crossfit.fold_statistics` in one pass per problem: ``f [*, k, M, C]``,
    ``pdf [*, k, M, N]`` -> ``[*, folds, 2 N (N + C)]`` (packed fold layout). Only when ``numba_kernels.usable``."""
    batch, iterations, samples, size = pdf.shape[:-3], pdf.shape[-3], pdf.shape[-2], pdf.shape[-1]
    channels = f.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    state = pdf.new_zeros(problems, folds, 2, size, size + channels)
    if problems and iterations:
        numpy_dtype = np.float32 if pdf.dtype == torch.float32 else np.float64
        constants = np.array([1.0, np.finfo(numpy_dtype).tiny, np.inf], dtype=numpy_dtype)
        _fold_statistics_kernel(pdf.detach().reshape(problems, iterations, samples, size).contiguous().numpy(),
                                f.detach().reshape(problems, iterations, samples, channels).contiguous().numpy(),
                                np.asarray(counts, dtype=numpy_dtype), constants, int(start), state.numpy())
    return state.reshape(*batch, folds, 2 * size * (size + channels))


def crossfit_final(packed: Tensor, fold_iterations: Sequence[int], counts: Sequence[int], safeguard: bool,
                   rcond: float, regularization: float) -> Tensor:
    """The cross-fitted estimate from the fold sums ``packed [*, F, 2 N (N + C)]`` with ``fold_iterations``
    (K_k): ``[*, C]``, one pass per problem (the ``ldl`` solver; ``rcond`` resolved, ``regularization`` >= 0).
    Only when ``numba_kernels.usable``."""
    size = len(counts)
    batch, folds, width = packed.shape[:-2], packed.shape[-2], packed.shape[-1]
    channels = width // (2 * size) - size
    problems = int(np.prod(batch, dtype=np.int64))
    constants = _constants(packed.dtype)
    out = packed.new_zeros(problems, channels)
    if problems and channels:
        state = packed.detach().reshape(problems, folds, 2, size, size + channels)
        padded = -(-problems // LANES) * LANES  # a multiple of LANES: zero sums (finite, discarded) fill the last block
        if padded > problems:
            state = torch.cat([state, state.new_zeros(padded - problems, *state.shape[1:])])
        result = out if padded == problems else packed.new_zeros(padded, channels)
        _final_lanes_kernel(state.contiguous().numpy(), np.asarray(fold_iterations, dtype=constants.dtype),
                            np.asarray(counts, dtype=constants.dtype), constants, bool(safeguard), float(rcond),
                            float(regularization), result.numpy(), LANES)
        out = result[:problems]
    return out.reshape(*batch, channels)
