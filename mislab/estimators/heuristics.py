"""Weighting heuristics of Veach & Guibas (1995) in the multi-sample MIS estimator, Eq. (1).

Shapes follow the package convention: ``pdf`` is ``[*batch, K, M, N]`` (every technique's
density at every sample, one measure), ``f`` is ``[*batch, K, M, C]`` (channel dim always
present here; the public API adds/removes it), ``counts`` are ``n_1..n_N`` with ``M = sum(counts)``
and the samples of one iteration ordered technique by technique.

Conventions (documented in the package docstring; see :mod:`mislab.estimators.pooled`):

* ``n_i p_i(x)`` is the weighted density; ``q(x) = sum_k n_k p_k(x)`` the pooled density, and
  ``S = 1/q`` (Eq. 21-22) with ``0/0 := 0``: a sample where every pdf is 0 contributes nothing.
* A sample whose own technique has pdf 0 there (it could not have been drawn: an inconsistency
  between ``sample()`` and ``pdf()``) has its ``f`` treated as 0 by every estimate: it contributes 0.
* Scale safety: weights and per-sample factors are computed from ``r_k = n_k p_k / max_j n_j p_j``
  (in [0, 1]) and divisions by the largest weighted density, never from a reciprocal that can
  overflow, so finite pdfs (subnormal ones included) give finite weights and estimates.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from pydantic import Field
from torch import Tensor

from mislab.registry import Options

from . import exact, numba_kernels
from .registry import (WEIGHTINGS, Index, NoOptions, Real, Samples, WeightingContext, WeightingMethod,
                       block_mean_combiner, checked_values)
from .validate import kernel_value_errors
from .pooled import (  # noqa: F401 - re-exported: part of this module's interface
    balance_sum,
    counts_tensor,
    own_values,
    pooled_terms,
    safe_divide,
    safe_reciprocal,
    technique_of_sample,
)


def weighted_ratios(pdf: Tensor, counts: Sequence[int]) -> tuple[Tensor, Tensor]:
    """``(r, l)``: ``r_k = n_k p_k / l`` in [0, 1] ``[*batch, K, M, N]`` and ``l = max_k n_k p_k`` ``[*batch, K, M]``
    (``r = 0`` where every pdf is 0)."""
    weighted = pdf * counts_tensor(counts, pdf)
    largest = weighted.amax(-1)
    return safe_divide(weighted, largest[..., None]), largest


# --------------------------------------------------------------------------------------------
# weights w_i(x) at every sample for every technique: [*batch, K, M, N]
# --------------------------------------------------------------------------------------------

def power_weights(pdf: Tensor, counts: Sequence[int], beta: float = 2.0) -> Tensor:
    """Power heuristic, Eq. (5): ``w_i = (n_i p_i)^beta / sum_k (n_k p_k)^beta``; beta=1 is the balance heuristic.

    ``pdf [*batch, K, M, N] -> [*batch, K, M, N]``; all-zero rows get weights 0. Computed on
    ``r_i = n_i p_i / max_k n_k p_k`` so that neither large ``beta`` nor subnormal pdfs overflow.
    """
    ratios, _ = weighted_ratios(pdf, counts)
    powered = ratios if beta == 1 else ratios**beta
    return safe_divide(powered, powered.sum(-1, keepdim=True))


def balance_weights(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Balance heuristic, Eq. (5) with beta = 1: ``w_i = n_i p_i / sum_k n_k p_k``. ``[*batch, K, M, N]``."""
    return power_weights(pdf, counts, 1.0)


