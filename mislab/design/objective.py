"""Design objectives: the variance of an MIS combination as a differentiable function of the pdfs.

Sec. 6.3 / Eq. 18 of the paper: with the optimal weights (Eq. 13) the MIS estimator's variance
equals the balance-heuristic variance of ``f - g`` with the control variate
``g = sum_k alpha_k p_k`` and ``A alpha = b`` (Eq. 10-12). Because ``b_i - (A alpha)_i =
<f - g, p_i / sum_j n_j p_j> = 0`` the second term of Eq. 7 vanishes and

    V_opt = int (f - sum_k alpha_k p_k)^2 / (sum_j n_j p_j) dx.                     (*)

A new technique therefore lowers ``V_opt`` exactly when it widens the span of the pdfs towards
``f`` -- even when it is poor on its own (NoMax, Parallel, Sec. 8.3).

All integrals here are estimated from FIXED training samples ``x_s ~ q`` (a proposal density,
independent of the learnable parameters), importance weighted:

    A_ik = mean_s p_i p_k / (mix q),   b_i = mean_s f p_i / (mix q),
    V_opt = mean_s (f - sum_k alpha_k p_k)^2 / (mix q),      mix = sum_j n_j p_j,

so that gradients flow into the pdfs (and, through the differentiable linear solve
:func:`mislab.estimators.solve_alpha`, into ``alpha``) while the samples stay put.

Shapes (``S`` training samples per problem, ``N`` techniques, ``*batch`` problems/pixels):
    f:            [*batch, S] integrand values (one channel; see :func:`reduce_channels`)
    technique_pdf:[*batch, S, N] every technique's density at every training sample, in the same
                  measure as ``proposal_pdf`` (the one-measure rule)
    proposal_pdf: [*batch, S] density q of the proposal that drew the samples
    counts:       sequence of N positive ints, samples per technique
Samples with ``q = 0`` carry no weight. Where ``mix = 0`` but ``f != 0`` the technique set does
not cover the integrand (the MIS estimator is biased there, its variance does not see that part);
those samples contribute 0 -- keep a defensive technique in the set so this cannot happen.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from mislab.estimators.solve import solve_alpha

__all__ = [
    "reduce_channels",
    "importance_weighted_system",
    "optimal_variance",
    "balance_variance",
    "power_variance",
    "variance_objective",
    "OBJECTIVES",
]


def reduce_channels(f: Tensor, channel_dim: int = -1) -> Tensor:
    """Colour integrand -> one channel: the mean over the RGB channels ``[..., C] -> [...]``.

    The design objective uses the mean of the channels (a luminance-free average, the same
    one :attr:`QuadLights.power` uses); for grey lights it is the common channel value.
    """
    return f.mean(dim=channel_dim)


def _check(f: Tensor, technique_pdf: Tensor, proposal_pdf: Tensor, counts: Sequence[int]) -> Tensor:
    if technique_pdf.dim() < 2:
        raise ValueError(f"technique_pdf: expected [*batch, S, N], got shape {tuple(technique_pdf.shape)}")
    if f.shape != technique_pdf.shape[:-1]:
        raise ValueError(f"f: expected shape {tuple(technique_pdf.shape[:-1])} (technique_pdf without N), "
                         f"got {tuple(f.shape)}")
    if proposal_pdf.shape != f.shape:
        raise ValueError(f"proposal_pdf: expected shape {tuple(f.shape)}, got {tuple(proposal_pdf.shape)}")
    counts_t = torch.as_tensor(list(counts), dtype=technique_pdf.dtype)
    if counts_t.dim() != 1 or counts_t.numel() != technique_pdf.shape[-1]:
        raise ValueError(f"counts: expected {technique_pdf.shape[-1]} sample counts (one per technique), got {list(counts)}")
    if not bool((counts_t > 0).all()):
        raise ValueError(f"counts: every technique needs at least one sample, got {list(counts)}")
    return counts_t


def _importance(technique_pdf: Tensor, proposal_pdf: Tensor, counts_t: Tensor) -> tuple[Tensor, Tensor]:
    """(mix [*batch,S], weight [*batch,S] = 1/(mix q) where both > 0, else 0)."""
    mix = (technique_pdf * counts_t).sum(-1)
    valid = (mix > 0) & (proposal_pdf > 0)
    safe = torch.where(valid, mix * proposal_pdf, torch.ones((), dtype=mix.dtype))
    weight = torch.where(valid, 1.0 / safe, torch.zeros((), dtype=mix.dtype))
    return mix, weight


def importance_weighted_system(f: Tensor, technique_pdf: Tensor, proposal_pdf: Tensor,
                               counts: Sequence[int]) -> tuple[Tensor, Tensor, Tensor]:
    """Importance-weighted estimates of Eq. 10-11 and of ``int f^2 / mix``.

    Returns (technique_matrix [*batch,N,N], contributions [*batch,N], second_moment [*batch]),
    all in the measure of the pdfs (e.g. A in 1/length for 1-D, b in units of f).
    """
    counts_t = _check(f, technique_pdf, proposal_pdf, counts)
    _, weight = _importance(technique_pdf, proposal_pdf, counts_t)
    samples = f.shape[-1]
    weighted_pdf = technique_pdf * weight.unsqueeze(-1)                                   # p_i / (mix q)
    technique_matrix = torch.einsum("...si,...sk->...ik", weighted_pdf, technique_pdf) / samples
    contributions = torch.einsum("...si,...s->...i", weighted_pdf, f) / samples
    second_moment = (f * f * weight).mean(-1)
    return technique_matrix, contributions, second_moment


def _solve(technique_matrix: Tensor, contributions: Tensor) -> Tensor:
    """alpha [*batch, N] from A alpha = b with the estimators' robust differentiable solve."""
    return solve_alpha(technique_matrix, contributions)


