"""Block-diagonal Direct (beyond the paper): the optimal weights' cost traded for variance at many techniques.

Direct (Alg. 2) accumulates the full ``<A>`` (Eq. 21): ``N (N + 1) / 2`` products per sample, and
solves an N x N system per problem -- at N = 64 that is most of an estimate's cost
(``scripts/bench_estimators.py``). ``direct-block`` keeps only the diagonal blocks of ``<A>``:

* the techniques are split into consecutive blocks of ``B = block_size`` (the last one shorter);
  ``<A>_B`` is ``<A>`` (Eq. 21) with every entry between two different blocks set to 0 --
  ``N B`` products per sample instead of ``N^2 / 2``; ``<b>`` (Eq. 22) is kept whole (``N C``);
* ``alpha_B`` solves ``<A>_B alpha = <b>`` block by block (N / B solves of B x B, Eq. 12 per block);
* the estimate is the control-variate form Eq. 16 with that alpha,
  ``(1/K) sum_j [F^b_j + alpha_B . (1 - g_j)]`` with ``g_j = sum_s W_s`` and ``F^b_j = sum_s f S``
  (Eq. 16 = ``F^b + alpha . (1 - g)``, :mod:`mislab.estimators.optimal`), i.e. the MIS estimator with
  the Eq. 13 weights of ``alpha_B``. Where ``alpha_B`` solves the full system (B >= N, or ``<A>``
  block-diagonal itself) this is exactly Direct's ``sum(alpha)`` (``<g> = <A> n``, ``A n = 1``).

Bias: ``alpha_B`` is solved from the SAME samples it weights, as Direct's alpha is, so the estimate
is biased at small K (bias ``O(1/K)``: ``E[(alpha_B - alpha_B*) . (1 - <g>)]``, both factors
``O(K^-1/2)``) and consistent; it is not the unbiased cross-fit (:mod:`mislab.estimators.crossfit`).
Variance: to first order ``alpha_B`` may be replaced by its limit ``alpha_B* = A_B^+ b`` (the error
term is a product of two ``O(K^-1/2)`` factors), so ``MSE ~ V_cv(alpha_B*) / K``, the variance of
Eq. 16 with the fixed alpha ``alpha_B*`` (:func:`mislab.theory.block_direct_asymptotic_variance`);
``V_cv(alpha_B*) >= V_opt`` with equality when ``A`` is block-diagonal in those blocks (e.g. the
single-light techniques of different lights never overlap: their A entries vanish).

``block_size: 1`` is the diagonal approximation ``alpha_i = <b>_i / <A>_ii``. Degenerate input: a
block whose ``<A>_B`` is singular (a duplicated technique, a technique with pdf 0 everywhere, f = 0)
gets the pivot-dropping solve's finite alpha (:func:`mislab.estimators.solve_alpha`; 0 on the
dropped directions, which Eq. 16 does not see since ``v . g = 0`` for ``<A>_B v = 0``); K = 1 works.
Streaming state per problem: ``N B + N C + N + C`` numbers (independent of K).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

try:  # the compiled block sums (as mislab.estimators.numba_kernels; without numba the torch path runs)
    import numba
except ImportError:  # pragma: no cover
    numba = None

from mislab.registry import Spec

from . import numba_kernels
from .pooled import f_over_pooled, large_value_scale, pooled_terms
from .registry import WEIGHTINGS, Index, Samples, SolverOptions, WeightingContext, WeightingMethod
from .solve import solve_alpha
from .validate import check_counts, check_sample_arrays

__all__ = ["BlockDirectOptions", "BlockDirectCombiner", "block_sums", "block_alpha", "block_direct_estimate"]


def _blocks(techniques: int, block_size: int) -> tuple[int, int]:
    """(B, number of blocks) for N techniques: B = min(block_size, N), ceil(N / B) blocks."""
    size = min(block_size, techniques)
    return size, -(-techniques // size)


def block_sums(f: Tensor, pdf: Tensor, counts: Sequence[int], block_size: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Sums over all iterations and samples of ``f [*, K, M, C]``, ``pdf [*, K, M, N]``:

    ``(A_blocks [*, nb, B, B], b [*, N, C], g [*, N], F^b [*, C])`` -- the diagonal blocks of Eq. 21's
    ``sum W W^T`` (techniques zero-padded to ``nb B``), Eq. 22's ``sum f S W``, ``sum W`` and
    ``sum f S`` (``W = p / sum_k n_k p_k``, ``S = 1 / sum_k n_k p_k``). One batched matrix product per
    block: ``N B`` products per sample, never ``[.., M, N, N]``. CPU float32/float64 without gradients:
    one fused numba pass per problem (:func:`_compiled_block_sums`), equal to rounding."""
    if numba is not None and numba_kernels.usable(f, pdf):
        return _compiled_block_sums(f, pdf, counts, block_size)
    terms = pooled_terms(pdf, counts)
    scaled = terms.scaled  # W, [*, K, M, N]
    f_scaled = f_over_pooled(f, terms)  # f S, [*, K, M, C]
    batch, techniques = pdf.shape[:-3], pdf.shape[-1]
    size, count = _blocks(techniques, block_size)
    samples = pdf.shape[-3] * pdf.shape[-2]
    rows = scaled.reshape(*batch, samples, techniques)
    padded = torch.nn.functional.pad(rows, (0, size * count - techniques))  # [*, S, nb B]
    columns = padded.reshape(*batch, samples, count, size).movedim(-3, -1)  # [*, nb, B, S]
    matrix = columns @ columns.transpose(-1, -2)  # diagonal blocks of Eq. 21, [*, nb, B, B]
    f_rows = f_scaled.reshape(*batch, samples, f_scaled.shape[-1])
    contributions = rows.transpose(-1, -2) @ f_rows  # Eq. 22 (sum), [*, N, C]
    return matrix, contributions, rows.sum(-2), f_rows.sum(-2)


