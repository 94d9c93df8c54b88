"""Streaming combination of samples, one block of iterations at a time (memory independent of K).

A :class:`Combiner` turns blocks of samples ``f [*batch, k, M, C]``, ``pdf [*batch, k, M, N]``
(k iterations of a block, all pdfs in one measure) into a per-problem estimate ``[*batch, C]``
with one weighting method: it is the registered method's own streaming combiner
(:attr:`mislab.estimators.registry.WeightingMethod.combiner`) -- e.g. the heuristics' k-weighted
mean of block estimates, Direct's streamed ``<A>, <b>`` and one solve, Progressive's state over
the global iteration index, the uncorrelated variants' even/odd split by global index, fan2006's
whole batches -- so any registered method (a plugin's too) streams without a change here.

:class:`WeightMapAccumulator` gathers the false-colour weight maps: per problem and technique i
the contribution-weighted mean weight

    map_i = sum_X w_i(X) f(X) / p_mix(X)  /  sum_X f(X) / p_mix(X),     p_mix = sum_k n_k p_k / M

over all samples X (of every technique), with f the channel mean. It estimates
int w_i f / int f, the share of technique i in the pixel value; the shares sum to 1. For the
optimal weights (Eq. 13, with the combiner's alpha: Direct's solved one, a control variate's given
one) w_i f stays finite where f = 0 (its limit
alpha_i p_i - n_i p_i S alpha.p is used there), and with alpha solved from the same samples the
map equals alpha_i g_i / F^b exactly (g_i = mean over iterations of sum_samples S p_i, ~1;
F^b the balance estimate), i.e. about alpha_i / sum(alpha): it may be negative. A problem with
sum f / p_mix = 0 (all samples zero) has no defined share and is reported invalid (mask).
"""

from __future__ import annotations


import torch
from torch import Tensor

from mislab.estimators.api import weights_spec
from mislab.estimators.registry import WeightingContext, WeightingMethod, has_weights, iteration_multiple
from mislab.registry import Spec

__all__ = ["Combiner", "WeightMapAccumulator", "has_weight_map"]


class Combiner:
    """Streams blocks of iterations into one method's estimate (the registered method's combiner).

    weighting: the validated ``{method, <options>}`` spec; counts: n_1..n_N (samples per technique per
    iteration); iterations: the stream's total K when known (fan2006 fixes its default batch from it).
    """

    def __init__(self, weighting: Spec[WeightingMethod], counts: list[int], iterations: int | None = None):
        self.weighting = weighting
        self.counts = list(counts)
        self.method = weighting.name
        context = WeightingContext(techniques=len(self.counts), counts=tuple(self.counts), iterations=iterations)
        self.batch_iterations = iteration_multiple(weighting, self.counts, iterations)
        """Blocks fed to this combiner must be a multiple of this many iterations."""
        self._combiner = weighting.entry.combiner(weighting, context)
        self._iterations = 0

    def update(self, f: Tensor, pdf: Tensor) -> None:
        """Add one block: f [*batch, k, M, C], pdf [*batch, k, M, N]."""
        iterations = f.shape[-3]
        if iterations % self.batch_iterations:
            raise ValueError(f"f: a block of {iterations} iterations is not a multiple of {self.batch_iterations} "
                             f"(the iteration multiple of method {self.method!r})")
        self._combiner.update(f, pdf)
        self._iterations += iterations

    def result(self) -> Tensor:
        """Estimate [*batch, C] after all blocks."""
        if self._iterations == 0:
            raise ValueError("Combiner.result: no samples were added")
        return self._combiner.result()

    def alpha(self) -> Tensor | None:
        """The alpha [*batch, N, C] of this method's optimal weights after :meth:`result` (Direct: solved;
        control variate: given), None for the others."""
        return self._combiner.alpha()


def has_weight_map(weighting: Spec[WeightingMethod]) -> bool:
    """Can a weight map be drawn for this method (per-sample weights: a heuristic's, or Eq. 13 with the
    combiner's one alpha)? Progressive and fan2006 change alpha over the iterations: no."""
    return has_weights(weighting)


class WeightMapAccumulator:
    """Contribution-weighted mean weight of each technique per problem (see module docstring).

    batch_shape: the problem shape (pixels, or pixels x lights: summed over the trailing
    ``sum_dims`` problem dims, e.g. the lights of a per-light Veach problem).
    """

    def __init__(self, weighting: Spec[WeightingMethod], counts: list[int], alpha: Tensor | None = None,
                 sum_dims: int = 0):
        self.weighting = weighting
        self.counts = list(counts)
        self.alpha = alpha
        self.sum_dims = sum_dims
        self.numerator: Tensor | None = None
        self.denominator: Tensor | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        """Add a block: f [*batch, k, M, C], pdf [*batch, k, M, N]."""
        luminance = f.mean(dim=-1)                                   # [*batch, k, M]
        counts = torch.as_tensor(self.counts, dtype=pdf.dtype)
        pooled = (pdf * counts).sum(dim=-1)                          # sum_k n_k p_k = M p_mix
        positive = pooled > 0
        reciprocal_mixture = torch.where(positive, counts.sum() / torch.where(positive, pooled, 1.0), 0.0)
        if self.weighting.entry.optimal:
            if self.alpha is None:
                raise ValueError("WeightMapAccumulator: optimal weights need alpha")
            alpha = self.alpha.mean(dim=-1, keepdim=True)            # channel-mean alpha [*batch, N, 1]
            weight = weights_spec(self.weighting, pdf, self.counts, f=luminance, alpha=alpha.squeeze(-1))  # Eq. 13
            # w_i f: Eq. 13 times f. Where f = 0 the estimators report balance weights (Eq. 13 is
            # undefined), but the product has the finite limit alpha_i p_i - n_i p_i S alpha.p, which
            # is what a zero-valued sample contributes to technique i (Sec. 7.3: not discarded).
            alpha_pdf = pdf * alpha.squeeze(-1).unsqueeze(-2).unsqueeze(-2)          # alpha_i p_i
            balance = pdf * counts / torch.where(positive, pooled, 1.0).unsqueeze(-1)  # n_i p_i S
            limit = alpha_pdf - balance * alpha_pdf.sum(dim=-1, keepdim=True)
            weighted_f = torch.where((luminance != 0).unsqueeze(-1), weight * luminance.unsqueeze(-1), limit)
        else:
            weight = weights_spec(self.weighting, pdf, self.counts)                 # the heuristic's weights
            weighted_f = weight * luminance.unsqueeze(-1)
        weighted_f = torch.where(positive.unsqueeze(-1), weighted_f, 0.0)
        numerator = (weighted_f * reciprocal_mixture.unsqueeze(-1)).sum(dim=(-3, -2))   # [*batch, N]
        denominator = (luminance * reciprocal_mixture).sum(dim=(-2, -1))               # [*batch]
        if self.sum_dims:
            numerator = numerator.sum(dim=tuple(range(-1 - self.sum_dims, -1)))
            denominator = denominator.sum(dim=tuple(range(-self.sum_dims, 0)))
        self.numerator = numerator if self.numerator is None else self.numerator + numerator
        self.denominator = denominator if self.denominator is None else self.denominator + denominator

    def result(self) -> tuple[Tensor, Tensor]:
        """(maps [*problems, N], valid [*problems]); maps are 0 where not valid (all f = 0)."""
        valid = self.denominator > 0
        maps = torch.where(valid.unsqueeze(-1), self.numerator / torch.where(valid, self.denominator, 1.0).unsqueeze(-1),
                           0.0)
        return maps, valid