def maximum_weights(pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Maximum heuristic (Veach 1997, Sec. 9.2.3): ``w_i = 1`` for the technique with the largest
    ``n_i p_i`` (ties: the first such technique), else 0; all-zero rows get weights 0. ``[*batch, K, M, N]``."""
    weighted = pdf * counts_tensor(counts, pdf)
    winner = weighted.argmax(-1, keepdim=True)
    one_hot = torch.zeros_like(weighted).scatter_(-1, winner, 1.0)
    return one_hot * (weighted.amax(-1, keepdim=True) > 0)


def cutoff_weights(pdf: Tensor, counts: Sequence[int], alpha: float = 0.1) -> Tensor:
    """Cutoff heuristic (Veach 1997, Sec. 9.2.3): techniques with ``n_i p_i < alpha max_k n_k p_k`` get
    weight 0, the others share balance-style: ``w_i = n_i p_i / sum_{k kept} n_k p_k``.

    ``alpha`` in [0, 1]: 0 is the balance heuristic; 1 keeps only the techniques tied at the maximum and
    shares among them (unlike ``maximum_weights``, which gives a tie to the first technique).
    ``[*batch, K, M, N]``.
    """
    kept_ratios = _kept_ratios(pdf, counts, alpha)
    return safe_divide(kept_ratios, kept_ratios.sum(-1, keepdim=True))


def _kept_ratios(pdf: Tensor, counts: Sequence[int], alpha: float) -> Tensor:
    """``r_k`` where ``n_k p_k >= alpha max_j n_j p_j``, else 0: ``[*batch, K, M, N]``."""
    weighted = pdf * counts_tensor(counts, pdf)
    largest = weighted.amax(-1, keepdim=True)
    kept = weighted >= alpha * largest
    return safe_divide(weighted * kept, largest)


def single_technique_weights(pdf: Tensor, counts: Sequence[int], index: int) -> Tensor:
    """One technique alone: ``w_index = 1`` where ``p_index > 0``, every other weight 0. ``[*batch, K, M, N]``."""
    one_hot = torch.zeros(pdf.shape[-1], dtype=pdf.dtype, device=pdf.device)
    one_hot[index] = 1.0
    return one_hot * (pdf[..., index : index + 1] > 0)


# --------------------------------------------------------------------------------------------
# estimates, Eq. (1): sum_i sum_j w_i(X_ij) f(X_ij) / (n_i p_i(X_ij)), averaged over K iterations
# --------------------------------------------------------------------------------------------

def _factor_sum(f: Tensor, factor: Tensor, divisor: Tensor) -> Tensor:
    """``sum_{K, M} f * factor / divisor`` ``[*batch, C]`` (``factor, divisor [*batch, K, M]``, divisor > 0).

    Fast path: one contraction with ``factor / divisor``; when that ratio overflows (a subnormal
    divisor), ``f * factor`` is divided by the divisor per sample instead (finite whenever each
    sample's term is)."""
    combined = factor / divisor
    if combined.numel() == 0 or bool(combined.detach().abs().amax() < float("inf")):
        return torch.einsum("...km,...kmc->...c", combined, f)
    return ((f * factor[..., None]) / divisor[..., None]).sum((-3, -2))


def balance_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Balance-heuristic MIS estimate (Eq. 1 + Eq. 5, beta = 1), averaged over K iterations.

    Each sample contributes ``f S = f / sum_k n_k p_k`` (Eq. 17, ``<F>^b``); 0 where its own pdf is 0.
    ``f [*batch, K, M, C], pdf [*batch, K, M, N] -> [*batch, C]``.
    """
    if numba_kernels.usable(f, pdf):  # one fused pass per problem; the same per-sample arithmetic
        return numba_kernels.heuristic_estimate("balance", f, pdf, counts)[0]
    return balance_sum(f, pooled_terms(pdf, counts, with_scaled=False)) / pdf.shape[-3]


def _own_factor_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], own_factor: Tensor, largest: Tensor) -> Tensor:
    """Eq. (1) from ``own_factor = w_t l / (n_t p_t)`` of the drawing technique t ``[*batch, K, M]``
    (0 for undrawable samples) and ``l = max_k n_k p_k``: each sample contributes ``f own_factor / l``."""
    divisor = torch.where(largest > 0, largest, torch.ones((), dtype=pdf.dtype, device=pdf.device))
    return _factor_sum(f, own_factor, divisor) / pdf.shape[-3]


def weighted_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], weights: Tensor) -> Tensor:
    """Multi-sample MIS estimate Eq. (1) for given weights ``[*batch, K, M, N]`` (of the drawing technique
    at each sample), averaged over K iterations. ``-> [*batch, C]``. Samples whose own ``n_t p_t`` is 0
    contribute 0."""
    ratios, largest = weighted_ratios(pdf, counts)
    own_factor = safe_divide(own_values(weights, counts), own_values(ratios, counts))  # w_t / r_t
    return _own_factor_estimate(f, pdf, counts, own_factor, largest)


def power_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], beta: float = 2.0) -> Tensor:
    """Power-heuristic estimate (Eq. 1 + Eq. 5). ``-> [*batch, C]``.

    Per sample ``w_t / (n_t p_t) = r_t^(beta - 1) / (l sum_k r_k^beta)`` with ``r_k = n_k p_k / l``: continuous
    in beta (beta = 1 is :func:`balance_estimate`), 0 for undrawable samples at every beta."""
    if beta == 1:
        return balance_estimate(f, pdf, counts)
    if numba_kernels.usable(f, pdf):
        return numba_kernels.heuristic_estimate("power", f, pdf, counts, beta)[0]
    ratios, largest = weighted_ratios(pdf, counts)
    total = (ratios**beta).sum(-1)  # >= 1 where l > 0
    own = own_values(ratios, counts)
    positive = own > 0
    own_safe = torch.where(positive, own, torch.ones_like(own))
    own_factor = torch.where(positive, own_safe ** (beta - 1.0) / torch.where(positive, total, torch.ones_like(total)),
                             torch.zeros((), dtype=pdf.dtype, device=pdf.device))
    return _own_factor_estimate(f, pdf, counts, own_factor, largest)


def maximum_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Maximum-heuristic estimate: a sample counts ``f / (n_t p_t)`` if its own technique t has the largest
    ``n_k p_k`` (ties: the first), else 0. ``-> [*batch, C]``."""
    if numba_kernels.usable(f, pdf):
        return numba_kernels.heuristic_estimate("maximum", f, pdf, counts)[0]
    weighted = pdf * counts_tensor(counts, pdf)
    largest = weighted.amax(-1)
    techniques = technique_of_sample(counts, pdf.device)
    own_wins = (weighted.argmax(-1) == techniques) & (largest > 0)
    return _own_factor_estimate(f, pdf, counts, own_wins.to(pdf.dtype), largest)


def cutoff_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], alpha: float = 0.1) -> Tensor:
    """Cutoff-heuristic estimate: a sample whose own technique is kept counts ``f / sum_{k kept} n_k p_k``.
    ``-> [*batch, C]``."""
    if numba_kernels.usable(f, pdf):
        return numba_kernels.heuristic_estimate("cutoff", f, pdf, counts, alpha)[0]
    kept_ratios = _kept_ratios(pdf, counts, alpha)
    largest = (pdf * counts_tensor(counts, pdf)).amax(-1)
    own_kept = own_values(kept_ratios, counts) > 0  # kept and p_t > 0 (undrawable samples drop out)
    own_factor = safe_divide(own_kept.to(pdf.dtype), kept_ratios.sum(-1))  # l / sum_kept n_k p_k
    return _own_factor_estimate(f, pdf, counts, own_factor, largest)


