"""Fused per-problem kernels (numba) for the estimator hot path: Eq. 21-22 sums, Alg. 1, and the heuristics'
Eq. 1 estimates (balance, power, maximum, cutoff) with the undrawable-sample test of the value checks.

The eager torch code makes one pass over memory per operation (``q = p . n``, ``1/q``, ``W = S p``,
two batched matrix products); these kernels read each problem's ``pdf [K*M, N]`` and ``f [K*M, C]``
once and keep everything else in L1 (the scratch ``W^T [N, K*M]`` of one problem), so the cost per
sample is a few nanoseconds (measured by ``scripts/bench_estimators.py``).

Used only where it gives the eager path's result to rounding and nothing needs gradients:
CPU tensors of float32 / float64, none requiring grad, numba importable, and the switch
:func:`set_compiled_kernels` on (default). Everything else -- autograd through :func:`estimate`
(the design module differentiates it), other devices, the ``pinv`` solver -- runs the eager torch code.
The kernels compute in the input dtype; numba compiles once per dtype and caches the machine code
on disk (``cache=True``), so the compile (a few seconds) is paid once per installation, not per run.

Numerics match :mod:`mislab.estimators.pooled`: per sample ``S = 1/q`` where ``q`` is a normal finite
number, else the ratio form ``W = (p / l) / sum_k n_k (p_k / l)``, ``l = max_k n_k p_k`` (0 where every
pdf is 0); the eager code picks the form per array, the kernel per sample -- equal to rounding.
The sums over samples are reassociated (SIMD), as a BLAS matrix product is.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor

try:  # numba is a dependency; without it (or on a platform it does not support) the eager path runs
    import numba
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None

_switch = {"enabled": numba is not None}


def set_compiled_kernels(enabled: bool = True) -> None:
    """Use the numba kernels where they apply (default on when numba imports); off: always eager torch."""
    _switch["enabled"] = bool(enabled) and numba is not None


@contextmanager
def compiled_kernels(enabled: bool) -> Iterator[None]:
    """Context manager form of :func:`set_compiled_kernels` (restores the previous setting)."""
    previous = _switch["enabled"]
    set_compiled_kernels(enabled)
    try:
        yield
    finally:
        _switch["enabled"] = previous


def usable(*tensors: Tensor | None) -> bool:
    """True when the kernels may replace the eager code for these tensors: switch on, all on the CPU,
    float32/float64 of one dtype, none requiring grad."""
    if not _switch["enabled"]:
        return False
    dtype = None
    for tensor in tensors:
        if tensor is None:
            continue
        if tensor.requires_grad or tensor.device.type != "cpu" or tensor.dtype not in (torch.float32, torch.float64):
            return False
        if dtype is not None and tensor.dtype != dtype:
            return False
        dtype = tensor.dtype
    return True


def _constants(dtype: torch.dtype) -> np.ndarray:
    """``[1, smallest normal, inf]`` in the kernel dtype (numba literals would be float64)."""
    numpy_dtype = np.float32 if dtype == torch.float32 else np.float64
    return np.array([1.0, np.finfo(numpy_dtype).tiny, np.inf], dtype=numpy_dtype)


if numba is not None:
    _kernel = numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy", nogil=True)
    _inlined = numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy", inline="always")  # no per-call refcounts

    @_kernel
    def _pooled_terms_safe(pdf, f, counts, constants, scaled, f_scaled):  # pragma: no cover - compiled
        """Ratio form of ``W``, ``f S`` for every sample of one problem (``pdf [S, N]``, ``f [S, C]`` into
        ``scaled [N, S]``, ``f_scaled [C, S]``): ``l = max_k n_k p_k``, ``W = (p / l) / sum_k n_k (p_k / l)``;
        0 where every pdf is 0. Used for a problem where some ``q`` is subnormal, 0 or overflows."""
        samples, size = pdf.shape
        channels = f.shape[1]
        one = constants[0]
        for s in range(samples):
            largest = counts[0] * pdf[s, 0]
            for k in range(1, size):
                largest = max(largest, counts[k] * pdf[s, k])
            if not largest > 0:  # every pdf 0: the sample contributes nothing (0/0 := 0)
                for k in range(size):
                    scaled[k, s] = 0 * one
                for c in range(channels):
                    f_scaled[c, s] = 0 * one
                continue
            ratio_sum = counts[0] * (pdf[s, 0] / largest)
            for k in range(1, size):
                ratio_sum += counts[k] * (pdf[s, k] / largest)
            reciprocal = one / ratio_sum
            for k in range(size):
                scaled[k, s] = (pdf[s, k] / largest) * reciprocal
            for c in range(channels):
                f_scaled[c, s] = (f[s, c] / largest) * reciprocal

    @_inlined
    def _gram_lower(rows, gram):  # pragma: no cover - compiled
        """``gram[i, j] = rows[i] . rows[j]`` for ``j <= i`` (``rows [R, S]``, ``gram [R, R]``), four rows ``i``
        per pass over a row ``j`` (independent accumulators: the dot products are not latency bound)."""
        count, samples = rows.shape
        zero = 0 * rows[0, 0] if samples else rows.dtype.type(0)
        for j in range(count):
            i = j
            while i + 3 < count:
                t0 = zero
                t1 = zero
                t2 = zero
                t3 = zero
                for s in range(samples):
                    w = rows[j, s]
                    t0 += rows[i, s] * w
                    t1 += rows[i + 1, s] * w
                    t2 += rows[i + 2, s] * w
                    t3 += rows[i + 3, s] * w
                gram[i, j] = t0
                gram[i + 1, j] = t1
                gram[i + 2, j] = t2
                gram[i + 3, j] = t3
                i += 4
            while i < count:
                t0 = zero
                for s in range(samples):
                    t0 += rows[i, s] * rows[j, s]
                gram[i, j] = t0
                i += 1

    @_inlined
    def _pooled_rows(pdf, f, g, counts, constants, rows, reciprocal):  # pragma: no cover - compiled
        """Rows ``[W_1..W_N, (f S)_1..(f S)_C, 1]`` ``[N + C + 1, S]`` of the samples of group g of
        ``pdf [G, S, N]``, ``f [G, S, C]`` (Eq. 22, transposed so that the loops over samples are SIMD):
        ``S = 1/q`` where every ``q`` of the group is normal and finite, else the ratio form.
        ``reciprocal [S]`` is scratch."""
        samples, size = pdf.shape[1], pdf.shape[2]
        channels = f.shape[2]
        one, tiny, infinity = constants[0], constants[1], constants[2]
        for k in range(size):
            for s in range(samples):
                rows[k, s] = pdf[g, s, k]
        for s in range(samples):
            rows[size + channels, s] = one
            reciprocal[s] = counts[0] * rows[0, s]
        for k in range(1, size):
            for s in range(samples):
                reciprocal[s] += counts[k] * rows[k, s]
        outside = 0
        for s in range(samples):
            pooled = reciprocal[s]
            outside += (pooled < tiny) | (pooled >= infinity) | (pooled != pooled)
            reciprocal[s] = one / pooled
        if outside:
            _pooled_terms_safe(pdf[g], f[g], counts, constants, rows[:size], rows[size:size + channels])
            return
        for k in range(size):
            for s in range(samples):
                rows[k, s] *= reciprocal[s]
        for c in range(channels):
            for s in range(samples):
                rows[size + c, s] = f[g, s, c] * reciprocal[s]

    @_kernel
    def _group_sums_kernel(pdf, f, counts, constants, matrix, contributions, scaled_sum, balance):  # pragma: no cover
        """Per group g (a problem, or one iteration of one): ``matrix[g] = sum_s W W^T``,
        ``contributions[g] = sum_s W (f S)^T``, ``scaled_sum[g] = sum_s W``, ``balance[g] = sum_s f S``
        over the S samples of ``pdf [G, S, N]``, ``f [G, S, C]`` (Eq. 21-22): all four are blocks of the
        Gram matrix of the rows ``[W, f S, 1]``."""
        groups, samples, size = pdf.shape
        channels = f.shape[2]
        count = size + channels + 1
        rows = np.empty((count, samples), dtype=pdf.dtype)
        gram = np.empty((count, count), dtype=pdf.dtype)
        reciprocal = np.empty(samples, dtype=pdf.dtype)
        ones = size + channels
        for g in range(groups):
            _pooled_rows(pdf, f, g, counts, constants, rows, reciprocal)
            _gram_lower(rows, gram)
            for i in range(size):
                for j in range(i + 1):
                    matrix[g, i, j] = gram[i, j]
                    matrix[g, j, i] = gram[i, j]
                for c in range(channels):
                    contributions[g, i, c] = gram[size + c, i]
                scaled_sum[g, i] = gram[ones, i]
            for c in range(channels):
                balance[g, c] = gram[ones, size + c]


def group_sums(f: Tensor, pdf: Tensor, counts: Sequence[int], group_dims: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Eq. 21-22 sums over the trailing ``group_dims`` sample dims (2: over K and M, the Direct sums;
    1: over M, per iteration) of ``f [*, K, M, C]``, ``pdf [*, K, M, N]``: ``sum W W^T [.., N, N]``,
    ``sum W (f S)^T [.., N, C]``, ``sum W [.., N]``, ``sum f S [.., C]`` (``..`` = the leading dims).
    Only call when :func:`usable`."""
    size, channels = pdf.shape[-1], f.shape[-1]
    leading = pdf.shape[:-1 - group_dims]
    groups, samples = int(np.prod(leading, dtype=np.int64)), int(np.prod(pdf.shape[-1 - group_dims:-1], dtype=np.int64))
    pdf_groups = pdf.detach().reshape(groups, samples, size)
    f_groups = f.detach().reshape(groups, samples, channels)
    matrix = pdf.new_empty(groups, size, size)
    contributions = pdf.new_empty(groups, size, channels)
    scaled_sum = pdf.new_empty(groups, size)
    balance = pdf.new_empty(groups, channels)
    if groups and samples:
        _group_sums_kernel(pdf_groups.contiguous().numpy(), f_groups.contiguous().numpy(),
                           np.asarray(counts, dtype=_constants(pdf.dtype).dtype), _constants(pdf.dtype),
                           matrix.numpy(), contributions.numpy(), scaled_sum.numpy(), balance.numpy())
    elif groups:
        for tensor in (matrix, contributions, scaled_sum, balance):
            tensor.zero_()
    return (matrix.reshape(*leading, size, size), contributions.reshape(*leading, size, channels),
            scaled_sum.reshape(*leading, size), balance.reshape(*leading, channels))