if numba is not None:
    @numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy", nogil=True)
    def _block_sums_kernel(pdf, f, counts, block_size, matrix, contributions, scaled_sum, balance):  # pragma: no cover
        """Per problem g of ``pdf [G, S, N]``, ``f [G, S, C]``: the rows ``W [N, S]``, ``f S [C, S]``
        (``S = 1/q`` where every ``q`` of the problem is normal and finite, else the ratio form
        ``l = max_k n_k p_k``, ``W = (p / l) / sum_k n_k (p_k / l)``, 0 where every pdf is 0, as
        :mod:`mislab.estimators.pooled`), then ``matrix[g, b] = sum_s W_b W_b^T`` per block b,
        ``contributions[g] = sum_s W (f S)^T``, ``scaled_sum[g] = sum_s W``, ``balance[g] = sum_s f S``."""
        groups, samples, size = pdf.shape
        channels = f.shape[2]
        blocks = matrix.shape[1]
        rows = np.zeros((blocks * block_size, samples), dtype=pdf.dtype)
        f_rows = np.empty((channels, samples), dtype=pdf.dtype)
        reciprocal = np.empty(samples, dtype=pdf.dtype)
        zero = pdf.dtype.type(0)
        one = pdf.dtype.type(1)
        tiny = np.finfo(pdf.dtype).tiny
        for g in range(groups):
            for tile in range(0, samples, 64):  # transposed copy by tiles of 64 samples (in L1)
                stop = min(tile + 64, samples)
                for k in range(size):
                    for s in range(tile, stop):
                        rows[k, s] = pdf[g, s, k]
            for s in range(samples):
                reciprocal[s] = counts[0] * rows[0, s]
            for k in range(1, size):
                for s in range(samples):
                    reciprocal[s] += counts[k] * rows[k, s]
            outside = 0
            for s in range(samples):
                pooled = reciprocal[s]
                outside += (pooled < tiny) | (pooled >= np.inf) | (pooled != pooled)
                reciprocal[s] = one / pooled
            if outside == 0:  # every q normal and finite: S = 1 / q
                for k in range(size):
                    for s in range(samples):
                        rows[k, s] *= reciprocal[s]
                for c in range(channels):
                    for s in range(samples):
                        f_rows[c, s] = f[g, s, c] * reciprocal[s]
            else:  # the ratio form, per sample
                for s in range(samples):
                    largest = counts[0] * pdf[g, s, 0]
                    for k in range(1, size):
                        largest = max(largest, counts[k] * pdf[g, s, k])
                    if not largest > 0:
                        for k in range(size):
                            rows[k, s] = zero
                        for c in range(channels):
                            f_rows[c, s] = zero
                        continue
                    ratio_sum = zero
                    for k in range(size):
                        ratio_sum += counts[k] * (pdf[g, s, k] / largest)
                    inverse = one / ratio_sum
                    for k in range(size):
                        rows[k, s] = (pdf[g, s, k] / largest) * inverse
                    for c in range(channels):
                        f_rows[c, s] = (f[g, s, c] / largest) * inverse
            for b in range(blocks):
                start = b * block_size
                for i in range(block_size):
                    for j in range(i + 1):
                        total = zero
                        for s in range(samples):
                            total += rows[start + i, s] * rows[start + j, s]
                        matrix[g, b, i, j] = total
                        matrix[g, b, j, i] = total
            for i in range(size):
                total = zero
                for s in range(samples):
                    total += rows[i, s]
                scaled_sum[g, i] = total
                for c in range(channels):
                    total = zero
                    for s in range(samples):
                        total += rows[i, s] * f_rows[c, s]
                    contributions[g, i, c] = total
            for c in range(channels):
                total = zero
                for s in range(samples):
                    total += f_rows[c, s]
                balance[g, c] = total


