"""Fused per-problem kernels (numba) for the estimator hot path: Eq. 21-22 sums and Alg. 1.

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
    _kernel = numba.njit(cache=True, fastmath={"reassoc", "contract"}, nogil=True)
    _inlined = numba.njit(cache=True, fastmath={"reassoc", "contract"}, inline="always")  # no per-call refcounts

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
