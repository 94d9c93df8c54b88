"""Per-sample quantities shared by every estimator, computed so that finite input gives finite output.

For a sample ``X`` with every technique's pdf ``p(X) = (p_1..p_N)`` (``[*batch, K, M, N]``):

* ``q = sum_k n_k p_k(X)``, the pooled density; ``S = 1/q`` and ``W = S p`` (Eq. 21-22) with
  ``0/0 := 0``: a sample where every pdf is 0 contributes nothing.
* **Undrawable samples.** A sample whose *own* technique (the one that drew it) has pdf 0 there
  could not have been drawn: it is an inconsistency between ``sample()`` and ``pdf()`` (a ray that
  grazes a light's edge, a hand-made input). Every estimator treats its ``f`` as 0 (Veach's
  condition ``w_t = 0`` where ``p_t = 0``, under which its Eq. 1 term ``w_t f / (n_t p_t)`` is 0/0 := 0;
  renderers drop such samples the same way). It still counts as a drawn sample: its ``W`` enters
  ``<A>`` and, under Eq. 16, the estimate, exactly like a sample with ``f = 0`` (Sec. 7.3). The
  public entry points apply this once to their input (:func:`zero_undrawable`, part of the value
  checks: skipped with ``validate=False``, which trusts the input to be consistent); the per-sample
  code below never needs the mask.

Scale safety. ``W`` and ``f S`` are computed as ``p / q`` and ``f / q`` in a form that stays finite
for any finite non-negative pdfs: the fast path (``S = 1/q``, one reciprocal per sample) is used
when every positive ``q`` has a finite reciprocal and ``q`` itself did not overflow (two cheap
reductions over ``[*batch, K, M]``); otherwise the pdfs are first divided by their largest
weighted value per sample (``W = (p / l) / sum_k n_k (p_k / l)`` with ``l = max_k n_k p_k``, and
``f S = (f / l) / sum_k n_k (p_k / l)``), which is exact up to rounding and never overflows or
divides by a subnormal. (Overflow of ``f`` itself is handled per problem by the callers, which
rescale ``f`` by a power of two.)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from . import numba_kernels
from .validate import known_drawable, known_zero_where_undrawable


def counts_tensor(counts: Sequence[int], like: Tensor) -> Tensor:
    """``counts`` as a float tensor ``[N]`` with the dtype/device of ``like``."""
    return torch.tensor(list(counts), dtype=like.dtype, device=like.device)


def technique_of_sample(counts: Sequence[int], device: torch.device | None = None) -> Tensor:
    """Index of the technique that drew each sample of an iteration: ``[M]`` long tensor ``(0,..,0,1,..)``."""
    return torch.repeat_interleave(
        torch.arange(len(counts), device=device), torch.tensor(list(counts), device=device)
    )


def own_values(values: Tensor, counts: Sequence[int]) -> Tensor:
    """``values[..., m, t(m)]`` for the technique ``t(m)`` that drew sample m: ``[*, M, N] -> [*, M]``."""
    if all(count == 1 for count in counts):
        return values.diagonal(dim1=-2, dim2=-1)
    techniques = technique_of_sample(counts, values.device)
    return values[..., torch.arange(values.shape[-2], device=values.device), techniques]


def drawable(pdf: Tensor, counts: Sequence[int]) -> Tensor | None:
    """Mask ``[*batch, K, M]``: the sample's own technique has pdf > 0 there; None when every sample is
    drawable (a min-reduction over pdf decides first; the own pdfs are read only if some pdf is 0)."""
    if pdf.numel() == 0:
        return None
    if numba_kernels.usable(pdf):  # counted by the fused value checks, else one pass over the own pdfs (numba)
        if known_drawable(pdf, counts) or not numba_kernels.any_undrawable(pdf, counts):
            return None
    elif bool(pdf.detach().amin() > 0):
        return None
    mask = own_values(pdf.detach(), counts) > 0
    return None if bool(mask.all()) else mask


def zero_undrawable(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """``f [*batch, K, M, C]`` with the values of undrawable samples (own technique's pdf 0) set to 0 (``f``
    itself when there are none or when f is 0 there already -- a renderer's output --; a new tensor otherwise:
    measured on veach-mis's per-light outputs, float64, the copy and its fresh pages cost about 11 ns per
    technique sample, a third of Direct's time)."""
    if pdf.numel() and f.shape[:-1] == pdf.shape[:-1] and numba_kernels.usable(f, pdf):
        if (known_drawable(pdf, counts) or known_zero_where_undrawable(f, pdf, counts)
                or not numba_kernels.any_undrawable(pdf, counts, f)):
            return f
        return numba_kernels.zero_undrawable_copy(f, pdf, counts)  # one compiled pass
    mask = drawable(pdf, counts)
    return f if mask is None else torch.where(mask[..., None], f, torch.zeros((), dtype=f.dtype, device=f.device))


SLICED_SUM_UP_TO = 4
"""Up to this many rows torch's ``sum(-2)`` adds them in order, and :func:`sum_second_last` adds the slices:
the same numbers (checked equal, float32 and float64)."""


def sum_second_last(values: Tensor) -> Tensor:
    """``values.sum(-2)`` of ``[*, n, C]``, for 2 <= n <= SLICED_SUM_UP_TO the rows added in order one slice at a
    time -- the same numbers. torch's reduction over a middle dim of 2 rows with C = 3 took 2.5 ms for alpha
    [11982, 4, 2, 3] (Direct's sum_i alpha_i on veach-mis's per-light problems), the slices 0.2 ms. (Not for
    many rows: each slice then reads the whole tensor again; 10 rows took 5.5 ms against torch's 2.9.)"""
    rows = values.shape[-2]
    if not 1 < rows <= SLICED_SUM_UP_TO:
        return values.sum(-2)
    total = values[..., 0, :] + values[..., 1, :]
    for index in range(2, rows):
        total = total + values[..., index, :]
    return total


def safe_reciprocal(value: Tensor) -> Tensor:
    """``1/value`` where ``value > 0``, else 0 (the ``0/0 := 0`` convention; gradient-safe)."""
    positive = value > 0
    if not value.requires_grad:  # fast path: inf from 1/0 is masked, no gradient to poison
        return torch.where(positive, value.reciprocal(), 0.0)
    return torch.where(positive, 1.0 / torch.where(positive, value, torch.ones_like(value)), torch.zeros_like(value))


def safe_divide(numerator: Tensor, denominator: Tensor) -> Tensor:
    """``numerator / denominator`` where ``denominator > 0``, else 0 (gradient-safe); broadcasts."""
    positive = denominator > 0
    return torch.where(positive, numerator / torch.where(positive, denominator, torch.ones_like(denominator)),
                       torch.zeros((), dtype=numerator.dtype, device=numerator.device))


class PooledTerms(NamedTuple):
    """Per-sample terms of Eq. 21-22 for one ``pdf [*batch, K, M, N]``.

    ``scaled``: ``W = p / sum_k n_k p_k`` ``[*batch, K, M, N]``. ``f S`` at every sample is
    ``f * reciprocal / divisor`` (see :func:`f_over_pooled`): ``reciprocal [*batch, K, M]`` is
    ``1/q`` on the fast path (``divisor`` None) or ``1 / sum_k n_k (p_k / l)`` with ``divisor = l =
    max_k n_k p_k`` on the safe path; it is 0 where every pdf is 0.
    """

    scaled: Tensor | None
    reciprocal: Tensor
    divisor: Tensor | None


def pooled_terms(pdf: Tensor, counts: Sequence[int], *, with_scaled: bool = True) -> PooledTerms:
    """:class:`PooledTerms` of ``pdf [*batch, K, M, N]`` (scale-safe; ``scaled`` is None unless
    ``with_scaled``: the balance heuristic needs only ``f S``)."""
    counts_vector = counts_tensor(counts, pdf)
    pooled = pdf @ counts_vector  # q, [*batch, K, M]
    reciprocal = _fast_reciprocal(pooled)
    if reciprocal is None:
        return _safe_pooled_terms(pdf, counts_vector)
    scaled = pdf * reciprocal[..., None] if with_scaled else None
    return PooledTerms(scaled, reciprocal, None)


def _fast_reciprocal(pooled: Tensor) -> Tensor | None:
    """``S = 1/q`` (0 where q = 0) if that is exact: ``q`` did not overflow and every positive ``q`` has a finite
    reciprocal; else None (use the ratio form). One min/max pass over ``q`` decides; when every ``q`` is
    a normal number the reciprocal needs no mask at all."""
    if pooled.numel() == 0:
        return pooled.clone()
    lowest, highest = torch.aminmax(pooled.detach())
    if not bool(highest < float("inf")):
        return None
    if bool(lowest >= torch.finfo(pooled.dtype).tiny):
        return pooled.reciprocal()
    reciprocal = safe_reciprocal(pooled)
    return reciprocal if bool(reciprocal.detach().amax() < float("inf")) else None


def _safe_pooled_terms(pdf: Tensor, counts_vector: Tensor) -> PooledTerms:
    """Ratio form of :func:`pooled_terms`: pdfs divided by ``l = max_k n_k p_k`` per sample first."""
    largest = (pdf * counts_vector).amax(-1)  # l, [*batch, K, M]
    ratios = safe_divide(pdf, largest[..., None])  # p_k / l, [*batch, K, M, N]
    ratio_sum = ratios @ counts_vector  # sum_k n_k p_k / l, in [1, sum n] where l > 0
    reciprocal = safe_reciprocal(ratio_sum)
    scaled = ratios * reciprocal[..., None]
    divisor = torch.where(largest > 0, largest, torch.ones((), dtype=pdf.dtype, device=pdf.device))
    return PooledTerms(scaled, reciprocal, divisor)


def f_over_pooled(f: Tensor, terms: PooledTerms) -> Tensor:
    """``f S = f / sum_k n_k p_k`` ``[*batch, K, M, C]`` for ``f [*batch, K, M, C]``."""
    if terms.divisor is None:
        return f * terms.reciprocal[..., None]
    return (f / terms.divisor[..., None]) * terms.reciprocal[..., None]


def balance_sum(f: Tensor, terms: PooledTerms) -> Tensor:
    """``sum_{K, M} f S`` ``[*batch, C]`` without materializing ``f S`` on the fast path."""
    if terms.divisor is None:
        return torch.einsum("...km,...kmc->...c", terms.reciprocal, f)
    return torch.einsum("...km,...kmc->...c", terms.reciprocal, f / terms.divisor[..., None])


def power_of_two_scale(values: Tensor, dims: int) -> Tensor:
    """Per problem a power of two ``s >= 1`` with ``max |values| / s < 2`` over the trailing ``dims`` dims
    (1 where the values are below 2 already): dividing by it is exact (no rounding) and keeps sums of
    the values far from overflow. ``[*batch, ...] -> [*batch]``."""
    largest = values.detach().abs().amax(dim=tuple(range(-dims, 0))) if dims else values.detach().abs()
    _, exponent = torch.frexp(largest)  # largest = m 2^e, m in [0.5, 1)
    exponent = (exponent - 1).clamp(min=0)
    return torch.ldexp(torch.ones_like(largest), exponent)


def large_value_scale(f: Tensor) -> Tensor:
    """Per problem scale for ``f [*, k, M, C]``: 1 unless ``max |f| >= sqrt(dtype max)`` (about 1e154 in
    float64, 2e19 in float32), else a power of two bringing f below 2 (exact; see
    :func:`mislab.estimators.pooled.power_of_two_scale`). ``-> [*]``."""
    threshold = torch.finfo(f.dtype).max ** 0.5
    batch = f.shape[:-3]
    if f.numel() == 0:
        return torch.ones(batch, dtype=f.dtype, device=f.device)
    lowest, highest = torch.aminmax(f.detach())
    if bool(highest < threshold) and bool(lowest > -threshold):
        return torch.ones(batch, dtype=f.dtype, device=f.device)
    return power_of_two_scale(f, 3)