def single_technique_estimate(f: Tensor, pdf: Tensor, counts: Sequence[int], index: int) -> Tensor:
    """Technique ``index`` alone: ``(1/K) sum_k (1/n_i) sum_j f(X_ij)/p_i(X_ij)`` over its own samples only.

    ``-> [*batch, C]``. The other techniques' samples are ignored (their weight for technique
    ``index`` is irrelevant since only the drawing technique's weight enters Eq. 1); own samples with
    ``p_i = 0`` contribute 0.
    """
    start = sum(counts[:index])
    stop = start + counts[index]
    own_density = pdf[..., start:stop, index] * counts[index]  # [*batch, K, n_i]
    return safe_divide(f[..., start:stop, :], own_density[..., None]).sum((-3, -2)) / pdf.shape[-3]


# --------------------------------------------------------------------------------------------
# registry entries (mislab.estimators.registry): balance, power, maximum, cutoff, technique
# --------------------------------------------------------------------------------------------

class PowerOptions(Options):
    beta: Real = Field(2.0, gt=0, description="exponent of Eq. 5: w_i ~ (n_i p_i)^beta (1: balance; large: maximum)")


class CutoffOptions(Options):
    alpha: Real = Field(0.1, ge=0, le=1, description="threshold: techniques with n_i p_i < alpha max_k n_k p_k get "
                                                     "weight 0 (0: balance; 1: the maximal ones share)")


class SingleTechniqueOptions(Options):
    index: Index = Field(ge=0, description="the technique used alone (0-based, < N)")


def _check_index(options: SingleTechniqueOptions, context: WeightingContext) -> None:
    if options.index >= context.techniques:
        raise ValueError(f"index: {options.index} is not a technique index (there are {context.techniques} "
                         f"techniques)")