def optimal_variance(f: Tensor, technique_pdf: Tensor, proposal_pdf: Tensor, counts: Sequence[int],
                     return_alpha: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """Variance (*) of the optimal-weight MIS estimator with ``counts`` samples, per problem [*batch].

    Units: (units of f times measure)^2. Differentiable in ``technique_pdf`` (also through alpha).
    Computed in the residual form (a mean of squares, hence >= 0 even for estimated A, b).
    With ``return_alpha`` also returns alpha [*batch, N].
    """
    technique_matrix, contributions, _ = importance_weighted_system(f, technique_pdf, proposal_pdf, counts)
    alpha = _solve(technique_matrix, contributions)
    counts_t = torch.as_tensor(list(counts), dtype=technique_pdf.dtype)
    _, weight = _importance(technique_pdf, proposal_pdf, counts_t)
    residual = f - (technique_pdf * alpha.unsqueeze(-2)).sum(-1)                         # f - g, Eq. 16
    variance = (residual * residual * weight).mean(-1)
    return (variance, alpha) if return_alpha else variance


def balance_variance(f: Tensor, technique_pdf: Tensor, proposal_pdf: Tensor, counts: Sequence[int]) -> Tensor:
    """Eq. 7 with balance weights: ``int f^2/mix - sum_i n_i b_i^2`` per problem [*batch]."""
    _, contributions, second_moment = importance_weighted_system(f, technique_pdf, proposal_pdf, counts)
    counts_t = torch.as_tensor(list(counts), dtype=technique_pdf.dtype)
    return second_moment - (counts_t * contributions * contributions).sum(-1)


def power_variance(f: Tensor, technique_pdf: Tensor, proposal_pdf: Tensor, counts: Sequence[int],
                   beta: float = 2.0) -> Tensor:
    """Eq. 7 with power-heuristic weights ``w_i = (n_i p_i)^beta / sum_j (n_j p_j)^beta``, per problem.

    First term ``sum_i int w_i^2 f^2 / (n_i p_i)`` written as ``(n_i p_i)^(2 beta - 1) / (sum_j
    (n_j p_j)^beta)^2`` so that ``p_i = 0`` needs no division; second term ``sum_i <w_i, f>^2 / n_i``.
    """
    if beta < 1:
        raise ValueError(f"beta: expected >= 1, got {beta}")
    counts_t = _check(f, technique_pdf, proposal_pdf, counts)
    scaled = technique_pdf * counts_t                                                    # n_i p_i
    powered = scaled.pow(beta)
    total = powered.sum(-1, keepdim=True)
    valid = (total > 0) & (proposal_pdf.unsqueeze(-1) > 0)
    safe_total = torch.where(valid, total, torch.ones((), dtype=total.dtype))
    safe_q = torch.where(proposal_pdf > 0, proposal_pdf, torch.ones((), dtype=total.dtype)).unsqueeze(-1)
    weights = torch.where(valid, powered / safe_total, torch.zeros((), dtype=total.dtype))  # w_i
    first = torch.where(valid, scaled.pow(2 * beta - 1) / (safe_total * safe_total) / safe_q,
                        torch.zeros((), dtype=total.dtype))
    first_term = (first * (f * f).unsqueeze(-1)).mean(-2).sum(-1)
    inner = (weights * f.unsqueeze(-1) / safe_q).mean(-2)                                # <w_i, f>
    return first_term - (inner * inner / counts_t).sum(-1)


OBJECTIVES = {"optimal": optimal_variance, "balance": balance_variance, "power": power_variance}


def variance_objective(name: str, f: Tensor, technique_pdf: Tensor, proposal_pdf: Tensor,
                       counts: Sequence[int]) -> Tensor:
    """Dispatch ``name`` in {"optimal", "balance", "power"}; returns the per-problem variance [*batch]."""
    if name not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {sorted(OBJECTIVES)}, got {name!r}")
    result = OBJECTIVES[name](f, technique_pdf, proposal_pdf, counts)
    return result
