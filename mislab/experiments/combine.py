"""Streaming combination of samples, one block of iterations at a time (memory independent of K).

A :class:`Combiner` turns blocks of samples ``f [*batch, k, M, C]``, ``pdf [*batch, k, M, N]``
(k iterations of a block, all pdfs in one measure) into a per-problem estimate ``[*batch, C]``
with one weighting method of :mod:`mislab.estimators`:

- heuristics (balance, power, maximum, cutoff, technique alone) are linear in the iterations, so
  the estimate over K iterations is the k-weighted mean of the block estimates;
- ``direct`` (Alg. 2) streams ``<A>``, ``<b>`` (Eq. 21) through the estimators' accumulator and
  returns sum(alpha) (Eq. 24) after the last block;
- ``progressive`` (Alg. 1) streams through the estimators' progressive state (update step U);
- ``fan2006`` averages fixed-size batch estimates, so blocks are whole numbers of batches.

:class:`WeightMapAccumulator` gathers the false-colour weight maps: per problem and technique i
the contribution-weighted mean weight

    map_i = sum_X w_i(X) f(X) / p_mix(X)  /  sum_X f(X) / p_mix(X),     p_mix = sum_k n_k p_k / M

over all samples X (of every technique), with f the channel mean. It estimates
int w_i f / int f, the share of technique i in the pixel value; the shares sum to 1. For the
optimal weights (Eq. 13, with the Direct alpha) w_i f stays finite where f = 0 (its limit
alpha_i p_i - n_i p_i S alpha.p is used there), and with alpha solved from the same samples the
map equals alpha_i g_i / F^b exactly (g_i = mean over iterations of sum_samples S p_i, ~1;
F^b the balance estimate), i.e. about alpha_i / sum(alpha): it may be negative. A problem with
sum f / p_mix = 0 (all samples zero) has no defined share and is reported invalid (mask).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from mislab.estimators.accumulate import OptimalMISAccumulator
from mislab.estimators.api import estimate, weights
from mislab.estimators.optimal import ProgressiveMISAccumulator
from mislab.experiments.schema import Weighting

HEURISTICS = ("balance", "power", "maximum", "cutoff", "technique")


class Combiner:
    """Streams blocks of iterations into one method's estimate.

    weighting: the method and its options; counts: n_1..n_N (samples per technique per iteration).
    """

    def __init__(self, weighting: Weighting, counts: list[int]):
        self.weighting = weighting
        self.counts = list(counts)
        self.method = weighting.method
        self.options = weighting.options()
        self._sum: Tensor | None = None
        self._iterations = 0
        self._state: Any = None
        self._alpha: Tensor | None = None

    @property
    def batch_iterations(self) -> int:
        """Blocks fed to this combiner must be a multiple of this many iterations."""
        if self.method == "fan2006":
            return max(1, self.weighting.batch_size // sum(self.counts))
        return 1

    def update(self, f: Tensor, pdf: Tensor) -> None:
        """Add one block: f [*batch, k, M, C], pdf [*batch, k, M, N]."""
        iterations = f.shape[-3]
        if self.method in HEURISTICS or self.method == "fan2006":
            if iterations % self.batch_iterations:
                raise ValueError(f"f: a block of {iterations} iterations is not a multiple of "
                                 f"{self.batch_iterations} (fan2006 batch)")
            block = estimate(self.method, f, pdf, self.counts, **self.options) * iterations
            self._sum = block if self._sum is None else self._sum + block
        elif self.method == "direct":
            if self._state is None:
                self._state = OptimalMISAccumulator(self.counts)
            self._state.update(f, pdf)
        elif self.method == "progressive":
            if self._state is None:
                self._state = ProgressiveMISAccumulator(self.counts, update_step=self.weighting.update_step)
            self._state.update(f, pdf)
        else:  # pragma: no cover - the schema restricts the methods
            raise ValueError(f"weighting.method: unknown {self.method!r}")
        self._iterations += iterations

    def result(self) -> Tensor:
        """Estimate [*batch, C] after all blocks."""
        if self._iterations == 0:
            raise ValueError("Combiner.result: no samples were added")
        if self._sum is not None:
            return self._sum / self._iterations
        if self.method == "direct":
            self._alpha = self._state.solve()            # Eq. 12 on the streamed <A>, <b> (Eq. 21)
            return self._alpha.sum(dim=-2)               # Eq. 24: sum_i alpha_i
        return self._state.estimate()

    def alpha(self) -> Tensor | None:
        """The Direct estimator's alpha [*batch, N, C] after :meth:`result` (None for other methods)."""
        return self._alpha


class WeightMapAccumulator:
    """Contribution-weighted mean weight of each technique per problem (see module docstring).

    batch_shape: the problem shape (pixels, or pixels x lights: summed over the trailing
    ``sum_dims`` problem dims, e.g. the lights of a per-light Veach problem).
    """

    def __init__(self, weighting: Weighting, counts: list[int], alpha: Tensor | None = None, sum_dims: int = 0):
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
        method = self.weighting.method
        if method in ("direct", "progressive", "fan2006"):
            if self.alpha is None:
                raise ValueError("WeightMapAccumulator: optimal weights need alpha")
            alpha = self.alpha.mean(dim=-1, keepdim=True)            # channel-mean alpha [*batch, N, 1]
            weight = _optimal_weights(pdf, self.counts, luminance, alpha)
            # w_i f: Eq. 13 times f. Where f = 0 the estimators report balance weights (Eq. 13 is
            # undefined), but the product has the finite limit alpha_i p_i - n_i p_i S alpha.p, which
            # is what a zero-valued sample contributes to technique i (Sec. 7.3: not discarded).
            alpha_pdf = pdf * alpha.squeeze(-1).unsqueeze(-2).unsqueeze(-2)          # alpha_i p_i
            balance = pdf * counts / torch.where(positive, pooled, 1.0).unsqueeze(-1)  # n_i p_i S
            limit = alpha_pdf - balance * alpha_pdf.sum(dim=-1, keepdim=True)
            weighted_f = torch.where((luminance != 0).unsqueeze(-1), weight * luminance.unsqueeze(-1), limit)
        else:
            weight = _heuristic_weights(method, pdf, self.counts, self.weighting.options())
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


def _optimal_weights(pdf: Tensor, counts: list[int], f: Tensor, alpha: Tensor) -> Tensor:
    """Eq. 13 weights [*batch, k, M, N] of a scalar integrand f [*batch, k, M], alpha [*batch, N, 1]."""
    return weights("optimal", pdf, counts, f=f, alpha=alpha.squeeze(-1))


def _heuristic_weights(method: str, pdf: Tensor, counts: list[int], options: dict[str, Any]) -> Tensor:
    """Heuristic weights [*batch, k, M, N] (balance, power, maximum, cutoff, technique alone)."""
    if method == "cutoff":
        options = {"cutoff": options["alpha"]}
    return weights(method, pdf, counts, **options)
