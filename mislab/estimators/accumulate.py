"""Estimates of the technique matrix A and contribution vector b (Eq. 21-22) and streaming accumulators.

Per sample ``X`` (every technique's pdf ``p(X) = (p_1..p_N)`` known):

* ``S = 1 / sum_k n_k p_k(X)`` (``0/0 := 0``: a sample with all pdfs 0 contributes nothing),
* ``W = S p(X)`` (Eq. 22), an N-vector,
* ``<A> += W W^T``, ``<b> += f(X) S W`` (Eq. 21).

``W`` and ``f S`` come from :func:`mislab.estimators.pooled.pooled_terms` (scale-safe). The public
functions and the accumulators set ``f`` of an undrawable sample (own technique's pdf 0) to 0 when
validating; the sample still enters ``<A>``.

Normalization: the functions here return the *mean over iterations*,
``<A> = (1/K) sum_iterations sum_samples W W^T`` and ``<b> = (1/K) sum f S W``, so that
``E<A> = A`` and ``E<b> = b`` of Definition 5.1 with the per-iteration counts ``n_i``
(check: ``counts . <b>`` is the balance-heuristic estimate of F). With ``f`` of C channels,
``A`` is shared and ``b`` is ``[*batch, N, C]``.

Streaming: :class:`OptimalMISAccumulator` keeps per problem only ``A [N, N]``, ``b [N, C]`` and the
iteration count (Direct estimator, Alg. 2); :class:`ProgressiveMISAccumulator` additionally keeps
the current ``alpha [N, C]`` and the running sum of per-iteration estimates (Alg. 1). Memory is
``O(batch * (N^2 + N C))`` independent of the number of iterations.
"""

from __future__ import annotations

from collections.abc import Sequence
import warnings
from typing import Any

import torch
from torch import Tensor

from . import numba_kernels
from .pooled import counts_tensor, f_over_pooled, large_value_scale, pooled_terms, zero_undrawable
from .solve import solve_alpha
from .validate import check_chunk_against_state, check_counts, check_estimator_dtype, check_pdf, check_sample_arrays


_fused_accumulation: dict[str, Any] = {"enabled": False, "function": None}


def set_fused_accumulation(enabled: bool = True) -> None:
    """Opt in to a ``torch.compile``-fused Eq. 21-22 accumulation (Direct, accumulators, Fan).

    Used only for inputs that do not require gradients. It needs a working inductor toolchain
    (a C++ compiler) and compiles once per shape (seconds to a minute); if compiling fails, a
    warning is issued and the eager path is used from then on. Measured by
    ``scripts/bench_estimators.py --compile 2``: about 2.5x faster accumulation than eager at N = 2.
    """
    _fused_accumulation["enabled"] = bool(enabled)
    if enabled and _fused_accumulation["function"] is None:
        _fused_accumulation["function"] = torch.compile(_fusable_sums)


def fused_accumulation_enabled() -> bool:
    """Is the ``torch.compile`` accumulation of :func:`set_fused_accumulation` on?"""
    return bool(_fused_accumulation["enabled"])