if numba is not None:

    @_inlined
    def _ldl_solve_one(matrix, mp, columns, cp, rcond, regularization, work, pivot_inverse, alpha, ap):  # pragma: no cover
        """Pivot-dropping ``L D L^T`` solve of one system (:func:`mislab.estimators.solve._ldl_solve`, same
        order and test): ``matrix[mp] [N, N]`` (lower triangle read), ``columns[cp] [N, C]`` -> ``alpha[ap]``
        (3-D arrays indexed here: a view per call would cost refcounts);
        ``regularization`` adds ``lambda mean(diag) I`` first. ``work [N, N]``, ``pivot_inverse [N]`` scratch."""
        size = matrix.shape[1]
        channels = columns.shape[2]
        zero = 0 * matrix[mp, 0, 0]
        for i in range(size):
            for j in range(i + 1):
                work[i, j] = matrix[mp, i, j]
        if regularization > 0:
            scale = zero
            for i in range(size):
                scale += matrix[mp, i, i]
            shift = regularization * (scale / size)
            for i in range(size):
                work[i, i] = work[i, i] + shift
        for i in range(size):
            pivot_inverse[i] = work[i, i]  # the (regularized) diagonal, read by step i before it is replaced
        for j in range(size):  # right-looking elimination on the trailing Schur complement (lower part)
            pivot = work[j, j]
            if pivot > rcond * pivot_inverse[j]:  # else technique j is in the span of those before: dropped
                inverse = 1 / pivot
            else:
                inverse = zero
            pivot_inverse[j] = inverse
            for k in range(j + 1, size):  # column j below the pivot, copied into the unused upper triangle
                work[j, k] = work[k, j]   # (row j: a contiguous inner loop; the same numbers)
            for i in range(j + 1, size):
                below = work[i, j]
                multiplier = below * inverse
                for k in range(j + 1, i + 1):
                    work[i, k] -= multiplier * work[j, k]
            for i in range(j + 1, size):
                work[i, j] = work[i, j] * inverse  # column j of L
        for c in range(channels):
            for i in range(size):
                alpha[ap, i, c] = columns[cp, i, c]
            for j in range(size):  # L y = b
                for k in range(j + 1, size):
                    alpha[ap, k, c] -= work[k, j] * alpha[ap, j, c]
            for j in range(size):  # z = D^+ y
                alpha[ap, j, c] *= pivot_inverse[j]
            for j in range(size - 1, -1, -1):  # L^T alpha = z
                value = alpha[ap, j, c]
                for k in range(j + 1, size):
                    value -= work[k, j] * alpha[ap, k, c]
                alpha[ap, j, c] = value

    @_kernel
    def _ldl_solve_batch(matrix, columns, rcond, alpha):  # pragma: no cover - compiled
        """:func:`_ldl_solve_one` for every problem: ``matrix [B, N, N]``, ``columns [B, N, C]`` -> ``alpha``."""
        problems, size = matrix.shape[0], matrix.shape[1]
        work = np.empty((size, size), dtype=matrix.dtype)
        pivot_inverse = np.empty(size, dtype=matrix.dtype)
        for p in range(problems):
            _ldl_solve_one(matrix, p, columns, p, rcond, 0.0, work, pivot_inverse, alpha, p)


