"""Fused per-problem kernels (numba) for the estimator hot path: Eq. 21-22 sums, Alg. 1 (32 to 128 problems side
by side), the heuristics' Eq. 1 estimates (balance, power, maximum, cutoff), and the value checks in one pass.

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

if numba is not None:
    from llvmlite import ir as _llvm_ir
    from numba.core import cgutils as _cgutils
    from numba.core import types as _numba_types
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def prefetch(typing_context, array, index):  # pragma: no cover - compiled
        """``llvm.prefetch`` of ``array``'s element ``index`` (a flat index into its data; read, keep in all
        cache levels): a hint, no effect on the numbers. The Progressive kernel asks for the next lane block's
        samples while it computes the current one (they come from memory, not cache: the outputs of a render)."""
        signature = _numba_types.void(array, _numba_types.intp)

        def codegen(context, builder, signature, arguments):
            array_type = signature.args[0]
            data = context.make_array(array_type)(context, builder, arguments[0]).data
            address = builder.bitcast(builder.gep(data, [arguments[1]]), _llvm_ir.IntType(8).as_pointer())
            word = _llvm_ir.IntType(32)
            function = _cgutils.get_or_insert_function(
                builder.module, _llvm_ir.FunctionType(_llvm_ir.VoidType(), [address.type, word, word, word]),
                "llvm.prefetch.p0")
            builder.call(function, [address, word(0), word(3), word(1)])  # read, high locality, data cache
            return context.get_dummy_value()

        return signature, codegen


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


GRAM_PAIRS_FROM = 10
"""From this many rows (N + C + 1: N >= 8 with one channel) :func:`_gram_lower` works on two columns per pass.
Measured (one thread, CPU time, rows [N + 2, 16 N] in cache, per Gram matrix): float64 N = 8 571 -> 500 ns,
N = 16 3226 -> 2573 ns, N = 32 23440 -> 15833 ns; float32 N = 32 14602 -> 10210 ns; at N = 2-4 the pairs are
10-30 % slower."""

ONE_PASS_GRAM_UP_TO = 9
"""Up to this many rows (N + C + 1: N = 2 with three channels, N <= 7 with one) :func:`_group_sums_kernel` takes
its Gram matrix in ONE pass over the samples, every lower-triangle entry an accumulator of its own
(:func:`one_pass_gram_source`), instead of :func:`_gram_lower`'s passes of four rows, each with its loop set-up
and final reduction over a few dozen samples. Measured (one thread, rows in cache, ns per Gram matrix, passes ->
one pass): float64 3 rows x 48 samples 38 -> 14, 5 x 48 79 -> 31, 6 x 20 72 -> 24, 6 x 40 118 -> 47, 8 x 40
173 -> 90, 9 x 40 213 -> 128, 10 x 40 224 -> 178; float32 6 x 40 125 -> 31, 9 x 40 147 -> 82. The sums are
reassociated differently: the same numbers to rounding."""


def one_pass_gram_source(count: int) -> str:
    """Python source of ``gram(rows, out)``: ``out[i, j] = rows[i] . rows[j]`` for ``j <= i`` (``rows [count, S]``,
    ``out [count, count]``, lower triangle written) in one loop over the S samples with ``count (count + 1) / 2``
    scalar accumulators (SIMD over the samples: the loop is a set of reductions). Generated, as the accumulators
    must be separate variables for the compiler to keep them in registers."""
    if not isinstance(count, int) or count < 1:
        raise ValueError(f"count: expected an integer >= 1, got {count!r}")
    pairs = [(i, j) for i in range(count) for j in range(i + 1)]
    lines = ["def gram(rows, out):", "    zero = rows.dtype.type(0)"]
    lines += [f"    a{i}_{j} = zero" for i, j in pairs]
    lines.append("    for s in range(rows.shape[1]):")
    lines += [f"        r{i} = rows[{i}, s]" for i in range(count)]
    lines += [f"        a{i}_{j} += r{i} * r{j}" for i, j in pairs]
    lines += [f"    out[{i}, {j}] = a{i}_{j}" for i, j in pairs]
    return "\n".join(lines) + "\n"


POOLED_ROWS_BY_SAMPLE_FROM = 16
"""From this many techniques :func:`_pooled_rows` computes each sample's ``q`` from its contiguous pdfs and then
transposes once (scaled); below, it transposes first and computes ``q`` on the rows. Measured (one thread, CPU
time, K = 16, M = N, per problem): float64 N = 16 5.1 -> 4.2-4.6 us, N = 32 35 -> 27 us; at N = 8 the
transposition first is faster (0.70-0.76 vs 0.97-1.13 us). float64 at N = 16 does not fit the pdfs and the
rows of a problem in the 48 KiB L1 data cache, which the repeated strided passes of the first form need."""

if numba is not None:
    _kernel = numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy", nogil=True)
    _inlined = numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy", inline="always")  # no per-call refcounts

    @_inlined
    def _add_value_sums(pdf_values, f_values, pdf_total, pdf_sign, f_total):  # pragma: no cover - compiled
        """The value checks' sums over contiguous numbers, returned updated: ``pdf_total += sum (p - p)`` (0 when
        every p is finite, NaN otherwise: NaN and +-Inf give NaN), ``pdf_sign += sum (p - |p|)`` (negative when
        some finite p is), ``f_total += sum (f - f)``: sums, so that the loops are SIMD (indices from 0)."""
        for index in range(pdf_values.shape[0]):
            value = pdf_values[index]
            pdf_total += value - value
            pdf_sign += value - abs(value)  # 2 x < 0 for x < 0, else 0: a sum of non-positive terms
        for index in range(f_values.shape[0]):
            value = f_values[index]
            f_total += value - value
        return pdf_total, pdf_sign, f_total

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
                    scaled[k, s] = one - one
                for c in range(channels):
                    f_scaled[c, s] = one - one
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
        """``gram[i, j] = rows[i] . rows[j]`` for ``j <= i`` (``rows [R, S]``, ``gram [R, R]``): from
        :data:`GRAM_PAIRS_FROM` rows on two columns ``j, j + 1`` and four rows ``i`` per pass over the samples
        (8 independent accumulators, 6 loads per 8 FMAs), else one column and four rows (5 loads per 4)."""
        count, samples = rows.shape
        zero = rows.dtype.type(0)  # the rows' dtype (0 * x would be float64: numba promotes int64 * float32)
        if count >= GRAM_PAIRS_FROM:
            j = 0
            while j + 1 < count:
                t0 = zero
                t1 = zero
                for s in range(samples):
                    t0 += rows[j, s] * rows[j, s]
                    t1 += rows[j + 1, s] * rows[j, s]
                gram[j, j] = t0
                gram[j + 1, j] = t1
                i = j + 1  # rows i >= j + 1 against columns j and j + 1 (gram[j + 1, j] is rewritten equal)
                while i + 3 < count:
                    a0 = zero
                    a1 = zero
                    a2 = zero
                    a3 = zero
                    b0 = zero
                    b1 = zero
                    b2 = zero
                    b3 = zero
                    for s in range(samples):
                        w = rows[j, s]
                        v = rows[j + 1, s]
                        r0 = rows[i, s]
                        r1 = rows[i + 1, s]
                        r2 = rows[i + 2, s]
                        r3 = rows[i + 3, s]
                        a0 += r0 * w
                        a1 += r1 * w
                        a2 += r2 * w
                        a3 += r3 * w
                        b0 += r0 * v
                        b1 += r1 * v
                        b2 += r2 * v
                        b3 += r3 * v
                    gram[i, j] = a0
                    gram[i + 1, j] = a1
                    gram[i + 2, j] = a2
                    gram[i + 3, j] = a3
                    gram[i, j + 1] = b0
                    gram[i + 1, j + 1] = b1
                    gram[i + 2, j + 1] = b2
                    gram[i + 3, j + 1] = b3
                    i += 4
                while i < count:
                    a0 = zero
                    b0 = zero
                    for s in range(samples):
                        r0 = rows[i, s]
                        a0 += r0 * rows[j, s]
                        b0 += r0 * rows[j + 1, s]
                    gram[i, j] = a0
                    gram[i, j + 1] = b0
                    i += 1
                j += 2
            if j < count:
                t0 = zero
                for s in range(samples):
                    t0 += rows[j, s] * rows[j, s]
                gram[j, j] = t0
            return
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

    def _gram_of_rows_compiled():
        """``gram_of_rows(rows, gram)``: :func:`_gram_lower`'s ``gram`` of ``rows [R, S]``, by the compiled
        :func:`one_pass_gram_source` of R rows for 3 <= R <= :data:`ONE_PASS_GRAM_UP_TO` (N + C + 1 >= 3), else by
        :func:`_gram_lower`; every function inlined into its caller (not cached on their own: the caller's cache
        holds them)."""
        compile_inlined = numba.njit(fastmath={"reassoc", "contract"}, error_model="numpy", inline="always")
        namespace: dict = {"gram_lower": _gram_lower}
        lines = ["def gram_of_rows(rows, gram):", "    count = rows.shape[0]"]
        for count in range(3, ONE_PASS_GRAM_UP_TO + 1):
            exec(compile(one_pass_gram_source(count), f"<one-pass Gram of {count} rows>", "exec"), namespace)
            namespace[f"gram_{count}"] = compile_inlined(namespace.pop("gram"))
            lines += [f"    {'if' if count == 3 else 'elif'} count == {count}:", f"        gram_{count}(rows, gram)"]
        lines += ["    else:", "        gram_lower(rows, gram)"]
        exec(compile("\n".join(lines) + "\n", "<Gram of rows>", "exec"), namespace)
        return compile_inlined(namespace["gram_of_rows"])

    _gram_of_rows = _gram_of_rows_compiled()

    @_inlined
    def _pooled_rows(pdf, f, g, counts, constants, rows, reciprocal):  # pragma: no cover - compiled
        """Rows ``[W_1..W_N, (f S)_1..(f S)_C, 1]`` ``[N + C + 1, S]`` of the samples of group g of
        ``pdf [G, S, N]``, ``f [G, S, C]`` (Eq. 22, transposed so that the loops over samples are SIMD):
        ``S = 1/q`` where every ``q`` of the group is normal and finite, else the ratio form.
        ``reciprocal [S]`` is scratch."""
        samples, size = pdf.shape[1], pdf.shape[2]
        channels = f.shape[2]
        one, tiny, infinity = constants[0], constants[1], constants[2]
        outside = 0
        if size >= POOLED_ROWS_BY_SAMPLE_FROM:  # q from each sample's contiguous pdfs, then one scaled transposition
            for s in range(samples):
                pooled = counts[0] * pdf[g, s, 0]
                for k in range(1, size):
                    pooled += counts[k] * pdf[g, s, k]
                outside += (pooled < tiny) | (pooled >= infinity) | (pooled != pooled)
                reciprocal[s] = one / pooled
                rows[size + channels, s] = one
            if outside:
                _pooled_terms_safe(pdf[g], f[g], counts, constants, rows[:size], rows[size:size + channels])
                return
            for k in range(size):
                for s in range(samples):
                    rows[k, s] = pdf[g, s, k] * reciprocal[s]
        else:  # the transposition first, then q and the scaling on the rows (SIMD over the samples)
            for k in range(size):
                for s in range(samples):
                    rows[k, s] = pdf[g, s, k]
            for s in range(samples):
                rows[size + channels, s] = one
                reciprocal[s] = counts[0] * rows[0, s]
            for k in range(1, size):
                for s in range(samples):
                    reciprocal[s] += counts[k] * rows[k, s]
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
    def _group_sums_kernel(pdf, f, counts, constants, matrix, contributions, scaled_sum, balance, checked,
                           technique, check_sums):  # pragma: no cover
        """Per group g (a problem, or one iteration of one): ``matrix[g] = sum_s W W^T``,
        ``contributions[g] = sum_s W (f S)^T``, ``scaled_sum[g] = sum_s W``, ``balance[g] = sum_s f S``
        over the S samples of ``pdf [G, S, N]``, ``f [G, S, C]`` (Eq. 21-22): all four are blocks of the
        Gram matrix of the rows ``[W, f S, 1]``. ``checked``: the value checks made as each group is read
        (``check_sums [3]`` <- :func:`value_checks`' sums; the caller raises) and f counted as 0 at the
        undrawable samples (``technique [S]``: each sample's technique)."""
        groups, samples, size = pdf.shape
        channels = f.shape[2]
        count = size + channels + 1
        rows = np.empty((count, samples), dtype=pdf.dtype)
        gram = np.empty((count, count), dtype=pdf.dtype)
        reciprocal = np.empty(samples, dtype=pdf.dtype)
        ones = size + channels
        zero = constants[0] - constants[0]
        group_pdf = pdf.reshape(groups, samples * size)  # flat rows, for the value checks
        group_f = f.reshape(groups, samples * channels)
        pdf_total = zero
        pdf_sign = zero
        f_total = zero
        for g in range(groups):
            if checked:  # the value checks' sums over the group's numbers (then in cache for the sums)
                pdf_total, pdf_sign, f_total = _add_value_sums(group_pdf[g], group_f[g], pdf_total, pdf_sign, f_total)
            _pooled_rows(pdf, f, g, counts, constants, rows, reciprocal)
            if checked:  # f S := 0 at the undrawable samples
                for s in range(samples):
                    if not pdf[g, s, technique[s]] > zero:
                        for c in range(channels):
                            rows[size + c, s] = zero
            _gram_of_rows(rows, gram)
            for i in range(size):
                for j in range(i + 1):
                    matrix[g, i, j] = gram[i, j]
                    matrix[g, j, i] = gram[i, j]
                for c in range(channels):
                    contributions[g, i, c] = gram[size + c, i]
                scaled_sum[g, i] = gram[ones, i]
            for c in range(channels):
                balance[g, c] = gram[ones, size + c]
        check_sums[0] = pdf_total
        check_sums[1] = pdf_sign
        check_sums[2] = f_total


def group_sums(f: Tensor, pdf: Tensor, counts: Sequence[int], group_dims: int,
               check_sums: np.ndarray | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Eq. 21-22 sums over the trailing ``group_dims`` sample dims (2: over K and M, the Direct sums;
    1: over M, per iteration) of ``f [*, K, M, C]``, ``pdf [*, K, M, N]``: ``sum W W^T [.., N, N]``,
    ``sum W (f S)^T [.., N, C]``, ``sum W [.., N]``, ``sum f S [.., C]`` (``..`` = the leading dims).
    ``check_sums [3]`` (float64; given: the value checks made in the pass, f counted as 0 at the undrawable
    samples): <- the checks' sums, for :func:`mislab.estimators.validate.kernel_value_errors`. Only call when
    :func:`usable`."""
    size, channels = pdf.shape[-1], f.shape[-1]
    leading = pdf.shape[:-1 - group_dims]
    groups, samples = int(np.prod(leading, dtype=np.int64)), int(np.prod(pdf.shape[-1 - group_dims:-1], dtype=np.int64))
    pdf_groups = pdf.detach().reshape(groups, samples, size)
    f_groups = f.detach().reshape(groups, samples, channels)
    matrix = pdf.new_empty(groups, size, size)
    contributions = pdf.new_empty(groups, size, channels)
    scaled_sum = pdf.new_empty(groups, size)
    balance = pdf.new_empty(groups, channels)
    checked = check_sums is not None
    sums = check_sums if checked else np.zeros(3)
    sums[:] = 0
    if groups and samples:
        _group_sums_kernel(pdf_groups.contiguous().numpy(), f_groups.contiguous().numpy(),
                           np.asarray(counts, dtype=_constants(pdf.dtype).dtype), _constants(pdf.dtype),
                           matrix.numpy(), contributions.numpy(), scaled_sum.numpy(), balance.numpy(), checked,
                           np.tile(_technique_array(counts), samples // pdf.shape[-2]), sums)
    elif groups:
        for tensor in (matrix, contributions, scaled_sum, balance):
            tensor.zero_()
    return (matrix.reshape(*leading, size, size), contributions.reshape(*leading, size, channels),
            scaled_sum.reshape(*leading, size), balance.reshape(*leading, channels))


LANES = 32
"""Problems processed together by the Progressive kernel and :func:`ldl_solve`, one per lane: every loop over techniques, channels,
samples and iterations has an innermost loop over the LANES problems, so small N and C cost no loop set-up per
operation and the index arithmetic is shared by the lanes; the last block is padded (pdf 1, f 0, state 0).
The kernel reads the count at run time (``lane_count``): with a compile-time count LLVM unrolls each lane loop
fully and then cannot vectorize it (it cannot prove the scratch arrays do not alias); a run-time count is
vectorized with a run-time alias check, and 32 lanes fill its vector body (16 float32 lanes fell to the scalar
remainder loop). Measured (one thread, CPU time, K = 16, U = 4, per problem, shared machine), compile-time 16
lanes -> run-time 16 -> run-time 32: float32 N = 2 0.51 -> 0.46 -> 0.31 us, N = 4 1.60 -> 1.44 -> 0.91 us,
N = 8 (with :data:`FOLD_GRAM_FROM` 8 -> 48) 6.7 -> 4.5 -> 3.1 us; float64 N = 4 1.89 -> 1.58 -> 1.35 us,
N = 8 6.9 -> 5.1 -> 5.1 us (64 lanes: float32 N = 8 3.5 us, float64 no better). Scratch: about
``K M (N + C) LANES`` numbers per call (float64 N = 47, K = 16: 9 MB). Small problems take more lanes in the
Progressive kernel (:func:`progressive_lanes`)."""

if numba is not None:

    @_inlined
    def ldl_solve_lanes(matrix, mp, columns, cp, rcond, regularization, work, pivot_inverse, column, alpha, ap):  # pragma: no cover
        """The pivot-dropping ``L D L^T`` solve (:func:`mislab.estimators.solve._ldl_solve`, same order and pivot
        test per lane; the compiled solver of every lane kernel, :mod:`mislab.estimators.crossfit_kernels` too; ``regularization`` adds ``lambda mean(diag) I`` first) of lane_count problems at once:
        ``matrix[mp] [N, N, L]`` (lower triangle read), ``columns[cp] [N, C, L]`` -> ``alpha[ap] [N, C, L]``;
        ``work [N, N, L]``, ``pivot_inverse [N, L]``, ``column [N, L]`` scratch."""
        size = matrix.shape[1]
        channels = columns.shape[2]
        lane_count = work.shape[2]  # LANES, read at run time (a compile-time count is unrolled, not vectorized)
        zero = matrix.dtype.type(0)
        one = matrix.dtype.type(1)
        for i in range(size):
            for j in range(i + 1):
                for b in range(lane_count):
                    work[i, j, b] = matrix[mp, i, j, b]
        if regularization > 0:
            for b in range(lane_count):
                scale = zero
                for i in range(size):
                    scale += matrix[mp, i, i, b]
                shift = regularization * (scale / size)
                for i in range(size):
                    work[i, i, b] = work[i, i, b] + shift
        for i in range(size):
            for b in range(lane_count):
                pivot_inverse[i, b] = work[i, i, b]  # the (regularized) diagonal, read by step i before it is replaced
        for j in range(size):  # right-looking elimination on the trailing Schur complement (lower part)
            for b in range(lane_count):
                pivot = work[j, j, b]
                # else technique j is in the span of those before: dropped (inverse 0)
                pivot_inverse[j, b] = one / pivot if pivot > rcond * pivot_inverse[j, b] else zero
            for k in range(j + 1, size):  # column j below the pivot: kept unscaled, replaced by column j of L
                for b in range(lane_count):
                    column[k, b] = work[k, j, b]
                    work[k, j, b] = work[k, j, b] * pivot_inverse[j, b]
            for i in range(j + 1, size):
                for k in range(j + 1, i + 1):
                    for b in range(lane_count):
                        work[i, k, b] -= work[i, j, b] * column[k, b]
        for c in range(channels):
            for i in range(size):
                for b in range(lane_count):
                    alpha[ap, i, c, b] = columns[cp, i, c, b]
            for j in range(size):  # L y = b
                for k in range(j + 1, size):
                    for b in range(lane_count):
                        alpha[ap, k, c, b] -= work[k, j, b] * alpha[ap, j, c, b]
            for j in range(size):  # z = D^+ y
                for b in range(lane_count):
                    alpha[ap, j, c, b] *= pivot_inverse[j, b]
            for j in range(size - 1, -1, -1):  # L^T alpha = z
                for k in range(j + 1, size):
                    for b in range(lane_count):
                        alpha[ap, j, c, b] -= work[k, j, b] * alpha[ap, k, c, b]

    @_kernel
    def _ldl_solve_lanes_batch(matrix, columns, rcond, alpha, lane_count):  # pragma: no cover - compiled
        """:func:`ldl_solve_lanes` for every problem, ``lane_count`` at a time (the last block padded with
        zero systems: alpha 0): ``matrix [B, N, N]`` (lower triangle read), ``columns [B, N, C]`` -> ``alpha``."""
        problems, size = matrix.shape[0], matrix.shape[1]
        channels = columns.shape[2]
        dtype = matrix.dtype
        zero = dtype.type(0)
        lane_matrix = np.zeros((1, size, size, lane_count), dtype=dtype)
        lane_columns = np.zeros((1, size, channels, lane_count), dtype=dtype)
        lane_alpha = np.empty((1, size, channels, lane_count), dtype=dtype)
        work = np.empty((size, size, lane_count), dtype=dtype)
        pivot_inverse = np.empty((size, lane_count), dtype=dtype)
        column = np.empty((size, lane_count), dtype=dtype)
        for first in range(0, problems, lane_count):
            lanes = min(lane_count, problems - first)
            for b in range(lanes):
                for i in range(size):
                    for j in range(i + 1):
                        lane_matrix[0, i, j, b] = matrix[first + b, i, j]
                    for c in range(channels):
                        lane_columns[0, i, c, b] = columns[first + b, i, c]
            for b in range(lanes, lane_count):
                for i in range(size):
                    for j in range(i + 1):
                        lane_matrix[0, i, j, b] = zero
                    for c in range(channels):
                        lane_columns[0, i, c, b] = zero
            ldl_solve_lanes(lane_matrix, 0, lane_columns, 0, rcond, 0.0, work, pivot_inverse, column, lane_alpha, 0)
            for b in range(lanes):
                for i in range(size):
                    for c in range(channels):
                        alpha[first + b, i, c] = lane_alpha[0, i, c, b]

    @_inlined
    def _add_outer_lanes(sums, fold, pair, vectors, row, size, lane_count):  # pragma: no cover - compiled
        """``sums[fold, pair, i, j, :] += v_i v_j`` for ``j <= i < size`` and for ``size <= j < width``, with
        ``v = vectors[row] [width, lanes]`` (one vector per lane): one sample's or one iteration's outer product
        into the lower triangle and the right-hand block of a fold's sums."""
        width = vectors.shape[1]
        for i in range(size):
            for j in range(i + 1):
                for b in range(lane_count):
                    sums[fold, pair, i, j, b] += vectors[row, i, b] * vectors[row, j, b]
            for j in range(size, width):
                for b in range(lane_count):
                    sums[fold, pair, i, j, b] += vectors[row, i, b] * vectors[row, j, b]

    @_inlined
    def _to_lanes(values, first, lanes, row_of, lane_rows):  # pragma: no cover - compiled
        """``lane_rows[row_of[j], b] = values[first + b, j]`` for ``b < lanes``: problems' contiguous numbers
        ``values [B, J]`` into lane-minor rows ``lane_rows [R, lanes]``, by blocks of 4 lanes x 4 numbers (four
        contiguous loads, four contiguous stores: LLVM's shuffles). Measured (float64, veach-mis's shape, 100
        numbers per problem, one thread): 147 ns per problem lane by lane, number by number -> 47-56 ns (a
        plain read of them: 30 ns)."""
        count = values.shape[1]
        b = 0
        while b + 4 <= lanes:
            r0 = values[first + b]
            r1 = values[first + b + 1]
            r2 = values[first + b + 2]
            r3 = values[first + b + 3]
            j = 0
            while j + 4 <= count:
                for jj in range(4):
                    row = lane_rows[row_of[j + jj]]
                    row[b] = r0[j + jj]
                    row[b + 1] = r1[j + jj]
                    row[b + 2] = r2[j + jj]
                    row[b + 3] = r3[j + jj]
                j += 4
            while j < count:
                row = lane_rows[row_of[j]]
                row[b] = r0[j]
                row[b + 1] = r1[j]
                row[b + 2] = r2[j]
                row[b + 3] = r3[j]
                j += 1
            b += 4
        while b < lanes:
            values_b = values[first + b]
            for j in range(count):
                lane_rows[row_of[j], b] = values_b[j]
            b += 1

    @_inlined
    def _flush_fold(ordered, ordered_stats, samples, size, low, high, pair, gram, sums, b, q):  # pragma: no cover
        """Add iterations ``[low, high)`` of lane b's fold-ordered columns to fold q's sums: pair 0,
        ``sums[q, 0, :, :, b]`` += the Gram blocks of ``r = [W, f S]`` over their samples (``<A>`` lower triangle,
        ``<b>``); pair 1, ``sums[q, 1, :, :, b]`` += those of ``d = [1 - g, F^b]`` over their iterations
        (``sum (1-g)(1-g)^T`` lower triangle, ``sum (1-g) F^b``). Contiguous columns, four rows per pass
        (:func:`_gram_lower`); ``gram`` is scratch."""
        if high <= low:
            return
        width = ordered.shape[1]
        if pair == 0:
            rows, first, last = ordered[b], low * samples, high * samples
        else:
            rows, first, last = ordered_stats[b], low, high
        if last - first < 16:  # a few columns: add them one by one (a Gram pass costs more to set up)
            for s in range(first, last):
                for i in range(size):
                    r_i = rows[i, s]
                    for j in range(i + 1):
                        sums[q, pair, i, j, b] += r_i * rows[j, s]
                    for j in range(size, width):
                        sums[q, pair, i, j, b] += r_i * rows[j, s]
            return
        _gram_lower(rows[:, first:last], gram)
        for i in range(size):
            for j in range(i + 1):
                sums[q, pair, i, j, b] += gram[i, j]
            for j in range(size, width):
                sums[q, pair, i, j, b] += gram[j, i]

    @_kernel
    def _progressive_kernel(pdf, f, counts, constants, is_update, is_decision, start, rcond, regularization,
                            lazy, state, alpha, plain, estimates, averaged, checked, technique, check_sums,
                            lane_count):  # pragma: no cover - compiled
        """Alg. 1 with the safe early solves (:func:`mislab.estimators.progressive.progressive_chunk`, same
        rule) over a chunk of k iterations of every problem, lane_count problems at a time (one per SIMD lane).

        ``pdf [B, k, M, N]``, ``f [B, k, M, C]``; ``is_update``/``is_decision [k]`` (chunk positions);
        fold state (global parity) in :class:`~mislab.estimators.progressive.FoldLayout`'s packed layout,
        updated in place: ``state [B, 2 (fold), 2, N, N + C]`` (``[<A> | <b>]`` and ``[Q | r]`` per fold;
        symmetric N x N blocks; inside the kernel only their lower triangles are updated, mirrored at the
        end), ``alpha [B, N, C]``, ``plain [B, C]`` (uint8); out: ``estimates [B, k, C]`` (Eq. 16 per
        iteration), or with ``averaged`` ``estimates [B, 1, C]``: their mean over the chunk (added in order of
        the iterations; Alg. 1's estimate when the chunk is all K iterations: no [B, K, C] array and no pass of
        its own). ``checked`` (not ``lazy``): the value checks made on the lanes' samples as they are read
        (``check_sums [3]`` <- :func:`value_checks`' sums; the caller raises) and f counted as 0 at the
        undrawable samples (own pdf not > 0; ``technique [M]``: each sample's technique). ``state``, ``alpha`` and ``plain`` with 0 problems: start from zero state, none kept. ``lazy`` (many techniques): the fold sums are added just before an update reads them (and
        at the end) by Gram passes over each lane's samples laid out contiguously per fold (SIMD over the
        samples); else each iteration's samples are added to its fold's sums after its estimate (lane by lane
        operations: no loop set-up per operation for small N, C)."""
        problems, chunk, samples, size = pdf.shape
        channels = f.shape[3]
        width = size + channels
        total = chunk * samples
        with_state = state.shape[0] > 0  # else: from zero state (iteration 0), the state after not wanted
        one, tiny, infinity = constants[0], constants[1], constants[2]
        zero = one - one
        dtype = pdf.dtype
        iteration_count = dtype.type(chunk)  # the dtype's (an int64 divisor would make the mean float64)
        rows = np.empty((0 if lazy else total, width, lane_count), dtype=dtype)  # [W, f S] of every sample
        stats = np.empty((chunk, width, lane_count), dtype=dtype)  # [1 - g, F^b] of every iteration
        sums = np.empty((2, 2, size, width, lane_count), dtype=dtype)  # the block's fold state
        lane_alpha = np.empty((size, channels, lane_count), dtype=dtype)
        lane_plain = np.empty((channels, lane_count), dtype=np.bool_)
        lane_estimates = np.empty((chunk, channels, lane_count), dtype=dtype)
        estimate_sum = np.empty((channels, lane_count), dtype=dtype)  # averaged: the sum of the lanes' estimates
        check_lanes = np.zeros((3, lane_count), dtype=dtype)  # checked: the value checks' sums per lane
        work = np.empty((size, size, lane_count), dtype=dtype)
        pivot_inverse = np.empty((size, lane_count), dtype=dtype)
        column = np.empty((size, lane_count), dtype=dtype)
        system = np.empty((2, size, size, lane_count), dtype=dtype)  # [plain, ridge] or the two folds
        right = np.empty((2, size, channels, lane_count), dtype=dtype)
        solution = np.zeros((2, size, channels, lane_count), dtype=dtype)  # zeros: padding lanes may read an unsolved one
        deviation = np.empty((2, size, lane_count), dtype=dtype)
        balance_mean = np.empty((2, channels, lane_count), dtype=dtype)
        product = np.empty((size, lane_count), dtype=dtype)
        # per fold, one channel at a time, divided by that channel's max |alpha| over both folds' solves:
        scaled_alpha = np.empty((2, size, lane_count), dtype=dtype)  # the fold's plain-solve alpha
        scaled_balance_sums = np.empty((2, size, lane_count), dtype=dtype)  # sum over its iterations of (1 - g) F^b
        scaled_balance_mean = np.empty((2, lane_count), dtype=dtype)  # its balance mean
        dimensions = np.zeros((3, lane_count), dtype=np.int64)  # kept pivots of the two fold solves and the full one
        weak = np.zeros(lane_count, dtype=np.bool_)  # the full solve keeps a weak pivot
        lane_scalars = np.empty((7, lane_count), dtype=dtype)
        lane_scale, excess, quadratic, linear = lane_scalars[0], lane_scalars[1], lane_scalars[2], lane_scalars[3]
        weighted_diagonal, live, total_samples = lane_scalars[4], lane_scalars[5], lane_scalars[6]  # ridge: -> lambda
        pooled = np.empty(lane_count, dtype=dtype)
        lazy_lanes = lane_count if lazy else 0
        lazy_total = total if lazy else 0
        natural = np.empty((width + 1, lazy_total), dtype=dtype)  # one problem's [W, f S, 1] (lazy)
        reciprocal = np.empty(lazy_total, dtype=dtype)
        ordered = np.empty((lazy_lanes, width, lazy_total), dtype=dtype)  # per lane [W, f S], fold 0 first
        ordered_stats = np.empty((lazy_lanes, width, chunk), dtype=dtype)
        gram = np.empty((width, width), dtype=dtype)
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
        flat_pdf = pdf.reshape(problems, total, size)
        flat_f = f.reshape(problems, total, channels)
        problem_pdf = pdf.reshape(problems, total * size)  # one row per problem, for _to_lanes
        problem_f = f.reshape(problems, total * channels)
        all_pdf = pdf.reshape(problems * total * size)  # flat, for prefetch
        all_f = f.reshape(problems * total * channels)
        line_numbers = max(64 // pdf.itemsize, 1)  # numbers per 64-byte cache line
        sample_rows = rows.reshape(rows.shape[0] * width, lane_count)  # rows[s, k] is sample_rows[s * width + k]
        pdf_row_of = np.empty(0 if lazy else total * size, dtype=np.int64)  # the sample row of each problem number
        f_row_of = np.empty(0 if lazy else total * channels, dtype=np.int64)
        for s in range(0 if lazy else total):
            for k in range(size):
                pdf_row_of[s * size + k] = s * width + k
            for c in range(channels):
                f_row_of[s * channels + c] = s * width + size + c
        for first_problem in range(0, problems, lane_count):
            lanes = min(lane_count, problems - first_problem)
            if lanes < lane_count:  # padding: every pdf 1, f 0, state 0 (finite; discarded)
                for b in range(lanes, lane_count):
                    for s in range(0 if lazy else total):
                        for k in range(size):
                            rows[s, k, b] = one
                        for c in range(channels):
                            rows[s, size + c, b] = zero
                    for q in range(2):
                        for pair in range(2):
                            for i in range(size):
                                for j in range(width):
                                    sums[q, pair, i, j, b] = zero
                    for c in range(channels):
                        lane_plain[c, b] = False
                        for i in range(size):
                            lane_alpha[i, c, b] = zero
            for b in range(lanes):  # the block's samples and state, problem by problem (contiguous reads)
                p = first_problem + b
                for q in range(2):
                    for pair in range(2):
                        for i in range(size):
                            for j in range(width):
                                sums[q, pair, i, j, b] = state[p, q, pair, i, j] if with_state else zero
                for c in range(channels):
                    lane_plain[c, b] = plain[p, c] != 0 if with_state else False
                    for i in range(size):
                        lane_alpha[i, c, b] = alpha[p, i, c] if with_state else zero
            if not lazy:  # the block's samples, lane-minor; the next block's asked for (a cache line each)
                _to_lanes(problem_pdf, first_problem, lanes, pdf_row_of, sample_rows)
                _to_lanes(problem_f, first_problem, lanes, f_row_of, sample_rows)
                if checked:  # the value checks' sums (padding lanes: pdf 1, f 0), then f := 0 where undrawable
                    for s in range(total):
                        own = technique[s % samples]
                        for k in range(size):
                            for b in range(lane_count):
                                value = rows[s, k, b]
                                check_lanes[0, b] += value - value
                                check_lanes[1, b] += value - abs(value)
                        for c in range(channels):
                            for b in range(lane_count):
                                value = rows[s, size + c, b]
                                check_lanes[2, b] += value - value
                                rows[s, size + c, b] = value if rows[s, own, b] > zero else zero
                next_last = min(first_problem + 2 * lane_count, problems)
                for index in range(min(first_problem + lane_count, problems) * total * size, next_last * total * size,
                                   line_numbers):
                    prefetch(all_pdf, index)
                for index in range(min(first_problem + lane_count, problems) * total * channels,
                                   next_last * total * channels, line_numbers):
                    prefetch(all_f, index)
            if lazy:  # per lane: Eq. 22 (as Direct), 1 - g and F^b per iteration, the samples in fold order
                for b in range(lane_count):
                    if b < lanes:
                        _pooled_rows(flat_pdf, flat_f, first_problem + b, counts, constants, natural, reciprocal)
                    else:
                        for i in range(width):
                            for s in range(total):
                                natural[i, s] = zero
                    for position in range(chunk):
                        first = position * samples
                        target = slot[position] * samples
                        for i in range(width):
                            # views, so that the loop's indices start at 0 (no negative-index wrap-around test
                            # per element: the loop vectorizes)
                            source = natural[i, first:first + samples]
                            destination = ordered[b, i, target:target + samples]
                            value = zero
                            for s in range(samples):
                                entry = source[s]
                                value += entry
                                destination[s] = entry
                            stats[position, i, b] = one - value if i < size else value
                            ordered_stats[b, i, slot[position]] = stats[position, i, b]
            else:
                # Eq. 22 per sample: S = 1/q, W = S p, f S (q normal and finite; else the ratio form, below)
                for s in range(total):
                    for b in range(lane_count):
                        pooled[b] = counts[0] * rows[s, 0, b]
                    for k in range(1, size):
                        for b in range(lane_count):
                            pooled[b] += counts[k] * rows[s, k, b]
                    outside = 0
                    for b in range(lane_count):
                        value = pooled[b]
                        outside += (value < tiny) | (value >= infinity) | (value != value)
                        pooled[b] = one / value
                    for k in range(width):
                        for b in range(lane_count):
                            rows[s, k, b] *= pooled[b]
                    if outside:  # some lane's q is 0, subnormal or overflows: the ratio form for those lanes
                        for b in range(lanes):
                            p = first_problem + b
                            value = counts[0] * flat_pdf[p, s, 0]
                            for k in range(1, size):
                                value += counts[k] * flat_pdf[p, s, k]
                            if value >= tiny and value < infinity:
                                continue
                            largest = counts[0] * flat_pdf[p, s, 0]
                            for k in range(1, size):
                                largest = max(largest, counts[k] * flat_pdf[p, s, k])
                            if not largest > 0:  # every pdf 0: the sample contributes nothing (0/0 := 0)
                                for k in range(width):
                                    rows[s, k, b] = zero
                                continue
                            ratio_sum = counts[0] * (flat_pdf[p, s, 0] / largest)
                            for k in range(1, size):
                                ratio_sum += counts[k] * (flat_pdf[p, s, k] / largest)
                            inverse_sum = one / ratio_sum
                            for k in range(size):
                                rows[s, k, b] = (flat_pdf[p, s, k] / largest) * inverse_sum
                            drawable = not checked or flat_pdf[p, s, technique[s % samples]] > zero
                            for c in range(channels):
                                f_value = flat_f[p, s, c] if drawable else zero
                                rows[s, size + c, b] = (f_value / largest) * inverse_sum
                for position in range(chunk):  # per iteration 1 - g and F^b
                    first = position * samples
                    for i in range(width):
                        for b in range(lane_count):
                            stats[position, i, b] = rows[first, i, b]
                        for s in range(first + 1, first + samples):
                            for b in range(lane_count):
                                stats[position, i, b] += rows[s, i, b]
                        if i < size:
                            for b in range(lane_count):
                                stats[position, i, b] = one - stats[position, i, b]
            for q in range(2):
                seen[q] = 0
                flushed[q] = 0
                flushed_stats[q] = 0
            for position in range(chunk + 1):  # the chunk's iterations, then (position == chunk) its end
                final = position == chunk
                if lazy and (final or is_update[position]):
                    # the folds' sums of every iteration before t, the statistics of the rule for a decision
                    # and at the end (one call site: the Gram pass is compiled once)
                    both_pairs = final or is_decision[position]
                    for q in range(2):
                        for b in range(lane_count):
                            for pair in range(2 if both_pairs else 1):
                                low = flushed[q] if pair == 0 else flushed_stats[q]
                                _flush_fold(ordered, ordered_stats, samples, size, base[q] + low,
                                            base[q] + seen[q], pair, gram, sums, b, q)
                        flushed[q] = seen[q]
                        if both_pairs:
                            flushed_stats[q] = seen[q]
                if final:
                    break
                t = start + position
                if is_update[position]:
                    if is_decision[position]:
                        # plain solve of each fold; cross-fitted excess over balance (progressive._cross_fitted_excess)
                        for q in range(2):
                            for i in range(size):
                                for j in range(i + 1):
                                    for b in range(lane_count):
                                        system[q, i, j, b] = sums[q, 0, i, j, b]
                                for c in range(channels):
                                    for b in range(lane_count):
                                        right[q, i, c, b] = sums[q, 0, i, size + c, b]
                            ldl_solve_lanes(system, q, right, q, rcond, regularization, work, pivot_inverse,
                                             column, solution, q)
                            for b in range(lane_count):  # kept pivots (solve.kept_dimensions)
                                dimensions[q, b] = 0
                            for i in range(size):
                                for b in range(lane_count):
                                    dimensions[q, b] += pivot_inverse[i, b] != 0
                        # per lane the arithmetic of the one-problem rule, in the same order
                        fold_iterations = ((t + 1) // 2, t // 2)
                        for q in range(2):
                            for i in range(size):
                                for b in range(lane_count):
                                    deviation[q, i, b] = fold_iterations[q] * one
                                for j in range(size):
                                    high, low, count_j = max(i, j), min(i, j), counts[j]
                                    for b in range(lane_count):
                                        deviation[q, i, b] -= sums[q, 0, high, low, b] * count_j
                            for c in range(channels):
                                for b in range(lane_count):
                                    balance_mean[q, c, b] = zero
                                for i in range(size):
                                    for b in range(lane_count):
                                        balance_mean[q, c, b] += counts[i] * sums[q, 0, i, size + c, b]
                                for b in range(lane_count):
                                    balance_mean[q, c, b] = balance_mean[q, c, b] / fold_iterations[q]
                        for c in range(channels):
                            for b in range(lane_count):
                                lane_scale[b] = zero
                                excess[b] = zero
                            for q in range(2):
                                for i in range(size):
                                    for b in range(lane_count):
                                        lane_scale[b] = max(lane_scale[b], abs(solution[q, i, c, b]))
                            for b in range(lane_count):
                                lane_scale[b] = lane_scale[b] if lane_scale[b] > 0 else one
                            for fit in range(2):  # the scaled alpha, <b>-deviation sums and balance means (once each)
                                for i in range(size):
                                    for b in range(lane_count):
                                        scaled_alpha[fit, i, b] = solution[fit, i, c, b] / lane_scale[b]
                                        scaled_balance_sums[fit, i, b] = sums[fit, 1, i, size + c, b] / lane_scale[b]
                                for b in range(lane_count):
                                    scaled_balance_mean[fit, b] = balance_mean[fit, c, b] / lane_scale[b]
                            for fit in range(2):
                                held = 1 - fit
                                for i in range(size):
                                    for b in range(lane_count):
                                        product[i, b] = zero
                                    for j in range(size):
                                        high, low = max(i, j), min(i, j)
                                        for b in range(lane_count):
                                            product[i, b] += sums[held, 1, high, low, b] * scaled_alpha[fit, j, b]
                                for b in range(lane_count):
                                    quadratic[b] = zero
                                    linear[b] = zero
                                for i in range(size):
                                    for b in range(lane_count):
                                        a_i = scaled_alpha[fit, i, b]
                                        quadratic[b] += a_i * product[i, b]
                                        centred = (scaled_balance_sums[held, i, b]
                                                   - deviation[held, i, b] * scaled_balance_mean[fit, b])
                                        linear[b] += a_i * centred
                                for b in range(lane_count):
                                    excess[b] += quadratic[b] + 2 * linear[b]
                            for b in range(lane_count):
                                lane_plain[c, b] = excess[b] < 0
                    # full sums before t; ridge lambda = sum n_k A_kk / (sum_live n_k * n^T A n) (progressive.ridge_strength)
                    for b in range(lane_count):
                        weighted_diagonal[b] = zero
                        live[b] = zero
                        total_samples[b] = zero
                    for i in range(size):
                        for j in range(size):
                            high, low, count_i, count_j = max(i, j), min(i, j), counts[i], counts[j]
                            for b in range(lane_count):
                                value = sums[0, 0, high, low, b] + sums[1, 0, high, low, b]
                                system[0, i, j, b] = value
                                system[1, i, j, b] = value
                                total_samples[b] += value * count_i * count_j
                        for b in range(lane_count):
                            weighted_diagonal[b] += system[0, i, i, b] * counts[i]
                            live[b] += (system[0, i, i, b] > 0) * counts[i]
                        for c in range(channels):
                            for b in range(lane_count):
                                right[0, i, c, b] = sums[0, 0, i, size + c, b] + sums[1, 0, i, size + c, b]
                    for b in range(lane_count):
                        weighted_diagonal[b] = weighted_diagonal[b] / (max(live[b], one) * max(total_samples[b], one))
                    for i in range(size):
                        for b in range(lane_count):
                            system[1, i, i, b] = system[1, i, i, b] + weighted_diagonal[b] / counts[i]
                    # the full solves: `which` 0 the plain one (always at a decision, else when a lane keeps it),
                    # 1 the ridge one (when a lane takes it); one call site
                    for which in range(2):
                        needed = which == 0 and is_decision[position]
                        for c in range(channels):
                            for b in range(lanes):
                                needed |= lane_plain[c, b] == (which == 0)
                        if not needed:
                            continue
                        ldl_solve_lanes(system, which, right, 0, rcond, regularization, work, pivot_inverse, column,
                                        solution, which)
                        if which == 1 or not is_decision[position]:
                            continue
                        # the plain solve of both folds may keep no more pivots than each fold's
                        for b in range(lane_count):
                            dimensions[2, b] = 0
                        for i in range(size):
                            for b in range(lane_count):
                                dimensions[2, b] += pivot_inverse[i, b] != 0
                        for b in range(lane_count):  # a kept pivot d_i <= lambda / (n_i m^2) (solve.has_weak_pivot)
                            weak[b] = False
                        for i in range(size):
                            for b in range(lane_count):
                                inverse = pivot_inverse[i, b]  # no branch: the loop vectorizes
                                weak[b] |= (inverse != 0) & (inverse * (weighted_diagonal[b] / max(total_samples[b], one) ** 2 / counts[i]) >= one)
                        for c in range(channels):
                            for b in range(lane_count):
                                lane_plain[c, b] &= ~weak[b] | ((dimensions[0, b] >= dimensions[2, b])
                                                                & (dimensions[1, b] >= dimensions[2, b]))
                    for c in range(channels):
                        for i in range(size):
                            for b in range(lane_count):
                                plain_alpha, ridge_alpha = solution[0, i, c, b], solution[1, i, c, b]  # both loaded: a select
                                lane_alpha[i, c, b] = plain_alpha if lane_plain[c, b] else ridge_alpha
                # this iteration's Eq. 16 estimate F^b + alpha . (1 - g)
                for c in range(channels):
                    for b in range(lane_count):
                        lane_estimates[position, c, b] = stats[position, size + c, b]
                    for i in range(size):
                        for b in range(lane_count):
                            lane_estimates[position, c, b] += lane_alpha[i, c, b] * stats[position, i, b]
                fold = t % 2
                seen[fold] += 1
                if lazy:
                    continue
                # this iteration's sums into its fold (lower triangles): [<A> | <b>] from its samples, [Q | r] from it
                for s in range(position * samples, (position + 1) * samples):
                    _add_outer_lanes(sums, fold, 0, rows, s, size, lane_count)
                _add_outer_lanes(sums, fold, 1, stats, position, size, lane_count)
            if averaged:  # the mean over the chunk, its iterations added in order (SIMD over the lanes)
                for c in range(channels):
                    for b in range(lane_count):
                        estimate_sum[c, b] = zero
                for position in range(chunk):
                    for c in range(channels):
                        for b in range(lane_count):
                            estimate_sum[c, b] += lane_estimates[position, c, b]
            for b in range(lanes):  # back to the problems (the N x N blocks mirrored)
                p = first_problem + b
                if averaged:
                    for c in range(channels):
                        estimates[p, 0, c] = estimate_sum[c, b] / iteration_count
                else:
                    for position in range(chunk):
                        for c in range(channels):
                            estimates[p, position, c] = lane_estimates[position, c, b]
                if not with_state:
                    continue
                for q in range(2):
                    for pair in range(2):
                        for i in range(size):
                            for j in range(width):
                                if j < size and j > i:
                                    state[p, q, pair, i, j] = sums[q, pair, j, i, b]
                                else:
                                    state[p, q, pair, i, j] = sums[q, pair, i, j, b]
                for c in range(channels):
                    plain[p, c] = lane_plain[c, b]
                    for i in range(size):
                        alpha[p, i, c] = lane_alpha[i, c, b]
        for which in range(3):
            value = zero
            for b in range(lane_count):
                value += check_lanes[which, b]
            check_sums[which] = value


LAZY_LANES = 16
"""Lanes of the Progressive kernel when it adds the fold sums by Gram passes (:data:`FOLD_GRAM_FROM`): it keeps
every lane's samples of the chunk in fold order until the updates read them (``K M (N + C)`` numbers per lane,
17 MB for 32 lanes at N = 64, K = 16, float64), so fewer lanes stay in cache. Measured (one thread, CPU time,
K = 16, U = 4, per problem) with 4 / 8 / 16 / 32 lanes: float64 N = 48 424 / 371 / 322 / 353 us, N = 64
941 / 787 / 744 / 869 us; float32 N = 64 818 / 583 / 476 / 457 us."""

WIDE_LANE_BYTES = 512
"""Bytes of lanes of the Progressive kernel for small problems (:func:`progressive_lanes`)."""
WIDE_LANE_SCRATCH = 256 * 1024
"""Most bytes of a block's sample rows with :data:`WIDE_LANE_BYTES` of lanes (:func:`progressive_lanes`)."""


def progressive_lanes(chunk: int, samples: int, size: int, channels: int, itemsize: int) -> int:
    """Lanes of the Progressive kernel adding its fold sums iteration by iteration, for a chunk of ``chunk``
    iterations of ``samples`` samples, N = ``size``, C = ``channels``, numbers of ``itemsize`` bytes:
    :data:`WIDE_LANE_BYTES` of lanes (128 float32, 64 float64: eight 512-bit vectors per lane loop) when the
    block's sample rows, ``chunk samples (N + C)`` numbers per lane, then fit in :data:`WIDE_LANE_SCRATCH`;
    else :data:`LANES`. Each lane is its own problem and the kernel's arithmetic per lane does not depend on
    the count: the estimates are the same numbers for any count (tests). The update's many small lane loops
    (each with its set-up and alias check) cost less per problem over more lanes, while large N needs the
    rows in cache. Measured (one thread, CPU time, U = 4, ns per problem, lanes 32 / 64 / 128, synthetic
    samples): float32 K = 10, M = N = 2, C = 3 449 / 378 / 334, K = 20 738 / 603 / 550, K = 16, N = 4, C = 1
    972 / 865 / 790, N = 8 3619 / 3630 / 3678, N = 16 16446 / 15865 / 20073; float64 K = 10, N = 2, C = 3
    589 / 551 / 609, K = 20 1099 / 1056 / 953, K = 16, N = 4, C = 1 1406 / 1307 / 1461, N = 8 5649 / 5525 /
    6552, N = 16 27044 / 30455 / 35447."""
    wide = WIDE_LANE_BYTES // itemsize
    if chunk * samples * (size + channels) * itemsize * wide <= WIDE_LANE_SCRATCH:
        return wide
    return LANES


def ldl_solve(matrix: Tensor, columns: Tensor, rcond: float) -> Tensor:
    """The pivot-dropping LDL^T solve of :mod:`mislab.estimators.solve` (same order, same pivot test),
    ``matrix [*, N, N]``, ``columns [*, N, C]`` (same batch shape) -> ``alpha [*, N, C]``, LANES systems at a
    time (SIMD over the problems). Measured (one thread, CPU time, per system, 2^14 random SPD systems, against
    the earlier one-by-one kernel): float64 N = 3 47 -> 31 ns, N = 8 254 -> 107 ns, N = 16 1103 -> 549 ns;
    float32 N = 16 2056 -> 458 ns. Only when :func:`usable`."""
    batch, size, channels = matrix.shape[:-2], matrix.shape[-1], columns.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    alpha = columns.new_empty(problems, size, channels)
    if problems and size:
        _ldl_solve_lanes_batch(matrix.detach().reshape(problems, size, size).contiguous().numpy(),
                               columns.detach().reshape(problems, size, channels).contiguous().numpy(),
                               float(rcond), alpha.numpy(), LANES)
    return alpha.reshape(*batch, size, channels)


FOLD_GRAM_FROM = 48
"""From this many techniques on the Progressive kernel adds the fold sums by Gram passes (``lazy``); below,
lane by lane, iteration by iteration. Measured (one thread, CPU time, K = 16, U = 4, per problem, LANES 32):
lane by lane vs Gram passes, float32 N = 8 3.2 vs 5.2 us, N = 16 14.9 vs 18.6, N = 32 81 vs 95,
N = 64 477 vs 488; float64 N = 8 5.1 vs 6.4, N = 16 23.0 vs 27.1, N = 32 124 vs 143, N = 64 884 vs 860."""


def progressive_chunk(f: Tensor, pdf: Tensor, counts: Sequence[int], start: int, is_update: Sequence[bool],
                      is_decision: Sequence[bool], sums: Tensor | None, alpha: Tensor | None, plain: Tensor | None,
                      rcond: float, regularization: float, lazy: bool | None = None,
                      averaged: bool = False, check_sums: np.ndarray | None = None
                      ) -> tuple[Tensor, Tensor | None, Tensor | None, Tensor | None]:
    """The kernel above on torch tensors: ``sums [*, 2, D]`` are the fold sums before the chunk in
    :class:`~mislab.estimators.progressive.FoldLayout`'s packed layout (``D = 2 N (N + C)``); returns
    ``(estimates [*, k, C], sums after [*, 2, D], alpha after [*, N, C], plain after [*, C])``. ``sums``,
    ``alpha``, ``plain`` all None: from zero state (``start`` 0), and the state after is not returned (None).
    ``lazy``: how the fold sums are added (default: from :data:`FOLD_GRAM_FROM` techniques on; the same
    numbers to rounding). ``averaged``: the estimates' mean over the chunk, ``[*, C]``, instead of the
    estimates (the kernel adds them in order: :func:`mean_second_last`'s numbers). ``check_sums [3]`` (float64;
    only with the sums added per iteration, ``lazy`` False; given: the value checks made as the kernel
    reads the samples, f counted as 0 at the undrawable samples): <- the checks' sums, for
    :func:`mislab.estimators.validate.kernel_value_errors`. Only when :func:`usable`."""
    batch, chunk, samples, size = pdf.shape[:-3], pdf.shape[-3], pdf.shape[-2], pdf.shape[-1]
    channels = f.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    with_state = sums is not None
    kept = problems if with_state else 0
    if with_state:
        state = sums.detach().reshape(problems, 2, 2, size, size + channels).clone(memory_format=torch.contiguous_format)
        alpha_state = alpha.detach().reshape(problems, size, channels).clone(memory_format=torch.contiguous_format)
        plain_state = plain.reshape(problems, channels).to(torch.uint8).contiguous()
    else:
        state = pdf.new_empty(kept, 2, 2, size, size + channels)
        alpha_state = pdf.new_empty(kept, size, channels)
        plain_state = torch.empty(kept, channels, dtype=torch.uint8)
    estimates = pdf.new_empty(problems, 1 if averaged else chunk, channels)
    constants = _constants(pdf.dtype)
    checked = check_sums is not None
    sums_of_checks = check_sums if checked else np.zeros(3)
    sums_of_checks[:] = 0
    use_gram = bool(size >= FOLD_GRAM_FROM if lazy is None else lazy)
    if checked and use_gram:
        raise ValueError("check_sums: the value checks are made in the kernel only when it adds the fold sums per "
                         "iteration (lazy False)")
    if problems and chunk and samples:
        _progressive_kernel(
            pdf.detach().reshape(problems, chunk, samples, size).contiguous().numpy(),
            f.detach().reshape(problems, chunk, samples, channels).contiguous().numpy(),
            np.asarray(counts, dtype=constants.dtype), constants, np.asarray(is_update, dtype=np.bool_),
            np.asarray(is_decision, dtype=np.bool_), int(start), float(rcond), float(regularization),
            use_gram, state.numpy(), alpha_state.numpy(), plain_state.numpy(), estimates.numpy(), bool(averaged),
            checked, _technique_array(counts), sums_of_checks,
            LAZY_LANES if use_gram else progressive_lanes(chunk, samples, size, channels, pdf.element_size()))
    elif problems:
        estimates.fill_(float("nan") if averaged and not chunk else 0.0)  # the mean of no iterations: torch's NaN
    shape = (*batch, channels) if averaged else (*batch, chunk, channels)
    if not with_state:
        return estimates.reshape(shape), None, None, None
    return (estimates.reshape(shape), state.reshape(*batch, 2, 2 * size * (size + channels)),
            alpha_state.reshape(*batch, size, channels), plain_state.bool().reshape(*batch, channels))


# --------------------------------------------------------------------------------------------
# the heuristics' estimates (Eq. 1 + Eq. 5; maximum, cutoff) and the undrawable-sample test
# --------------------------------------------------------------------------------------------

HEURISTIC_KINDS = {"balance": 0, "power": 1, "maximum": 2, "cutoff": 3}
"""Kernel codes of the heuristics :func:`heuristic_estimate` computes."""

if numba is not None:

    @_kernel
    def _heuristic_kernel(pdf, f, counts, technique, constants, kind, parameter, checked, check_sums,
                          out):  # pragma: no cover
        """Eq. 1 with a heuristic's weights, ``sum_{K, M} w_t f / (n_t p_t)`` per problem (divided by K by the
        caller), same per-sample arithmetic as :mod:`mislab.estimators.heuristics`:

        with ``l = max_k n_k p_k`` and ``r_k = n_k p_k / l``, a sample of technique ``t = technique[m]``
        contributes ``f factor / l``: balance ``factor = l / q`` (``f / q`` with ``q = sum_k n_k p_k`` when q is
        a normal finite number, else the ratio form ``(f / l) / sum_k r_k``); power ``r_t^(beta - 1) /
        sum_k r_k^beta`` (beta = 2: ``f n_t p_t / sum_k (n_k p_k)^2``, one division, where that sum is a normal
        finite number); maximum 1 if t is the first technique with the largest ``n_k p_k``, else 0; cutoff
        ``1 / sum_{kept} r_k`` if t is kept (``n_t p_t >= alpha l``), else 0. ``f factor / l`` is one product
        with ``factor / l`` where that is finite, else ``(f factor) / l`` (a subnormal l). A sample with
        every pdf 0 contributes 0, and so does one whose own pdf is 0 (balance: its f, zeroed by the value
        checks as for the eager code). ``pdf [B, K, M, N]``, ``f [B, K, M, C]``, ``technique [M]``, ``parameter``: beta or alpha; -> ``out [B, C]``.
        ``checked``: the value checks made here, as each problem is read (``check_sums [3]`` <- ``sum (p - p)``,
        ``sum (p - |p|)``, ``sum (f - f)``: :func:`value_checks`' sums; the caller raises), and f counted as 0
        at the undrawable samples (balance; the other kinds give them weight 0 anyway).

        Balance and power with beta = 2 take a problem column by column (SIMD over its samples; the sum over
        the samples is reassociated, so it equals the sample-by-sample one to rounding) unless some sample's
        denominator is not a normal finite number while some pdf is > 0: that problem is redone sample by sample.
        Measured on staircase-2's outputs (float32, N = 2, one thread, CPU time, value checks off): power 9.5 ->
        4.4 ns per sample, balance 7.6 -> 4.3 ns.
        """
        problems, iterations, samples, size = pdf.shape
        channels = f.shape[3]
        one, tiny, infinity = constants[0], constants[1], constants[2]
        zero = one - one
        weighted = np.empty(size, dtype=pdf.dtype)
        total = np.empty(channels, dtype=pdf.dtype)
        # balance and power (beta = 2) first try a problem column by column, SIMD over its samples: per sample
        # the denominator q (or sum_k (n_k p_k)^2) and n_t p_t, then f times 1/q (or n_t p_t / sum); where some
        # denominator is not a normal finite number although some pdf > 0, the problem is redone sample by sample
        columns = kind == 0 or (kind == 1 and parameter == 2)
        sample_count = iterations * samples if columns else 0
        flat_pdf = pdf.reshape(problems, iterations * samples, size)
        flat_f = f.reshape(problems, iterations * samples, channels)
        pooled_of = np.empty(sample_count, dtype=pdf.dtype)  # sum_k n_k p_k
        denominator_of = np.empty(sample_count, dtype=pdf.dtype)  # q, or sum_k (n_k p_k)^2
        own_of = np.empty(sample_count, dtype=pdf.dtype)  # n_t p_t of the sample's technique t
        factor_of = np.empty(sample_count, dtype=pdf.dtype)  # w_t / (n_t p_t), 0 where the sample contributes 0
        technique_of = np.empty(sample_count, dtype=np.int64)
        for s in range(sample_count):
            technique_of[s] = technique[s % samples]
        problem_pdf = pdf.reshape(problems, iterations * samples * size)  # flat rows, for the value checks
        problem_f = f.reshape(problems, iterations * samples * channels)
        pdf_total = zero
        pdf_sign = zero
        f_total = zero
        for p in range(problems):
            if checked:  # the value checks' sums over the problem's numbers (then in cache for the estimate)
                pdf_total, pdf_sign, f_total = _add_value_sums(problem_pdf[p], problem_f[p], pdf_total, pdf_sign,
                                                               f_total)
            if columns:
                source = flat_pdf[p]
                for s in range(sample_count):
                    pooled_of[s] = zero
                    denominator_of[s] = zero
                for j in range(size):
                    count_j = counts[j]
                    for s in range(sample_count):
                        value = count_j * source[s, j]
                        pooled_of[s] += value
                        denominator_of[s] += value * value if kind == 1 else value
                        own_of[s] = value if technique_of[s] == j else own_of[s]
                outside = 0
                for s in range(sample_count):
                    denominator = denominator_of[s]
                    normal = (denominator >= tiny) & (denominator < infinity)
                    outside += (~normal) & (pooled_of[s] != zero)  # every pdf 0 (pooled 0): contributes 0
                    # power: 0 where the own pdf is 0; balance too when checked (f counts as 0 there)
                    numerator = own_of[s] if kind == 1 else (one if not checked or own_of[s] > zero else zero)
                    factor_of[s] = numerator / denominator if normal else zero
                if not outside:
                    values = flat_f[p]
                    for c in range(channels):
                        channel_sum = zero
                        for s in range(sample_count):
                            channel_sum += values[s, c] * factor_of[s]
                        out[p, c] = channel_sum
                    continue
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
                    if (kind != 0 or checked) and not own > 0:  # own pdf 0 (undrawable): w_t = 0 (balance: f
                        continue  # counts as 0, zeroed by the callers' value checks or here when checked)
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
                                powered += weighted[j] * weighted[j]
                            if powered >= tiny and powered < infinity:  # factor / l = n_t p_t / sum_k (n_k p_k)^2
                                combined = own / powered
                                for c in range(channels):
                                    total[c] += f[p, k, m, c] * combined
                                continue
                            powered = zero  # the squares under- or overflow: the ratio form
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
        check_sums[0] = pdf_total
        check_sums[1] = pdf_sign
        check_sums[2] = f_total

    @_kernel
    def _undrawable_count(pdf, technique):  # pragma: no cover - compiled
        """Number of samples whose own technique's pdf is 0 (``pdf [B, M, N]``, ``technique [M]``)."""
        problems, samples = pdf.shape[0], pdf.shape[1]
        count = 0
        for p in range(problems):
            for m in range(samples):
                count += not pdf[p, m, technique[m]] > 0
        return count

    @_inlined
    def _undrawable_with_f_in(pdf, f, technique, p):  # pragma: no cover - compiled
        """Number of problem p's samples whose own technique's pdf is 0 and whose f is not 0 in every channel
        (``pdf [B, M, N]``, ``f [B, M, C]``, ``technique [M]``)."""
        count = 0
        for m in range(pdf.shape[1]):
            if not pdf[p, m, technique[m]] > 0:
                carries_f = False
                for c in range(f.shape[2]):
                    carries_f = carries_f or not f[p, m, c] == 0
                count += carries_f
        return count

    @_kernel
    def _undrawable_with_f_count(pdf, f, technique):  # pragma: no cover - compiled
        """Number of samples whose own technique's pdf is 0 and whose f is not 0 in every channel (``pdf [B, M,
        N]``, ``f [B, M, C]``, ``technique [M]``): the samples :func:`zero_undrawable_copy` would change."""
        count = 0
        for p in range(pdf.shape[0]):
            count += _undrawable_with_f_in(pdf, f, technique, p)
        return count


if numba is not None:

    @_kernel
    def _zero_undrawable_kernel(pdf, f, technique, out):  # pragma: no cover - compiled
        """``out = f`` with the values of the samples whose own technique's pdf is not > 0 set to 0:
        ``pdf [B, M, N]``, ``f [B, M, C]``, ``technique [M]`` -> ``out [B, M, C]``."""
        problems, samples = pdf.shape[0], pdf.shape[1]
        channels = f.shape[2]
        zero = f.dtype.type(0)
        for p in range(problems):
            for m in range(samples):
                if pdf[p, m, technique[m]] > 0:
                    for c in range(channels):
                        out[p, m, c] = f[p, m, c]
                else:
                    for c in range(channels):
                        out[p, m, c] = zero


def zero_undrawable_copy(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """A copy of ``f [*, M, C]`` with the values of the samples of ``pdf [*, M, N]`` whose own technique's pdf is
    0 set to 0, in one pass (against a mask, a broadcast and ``torch.where`` in torch: measured on veach-mis's
    per-light outputs, float64, 16% of the samples undrawable, 28 -> 8 ns per pixel sample, one thread, CPU).
    Only when :func:`usable`."""
    samples, size, channels = pdf.shape[-2], pdf.shape[-1], f.shape[-1]
    problems = int(np.prod(pdf.shape[:-2], dtype=np.int64))
    out = torch.empty(f.shape, dtype=f.dtype)
    if problems and samples and channels:
        _zero_undrawable_kernel(pdf.detach().reshape(problems, samples, size).contiguous().numpy(),
                                f.detach().reshape(problems, samples, channels).contiguous().numpy(),
                                _technique_array(counts), out.numpy().reshape(problems, samples, channels))
    return out


def _technique_array(counts: Sequence[int]) -> np.ndarray:
    """The technique that drew each sample of an iteration, ``[M]`` (int64)."""
    return np.repeat(np.arange(len(counts), dtype=np.int64), np.asarray(counts, dtype=np.int64))


def heuristic_estimate(kind: str, f: Tensor, pdf: Tensor, counts: Sequence[int], parameter: float = 0.0,
                       checked: bool = False) -> tuple[Tensor, np.ndarray]:
    """A heuristic's Eq. 1 estimate averaged over K (``kind`` in :data:`HEURISTIC_KINDS`; ``parameter``: power's
    beta, cutoff's alpha): ``f [*, K, M, C]``, ``pdf [*, K, M, N]`` -> ``([*, C], check sums [3])``, one pass per
    problem. ``checked``: the value checks made in that pass and f counted as 0 at the undrawable samples
    (the check sums for :func:`mislab.estimators.validate.kernel_value_errors`; zeros otherwise). Only when
    :func:`usable`."""
    batch, iterations, samples, size = pdf.shape[:-3], pdf.shape[-3], pdf.shape[-2], pdf.shape[-1]
    channels = f.shape[-1]
    problems = int(np.prod(batch, dtype=np.int64))
    out = pdf.new_zeros(problems, channels)
    constants = _constants(pdf.dtype)
    check_sums = np.zeros(3)
    if problems and iterations and samples and channels:
        _heuristic_kernel(pdf.detach().reshape(problems, iterations, samples, size).contiguous().numpy(),
                          f.detach().reshape(problems, iterations, samples, channels).contiguous().numpy(),
                          np.asarray(counts, dtype=constants.dtype), _technique_array(counts), constants,
                          HEURISTIC_KINDS[kind], constants.dtype.type(parameter), bool(checked), check_sums,
                          out.numpy())
    elif checked and problems and iterations and samples:  # no channels: the pdf's checks alone
        pdf_bad, negative, _, _, _ = value_checks(None, pdf, counts)
        check_sums[0] = np.nan if pdf_bad else 0.0
        check_sums[1] = -1.0 if negative else 0.0
    return out.reshape(*batch, channels) / iterations, check_sums


def any_undrawable(pdf: Tensor, counts: Sequence[int], f: Tensor | None = None) -> bool:
    """Has some sample of ``pdf [*, M, N]`` its own technique's pdf 0 (and, given ``f [*, M, C]``, an f that is
    not 0 in every channel there: a sample that zeroing would change)? One pass. Only when :func:`usable`."""
    samples, size = pdf.shape[-2], pdf.shape[-1]
    problems = int(np.prod(pdf.shape[:-2], dtype=np.int64))
    if not problems or not samples:
        return False
    flat_pdf = pdf.detach().reshape(problems, samples, size).contiguous().numpy()
    if f is None:
        return bool(_undrawable_count(flat_pdf, _technique_array(counts)))
    values = f.detach().reshape(problems, samples, f.shape[-1]).contiguous().numpy()
    return bool(_undrawable_with_f_count(flat_pdf, values, _technique_array(counts)))


if numba is not None:

    @_kernel
    def _mean_rows_kernel(values, out):  # pragma: no cover - compiled
        """``out[b, c] = sum_k values[b, k, c] / K`` in order of k (``values [B, K, C]``)."""
        problems, rows, channels = values.shape
        zero = values.dtype.type(0)
        count = values.dtype.type(rows)
        for b in range(problems):
            for c in range(channels):  # a scalar sum (an out[b, c] += ... may alias values: a store per row)
                total = zero
                for k in range(rows):
                    total += values[b, k, c]
                out[b, c] = total / count


def mean_second_last(values: Tensor) -> Tensor:
    """``values.mean(-2)`` of ``[*, K, C]`` in one compiled pass (Progressive's mean of its K per-iteration
    estimates, Alg. 1): torch's reduction over a middle dim of 10 rows with C = 3 took 3.9 ms for
    [11982, 4, 10, 3] (veach-mis's per-light problems), this pass ~0.5 ms. The rows are added in order (torch's
    order may differ: equal to rounding). Only when :func:`usable`."""
    *batch, rows, channels = values.shape
    problems = int(np.prod(batch, dtype=np.int64))
    out = values.new_empty(problems, channels)
    if problems and channels:
        if rows == 0:
            out.fill_(float("nan"))  # torch's mean of no rows
        else:
            _mean_rows_kernel(values.detach().reshape(problems, rows, channels).contiguous().numpy(), out.numpy())
    return out.reshape(*batch, channels)


# --------------------------------------------------------------------------------------------
# the value checks of mislab.estimators.validate in one pass
# --------------------------------------------------------------------------------------------

VALUE_CHECK_BLOCK = 4096
"""Numbers (pdf and f) per block of problems in :func:`value_checks`' pass (32 KiB of float64: in L1/L2 when
the own-pdf tests read the block's pdfs again)."""

if numba is not None:

    @_kernel
    def _value_check_kernel(pdf, f, technique, out):  # pragma: no cover - compiled
        """One pass over ``pdf [B, M, N]`` and ``f [B, M, C]`` (``technique [M]``: the technique of each sample):
        ``out = [pdf has NaN/Inf, pdf has a value < 0, f has NaN/Inf, undrawable samples (own pdf not > 0),
        undrawable samples whose f is not 0 in every channel]`` (the last: the samples
        :func:`zero_undrawable_copy` would change). ``sum (x - x)`` is 0 when every x is finite and NaN
        otherwise (NaN and +-Inf give NaN), ``sum (x - |x|)`` is negative when some finite x is: sums, so that
        the pass is SIMD. The f test runs only on the problems with an undrawable sample, while their rows
        are in cache (in the SIMD loops it made the pass 2.7x slower, 1.8 -> 4.7 ns per sample on
        veach-mis's outputs; a second pass of its own cost 3.3 ns per sample there)."""
        problems, samples, size = pdf.shape
        channels = f.shape[2]
        flat_pdf = pdf.reshape(problems * samples * size)
        flat_f = f.reshape(problems * samples * channels)
        zero = pdf.dtype.type(0)
        pdf_total = zero
        pdf_sign = zero
        f_total = f.dtype.type(0)
        undrawable = 0
        carrying = 0
        # blocks of problems: the value sums in long SIMD loops (a problem's rows alone are a few vectors: the
        # loops' remainders and reductions cost more than their adds), the own-pdf tests on rows still in cache
        block = max(1, VALUE_CHECK_BLOCK // max(samples * (size + channels), 1))
        for first in range(0, problems, block):
            last = min(first + block, problems)
            # views, so that the loops' indices start at 0 (no negative-index wrap-around test: they vectorize)
            pdf_total, pdf_sign, f_total = _add_value_sums(flat_pdf[first * samples * size:last * samples * size],
                                                           flat_f[first * samples * channels:last * samples * channels],
                                                           pdf_total, pdf_sign, f_total)
            for p in range(first, last):
                missing = 0
                for m in range(samples):
                    missing += not pdf[p, m, technique[m]] > 0
                undrawable += missing
                if missing and channels:
                    carrying += _undrawable_with_f_in(pdf, f, technique, p)
        out[0] = not pdf_total == 0
        out[1] = pdf_sign < 0
        out[2] = not f_total == 0
        out[3] = undrawable
        out[4] = carrying


def value_checks(f: Tensor | None, pdf: Tensor, counts: Sequence[int]) -> tuple[int, int, int, int, int]:
    """``(pdf has NaN/Inf, pdf has negative values, f has NaN/Inf, number of undrawable samples, number of
    undrawable samples whose f is not 0 in every channel)`` of ``pdf [*, K, M, N]`` and ``f [*, K, M, C]``
    (None: no f, the last count 0) in one pass (numba). Only when :func:`usable`."""
    iterations, samples, size = (pdf.shape[-3] if pdf.dim() >= 3 else 1), pdf.shape[-2], pdf.shape[-1]
    problems = int(np.prod(pdf.shape[:-3], dtype=np.int64)) if pdf.dim() >= 3 else 1
    out = np.zeros(5, dtype=np.int64)
    if problems and iterations and samples:  # per problem its K M samples in one row (long SIMD loops)
        rows = iterations * samples
        values = (f.detach().reshape(problems, rows, f.shape[-1]) if f is not None
                  else pdf.new_empty(problems, rows, 0))
        _value_check_kernel(pdf.detach().reshape(problems, rows, size).contiguous().numpy(),
                            values.contiguous().numpy(), np.tile(_technique_array(counts), iterations), out)
    return int(out[0]), int(out[1]), int(out[2]), int(out[3]), int(out[4])


def compile_kernels(dtype: torch.dtype) -> None:
    """Compile (or load from numba's cache) every kernel of this module for ``dtype`` by calling each on a tiny
    input (2 problems, K = 2, N = M = 2, one channel; both Progressive sum forms, with and without state).

    Timed passes call it first (:meth:`mislab.experiments.runner.Experiment.warm_up`): a kernel first called
    inside a timed method is compiled there, and a path the untimed tiny render does not take (measured: the
    undrawable-sample pass, first called by the equal-sample pass's power heuristic) added its compile time,
    0.1-0.3 s, to that method's ``time_s`` in a process with a cold numba cache. No-op without numba."""
    if numba is None:
        return
    pdf = torch.full((2, 2, 2, 2), 0.5, dtype=dtype)
    f = torch.ones(2, 2, 2, 1, dtype=dtype)
    counts = (1, 1)
    group_sums(f, pdf, counts, 2)
    ldl_solve(torch.eye(2, dtype=dtype).expand(2, 2, 2), torch.ones(2, 2, 1, dtype=dtype), 1e-7)
    for kind in HEURISTIC_KINDS:
        heuristic_estimate(kind, f, pdf, counts, 1.0)
    any_undrawable(pdf, counts)
    any_undrawable(pdf, counts, f)
    zero_undrawable_copy(f, pdf, counts)
    value_checks(f, pdf, counts)
    mean_second_last(f)
    for lazy in (False, True):
        _, sums, alpha, plain = progressive_chunk(f, pdf, counts, 0, [False, True], [False, True],
                                                  pdf.new_zeros(2, 2, 2 * 2 * 3), pdf.new_zeros(2, 2, 1),
                                                  torch.zeros(2, 1, dtype=torch.bool), 1e-7, 0.0, lazy=lazy)
        progressive_chunk(f, pdf, counts, 0, [False, True], [False, True], None, None, None, 1e-7, 0.0, lazy=lazy)