def _heuristic(kind: str, samples: Samples, parameter: float = 0.0) -> Tensor:
    """The heuristic ``kind`` (a ``numba_kernels.HEURISTIC_KINDS`` name; ``parameter``: power's beta, cutoff's
    alpha). ``checks_values``: samples not yet checked are checked in the kernel's own pass where it applies,
    else by :func:`checked_values` before the estimate."""
    if not samples.values_checked and numba_kernels.usable(samples.f, samples.pdf):
        estimate, check_sums = numba_kernels.heuristic_estimate(kind, samples.f, samples.pdf, samples.counts,
                                                                parameter, checked=True)
        kernel_value_errors(check_sums)
        return estimate
    samples = checked_values(samples)
    f, pdf, counts = samples.f, samples.pdf, samples.counts
    if kind == "balance":
        return balance_estimate(f, pdf, counts)
    if kind == "power":
        return power_estimate(f, pdf, counts, parameter)
    if kind == "maximum":
        return maximum_estimate(f, pdf, counts)
    return cutoff_estimate(f, pdf, counts, parameter)


def _balance(options: NoOptions, samples: Samples) -> Tensor:
    return _heuristic("balance", samples)


def _power(options: PowerOptions, samples: Samples) -> Tensor:
    return _heuristic("balance", samples) if options.beta == 1 else _heuristic("power", samples, options.beta)


def _maximum(options: NoOptions, samples: Samples) -> Tensor:
    return _heuristic("maximum", samples)


def _cutoff(options: CutoffOptions, samples: Samples) -> Tensor:
    return _heuristic("cutoff", samples, options.alpha)


def _technique(options: SingleTechniqueOptions, samples: Samples) -> Tensor:
    return single_technique_estimate(samples.f, samples.pdf, samples.counts, options.index)


def _balance_weights(options: NoOptions, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    return balance_weights(pdf, counts)


def _power_weights(options: PowerOptions, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    return power_weights(pdf, counts, options.beta)


def _maximum_weights(options: NoOptions, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    return maximum_weights(pdf, counts)


def _cutoff_weights(options: CutoffOptions, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    return cutoff_weights(pdf, counts, options.alpha)


def _technique_weights(options: SingleTechniqueOptions, pdf: Tensor, counts: Sequence[int]) -> Tensor:
    return single_technique_weights(pdf, counts, options.index)


WEIGHTINGS.register(WeightingMethod(
    name="balance", options=NoOptions, summary="balance heuristic, Eq. 1 + Eq. 5 with beta = 1: w_i = n_i p_i / sum_k n_k p_k",
    estimate=_balance, weights=_balance_weights, combiner=block_mean_combiner, checks_values=True, exact_weights=exact.balance,
))
WEIGHTINGS.register(WeightingMethod(
    name="power", options=PowerOptions, summary="power heuristic, Eq. 5: w_i = (n_i p_i)^beta / sum_k (n_k p_k)^beta",
    examples=({}, {"beta": 3.0}, {"beta": 1.0}),
    estimate=_power, weights=_power_weights, combiner=block_mean_combiner, checks_values=True, exact_weights=exact.power,
))
WEIGHTINGS.register(WeightingMethod(
    name="maximum", options=NoOptions, summary="maximum heuristic (Veach): w = 1 for the largest n_i p_i (ties: the first)",
    estimate=_maximum, weights=_maximum_weights, combiner=block_mean_combiner, checks_values=True, exact_weights=exact.maximum,
))
WEIGHTINGS.register(WeightingMethod(
    name="cutoff", options=CutoffOptions,
    summary="cutoff heuristic (Veach): n_i p_i < alpha max_k n_k p_k -> weight 0, the rest share balance-style",
    examples=({}, {"alpha": 0.5}),
    estimate=_cutoff, weights=_cutoff_weights, combiner=block_mean_combiner, checks_values=True, exact_weights=exact.cutoff,
    option_aliases={"cutoff": "alpha"},
))
WEIGHTINGS.register(WeightingMethod(
    name="technique", options=SingleTechniqueOptions,
    summary="one technique alone: (1/n_i) sum_j f(X_ij) / p_i(X_ij) over its own samples",
    examples=({"index": 0}, {"index": 1}),
    estimate=_technique, weights=_technique_weights, combiner=block_mean_combiner, check=_check_index,
    exact_weights=exact.technique,
))
