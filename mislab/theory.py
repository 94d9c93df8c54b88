"""Exact MIS theory on an interval by composite Gauss-Legendre quadrature (paper Sec. 3-6, App. B-D).

Everything here is deterministic and float64. A problem is an integrand ``f`` (a callable on
float64 tensors), N one-dimensional techniques (:mod:`mislab.techniques.oned`, densities in
1/length) and the per-iteration sample counts ``n_1..n_N`` (``M = sum n_i``).

Two layers:

1. Tensor functions that work on *any* quadrature rule ``(nodes [Q], quadrature_weights [Q])``
   given the integrand values ``f_values [Q]`` and the technique densities ``pdf_values [Q, N]``
   at the nodes: :func:`technique_matrix` (Eq. 10), :func:`contribution_vector` (Eq. 11),
   :func:`optimal_alpha` (Eq. 12), :func:`weighted_contributions` (``w_i(x) f(x)`` of every
   strategy: the registered weighting methods with exact weights, :func:`strategies` -- Eq. 5 / 13 /
   Veach's maximum and cutoff, formulas in :mod:`mislab.estimators.exact`), :func:`mis_variance` (Eq. 7),
   :func:`optimal_variance`, :func:`balance_minus_control_variance` (Eq. 18 with Eq. 37),
   :func:`single_technique_variance` (the best-technique heuristic), :func:`veach_bound` (Eq. 6),
   :func:`direct_asymptotic_variance` (the 1/K constant of the Direct estimator, correlated or not),
   :func:`one_sample_variance` (Eq. 4). A product of intervals would only need a tensor-product
   rule for ``nodes``; that is not built here (the 1-D lab does not need it).
2. :class:`IntervalProblem`, which builds the quadrature on ``[low, high]`` with panel boundaries
   at the union of the techniques' and the integrand's breakpoints and exposes the same
   quantities as methods, plus :meth:`IntervalProblem.summary` (the ``theory`` block of a
   1-D lab ``metrics.json``).

Variances are those of ONE iteration of the multi-sample estimator (Eq. 1) with ``n_i``
samples per technique; K independent iterations averaged have variance ``V / K``.

Degenerate but legal inputs get finite, documented answers: points where every pdf is 0 add
nothing to ``A`` or ``b`` (0/0 := 0); a singular ``A`` (a technique with pdf 0 everywhere, or a
technique that is a mixture of others, App. C) is solved in the minimum-norm least-squares sense;
``f = 0`` gives ``alpha = 0`` and zero variances. A strategy that violates unbiasedness (a weight
on a technique whose pdf is 0 where ``w f != 0``; a single technique that does not cover ``f``)
has variance ``inf``, reported as such.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from mislab.estimators.exact import safe_ratio as _safe_ratio
from mislab.estimators.registry import WEIGHTINGS, WeightingContext, parse_weighting
from mislab.registry import Spec
from mislab.techniques.oned import Technique1D

__all__ = [
    "gauss_legendre_rule",
    "technique_matrix",
    "contribution_vector",
    "optimal_alpha",
    "weighted_contributions",
    "mis_variance",
    "optimal_variance",
    "balance_minus_control_variance",
    "single_technique_variance",
    "direct_asymptotic_variance",
    "block_diagonal_alpha",
    "crossfit_coefficients",
    "crossfit_mse",
    "veach_bound",
    "one_sample_variance",
    "IntervalProblem",
    "STRATEGIES",
    "strategies",
    "strategy_spec",
    "spec_weighted_contributions",
]



# ----------------------------------------------------------------------------------------------
# quadrature
# ----------------------------------------------------------------------------------------------
def gauss_legendre_rule(low: float, high: float, breakpoints: Sequence[float] | Tensor = (),
                        order: int = 24, panels: int = 16) -> tuple[Tensor, Tensor]:
    """Composite Gauss-Legendre rule on ``[low, high]``.

    The interval is cut at every breakpoint inside it; each piece is split into ``panels``
    equal panels carrying an ``order``-point Gauss-Legendre rule (exact for polynomials of
    degree ``2 order - 1`` on each panel). Returns ``nodes [Q]`` and ``quadrature_weights [Q]``
    (float64, length units), ``Q = order * panels * pieces``.
    """
    if not (math.isfinite(low) and math.isfinite(high) and high > low):
        raise ValueError(f"low/high: need finite low < high, got low={low}, high={high}")
    if int(order) < 1:
        raise ValueError(f"order: must be a positive integer, got {order}")
    if int(panels) < 1:
        raise ValueError(f"panels: must be a positive integer, got {panels}")
    cuts = torch.as_tensor(breakpoints, dtype=torch.float64).reshape(-1)
    cuts = cuts[(cuts > low) & (cuts < high)]
    edges = torch.unique(torch.cat([torch.tensor([low, high], dtype=torch.float64), cuts]))
    # subdivide each piece into `panels` panels
    fractions = torch.linspace(0.0, 1.0, int(panels) + 1, dtype=torch.float64)
    left, right = edges[:-1, None], edges[1:, None]
    panel_edges = (left + (right - left) * fractions).reshape(-1)
    panel_edges = torch.unique(panel_edges)
    x_ref, w_ref = np.polynomial.legendre.leggauss(int(order))
    x_ref = torch.from_numpy(x_ref)
    w_ref = torch.from_numpy(w_ref)
    a, b = panel_edges[:-1, None], panel_edges[1:, None]
    half = 0.5 * (b - a)
    nodes = (0.5 * (a + b) + half * x_ref).reshape(-1)
    weights = (half * w_ref).reshape(-1)
    return nodes, weights


# ----------------------------------------------------------------------------------------------
# tensor-level theory
# ----------------------------------------------------------------------------------------------
def _counts_tensor(counts: Sequence[int] | Tensor, n_techniques: int) -> Tensor:
    counts_t = torch.as_tensor(counts, dtype=torch.float64).reshape(-1)
    if counts_t.numel() != n_techniques:
        raise ValueError(f"counts: expected {n_techniques} sample counts (one per technique), got {counts_t.numel()}")
    if not bool((counts_t >= 1).all()) or not bool((counts_t == counts_t.round()).all()):
        raise ValueError(f"counts: must be positive integers, got {counts_t.tolist()}")
    return counts_t


def _check_rule(pdf_values: Tensor, quadrature_weights: Tensor) -> None:
    if pdf_values.dim() != 2:
        raise ValueError(f"pdf_values: expected shape [Q, N], got {tuple(pdf_values.shape)}")
    if quadrature_weights.shape != pdf_values.shape[:1]:
        raise ValueError(f"quadrature_weights: expected shape [{pdf_values.shape[0]}], got {tuple(quadrature_weights.shape)}")
    if bool((pdf_values < 0).any()):
        raise ValueError("pdf_values: densities must be non-negative")


def mixture_density(pdf_values: Tensor, counts: Sequence[int] | Tensor) -> Tensor:
    """``S(x) = sum_j n_j p_j(x)``: [Q] from pdf_values [Q, N] (the balance-heuristic denominator)."""
    counts_t = _counts_tensor(counts, pdf_values.shape[-1]).to(pdf_values.dtype)
    return pdf_values @ counts_t


def technique_matrix(pdf_values: Tensor, counts: Sequence[int] | Tensor, quadrature_weights: Tensor) -> Tensor:
    """Technique matrix A (Eq. 10): ``a_ik = int p_i p_k / sum_j n_j p_j dx``.

    pdf_values: [Q, N] densities at the nodes; quadrature_weights: [Q]. Returns [N, N] (float64,
    symmetric, units 1/length).
    """
    pdf_values = pdf_values.double()
    quadrature_weights = quadrature_weights.double()
    _check_rule(pdf_values, quadrature_weights)
    scaled = _safe_ratio(pdf_values, mixture_density(pdf_values, counts)[:, None])     # p_k / sum n p, [Q, N]
    matrix = pdf_values.T @ (scaled * quadrature_weights[:, None])
    return 0.5 * (matrix + matrix.T)


def contribution_vector(f_values: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor,
                        quadrature_weights: Tensor) -> Tensor:
    """Contribution vector b (Eq. 11): ``b_i = int f p_i / sum_j n_j p_j dx``.

    f_values: [Q] or [Q, C]; pdf_values: [Q, N]. Returns [N] or [N, C]; ``counts . b = F``
    wherever the techniques cover f.
    """
    pdf_values = pdf_values.double()
    f_values = f_values.double()
    _check_rule(pdf_values, quadrature_weights)
    if f_values.shape[0] != pdf_values.shape[0] or f_values.dim() > 2:
        raise ValueError(f"f_values: expected shape [Q] or [Q, C] with Q={pdf_values.shape[0]}, got {tuple(f_values.shape)}")
    weighted = _safe_ratio(pdf_values, mixture_density(pdf_values, counts)[:, None]) * quadrature_weights.double()[:, None]
    return weighted.T @ f_values


def optimal_alpha(matrix: Tensor, vector: Tensor, rcond: float = 1e-12) -> Tensor:
    """Solve ``A alpha = b`` (Eq. 12) in the minimum-norm least-squares sense.

    matrix: [N, N] technique matrix; vector: [N] or [N, C]. Singular values below
    ``rcond * s_max`` are treated as zero (SVD-based ``gelsd``), so a singular but consistent
    system (App. C) gets its minimum-norm solution and ``A = 0`` gives ``alpha = 0``.
    Returns alpha with the shape of ``vector``.
    """
    matrix = matrix.double()
    vector = vector.double()
    if matrix.dim() != 2 or matrix.shape[0] != matrix.shape[1]:
        raise ValueError(f"matrix: expected a square [N, N] matrix, got {tuple(matrix.shape)}")
    if vector.shape[0] != matrix.shape[0]:
        raise ValueError(f"vector: expected leading size {matrix.shape[0]}, got {tuple(vector.shape)}")
    if not bool(torch.isfinite(matrix).all()) or not bool(torch.isfinite(vector).all()):
        raise ValueError("matrix/vector: must be finite")
    if float(matrix.abs().max()) == 0.0:
        return torch.zeros_like(vector)
    column = vector if vector.dim() == 2 else vector[:, None]
    solution = torch.linalg.lstsq(matrix, column, rcond=rcond, driver="gelsd").solution
    return solution if vector.dim() == 2 else solution[:, 0]


def strategies() -> tuple[str, ...]:
    """The strategies whose exact weights the theory knows: every registered weighting method with
    ``exact_weights`` (:data:`mislab.estimators.registry.WEIGHTINGS`: balance, power, maximum, cutoff,
    technique, control-variate, and plugins' methods), plus ``optimal`` (the control variate with the
    exact alpha of Eq. 12)."""
    return tuple(entry.name for entry in WEIGHTINGS if entry.exact_weights is not None) + ("optimal",)


def __getattr__(name: str):
    """``STRATEGIES``: :func:`strategies` now (methods registered later by plugins included)."""
    if name == "STRATEGIES":
        return strategies()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def strategy_spec(method: str, options: dict | None = None) -> Spec:
    """``(method, options)`` of a theory call -> a validated weighting-method Spec (ValueError naming the
    method or the option). ``optimal`` is the control variate with ``alpha`` (default ``exact``)."""
    options = dict(options or {})
    if method == "optimal":
        method = "control-variate"
        options.setdefault("alpha", "exact")
        if options["alpha"] is None:
            options["alpha"] = "exact"
    if not isinstance(method, str) or method not in WEIGHTINGS or WEIGHTINGS.entry(method).exact_weights is None:
        raise ValueError(f"method: unknown strategy {method!r}; expected one of {strategies()}")
    return parse_weighting(method, options)


def weighted_contributions(method: str, f_values: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor,
                           **options) -> Tensor:
    """``w_i(x) f(x)`` of a combination strategy at the nodes: [Q, N] (f_values [Q], pdf_values [Q, N]).

    ``method``: a registered weighting method with exact weights (:func:`strategies`; the formulas are
    in :mod:`mislab.estimators.exact`) and its options, or ``optimal`` (Eq. 13 times f; option
    ``alpha`` [N] -- the exact solution of Eq. 12 is required here, pass it). Working with ``w_i f``
    instead of ``w_i`` keeps the optimal weights (which divide by f) finite where ``f = 0``. Where every
    pdf is 0 all weights are 0.
    """
    f_values = f_values.double()
    pdf_values = pdf_values.double()
    n_techniques = pdf_values.shape[-1]
    counts_t = _counts_tensor(counts, n_techniques)
    if f_values.shape != pdf_values.shape[:1]:
        raise ValueError(f"f_values: expected shape [{pdf_values.shape[0]}] (scalar integrand), got {tuple(f_values.shape)}")
    if method == "optimal" and options.get("alpha") is None:
        raise ValueError("alpha: the optimal strategy needs the alpha vector (see optimal_alpha)")
    return spec_weighted_contributions(strategy_spec(method, options), f_values, pdf_values, counts_t)


def spec_weighted_contributions(spec: Spec, f_values: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor) -> Tensor:
    """:func:`weighted_contributions` of a validated weighting-method spec (its entry's ``exact_weights``;
    the entry need not be registered): ``w_i f`` [Q, N] at the nodes."""
    if spec.entry.exact_weights is None:
        raise ValueError(f"method: {spec.name!r} has no exact weights; strategies with exact weights: {strategies()}")
    if isinstance(getattr(spec.options, "alpha", None), str):
        raise ValueError("alpha: 'exact' needs the problem (IntervalProblem.weighted_contributions); pass the alpha vector")
    f_values, pdf_values = f_values.double(), pdf_values.double()
    counts_t = _counts_tensor(counts, pdf_values.shape[-1])
    if spec.entry.check is not None:
        spec.entry.check(spec.options, WeightingContext(techniques=pdf_values.shape[-1],
                                                        counts=tuple(int(n) for n in counts_t), channels=1))
    return spec.entry.exact_weights(spec.options, f_values, pdf_values, counts_t)


def mis_variance(weighted: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor,
                 quadrature_weights: Tensor) -> float:
    """Variance of one multi-sample MIS estimate (Eq. 7) from ``weighted = w_i f`` [Q, N]:

    ``V = sum_i int (w_i f)^2 / (n_i p_i) dx - sum_i (1/n_i) (int w_i f dx)^2``.

    Returns ``inf`` if some ``w_i f != 0`` where ``p_i = 0`` (weights violating Eq. 3).
    """
    weighted = weighted.double()
    pdf_values = pdf_values.double()
    counts_t = _counts_tensor(counts, pdf_values.shape[-1])
    if weighted.shape != pdf_values.shape:
        raise ValueError(f"weighted: expected shape {tuple(pdf_values.shape)}, got {tuple(weighted.shape)}")
    if bool(((pdf_values == 0) & (weighted != 0)).any()):
        return math.inf
    first = (weighted * _safe_ratio(weighted, pdf_values * counts_t)).T @ quadrature_weights.double()   # [N]
    second = (weighted.T @ quadrature_weights.double()) ** 2 / counts_t                              # [N]
    return float(first.sum() - second.sum())


def optimal_variance(f_values: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor,
                     quadrature_weights: Tensor, alpha: Tensor) -> float:
    """Variance of the MIS estimator with optimal weights (Eq. 16 as a balance estimator of f - g):

    ``V[F^o] = int (f - g)^2 / sum_k n_k p_k dx - sum_i n_i (b_i - (A alpha)_i)^2``, ``g = sum_k alpha_k p_k``.

    The second term vanishes when alpha solves Eq. 12; it is kept so that any alpha (e.g. a
    least-squares one) gets its true variance. Shapes: f_values [Q], pdf_values [Q, N], alpha [N].
    """
    counts_t = _counts_tensor(counts, pdf_values.shape[-1])
    pdf_values = pdf_values.double()
    residual = f_values.double() - pdf_values @ alpha.double()
    mixture = pdf_values @ counts_t
    first = float((residual * _safe_ratio(residual, mixture)) @ quadrature_weights.double())
    per_technique = (_safe_ratio(pdf_values, mixture[:, None]) * (residual * quadrature_weights.double())[:, None]).sum(0)
    return first - float((counts_t * per_technique ** 2).sum())


def balance_minus_control_variance(balance_variance: float, matrix: Tensor, alpha: Tensor,
                                   counts: Sequence[int] | Tensor) -> float:
    """Right-hand side of Eq. 18, ``V[F^b] - V[G^b]`` with ``V[G^b] = alpha^T (A - A N A) alpha`` (Eq. 37)."""
    counts_t = _counts_tensor(counts, matrix.shape[0])
    matrix = matrix.double()
    alpha = alpha.double()
    control_variance = alpha @ (matrix - matrix @ torch.diag(counts_t) @ matrix) @ alpha
    return float(balance_variance - control_variance)


def direct_asymptotic_variance(balance_variance: float, optimal_variance: float, correlated: bool = True) -> float:
    """Leading-order (1/K) variance constant of the Direct estimator (Alg. 2), ``MSE ~ V / K``.

    Linearising ``sum(<alpha>) = 1^T <A>^{-1} <b>`` about (A, b) and using ``A n = 1``
    (``sum_k a_ik n_k = int p_i = 1``, so ``A^{-1} 1 = n``) gives
    ``sum(<alpha>) - F ~ (<F>^b - F) - (<G>^b - G)`` with ``<F>^b = n . <b>`` the balance estimate
    of f and ``<G>^b = n . <A> alpha`` that of ``g = sum_k alpha_k p_k`` (Eq. 17). Hence

    - correlated (``<A>`` and ``<b>`` from the same samples): ``V[F^b - G^b] = V_opt`` (Eq. 18);
    - uncorrelated (``<A>`` from an independent sample set, Sec. 7.4): ``V[F^b] + V[G^b]
      = 2 V_bal - V_opt`` -- worse than the balance heuristic itself, which explains the much
      worse uncorrelated curves of the paper's Fig. 5 (left there as future work).

    Needs an invertible A; higher-order terms (bias ~1/K, extra variance ~1/K^2) are not included.
    """
    return float(optimal_variance if correlated else 2.0 * balance_variance - optimal_variance)


def block_diagonal_alpha(matrix: Tensor, vector: Tensor, block_size: int, rcond: float = 1e-12) -> Tensor:
    """``alpha_B* = A_B^+ b`` [N]: each diagonal block of ``matrix`` [N, N] (consecutive techniques,
    ``block_size`` each, the last one shorter) solved against its rows of ``vector`` [N]
    (:func:`optimal_alpha` per block, minimum-norm) -- the limit of the ``direct-block`` estimator's
    alpha (:mod:`mislab.estimators.blockwise`). ``block_size >= N`` gives :func:`optimal_alpha`."""
    if isinstance(block_size, bool) or not isinstance(block_size, int) or block_size < 1:
        raise ValueError(f"block_size: expected an int >= 1, got {block_size!r}")
    size = matrix.shape[-1]
    parts = [optimal_alpha(matrix[start:start + block_size, start:start + block_size],
                           vector[start:start + block_size], rcond) for start in range(0, size, block_size)]
    return torch.cat(parts)


def crossfit_coefficients(f_values: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor,
                          quadrature_weights: Tensor, alpha: Tensor) -> tuple[float, float]:
    """The two second-order constants ``(c_same, c_cross)`` of the cross-fit estimator's MSE
    (:func:`crossfit_mse`; :mod:`mislab.estimators.crossfit`), at the exact ``alpha`` [N] (Eq. 12).

    Per iteration j let ``u_j = 1 - g_j`` (``g_j = sum_s W_s``, Eq. 17) and ``r_j = <b>_j - <A>_j alpha``
    (Eq. 21-22 of one iteration: ``sum_s W_s (f - alpha . p) / q``, ``q = sum_k n_k p_k``); both have
    mean 0. With ``Sigma_u = Cov(u) = A - A N A`` (Eq. 37), ``Sigma_r = Cov(r)`` and
    ``C = A^+ Cov(r, u)`` (covariances of one iteration, sums over its independent samples: ``sum_i n_i
    Cov_{x ~ p_i}``, by the quadrature rule):

    ``c_same = tr(Sigma_u A^+ Sigma_r A^+)``, ``c_cross = tr(C C)``.
    """
    counts_t = _counts_tensor(counts, pdf_values.shape[-1])
    pdf_values = pdf_values.double()
    weights = quadrature_weights.double()
    mixture = pdf_values @ counts_t  # q, [Q]
    scaled = _safe_ratio(pdf_values, mixture[:, None])  # W per sample, [Q, N]
    residual = _safe_ratio(f_values.double() - pdf_values @ alpha.double(), mixture)  # (f - g) / q, [Q]
    contribution = scaled * residual[:, None]  # the sample's term of r, [Q, N]

    def covariance(first: Tensor, second: Tensor) -> Tensor:
        """sum_i n_i Cov_{p_i}(first, second) [N, N] of per-sample terms [Q, N]."""
        second_moment = torch.einsum("q,qa,qb->ab", mixture * weights, first, second)  # sum_i n_i E_i[x y^T]
        first_means = torch.einsum("qi,qa->ia", pdf_values * weights[:, None], first)  # E_i[x], [N, N]
        second_means = torch.einsum("qi,qb->ib", pdf_values * weights[:, None], second)
        return second_moment - torch.einsum("i,ia,ib->ab", counts_t, first_means, second_means)

    inverse = torch.linalg.pinv(technique_matrix(pdf_values, counts_t, weights), rtol=1e-12, hermitian=True)
    sigma_u = covariance(scaled, scaled)  # u = 1 - g: Cov(u) = Cov(g)
    sigma_r = covariance(contribution, contribution)
    cross = inverse @ -covariance(contribution, scaled)  # A^+ Cov(r, u), u = 1 - g
    return float(torch.trace(sigma_u @ inverse @ sigma_r @ inverse)), float(torch.trace(cross @ cross))


def crossfit_mse(optimal_variance_value: float, coefficients: tuple[float, float], fold_iterations: Sequence[int]) -> float:
    """The cross-fit estimator's MSE to order ``1/K^2`` from the fold sizes ``K_k`` (``K = sum K_k``,
    ``K_-k = K - K_k``; :mod:`mislab.estimators.crossfit`, plain solve, i.e. ``safeguard: false`` or
    K large enough that the plain solve wins):

    ``MSE = V_opt / K + [c_same sum_k t_k + c_cross sum_{k != l} t_k t_l] / K^2 + O(K^-3)``,
    ``t_k = K_k / K_-k`` (equal folds: ``t_k = 1 / (F - 1)``, bracket ``F/(F-1) (c_same + c_cross)``).

    Derivation (``e_j`` the known-alpha Eq. 16 error of iteration j, ``d_k = alpha_k - alpha``,
    ``U_k = sum_{j in k} u_j``): the error is ``(1/K) [sum_j e_j + sum_k d_k . U_k]``. ``d_k`` depends
    only on the other folds and ``E[u] = 0``, so ``E[(sum_j e_j) d_k . U_k] = K_k E[d_k] . E[u e] = 0``
    (``E[u e] = 0`` is the normal equation of the optimal control variate) and
    ``E[(d_k . U_k)^2] = K_k E[d_k^T Sigma_u d_k] = K_k tr(Sigma_u Cov d_k) + O(1/K)``, with
    ``d_k = <A>_-k^+ <r>_-k ~ A^+ <r>_-k`` (``Cov d_k ~ A^+ Sigma_r A^+ / K_-k``); for k != l the only
    pairing with non-zero mean in ``E[(d_k . U_k)(d_l . U_l)]`` is fold l's iterations in ``d_k`` with
    ``U_l`` and fold k's in ``d_l`` with ``U_k``: ``K_k K_l tr(C C) / (K_-k K_-l)``. Higher orders of the
    expansion of ``<A>_-k^+`` and ``E[d_k]^2`` are ``O(K^-3)``. K >= 2 with two non-empty folds needed
    (ValueError otherwise)."""
    sizes = [int(size) for size in fold_iterations]
    total = sum(sizes)
    if total < 2 or sum(1 for size in sizes if size > 0) < 2:
        raise ValueError(f"fold_iterations: the expansion needs two non-empty folds, got {sizes}")
    ratios = [size / (total - size) for size in sizes if size > 0]
    same, cross = coefficients
    second = same * sum(ratios) + cross * (sum(ratios) ** 2 - sum(r * r for r in ratios))
    return optimal_variance_value / total + second / total**2


def single_technique_variance(f_values: Tensor, pdf_values: Tensor, counts: Sequence[int] | Tensor,
                              quadrature_weights: Tensor, index: int, use_all_samples: bool = False) -> float:
    """Variance of the best-technique heuristic for technique ``index`` (footnote 6 of the paper):
    unit weight to technique i, the other techniques' samples are drawn but weighted 0, so

    ``V_i = int f^2 / (n_i p_i) dx - F^2 / n_i``  (Eq. 7 with w_i = 1).

    With ``use_all_samples=True`` it is instead technique i drawing all ``M = sum n`` samples
    (``n_i -> M``), an equal-sample comparison. ``inf`` if f != 0 where p_i = 0 (biased).
    """
    counts_t = _counts_tensor(counts, pdf_values.shape[-1])
    n_samples = float(counts_t.sum()) if use_all_samples else float(counts_t[index])
    f_values = f_values.double()
    pdf_i = pdf_values[:, index].double()
    if bool(((pdf_i == 0) & (f_values != 0)).any()):
        return math.inf
    integral = float(f_values @ quadrature_weights.double())
    second_moment = float((f_values * _safe_ratio(f_values, pdf_i)) @ quadrature_weights.double())
    return (second_moment - integral ** 2) / n_samples


def veach_bound(integral: float, counts: Sequence[int] | Tensor) -> float:
    """Veach's bound (Eq. 6): ``(1/min_i n_i - 1/sum_i n_i) F^2`` -- the most any non-negative
    weighting strategy can improve on the balance heuristic."""
    counts_t = _counts_tensor(counts, len(counts) if not isinstance(counts, Tensor) else counts.numel())
    return float((1.0 / counts_t.min() - 1.0 / counts_t.sum()) * integral ** 2)


def one_sample_variance(weighted: Tensor, pdf_values: Tensor, selection_probabilities: Sequence[float] | Tensor,
                        quadrature_weights: Tensor) -> float:
    """Variance of the one-sample MIS model (Eq. 4): pick technique i with probability ``c_i``,
    draw one sample, return ``w_i f / (c_i p_i)``:

    ``V = sum_i int (w_i f)^2 / (c_i p_i) dx - F^2``,  F = int sum_i w_i f.

    The balance heuristic with ``n_i := c_i`` minimises it [Veach 1997, Thm 9.4]. weighted: [Q, N].
    Returns ``inf`` when a weight sits where ``c_i p_i = 0``.
    """
    c = torch.as_tensor(selection_probabilities, dtype=torch.float64).reshape(-1)
    if c.numel() != pdf_values.shape[-1] or bool((c < 0).any()) or abs(float(c.sum()) - 1.0) > 1e-9:
        raise ValueError(f"selection_probabilities: expected {pdf_values.shape[-1]} non-negative values summing to 1, "
                         f"got {c.tolist()}")
    weighted = weighted.double()
    scaled = pdf_values.double() * c
    if bool(((scaled == 0) & (weighted != 0)).any()):
        return math.inf
    integral = float(weighted.sum(-1) @ quadrature_weights.double())
    second = float((weighted * _safe_ratio(weighted, scaled)).sum(-1) @ quadrature_weights.double())
    return second - integral ** 2


# ----------------------------------------------------------------------------------------------
# problem object
# ----------------------------------------------------------------------------------------------
class IntervalProblem:
    """An MIS integration problem on ``[low, high]`` with exact (quadrature) answers.

    integrand: callable ``f(x: Tensor[Q] float64) -> Tensor[Q]``; techniques: list of N
    :class:`~mislab.techniques.oned.Technique1D` with ``batch_shape == ()`` (each is evaluated in
    its own dtype and the results promoted to float64: build them with ``dtype=torch.float64``
    for exact answers); counts: N positive ints. ``low``/``high`` default to the union of the
    techniques' supports. ``integrand_breakpoints``: discontinuities/kinks of f. ``order`` and
    ``panels`` set the composite Gauss-Legendre rule (see :func:`gauss_legendre_rule`).
    """

    def __init__(self, integrand: Callable[[Tensor], Tensor], techniques: Sequence[Technique1D],
                 counts: Sequence[int], low: float | None = None, high: float | None = None,
                 integrand_breakpoints: Sequence[float] = (), order: int = 24, panels: int = 16):
        if not callable(integrand):
            raise ValueError("integrand: expected a callable f(x) -> Tensor")
        if len(techniques) == 0 or not all(isinstance(t, Technique1D) for t in techniques):
            raise ValueError("techniques: expected a non-empty list of Technique1D objects")
        for i, technique in enumerate(techniques):
            if technique.batch_shape != torch.Size([]):
                raise ValueError(f"techniques[{i}]: exact theory needs unbatched techniques, got batch_shape "
                                 f"{tuple(technique.batch_shape)}")
        self.techniques = list(techniques)
        self.counts = [int(n) for n in _counts_tensor(counts, len(self.techniques)).tolist()]
        supports = [t.support for t in self.techniques]
        self.low = float(min(float(s[0]) for s in supports)) if low is None else float(low)
        self.high = float(max(float(s[1]) for s in supports)) if high is None else float(high)
        breakpoints = torch.cat([t.breakpoints() for t in self.techniques]
                                + [torch.as_tensor(list(integrand_breakpoints), dtype=torch.float64).reshape(-1)])
        self.nodes, self.quadrature_weights = gauss_legendre_rule(self.low, self.high, breakpoints, order, panels)
        f_values = torch.as_tensor(integrand(self.nodes)).double()
        if f_values.shape != self.nodes.shape:
            raise ValueError(f"integrand: must map x [Q] to [Q] values, got shape {tuple(f_values.shape)}")
        if not bool(torch.isfinite(f_values).all()):
            raise ValueError("integrand: returned non-finite values on the domain")
        self.f_values = f_values
        self.pdf_values = torch.stack([t.pdf(self.nodes.to(t.dtype)).double() for t in self.techniques], -1)  # [Q, N]

    # basic integrals --------------------------------------------------------------------------
    def integral(self) -> float:
        """F = int f dx."""
        return float(self.f_values @ self.quadrature_weights)

    def pdf_masses(self) -> Tensor:
        """int p_i dx over [low, high] for each technique: [N] (1 up to quadrature error)."""
        return self.pdf_values.T @ self.quadrature_weights

    def uncovered_integral(self) -> float:
        """int |f| over the points where every pdf is 0 (no MIS strategy can reach them; bias)."""
        uncovered = self.pdf_values.sum(-1) == 0
        return float((self.f_values.abs() * uncovered) @ self.quadrature_weights)

    def technique_matrix(self) -> Tensor:
        """A (Eq. 10): [N, N]."""
        return technique_matrix(self.pdf_values, self.counts, self.quadrature_weights)

    def contribution_vector(self) -> Tensor:
        """b (Eq. 11): [N]."""
        return contribution_vector(self.f_values, self.pdf_values, self.counts, self.quadrature_weights)

    def optimal_alpha(self) -> Tensor:
        """alpha solving A alpha = b (Eq. 12), minimum-norm: [N]."""
        return optimal_alpha(self.technique_matrix(), self.contribution_vector())

    def control_function(self, x: Tensor | None = None) -> Tensor:
        """g(x) = sum_k alpha_k p_k(x) (Sec. 6.2) at ``x`` (default: the quadrature nodes)."""
        alpha = self.optimal_alpha()
        if x is None:
            return self.pdf_values @ alpha
        pdfs = torch.stack([t.pdf(x.to(t.dtype)).double() for t in self.techniques], -1)
        return pdfs @ alpha

    # variances --------------------------------------------------------------------------------
    def weighted_contributions(self, method: str, **options) -> Tensor:
        """``w_i f`` at the nodes for a strategy (see :func:`weighted_contributions`): [Q, N]; an alpha
        ``exact`` (the default of ``optimal``) is this problem's :meth:`optimal_alpha`."""
        spec = strategy_spec(method, options)
        if isinstance(getattr(spec.options, "alpha", None), str):  # "exact"
            method, options = spec.name, dict(options, alpha=self.optimal_alpha())
        return weighted_contributions(method, self.f_values, self.pdf_values, self.counts, **options)

    def variance(self, method: str, **options) -> float:
        """Eq. 7 variance of one iteration with strategy ``method`` (``optimal`` uses exact alpha)."""
        return mis_variance(self.weighted_contributions(method, **options), self.pdf_values, self.counts,
                            self.quadrature_weights)

    def exact_variance(self, spec: Spec) -> tuple[float | None, str]:
        """The one-iteration variance reference of a weighting-method spec and its kind: ``exact``
        (the entry's closed form ``exact_variance``, else Eq. 7 from its exact weights; the MSE of K
        iterations is V / K), ``asymptotic`` (the
        entry's ``asymptotic_variance``: MSE ~ V / K as K grows, e.g. Direct's V_opt), or
        ``(None, "none")`` (no reference: fan2006 is not consistent)."""
        entry = spec.entry
        if entry.exact_variance is not None:
            return float(entry.exact_variance(spec.options, self)), "exact"
        if entry.exact_weights is not None:
            if isinstance(getattr(spec.options, "alpha", None), str):   # "exact"
                spec = Spec(entry, spec.options.model_copy(update={"alpha": self.optimal_alpha()}), spec.key)
            weighted = spec_weighted_contributions(spec, self.f_values, self.pdf_values, self.counts)
            return mis_variance(weighted, self.pdf_values, self.counts, self.quadrature_weights), "exact"
        if entry.asymptotic_variance is not None:
            return float(entry.asymptotic_variance(spec.options, self)), "asymptotic"
        return None, "none"

    def control_variate_variance(self, alpha: Tensor | str | None = None) -> float:
        """Variance of Eq. 16 with a fixed alpha [N] (:func:`optimal_variance`, the control form; ``None`` or
        ``"exact"``: the exact alpha, giving V_opt)."""
        if alpha is None or isinstance(alpha, str):
            return self.optimal_variance()
        return optimal_variance(self.f_values, self.pdf_values, self.counts, self.quadrature_weights,
                                torch.as_tensor(alpha, dtype=torch.float64).reshape(-1))

    def direct_asymptotic_variance(self, correlated: bool = True) -> float:
        """:func:`direct_asymptotic_variance` of this problem: V_opt (correlated) or 2 V_bal - V_opt."""
        return direct_asymptotic_variance(self.variance("balance"), self.optimal_variance(), correlated)

    def block_direct_asymptotic_variance(self, block_size: int) -> float:
        """``V`` with ``MSE ~ V / K`` of the ``direct-block`` estimator (:mod:`mislab.estimators.blockwise`):
        the variance of Eq. 16 with the fixed alpha :func:`block_diagonal_alpha` (its alpha's limit;
        the alpha's own fluctuation enters the error only as a product of two ``O(K^-1/2)`` factors,
        i.e. in the bias ``O(1/K)`` and in the ``O(1/K^2)`` variance). ``>= V_opt``; equal for
        ``block_size >= N``."""
        alpha = block_diagonal_alpha(self.technique_matrix(), self.contribution_vector(), block_size)
        return self.control_variate_variance(alpha)

    def crossfit_coefficients(self) -> tuple[float, float]:
        """:func:`crossfit_coefficients` of this problem (at its exact alpha)."""
        return crossfit_coefficients(self.f_values, self.pdf_values, self.counts, self.quadrature_weights,
                                     self.optimal_alpha())

    def crossfit_mse(self, iterations: int, folds: int) -> float:
        """:func:`crossfit_mse` of the cross-fit estimator with ``folds`` folds (iteration j in fold
        ``j mod folds``) after ``iterations`` iterations: ``V_opt / K + c / K^2``."""
        sizes = [len(range(fold, iterations, folds)) for fold in range(folds)]
        return crossfit_mse(self.optimal_variance(), self.crossfit_coefficients(), sizes)

    def optimal_variance(self) -> float:
        """V[F^o] = int (f - g)^2 / sum n p (Sec. 6.3)."""
        return optimal_variance(self.f_values, self.pdf_values, self.counts, self.quadrature_weights,
                                self.optimal_alpha())

    def eq18_variance(self) -> float:
        """V[F^b] - V[G^b] (Eq. 18, Eq. 37): equals :meth:`optimal_variance` up to quadrature error."""
        return balance_minus_control_variance(self.variance("balance"), self.technique_matrix(),
                                              self.optimal_alpha(), self.counts)

    def single_technique_variances(self, use_all_samples: bool = False) -> list[float]:
        """Best-technique-heuristic variance of each technique (see :func:`single_technique_variance`)."""
        return [single_technique_variance(self.f_values, self.pdf_values, self.counts, self.quadrature_weights, i,
                                          use_all_samples) for i in range(len(self.techniques))]

    def best_technique(self) -> tuple[int, float]:
        """(index, variance) of the single technique with the lowest best-technique-heuristic variance."""
        variances = self.single_technique_variances()
        index = int(np.argmin(variances))
        return index, variances[index]

    def veach_bound(self) -> float:
        """Eq. 6 bound ``(1/min n - 1/sum n) F^2``."""
        return veach_bound(self.integral(), self.counts)

    def one_sample_variance(self, method: str = "balance", selection_probabilities: Sequence[float] | None = None,
                            **options) -> float:
        """One-sample model variance (Eq. 4) with selection probabilities ``c`` (default ``n / M``);
        the strategy's weights are computed with ``n_i := c_i`` (balance then is optimal)."""
        counts = torch.tensor(self.counts, dtype=torch.float64)
        c = counts / counts.sum() if selection_probabilities is None else torch.as_tensor(selection_probabilities,
                                                                                          dtype=torch.float64)
        q = self.pdf_values * c
        if method == "optimal":
            raise ValueError("method: 'optimal' is a multi-sample strategy; the balance heuristic is optimal for Eq. 4")
        # weights only depend on n through q_i = n_i p_i; scale counts to c by passing pdf*c with unit counts
        weighted = weighted_contributions(method, self.f_values, q, [1] * len(self.techniques), **options)
        return one_sample_variance(weighted, self.pdf_values, c, self.quadrature_weights)

    # summary ----------------------------------------------------------------------------------
    def summary(self, strategies: Sequence[tuple[str, str, dict]] | None = None) -> dict:
        """Exact-theory block for reports (all floats, lists; JSON-ready).

        strategies: (label, method, options) triples evaluated with :meth:`variance`; default:
        balance, power(beta=2), maximum, cutoff(alpha=0.1), optimal, and each technique alone.
        """
        if strategies is None:
            strategies = [("balance", "balance", {}), ("power", "power", {"beta": 2.0}), ("maximum", "maximum", {}),
                          ("cutoff", "cutoff", {"alpha": 0.1}), ("optimal", "optimal", {})]
            strategies += [(f"technique-{i}", "technique", {"index": i}) for i in range(len(self.techniques))]
        matrix = self.technique_matrix()
        vector = self.contribution_vector()
        alpha = self.optimal_alpha()
        integral = self.integral()
        variances = {label: self.variance(method, **options) for label, method, options in strategies}
        balance = self.variance("balance")
        bound = self.veach_bound()
        best_index, best_variance = self.best_technique()
        singular = torch.linalg.svdvals(matrix)
        return {
            "integral": integral,
            "counts": list(self.counts),
            "domain": [self.low, self.high],
            "quadrature_nodes": int(self.nodes.numel()),
            "pdf_masses": self.pdf_masses().tolist(),
            "uncovered_integral": self.uncovered_integral(),
            "technique_matrix": matrix.tolist(),
            "technique_matrix_condition": float(singular[0] / singular[-1]) if float(singular[-1]) > 0 else math.inf,
            "contribution_vector": vector.tolist(),
            "counts_dot_b": float(torch.tensor(self.counts, dtype=torch.float64) @ vector),
            "alpha": alpha.tolist(),
            "alpha_sum": float(alpha.sum()),
            "variance": variances,
            "optimal_variance_control_form": self.optimal_variance(),
            "optimal_variance_eq18": self.eq18_variance(),
            "control_variance_eq37": float(balance - self.eq18_variance()),
            "direct_uncorrelated_asymptotic": direct_asymptotic_variance(balance, self.optimal_variance(), False),
            "best_technique": {"index": best_index, "variance": best_variance},
            "single_technique_all_samples": self.single_technique_variances(use_all_samples=True),
            "veach_bound": bound,
            "veach_nonnegative_floor": balance - bound,
            "one_sample_balance": self.one_sample_variance("balance"),
            "one_sample_power": self.one_sample_variance("power", beta=2.0),
        }