def ldl_solve(matrix: Tensor, columns: Tensor, rcond: float) -> Tensor:
    """The pivot-dropping LDL^T solve of :mod:`mislab.estimators.solve` (same order, same pivot test),
    ``matrix [*, N, N]``, ``columns [*, N, C]`` (same batch shape) -> ``alpha [*, N, C]``. Only when :func:`usable`."""
    batch, size, channels = matrix.shape[:-2], matrix.shape[-1], columns.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    alpha = columns.new_empty(problems, size, channels)
    if problems and size:
        _ldl_solve_batch(matrix.detach().reshape(problems, size, size).contiguous().numpy(),
                         columns.detach().reshape(problems, size, channels).contiguous().numpy(), float(rcond),
                         alpha.numpy())
    return alpha.reshape(*batch, size, channels)


if numba is not None:

    @_inlined
    def _flush_fold(ordered, ordered_stats, samples, size, low, high, pair, gram, state, p, q):  # pragma: no cover
        """Add iterations ``[low, high)`` of the fold-ordered columns to fold q's sums: pair 0, ``state[p, q, 0]``
        += the Gram blocks of ``r = [W, f S]`` over their samples (``<A>`` lower triangle, ``<b>``); pair 1,
        ``state[p, q, 1]`` += those of ``d = [1 - g, F^b]`` over their iterations (``sum (1-g)(1-g)^T`` lower
        triangle, ``sum (1-g) F^b``). Contiguous columns, four rows per pass (:func:`_gram_lower`); ``gram`` is
        scratch."""
        if high <= low:
            return
        width = ordered.shape[0]
        if pair == 0:
            rows, first, last = ordered, low * samples, high * samples
        else:
            rows, first, last = ordered_stats, low, high
        if last - first < 16:  # a few columns: add them one by one (a Gram pass costs more to set up)
            for s in range(first, last):
                for i in range(size):
                    r_i = rows[i, s]
                    for j in range(i + 1):
                        state[p, q, pair, i, j] += r_i * rows[j, s]
                    for j in range(size, width):
                        state[p, q, pair, i, j] += r_i * rows[j, s]
            return
        _gram_lower(rows[:, first:last], gram)
        for i in range(size):
            for j in range(i + 1):
                state[p, q, pair, i, j] += gram[i, j]
            for j in range(size, width):
                state[p, q, pair, i, j] += gram[j, i]

    @_kernel
    def _progressive_kernel(pdf, f, counts, constants, is_update, is_decision, start, rcond, regularization,
                            lazy, state, alpha, plain, estimates):  # pragma: no cover - compiled
        """Alg. 1 with the safe early solves (:func:`mislab.estimators.progressive.progressive_chunk`, same
        rule) over a chunk of k iterations of every problem, sequentially per problem.

        ``pdf [B, k, M, N]``, ``f [B, k, M, C]``; ``is_update``/``is_decision [k]`` (chunk positions);
        fold state (global parity) in :class:`~mislab.estimators.progressive.FoldLayout`'s packed layout,
        updated in place: ``state [B, 2 (fold), 2, N, N + C]`` (``[<A> | <b>]`` and ``[Q | r]`` per fold; the
        N x N blocks hold their lower triangle while a problem is processed, mirrored after it),
        ``alpha [B, N, C]``, ``plain [B, C]`` (uint8); out: ``estimates [B, k, C]`` (Eq. 16 per iteration).
        ``lazy``: the fold sums are added just before an update reads them (and at the end) by Gram passes
        over the samples of each fold's iterations laid out contiguously (SIMD: from a few techniques on);
        else each iteration's samples are added after its estimate (fewer loop set-ups for small N, C)."""
        problems, chunk, samples, size = pdf.shape
        channels = f.shape[3]
        width = size + channels
        count = width + 1
        one = constants[0]
        zero = 0 * one
        rows = np.empty((count, chunk * samples), dtype=pdf.dtype)
        reciprocal = np.empty(chunk * samples, dtype=pdf.dtype)
        ordered = np.empty((width, chunk * samples), dtype=pdf.dtype)  # [W, f S], fold 0's iterations first
        stats = np.empty((width, chunk), dtype=pdf.dtype)  # [1 - g, F^b] per iteration
        ordered_stats = np.empty((width, chunk), dtype=pdf.dtype)
        work = np.empty((size, size), dtype=pdf.dtype)
        pivot_inverse = np.empty(size, dtype=pdf.dtype)
        system = np.empty((2, size, size), dtype=pdf.dtype)  # [plain, ridge] or the two folds
        right = np.empty((2, size, channels), dtype=pdf.dtype)
        solution = np.empty((2, size, channels), dtype=pdf.dtype)
        deviation = np.empty((2, size), dtype=pdf.dtype)
        balance_mean = np.empty((2, channels), dtype=pdf.dtype)
        product = np.empty(size, dtype=pdf.dtype)
        flat_pdf = pdf.reshape(problems, chunk * samples, size)
        flat_f = f.reshape(problems, chunk * samples, channels)
        gram = np.empty((width, width), dtype=pdf.dtype)
        slot = np.empty(chunk, dtype=np.int64)  # fold-ordered column of each chunk position
        base = np.zeros(2, dtype=np.int64)  # first fold-ordered column of each fold
        fold_size = np.zeros(2, dtype=np.int64)
        for position in range(chunk):
            fold_size[(start + position) % 2] += 1
        base[1] = fold_size[0]
        filled = np.zeros(2, dtype=np.int64)
        for position in range(chunk):
            fold = (start + position) % 2
            slot[position] = base[fold] + filled[fold]
            filled[fold] += 1
        seen = np.zeros(2, dtype=np.int64)
        flushed = np.zeros(2, dtype=np.int64)
        flushed_stats = np.zeros(2, dtype=np.int64)
        for p in range(problems):
            _pooled_rows(flat_pdf, flat_f, p, counts, constants, rows, reciprocal)  # W, f S of all k M samples
            for position in range(chunk):  # per iteration 1 - g, F^b; the samples in fold order
                first = position * samples
                target = slot[position] * samples
                for i in range(width):
                    value = zero
                    if lazy:
                        for s in range(samples):
                            entry = rows[i, first + s]
                            value += entry
                            ordered[i, target + s] = entry
                    else:
                        for s in range(samples):
                            value += rows[i, first + s]
                    stats[i, position] = one - value if i < size else value
                    ordered_stats[i, slot[position]] = stats[i, position]
            for q in range(2):
                seen[q] = 0
                flushed[q] = 0
                flushed_stats[q] = 0
            for position in range(chunk):
                t = start + position
                if is_update[position] and lazy:
                    for q in range(2):  # the folds' sums of every iteration before t (the statistics of the
                        _flush_fold(ordered, ordered_stats, samples, size, base[q] + flushed[q],  # rule: for a
                                    base[q] + seen[q], 0, gram, state, p, q)                    # decision only)
                        flushed[q] = seen[q]
                        if is_decision[position]:
                            _flush_fold(ordered, ordered_stats, samples, size, base[q] + flushed_stats[q],
                                        base[q] + seen[q], 1, gram, state, p, q)
                            flushed_stats[q] = seen[q]
                if is_update[position]:
                    if is_decision[position]:
                        # plain solve of each fold; cross-fitted excess over balance (progressive._cross_fitted_excess)
                        for q in range(2):
                            for i in range(size):
                                for j in range(i + 1):
                                    system[q, i, j] = state[p, q, 0, i, j]
                                for c in range(channels):
                                    right[q, i, c] = state[p, q, 0, i, size + c]
                            _ldl_solve_one(system, q, right, q, rcond, regularization, work, pivot_inverse,
                                           solution, q)
                        fold_iterations = ((t + 1) // 2, t // 2)
                        for q in range(2):
                            for i in range(size):
                                value = fold_iterations[q] * one
                                for j in range(size):
                                    value -= state[p, q, 0, max(i, j), min(i, j)] * counts[j]
                                deviation[q, i] = value
                            for c in range(channels):
                                value = zero
                                for i in range(size):
                                    value += counts[i] * state[p, q, 0, i, size + c]
                                balance_mean[q, c] = value / fold_iterations[q]
                        for c in range(channels):
                            scale = zero
                            for q in range(2):
                                for i in range(size):
                                    scale = max(scale, abs(solution[q, i, c]))
                            if not scale > 0:
                                scale = one
                            total = zero
                            for fit in range(2):
                                held = 1 - fit
                                for i in range(size):
                                    value = zero
                                    for j in range(size):
                                        value += state[p, held, 1, max(i, j), min(i, j)] * (solution[fit, j, c] / scale)
                                    product[i] = value
                                quadratic = zero
                                linear = zero
                                for i in range(size):
                                    a_i = solution[fit, i, c] / scale
                                    quadratic += a_i * product[i]
                                    centred = (state[p, held, 1, i, size + c] / scale
                                               - deviation[held, i] * (balance_mean[fit, c] / scale))
                                    linear += a_i * centred
                                total += quadratic + 2 * linear
                            plain[p, c] = total < 0
                    # full sums before t; ridge lambda = sum n_k A_kk / (sum_live n_k * n^T A n) (progressive._ridge)
                    weighted_diagonal = zero
                    live = zero
                    total_samples = zero
                    for i in range(size):
                        for j in range(size):
                            value = state[p, 0, 0, max(i, j), min(i, j)] + state[p, 1, 0, max(i, j), min(i, j)]
                            system[0, i, j] = value
                            system[1, i, j] = value
                            total_samples += value * counts[i] * counts[j]
                        weighted_diagonal += system[0, i, i] * counts[i]
                        live += (system[0, i, i] > 0) * counts[i]
                        for c in range(channels):
                            right[0, i, c] = state[p, 0, 0, i, size + c] + state[p, 1, 0, i, size + c]
                    ridge = weighted_diagonal / (max(live, one) * max(total_samples, one))
                    for i in range(size):
                        system[1, i, i] = system[1, i, i] + ridge / counts[i]
                    any_plain = False
                    any_ridge = False
                    for c in range(channels):
                        if plain[p, c]:
                            any_plain = True
                        else:
                            any_ridge = True
                    if any_plain:
                        _ldl_solve_one(system, 0, right, 0, rcond, regularization, work, pivot_inverse, solution, 0)
                    if any_ridge:
                        _ldl_solve_one(system, 1, right, 0, rcond, regularization, work, pivot_inverse, solution, 1)
                    for c in range(channels):
                        chosen = 0 if plain[p, c] else 1
                        for i in range(size):
                            alpha[p, i, c] = solution[chosen, i, c]
                # this iteration's Eq. 16 estimate F^b + alpha . (1 - g)
                for c in range(channels):
                    estimate_value = stats[size + c, position]
                    for i in range(size):
                        estimate_value += alpha[p, i, c] * stats[i, position]
                    estimates[p, position, c] = estimate_value
                fold = t % 2
                seen[fold] += 1
                if not lazy:  # this iteration's sums into its fold (lower triangles)
                    first = position * samples
                    for s in range(first, first + samples):
                        for i in range(size):
                            r_i = rows[i, s]
                            for j in range(i + 1):
                                state[p, fold, 0, i, j] += r_i * rows[j, s]
                            for j in range(size, width):
                                state[p, fold, 0, i, j] += r_i * rows[j, s]
                    for i in range(size):
                        d_i = stats[i, position]
                        for j in range(i + 1):
                            state[p, fold, 1, i, j] += d_i * stats[j, position]
                        for j in range(size, width):
                            state[p, fold, 1, i, j] += d_i * stats[j, position]
            for q in range(2):
                if lazy:
                    _flush_fold(ordered, ordered_stats, samples, size, base[q] + flushed[q], base[q] + seen[q], 0,
                                gram, state, p, q)
                    _flush_fold(ordered, ordered_stats, samples, size, base[q] + flushed_stats[q],
                                base[q] + seen[q], 1, gram, state, p, q)
                for pair in range(2):
                    for i in range(size):
                        for j in range(i):
                            state[p, q, pair, j, i] = state[p, q, pair, i, j]


FOLD_GRAM_FROM = 8
"""From this many techniques on the Progressive kernel adds the fold sums by Gram passes (``lazy``); below,
iteration by iteration. Measured (one thread, CPU time, U = 4): iteration by iteration 10-30% faster at
N = 2-6, the Gram passes 1.45x faster at N = 8 and 1.5x at N = 16."""


def progressive_chunk(f: Tensor, pdf: Tensor, counts: Sequence[int], start: int, is_update: Sequence[bool],
                      is_decision: Sequence[bool], sums: Tensor, alpha: Tensor, plain: Tensor,
                      rcond: float, regularization: float, lazy: bool | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The kernel above on torch tensors: ``sums [*, 2, D]`` are the fold sums before the chunk in
    :class:`~mislab.estimators.progressive.FoldLayout`'s packed layout (``D = 2 N (N + C)``); returns
    ``(estimates [*, k, C], sums after [*, 2, D], alpha after [*, N, C], plain after [*, C])``. ``lazy``: how the
    fold sums are added (default: from :data:`FOLD_GRAM_FROM` techniques on; the same numbers to rounding).
    Only when :func:`usable`."""
    batch, chunk, samples, size = pdf.shape[:-3], pdf.shape[-3], pdf.shape[-2], pdf.shape[-1]
    channels = f.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    state = sums.detach().reshape(problems, 2, 2, size, size + channels).clone(memory_format=torch.contiguous_format)
    alpha_state = alpha.detach().reshape(problems, size, channels).clone(memory_format=torch.contiguous_format)
    plain_state = plain.reshape(problems, channels).to(torch.uint8).contiguous()
    estimates = pdf.new_zeros(problems, chunk, channels)
    if problems and chunk and samples:
        constants = _constants(pdf.dtype)
        _progressive_kernel(
            pdf.detach().reshape(problems, chunk, samples, size).contiguous().numpy(),
            f.detach().reshape(problems, chunk, samples, channels).contiguous().numpy(),
            np.asarray(counts, dtype=constants.dtype), constants, np.asarray(is_update, dtype=np.bool_),
            np.asarray(is_decision, dtype=np.bool_), int(start), float(rcond), float(regularization),
            bool(size >= FOLD_GRAM_FROM if lazy is None else lazy), state.numpy(), alpha_state.numpy(),
            plain_state.numpy(), estimates.numpy())
    return (estimates.reshape(*batch, chunk, channels), state.reshape(*batch, 2, 2 * size * (size + channels)),
            alpha_state.reshape(*batch, size, channels), plain_state.bool().reshape(*batch, channels))


# --------------------------------------------------------------------------------------------
# the heuristics' estimates (Eq. 1 + Eq. 5; maximum, cutoff) and the undrawable-sample test
# --------------------------------------------------------------------------------------------

HEURISTIC_KINDS = {"balance": 0, "power": 1, "maximum": 2, "cutoff": 3}
"""Kernel codes of the heuristics :func:`heuristic_estimate` computes."""

if numba is not None:

    @_kernel
    def _heuristic_kernel(pdf, f, counts, technique, constants, kind, parameter, out):  # pragma: no cover
        """Eq. 1 with a heuristic's weights, ``sum_{K, M} w_t f / (n_t p_t)`` per problem (divided by K by the
        caller), same per-sample arithmetic as :mod:`mislab.estimators.heuristics`:

        with ``l = max_k n_k p_k`` and ``r_k = n_k p_k / l``, a sample of technique ``t = technique[m]``
        contributes ``f factor / l``: balance ``factor = l / q`` (``f / q`` with ``q = sum_k n_k p_k`` when q is
        a normal finite number, else the ratio form ``(f / l) / sum_k r_k``); power ``r_t^(beta - 1) /
        sum_k r_k^beta``; maximum 1 if t is the first technique with the largest ``n_k p_k``, else 0; cutoff
        ``1 / sum_{kept} r_k`` if t is kept (``n_t p_t >= alpha l``), else 0. ``f factor / l`` is one product
        with ``factor / l`` where that is finite, else ``(f factor) / l`` (a subnormal l). A sample with
        every pdf 0 contributes 0, and so does one whose own pdf is 0 (balance: its f, zeroed by the value
        checks as for the eager code). ``pdf [B, K, M, N]``, ``f [B, K, M, C]``, ``technique [M]``, ``parameter``: beta or alpha; -> ``out [B, C]``.
        """
        problems, iterations, samples, size = pdf.shape
        channels = f.shape[3]
        one, tiny, infinity = constants[0], constants[1], constants[2]
        zero = 0 * one
        weighted = np.empty(size, dtype=pdf.dtype)
        total = np.empty(channels, dtype=pdf.dtype)
        for p in range(problems):
            for c in range(channels):
                total[c] = zero
            for k in range(iterations):
                for m in range(samples):
                    t = technique[m]
                    largest = zero
                    pooled = zero
                    first = 0
                    for j in range(size):
                        value = counts[j] * pdf[p, k, m, j]
                        weighted[j] = value
                        pooled += value
                        if value > largest:
                            largest = value
                            first = j
                    if not largest > 0:  # every pdf 0: contributes 0
                        continue
                    own = weighted[t]
                    if kind != 0 and not own > 0:  # own pdf 0 (undrawable): w_t = 0 (balance: f is zeroed by
                        continue                   # the callers' value checks, as for the eager code)
                    factor = one
                    if kind == 0:  # balance: f / q
                        if pooled >= tiny and pooled < infinity:
                            combined = one / pooled
                            for c in range(channels):
                                total[c] += f[p, k, m, c] * combined
                        else:
                            ratio_sum = zero
                            for j in range(size):
                                ratio_sum += weighted[j] / largest
                            reciprocal = one / ratio_sum
                            for c in range(channels):
                                total[c] += (f[p, k, m, c] / largest) * reciprocal
                        continue
                    if kind == 1:  # power: r_t^(beta - 1) / sum_k r_k^beta
                        powered = zero
                        if parameter == 2:
                            for j in range(size):
                                ratio = weighted[j] / largest
                                powered += ratio * ratio
                            factor = (own / largest) / powered
                        else:
                            for j in range(size):
                                powered += (weighted[j] / largest) ** parameter
                            factor = (own / largest) ** (parameter - one) / powered
                    elif kind == 2:  # maximum: the first largest n_k p_k wins
                        if first != t:
                            continue
                    else:  # cutoff: the kept techniques share balance-style
                        threshold = parameter * largest
                        kept = zero
                        for j in range(size):
                            if weighted[j] >= threshold:
                                kept += weighted[j] / largest
                        if not own >= threshold:
                            continue
                        factor = one / kept
                    combined = factor / largest
                    if combined < infinity:
                        for c in range(channels):
                            total[c] += f[p, k, m, c] * combined
                    else:  # a subnormal l: divide per sample
                        for c in range(channels):
                            total[c] += (f[p, k, m, c] * factor) / largest
            for c in range(channels):
                out[p, c] = total[c]

    @_kernel
    def _undrawable_count(pdf, technique):  # pragma: no cover - compiled
        """Number of samples whose own technique's pdf is 0 (``pdf [B, M, N]``, ``technique [M]``)."""
        problems, samples = pdf.shape[0], pdf.shape[1]
        count = 0
        for p in range(problems):
            for m in range(samples):
                count += not pdf[p, m, technique[m]] > 0
        return count


def _technique_array(counts: Sequence[int]) -> np.ndarray:
    """The technique that drew each sample of an iteration, ``[M]`` (int64)."""
    return np.repeat(np.arange(len(counts), dtype=np.int64), np.asarray(counts, dtype=np.int64))


def heuristic_estimate(kind: str, f: Tensor, pdf: Tensor, counts: Sequence[int], parameter: float = 0.0) -> Tensor:
    """A heuristic's Eq. 1 estimate averaged over K (``kind`` in :data:`HEURISTIC_KINDS`; ``parameter``: power's
    beta, cutoff's alpha): ``f [*, K, M, C]``, ``pdf [*, K, M, N]`` -> ``[*, C]``, one pass per problem. Only
    when :func:`usable`."""
    batch, iterations, samples, size = pdf.shape[:-3], pdf.shape[-3], pdf.shape[-2], pdf.shape[-1]
    channels = f.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    out = pdf.new_zeros(problems, channels)
    if problems and iterations and samples and channels:
        constants = _constants(pdf.dtype)
        _heuristic_kernel(pdf.detach().reshape(problems, iterations, samples, size).contiguous().numpy(),
                          f.detach().reshape(problems, iterations, samples, channels).contiguous().numpy(),
                          np.asarray(counts, dtype=constants.dtype), _technique_array(counts), constants,
                          HEURISTIC_KINDS[kind], constants.dtype.type(parameter), out.numpy())
    return out.reshape(*batch, channels) / iterations


def any_undrawable(pdf: Tensor, counts: Sequence[int]) -> bool:
    """Has some sample of ``pdf [*, M, N]`` its own technique's pdf 0? One pass. Only when :func:`usable`."""
    samples, size = pdf.shape[-2], pdf.shape[-1]
    problems = int(np.prod(pdf.shape[:-2], dtype=np.int64))
    if not problems or not samples:
        return False
    return bool(_undrawable_count(pdf.detach().reshape(problems, samples, size).contiguous().numpy(),
                                  _technique_array(counts)))