def _fusable_sums(f: Tensor, pdf: Tensor, counts_vector: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. 21-22 written as broadcast-and-reduce, for torch.compile to fuse (eager it would materialize
    ``[*, K, M, N, N]``; it is only ever run compiled). Always the scale-safe ratio form of
    :func:`mislab.estimators.pooled.pooled_terms` (fused, the extra divisions cost nothing)."""
    largest = (pdf * counts_vector).amax(-1, keepdim=True)
    positive = largest > 0
    safe_largest = torch.where(positive, largest, 1.0)
    ratios = torch.where(positive, pdf / safe_largest, 0.0)
    ratio_sum = ratios @ counts_vector
    reciprocal = torch.where(ratio_sum > 0, ratio_sum.reciprocal(), 0.0)
    scaled = ratios * reciprocal[..., None]
    f_scaled = f / safe_largest * reciprocal[..., None]
    matrix = (scaled[..., :, None] * scaled[..., None, :]).sum((-4, -3))
    contributions = (scaled[..., :, None] * f_scaled[..., None, :]).sum((-4, -3))
    return matrix, contributions


def total_sums(
    f: Tensor, pdf: Tensor, counts: Sequence[int], *, with_vectors: bool = True
) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
    """Sums over all K iterations: ``(sum W W^T [*,N,N], sum f S W [*,N,C], sum W [*,N], sum f S [*,C])``
    (the last two None unless ``with_vectors``). ``f`` has a channel dim."""
    if (
        _fused_accumulation["enabled"]
        and not with_vectors
        and not (f.requires_grad or pdf.requires_grad)
    ):
        try:
            matrix, contributions = _fused_accumulation["function"](f, pdf, counts_tensor(counts, pdf))
            return matrix, contributions, None, None
        except Exception as error:  # noqa: BLE001 - any compile/toolchain failure falls back to eager
            warnings.warn(f"fused accumulation disabled (torch.compile failed: {error!r:.200})", RuntimeWarning)
            _fused_accumulation["enabled"] = False
    if numba_kernels.usable(f, pdf):  # one fused pass per problem (numba); same sums to rounding
        matrix, contributions, scaled_sum, balance = numba_kernels.group_sums(f, pdf, counts, 2)
        return (matrix, contributions, scaled_sum, balance) if with_vectors else (matrix, contributions, None, None)
    terms = pooled_terms(pdf, counts)
    scaled = terms.scaled  # W, [*, K, M, N]
    f_scaled = f_over_pooled(f, terms)  # f S, [*, K, M, C]
    # Eq. 21 as two batched matrix products over the K*M samples of each problem (no [.., M, N, N])
    samples = pdf.shape[-3] * pdf.shape[-2]
    scaled_rows = scaled.reshape(*scaled.shape[:-3], samples, scaled.shape[-1])
    scaled_columns = scaled_rows.transpose(-1, -2)
    matrix = scaled_columns @ scaled_rows  # Eq. 21, left
    contributions = scaled_columns @ f_scaled.reshape(*f_scaled.shape[:-3], samples, f_scaled.shape[-1])  # right
    if not with_vectors:
        return matrix, contributions, None, None
    return matrix, contributions, scaled.sum((-3, -2)), f_scaled.sum((-3, -2))


def per_iteration_technique_matrix(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Eq. 21 (left) per iteration, ``sum_s W_s W_s^T``: ``pdf [*, K, M, N] -> [*, K, N, N]``."""
    if numba_kernels.usable(pdf):
        return numba_kernels.group_sums(pdf.new_zeros(()).expand(*pdf.shape[:-1], 1), pdf, counts, 1)[0]
    scaled = pooled_terms(pdf, counts).scaled
    return torch.einsum("...kmi,...kmj->...kij", scaled, scaled)


def per_iteration_sums(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Per-iteration sums: ``A_k [*,K,N,N]``, ``b_k [*,K,N,C]``, ``g_k = sum_s W_s [*,K,N]``,
    ``F^b_k = sum_s f S [*,K,C]`` (the balance estimate of iteration k). ``f`` has a channel dim."""
    if numba_kernels.usable(f, pdf):
        return numba_kernels.group_sums(f, pdf, counts, 1)
    terms = pooled_terms(pdf, counts)
    scaled = terms.scaled
    f_scaled = f_over_pooled(f, terms)
    matrix = torch.einsum("...kmi,...kmj->...kij", scaled, scaled)
    contributions = torch.einsum("...kmi,...kmc->...kic", scaled, f_scaled)
    return matrix, contributions, scaled.sum(-2), f_scaled.sum(-2)


def technique_matrix_and_contributions(
    f: Tensor, pdf: Tensor, counts: Sequence[int], *, validate: bool = True
) -> tuple[Tensor, Tensor]:
    """Estimate the technique matrix and contribution vector, Eq. (21)-(22), averaged over iterations.

    Args:
        f: ``[*batch, K, M]`` or ``[*batch, K, M, C]`` integrand at every sample.
        pdf: ``[*batch, K, M, N]`` every technique's pdf at every sample (one measure).
        counts: ``n_1..n_N`` samples per technique per iteration, ``sum == M``.

    Returns:
        ``<A>`` ``[*batch, N, N]`` (symmetric) and ``<b>`` ``[*batch, N]`` or ``[*batch, N, C]``,
        both ``(1/K) sum`` over the iterations (unbiased for A, b of Definition 5.1).
    """
    f_channels, has_channels, counts = check_sample_arrays(f, pdf, counts, check_values=validate)
    if validate:
        f_channels = zero_undrawable(f_channels, pdf, counts)
    matrix, contributions, _, _ = total_sums(f_channels, pdf, counts, with_vectors=False)
    iterations = pdf.shape[-3]
    contributions = contributions / iterations
    return matrix / iterations, contributions if has_channels else contributions.squeeze(-1)


def technique_matrix(pdf: Tensor, counts: Sequence[int], *, validate: bool = True) -> Tensor:
    """``<A>`` alone (it does not depend on f): ``pdf [*batch, K, M, N] -> [*batch, N, N]``, mean over K."""
    counts = check_counts(counts)
    check_pdf(pdf, counts, check_values=validate)
    return per_iteration_technique_matrix(pdf, counts).mean(-3)


def _add_state(state: Tensor | None, batch_index: Any, value: Tensor) -> Tensor:
    """``state + value`` (full batch) or ``state[batch_index] += value`` (autograd-safe when needed)."""
    assert state is not None
    if batch_index is None:
        return state + value
    if state.requires_grad or value.requires_grad:
        state = state.clone()
    state[batch_index] = state[batch_index] + value
    return state


class OptimalMISAccumulator:
    """Streaming ``<A>``, ``<b>`` for the Direct estimator (Alg. 2), per problem ``O(N^2 + N C)`` memory.

    Usage::

        acc = OptimalMISAccumulator(counts)            # shapes fixed at the first update
        for f_chunk, pdf_chunk in chunks:               # [*batch, k, M(, C)], [*batch, k, M, N]
            acc.update(f_chunk, pdf_chunk)
        alpha = acc.solve()                             # [*batch, N(, C)]
        image = acc.estimate()                          # [*batch(, C)] = sum(alpha), Alg. 2 line 15

    For pixel chunks pass ``batch_index`` (anything that indexes the leading batch dims of the
    state, e.g. a slice of pixels) to ``update``; give ``batch_shape`` (and ``channels`` if f has
    channels) at construction so the state is allocated for the whole image. Iterations are counted
    per problem, so chunks may cover pixels and iterations in any order.

    State: ``matrix_sum [*batch, N, N]``, ``contribution_sum [*batch, N, C]``,
    ``balance_sum [*batch, C]`` (sum of ``f S``: the balance-heuristic estimate comes for free),
    ``iteration_count [*batch]``, ``f_scale [*batch]`` (a power of two, 1 unless f comes near the
    dtype's maximum; the f-proportional sums are kept divided by it, which is exact). dtype, device,
    batch shape and channels are fixed by the construction or the first update; a chunk that
    differs raises ValueError naming the argument.
    """

    def __init__(
        self,
        counts: Sequence[int],
        *,
        batch_shape: Sequence[int] | None = None,
        channels: int | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
        validate: bool = True,
    ) -> None:
        if dtype is not None:
            check_estimator_dtype(dtype, "dtype")
        if channels is not None and (isinstance(channels, bool) or not isinstance(channels, int) or channels < 1):
            raise ValueError(f"channels: must be an int >= 1, got {channels!r}")
        self.counts = check_counts(counts)
        self.validate = validate
        self.has_channels = channels is not None
        self.matrix_sum: Tensor | None = None
        self.contribution_sum: Tensor | None = None
        self.balance_sum: Tensor | None = None
        self.iteration_count: Tensor | None = None
        self.f_scale: Tensor | None = None
        if batch_shape is not None:
            dtype = dtype or torch.get_default_dtype()
            self._allocate(tuple(batch_shape), channels if channels is not None else 1, dtype, device)

    def _allocate(self, batch_shape: tuple[int, ...], channels: int, dtype: torch.dtype, device: Any) -> None:
        size = len(self.counts)
        self.matrix_sum = torch.zeros(*batch_shape, size, size, dtype=dtype, device=device)
        self.contribution_sum = torch.zeros(*batch_shape, size, channels, dtype=dtype, device=device)
        self.balance_sum = torch.zeros(*batch_shape, channels, dtype=dtype, device=device)
        self.iteration_count = torch.zeros(batch_shape, dtype=dtype, device=device)
        self.f_scale = torch.ones(batch_shape, dtype=dtype, device=device)

    def _prepare(self, f: Tensor, pdf: Tensor, batch_index: Any) -> Tensor:
        f_channels, has_channels, _ = check_sample_arrays(f, pdf, self.counts, check_values=self.validate)
        if self.matrix_sum is None:
            self.has_channels = has_channels
            self._allocate(tuple(pdf.shape[:-3]), f_channels.shape[-1], pdf.dtype, pdf.device)
        check_chunk_against_state(f_channels, pdf, has_channels, self.has_channels, self.balance_sum, batch_index)
        return zero_undrawable(f_channels, pdf, self.counts) if self.validate else f_channels

    def _rescale(self, f: Tensor, batch_index: Any) -> Tensor:
        """Divide ``f`` by the per-problem power-of-two scale (raising it, and shrinking the f-proportional
        sums, where this chunk's f is near the dtype's maximum); exact. Returns the scaled f."""
        chunk_scale = large_value_scale(f)
        if bool((chunk_scale == 1).all()) and bool((self.f_scale == 1).all()):  # type: ignore[union-attr]
            return f
        old = self.f_scale if batch_index is None else self.f_scale[batch_index]  # type: ignore[index]
        new = torch.maximum(old, chunk_scale)
        shrink = old / new
        for name, extra in (("contribution_sum", 2), ("balance_sum", 1)):
            state = getattr(self, name)
            factor = shrink.reshape(*shrink.shape, *([1] * extra))
            if batch_index is None:
                setattr(self, name, state * factor)
            else:
                state = state.clone() if state.requires_grad else state
                state[batch_index] = state[batch_index] * factor
                setattr(self, name, state)
        if batch_index is None:
            self.f_scale = new
        else:
            self.f_scale[batch_index] = new  # type: ignore[index]
        return f / new[..., None, None, None]

    def update(self, f: Tensor, pdf: Tensor, batch_index: Any = None) -> None:
        """Add a chunk of iterations: ``f [*b, k, M(, C)]``, ``pdf [*b, k, M, N]`` (Eq. 21, Alg. 2 lines 11-12).

        ``batch_index``: optional index into the state's batch dims (a pixel chunk); ``*b`` is then
        the indexed shape.
        """
        f_channels = self._rescale(self._prepare(f, pdf, batch_index), batch_index)
        matrix, contributions, _, balance = total_sums(f_channels, pdf, self.counts)
        self.matrix_sum = _add_state(self.matrix_sum, batch_index, matrix)
        self.contribution_sum = _add_state(self.contribution_sum, batch_index, contributions)
        self.balance_sum = _add_state(self.balance_sum, batch_index, balance)
        self.iteration_count = _add_state(
            self.iteration_count, batch_index, torch.full_like(balance[..., 0], float(pdf.shape[-3]))
        )

    def _require(self) -> Tensor:
        if self.iteration_count is None or not bool((self.iteration_count > 0).all()):
            raise ValueError("accumulator: some problems have no iterations yet (call update first)")
        return self.iteration_count

    def technique_matrix(self) -> Tensor:
        """``<A> = (1/K) sum W W^T``, ``[*batch, N, N]``."""
        count = self._require()
        return self.matrix_sum / count[..., None, None]  # type: ignore[operator]

    def contributions(self) -> Tensor:
        """``<b> = (1/K) sum f S W``, ``[*batch, N]`` or ``[*batch, N, C]``."""
        count = self._require()
        value = self.contribution_sum / count[..., None, None]  # type: ignore[operator]
        value = value * self.f_scale[..., None, None]  # type: ignore[index]
        return value if self.has_channels else value.squeeze(-1)

    def solve(self, **solver_options: Any) -> Tensor:
        """``alpha`` solving ``<A> alpha = <b>`` (Eq. 12) with :func:`solve_alpha`; ``[*batch, N(, C)]``."""
        count = self._require()
        scaled_contributions = self.contribution_sum / count[..., None, None]  # type: ignore[operator]
        alpha = solve_alpha(self.technique_matrix(), scaled_contributions, **solver_options)
        alpha = alpha * self.f_scale[..., None, None]  # type: ignore[index]
        return alpha if self.has_channels else alpha.squeeze(-1)

    def solve_with(self, matrix: Tensor, **solver_options: Any) -> Tensor:
        """``alpha`` solving ``matrix alpha = <b>`` with this accumulator's ``<b>`` and a technique matrix
        ``[*batch, N, N]`` from elsewhere (the uncorrelated Direct estimator: ``<A>`` of an independent
        sample set, Sec. 7.4); ``[*batch, N(, C)]``."""
        count = self._require()
        scaled_contributions = self.contribution_sum / count[..., None, None]  # type: ignore[operator]
        alpha = solve_alpha(matrix, scaled_contributions, **solver_options)
        alpha = alpha * self.f_scale[..., None, None]  # type: ignore[index]
        return alpha if self.has_channels else alpha.squeeze(-1)

    def estimate(self, **solver_options: Any) -> Tensor:
        """Direct estimate ``sum_i alpha_i`` (Alg. 2 line 15, Eq. 24): ``[*batch]`` or ``[*batch, C]``."""
        return self.solve(**solver_options).sum(-2 if self.has_channels else -1)

    def balance_estimate(self) -> Tensor:
        """Balance-heuristic estimate from the same samples (``(1/K) sum f S``): ``[*batch(, C)]``."""
        count = self._require()
        value = self.balance_sum / count[..., None] * self.f_scale[..., None]  # type: ignore[operator, index]
        return value if self.has_channels else value.squeeze(-1)