def _compiled_block_sums(f: Tensor, pdf: Tensor, counts: Sequence[int], block_size: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`block_sums` by :func:`_block_sums_kernel` (CPU, float32/float64, no gradients)."""
    batch, techniques, channels = pdf.shape[:-3], pdf.shape[-1], f.shape[-1]
    size, count = _blocks(techniques, block_size)
    groups = int(np.prod(batch, dtype=np.int64))
    samples = pdf.shape[-3] * pdf.shape[-2]
    matrix = pdf.new_zeros(groups, count, size, size)
    contributions = pdf.new_zeros(groups, techniques, channels)
    scaled_sum = pdf.new_zeros(groups, techniques)
    balance = pdf.new_zeros(groups, channels)
    if groups and samples:
        numpy_dtype = np.float32 if pdf.dtype == torch.float32 else np.float64
        _block_sums_kernel(pdf.detach().reshape(groups, samples, techniques).contiguous().numpy(),
                           f.detach().reshape(groups, samples, channels).contiguous().numpy(),
                           np.asarray(counts, dtype=numpy_dtype), size, matrix.numpy(), contributions.numpy(),
                           scaled_sum.numpy(), balance.numpy())
    return (matrix.reshape(*batch, count, size, size), contributions.reshape(*batch, techniques, channels),
            scaled_sum.reshape(*batch, techniques), balance.reshape(*batch, channels))


def block_alpha(matrix: Tensor, contributions: Tensor, techniques: int, **solver_options: Any) -> Tensor:
    """``alpha_B [*, N, C]`` solving each diagonal block ``matrix [*, nb, B, B]`` against its rows of
    ``contributions [*, N, C]`` (Eq. 12 per block; both may be sums or means, alike)."""
    count, size = matrix.shape[-3], matrix.shape[-1]
    padded = torch.nn.functional.pad(contributions, (0, 0, 0, count * size - techniques))  # [*, nb B, C]
    blocks = padded.reshape(*padded.shape[:-2], count, size, padded.shape[-1])
    alpha = solve_alpha(matrix, blocks, **solver_options)  # [*, nb, B, C]
    return alpha.reshape(*alpha.shape[:-3], count * size, alpha.shape[-1])[..., :techniques, :]


def _estimate_from_sums(matrix: Tensor, contributions: Tensor, scaled_sum: Tensor, balance: Tensor, iterations: int,
                        solver_options: dict[str, Any]) -> tuple[Tensor, Tensor]:
    """(estimate [*, C], alpha_B [*, N, C]) from :func:`block_sums` over ``iterations`` iterations: Eq. 16."""
    alpha = block_alpha(matrix / iterations, contributions / iterations, contributions.shape[-2], **solver_options)
    deviation = 1.0 - scaled_sum / iterations  # 1 - <g>, [*, N]
    return balance / iterations + torch.einsum("...ic,...i->...c", alpha, deviation), alpha


def block_direct_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], *, block_size: int = 8,
                          return_alpha: bool = False, **solver_options: Any) -> Tensor | tuple[Tensor, Tensor]:
    """Block-diagonal Direct (module docstring): ``f [*batch, K, M, C]``, ``pdf [*batch, K, M, N]`` ->
    ``[*batch, C]`` (and ``alpha_B [*batch, N, C]`` if ``return_alpha``); ``solver_options`` go to
    :func:`mislab.estimators.solve_alpha`."""
    sums = block_sums(f, pdf, counts, block_size)
    value, alpha = _estimate_from_sums(*sums, pdf.shape[-3], solver_options)
    return (value, alpha) if return_alpha else value


class BlockDirectCombiner:
    """Block-diagonal Direct over a stream of blocks of iterations: the sums of :func:`block_sums`
    (``N B + N C + N + C`` numbers per problem) and a power-of-two scale of f (1 unless f comes near the
    dtype's maximum; the f-proportional sums are kept divided by it, exactly)."""

    def __init__(self, counts: Sequence[int], block_size: int, solver_options: dict[str, Any]):
        self.counts = check_counts(counts)
        self.block_size, self.solver_options = block_size, solver_options
        self.iterations = 0
        self.has_channels = True
        self.sums: list[Tensor] | None = None  # [A_blocks, b, g, F^b] (:func:`block_sums`), also by name below
        self.matrix_blocks = self.contributions = self.scaled_sum = self.balance = None
        self.f_scale: Tensor | None = None
        self._alpha: Tensor | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        f_channels, has_channels, _ = check_sample_arrays(f, pdf, self.counts, check_values=False)
        if self.sums is None:
            self.has_channels = has_channels
            self.f_scale = pdf.new_ones(pdf.shape[:-3])
        new_scale = torch.maximum(self.f_scale, large_value_scale(f_channels))  # type: ignore[arg-type]
        if self.sums is not None and not bool((new_scale == self.f_scale).all()):
            shrink = self.f_scale / new_scale  # type: ignore[operator]
            self.sums[1] = self.sums[1] * shrink[..., None, None]  # b and F^b are proportional to f
            self.sums[3] = self.sums[3] * shrink[..., None]
        self.f_scale = new_scale
        block = block_sums(f_channels / new_scale[..., None, None, None], pdf, self.counts, self.block_size)
        self.sums = list(block) if self.sums is None else [s + b for s, b in zip(self.sums, block)]
        self.matrix_blocks, self.contributions, self.scaled_sum, self.balance = self.sums
        self.iterations += pdf.shape[-3]

    def result(self) -> Tensor:
        if self.sums is None:
            raise ValueError("combiner: no samples were added (call update first)")
        value, alpha = _estimate_from_sums(*self.sums, self.iterations, self.solver_options)
        value = value * self.f_scale[..., None]  # type: ignore[index]
        self._alpha = alpha * self.f_scale[..., None, None]  # type: ignore[index]
        if not self.has_channels:
            self._alpha = self._alpha.squeeze(-1)
        return value if self.has_channels else value.squeeze(-1)

    def alpha(self) -> Tensor | None:
        return self._alpha


# --------------------------------------------------------------------------------------------
# registry entry (mislab.estimators.registry): direct-block
# --------------------------------------------------------------------------------------------

class BlockDirectOptions(SolverOptions):
    """``block_size`` and the solver options."""

    block_size: Index = Field(8, ge=1, description="B: consecutive techniques per diagonal block of <A> (the rest of "
                                                   "<A> is dropped); B >= N is Direct, B = 1 the diagonal")


def _block_direct(options: BlockDirectOptions, samples: Samples) -> Tensor:
    return block_direct_estimate(samples.f, samples.pdf, samples.counts, block_size=options.block_size,
                                 **options.solver_options())


def _block_direct_alpha(options: BlockDirectOptions, samples: Samples) -> Tensor:
    return block_direct_estimate(samples.f, samples.pdf, samples.counts, block_size=options.block_size,
                                 return_alpha=True, **options.solver_options())[1]


def _block_direct_combiner(spec: Spec[Any], context: WeightingContext) -> BlockDirectCombiner:
    options = spec.options
    return BlockDirectCombiner(context.counts or (1,) * context.techniques, options.block_size,
                               options.solver_options())


def _block_direct_variance(options: BlockDirectOptions, problem: Any) -> float:
    return problem.block_direct_asymptotic_variance(options.block_size)


WEIGHTINGS.register(WeightingMethod(
    name="direct-block", options=BlockDirectOptions,
    summary="Direct with only the diagonal blocks (block_size techniques) of <A>, Eq. 16 with that alpha; "
            "N B instead of N^2/2 products per sample; biased ~1/K like Direct",
    examples=({}, {"block_size": 1}, {"block_size": 2, "solver": "pinv"}, {"block_size": 3, "regularization": 0.01}),
    estimate=_block_direct, alpha=_block_direct_alpha, combiner=_block_direct_combiner,
    asymptotic_variance=_block_direct_variance, optimal=True, unbiased=False, estimates_alpha=True,
))
