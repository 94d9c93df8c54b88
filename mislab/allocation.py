"""Optimal sample allocation on 1-D problems: the counts ``n_i`` that minimise variance x cost (issue 13, item 2).

The paper fixes the per-iteration counts ``n_1..n_N`` by hand; its optimal-weight variance depends on them,
because the technique matrix and the contribution vector do (Eq. 10-11, ``S_n(x) = sum_k n_k p_k(x)``):

    V_opt(n) = int (f - g_n)^2 / S_n dx,   g_n = sum_k alpha_k(n) p_k,   A(n) alpha(n) = b(n)  (Eq. 12, 16)

(the second term of :func:`mislab.theory.optimal_variance` vanishes at the exact alpha). ``V_opt(n) =
min_alpha int (f - sum_k alpha_k p_k)^2 / S_n`` is a minimum of functions that are jointly convex in
``(alpha, n)`` (quadratic over linear), so V_opt is **convex in n**; by the envelope theorem its gradient is
that of ``int (f - g)^2 / S_n`` at the fixed optimal alpha, ``dV/dn_j = -int (f - g)^2 p_j / S_n^2``. This
module differentiates the quadrature with torch autograd with alpha held at its exact (minimum-norm
least-squares, so a singular ``A`` is fine) value.

Cost: ``C(n) = sum_i n_i c_i`` with per-technique costs ``c_i`` (time per sample, measured or given; ``None``:
all 1, so C is the sample count). ``V(t n) = V(n) / t`` and ``C(t n) = t C(n)``: the product ``V x C`` (the
inverse efficiency) depends only on the sample fractions ``lambda = n / sum n``, and minimising it over the
fraction simplex is minimising the convex ``V(n)`` over ``{n >= 0, c . n = 1}``. That is what
:func:`optimal_counts` does: ``n = mu / c`` with ``mu = softmax(z)`` on the simplex, L-BFGS in ``z``, float64.

The comparison objective ``balance`` is He and Owen (2014, "Optimal mixture weights in multiple importance
sampling"): the variance of the balance-heuristic (mixture) estimator with ``M = sum n`` samples drawn i.i.d.
from the mixture ``S_n / M``,

    V_mix(n) = int f^2 / S_n dx - F^2 / M,

convex in the mixture weights at a fixed M (with unequal costs ``V_mix x C`` need not be convex; the
optimiser then returns a stationary point). The multi-sample balance heuristic with deterministic counts
(Eq. 7: ``V_bal(n) = int f^2 / S_n - sum_i n_i b_i^2``) is never worse; both are reported.

Integer counts for a total per iteration ``T``: largest-remainder rounding of ``T lambda`` (each technique
keeps at least ``minimum`` samples; the 1-D lab needs ``minimum = 1``), with the exact V of the rounded counts.

Degenerate but legal inputs (tested): N = 1 gives fraction 1; ``f = 0`` gives V = 0 and the uniform
fractions (every allocation is optimal); a technique that cannot reduce the variance (its support meets
neither f nor another technique) gets fraction -> 0 (below 1e-6 in the tests); a technique with pdf 0 where
``f != 0`` is fine as long as another technique covers those points; points no technique covers (every pdf
0) add nothing, as in :mod:`mislab.theory` (their integral is a bias, ``uncovered_integral``). A count
vector that leaves f uncovered where some pdf is positive (a zero count) has V = inf.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Literal, Sequence

import torch
from torch import Tensor

from mislab.theory import IntervalProblem

__all__ = ["continuous_optimal_variance", "continuous_balance_variance", "mixture_variance",
           "allocation_objective", "largest_remainder_counts", "optimal_counts", "Allocation",
           "measure_costs", "allocation_report"]

Objective = Literal["optimal", "balance"]


# ----------------------------------------------------------------------------------------------
# variances of real-valued counts, batched over count vectors
# ----------------------------------------------------------------------------------------------
def _counts_batch(counts: Sequence[float] | Tensor, n_techniques: int) -> Tensor:
    counts_t = torch.as_tensor(counts, dtype=torch.float64)
    if counts_t.dim() == 0 or counts_t.shape[-1] != n_techniques:
        raise ValueError(f"counts: expected [..., {n_techniques}] real counts (one per technique), got shape "
                         f"{tuple(counts_t.shape)}")
    if not bool(torch.isfinite(counts_t).all()) or bool((counts_t < 0).any()):
        raise ValueError("counts: must be finite and non-negative")
    if bool((counts_t.sum(-1) <= 0).any()):
        raise ValueError("counts: every count vector needs a positive total")
    return counts_t


def _ratio(numerator: Tensor, denominator: Tensor) -> Tensor:
    """numerator / denominator where denominator > 0, else 0; gradients stay finite (no 0/0 in the graph)."""
    positive = denominator > 0
    return torch.where(positive, numerator / torch.where(positive, denominator, torch.ones_like(denominator)),
                       torch.zeros_like(numerator))


def _unreachable(f_values: Tensor, pdf_values: Tensor, mixture: Tensor) -> Tensor:
    """[*G] True where some node with f != 0 and a positive pdf has S_n = 0 (a zero count leaves it unsampled)."""
    covered = (pdf_values > 0).any(-1)                                     # [Q]
    return ((mixture == 0) & covered & (f_values != 0)).any(-1)


def _mixture(pdf_values: Tensor, counts: Tensor) -> Tensor:
    return counts @ pdf_values.T.double()                                  # S_n at the nodes: [*G, Q]


def continuous_optimal_variance(f_values: Tensor, pdf_values: Tensor, counts: Sequence[float] | Tensor,
                                quadrature_weights: Tensor) -> Tensor:
    """V_opt(n) (Eq. 16 at the exact alpha of Eq. 12) for real, non-negative counts, differentiable in ``counts``.

    f_values [Q], pdf_values [Q, N] (densities, 1/length), quadrature_weights [Q] (length), counts [*G, N]
    (samples per technique per iteration; need not be integers). Returns V [*G] (float64, units of F^2).
    Agrees with :meth:`mislab.theory.IntervalProblem.optimal_variance` at integer counts. alpha is solved
    without gradient (minimum-norm least squares, a singular A is fine); the gradient is exact by the
    envelope theorem (V is a minimum over alpha). ``inf`` where a zero count leaves f unsampled.
    """
    f_values, pdf_values, weights = f_values.double(), pdf_values.double(), quadrature_weights.double()
    counts_t = _counts_batch(counts, pdf_values.shape[-1]) if not isinstance(counts, Tensor) or not counts.requires_grad \
        else counts
    mixture = _mixture(pdf_values, counts_t)                               # [*G, Q]
    with torch.no_grad():
        scaled = _ratio(weights, mixture.detach())                         # qw / S, [*G, Q]
        matrix = torch.einsum("qi,qk,...q->...ik", pdf_values, pdf_values, scaled)          # A(n), Eq. 10
        vector = torch.einsum("qi,q,...q->...i", pdf_values, f_values, scaled)              # b(n), Eq. 11
        norm = matrix.abs().amax((-1, -2), keepdim=True)
        unit = torch.where(norm > 0, norm, torch.ones_like(norm))
        alpha = torch.linalg.lstsq(matrix / unit, (vector / unit[..., 0])[..., None], rcond=1e-12,
                                   driver="gelsd").solution[..., 0]         # Eq. 12, [*G, N]
    residual = f_values - alpha @ pdf_values.T                             # f - g, [*G, Q]
    variance = (_ratio(residual ** 2, mixture) * weights).sum(-1)          # int (f - g)^2 / S_n
    return torch.where(_unreachable(f_values, pdf_values, mixture.detach()), torch.full_like(variance, math.inf),
                       variance)


def continuous_balance_variance(f_values: Tensor, pdf_values: Tensor, counts: Sequence[float] | Tensor,
                                quadrature_weights: Tensor) -> Tensor:
    """Multi-sample balance-heuristic variance (Eq. 7 with w_i = n_i p_i / S_n) for real counts [*G, N]:
    ``int f^2 / S_n - sum_i n_i b_i^2``, b (Eq. 11). Returns [*G]; differentiable in counts."""
    f_values, pdf_values, weights = f_values.double(), pdf_values.double(), quadrature_weights.double()
    counts_t = counts if isinstance(counts, Tensor) and counts.requires_grad else _counts_batch(counts, pdf_values.shape[-1])
    mixture = _mixture(pdf_values, counts_t)
    scaled = _ratio(weights, mixture)
    vector = torch.einsum("qi,q,...q->...i", pdf_values, f_values, scaled)
    variance = (f_values ** 2 * scaled).sum(-1) - (counts_t * vector ** 2).sum(-1)
    return torch.where(_unreachable(f_values, pdf_values, mixture.detach()), torch.full_like(variance, math.inf),
                       variance)


def mixture_variance(f_values: Tensor, pdf_values: Tensor, counts: Sequence[float] | Tensor,
                     quadrature_weights: Tensor) -> Tensor:
    """He and Owen's mixture-estimator variance for M = sum n i.i.d. samples from S_n / M, balance weights:
    ``int f^2 / S_n - F^2 / M`` (counts [*G, N] real; returns [*G]; differentiable)."""
    f_values, pdf_values, weights = f_values.double(), pdf_values.double(), quadrature_weights.double()
    counts_t = counts if isinstance(counts, Tensor) and counts.requires_grad else _counts_batch(counts, pdf_values.shape[-1])
    mixture = _mixture(pdf_values, counts_t)
    covered = (pdf_values > 0).any(-1)
    integral = (f_values * covered * weights).sum()                        # the part MIS can reach
    variance = (f_values ** 2 * _ratio(weights, mixture)).sum(-1) - integral ** 2 / counts_t.sum(-1)
    return torch.where(_unreachable(f_values, pdf_values, mixture.detach()), torch.full_like(variance, math.inf),
                       variance)


_VARIANCES = {"optimal": continuous_optimal_variance, "balance": mixture_variance}


def _costs(costs: Sequence[float] | Tensor | None, n_techniques: int) -> Tensor:
    if costs is None:
        return torch.ones(n_techniques, dtype=torch.float64)
    costs_t = torch.as_tensor(costs, dtype=torch.float64).reshape(-1)
    if costs_t.numel() != n_techniques:
        raise ValueError(f"costs: expected {n_techniques} per-technique costs, got {costs_t.numel()}")
    if not bool(torch.isfinite(costs_t).all()) or not bool((costs_t > 0).all()):
        raise ValueError(f"costs: must be finite and positive, got {costs_t.tolist()}")
    return costs_t


def allocation_objective(problem: IntervalProblem, fractions: Sequence[float] | Tensor,
                         costs: Sequence[float] | Tensor | None = None, objective: Objective = "optimal") -> Tensor:
    """Variance x cost per sample-fraction vector: ``V(lambda) x (c . lambda)`` (scale-free; with costs None
    this is the variance of one sample in total, V(M lambda) x M). fractions [*G, N] non-negative, summing to
    1 (not checked beyond positivity of the sum); returns [*G] (F^2 x cost units)."""
    if objective not in _VARIANCES:
        raise ValueError(f"objective: expected one of {sorted(_VARIANCES)}, got {objective!r}")
    fractions_t = _counts_batch(fractions, len(problem.techniques))
    variance = _VARIANCES[objective](problem.f_values, problem.pdf_values, fractions_t, problem.quadrature_weights)
    return variance * (fractions_t @ _costs(costs, len(problem.techniques)))


# ----------------------------------------------------------------------------------------------
# rounding
# ----------------------------------------------------------------------------------------------
def largest_remainder_counts(fractions: Sequence[float] | Tensor, total: int, minimum: int = 0) -> list[int]:
    """Integer counts summing to ``total`` from fractions [N] (Hamilton's largest-remainder method), each at
    least ``minimum``: techniques whose share ``total * lambda_i`` is below the minimum get it, the rest of
    the total is shared in proportion to the remaining fractions (repeated until stable), then floors plus
    one extra sample for the largest remainders (ties: the lower index)."""
    fractions_t = torch.as_tensor(fractions, dtype=torch.float64).reshape(-1)
    n_techniques = fractions_t.numel()
    if n_techniques == 0 or not bool(torch.isfinite(fractions_t).all()) or bool((fractions_t < 0).any()) \
            or float(fractions_t.sum()) <= 0:
        raise ValueError(f"fractions: expected non-negative numbers with a positive sum, got {fractions_t.tolist()}")
    if int(total) != total or total < 1:
        raise ValueError(f"total: expected a positive integer, got {total}")
    if int(minimum) != minimum or minimum < 0 or minimum * n_techniques > total:
        raise ValueError(f"minimum: expected an integer in [0, total / N = {total / n_techniques:g}], got {minimum}")
    fractions_t = fractions_t / fractions_t.sum()
    pinned = torch.zeros(n_techniques, dtype=torch.bool)
    while True:
        free_total = total - minimum * int(pinned.sum())
        free = fractions_t * ~pinned
        share = free / free.sum() * free_total if float(free.sum()) > 0 else torch.zeros_like(free)
        newly = (~pinned) & (share < minimum)
        if not bool(newly.any()):
            break
        pinned |= newly
    share = torch.where(pinned, torch.full_like(share, float(minimum)), share)
    counts = torch.floor(share + 1e-12)
    remainder = share - counts
    missing = int(round(total - float(counts.sum())))
    order = sorted(range(n_techniques), key=lambda i: (-float(remainder[i]), i))
    for i in order[:missing]:
        counts[i] += 1
    return [int(n) for n in counts.tolist()]


# ----------------------------------------------------------------------------------------------
# optimisation
# ----------------------------------------------------------------------------------------------
@dataclass
class Allocation:
    """Result of :func:`optimal_counts` (JSON-ready through :meth:`as_dict`).

    fractions: the optimal sample fractions lambda [N] (sum 1); objective_value: V x cost at them (scale
    free, see :func:`allocation_objective`); uniform_value: the same at lambda = 1/N; total: samples per
    iteration; continuous_counts: total * lambda; variance: the objective's exact variance (V_opt or He-Owen's
    V_mix) at the continuous counts; counts: the rounded integer counts (sum total, each >= minimum);
    rounded_variance: that variance at the rounded counts; optimal_variance / balance_variance (Eq. 7) /
    mixture_variance: all three at the rounded counts; iterations: L-BFGS iterations; gradient_norm: of the
    objective in the softmax coordinates at the end."""

    objective: str
    fractions: list[float]
    objective_value: float
    uniform_value: float
    total: int
    costs: list[float]
    continuous_counts: list[float]
    variance: float
    counts: list[int]
    rounded_variance: float
    optimal_variance: float
    balance_variance: float
    mixture_variance: float
    iterations: int
    gradient_norm: float
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def optimal_counts(problem: IntervalProblem, total: int, costs: Sequence[float] | Tensor | None = None,
                   objective: Objective = "optimal", minimum: int = 0, max_iterations: int = 400) -> Allocation:
    """The sample fractions minimising variance x cost over the simplex, and integer counts for ``total``.

    problem: an :class:`~mislab.theory.IntervalProblem` (its counts are ignored; its nodes, f and pdfs are
    used). total: samples per iteration (positive int). costs: per-technique cost of one sample [N] (seconds,
    or any unit; ``None``: all 1). objective: ``optimal`` (V_opt, optimal weights) or ``balance`` (He and
    Owen's mixture variance). minimum: the least integer count per technique after rounding (the 1-D lab
    needs 1). Convex for ``optimal`` (and for ``balance`` with equal costs): the L-BFGS optimum from the
    uniform start is the global one up to the solver tolerance (gradient 1e-13 in softmax coordinates).
    """
    if not isinstance(problem, IntervalProblem):
        raise ValueError(f"problem: expected a mislab.theory.IntervalProblem, got {type(problem).__name__}")
    if objective not in _VARIANCES:
        raise ValueError(f"objective: expected one of {sorted(_VARIANCES)}, got {objective!r}")
    if isinstance(total, bool) or int(total) != total or total < 1:
        raise ValueError(f"total: expected a positive integer (samples per iteration), got {total!r}")
    total = int(total)
    n_techniques = len(problem.techniques)
    costs_t = _costs(costs, n_techniques)
    variance_of = _VARIANCES[objective]
    f_values, pdf_values, weights = problem.f_values, problem.pdf_values, problem.quadrature_weights
    uniform = torch.full((n_techniques,), 1.0 / n_techniques, dtype=torch.float64)
    uniform_value = float(allocation_objective(problem, uniform, costs_t, objective))
    notes: list[str] = []
    scale = uniform_value if math.isfinite(uniform_value) and uniform_value > 0 else 1.0

    def counts_of(logits: Tensor) -> Tensor:        # n on {c . n = 1}: n = mu / c, mu = softmax(z)
        return torch.softmax(logits, -1) / costs_t

    def solve(start: Tensor) -> tuple[Tensor, int, float]:
        """L-BFGS in the softmax coordinates from start fractions [N]: (fractions, iterations, |gradient|)."""
        logits = torch.log(costs_t * start).clone().requires_grad_(True)      # mu ~ c lambda
        solver = torch.optim.LBFGS([logits], lr=1.0, max_iter=max_iterations, tolerance_grad=1e-13,
                                   tolerance_change=1e-16, history_size=20, line_search_fn="strong_wolfe")

        def closure():
            solver.zero_grad()
            value = variance_of(f_values, pdf_values, counts_of(logits)[None], weights)[0] / scale
            if not torch.isfinite(value):
                value = torch.as_tensor(1e30, dtype=torch.float64) + 0.0 * logits.sum()
            value.backward()
            return value

        solver.step(closure)
        steps = int(solver.state[logits].get("n_iter", 0))
        closure()
        with torch.no_grad():
            fractions = counts_of(logits.detach())
        return fractions / fractions.sum(), steps, float(logits.grad.norm())

    iterations, gradient_norm = 0, 0.0
    fractions = uniform.clone()
    if n_techniques == 1:
        notes.append("N = 1: the only allocation is fraction 1")
    elif not (math.isfinite(uniform_value) and uniform_value > 0):
        notes.append(f"the objective is {uniform_value} at uniform fractions (f = 0, or f not reachable): "
                     "uniform fractions returned")
    else:
        starts = [uniform]
        if objective == "balance" and bool((costs_t != costs_t[0]).any()):
            # V_mix x cost need not be convex with unequal costs: also start near every vertex, keep the best
            notes.append("balance objective with unequal costs (not convex): best of N + 1 starts")
            for i in range(n_techniques):
                start = torch.full((n_techniques,), 0.1 / (n_techniques - 1), dtype=torch.float64)
                start[i] = 0.9
                starts.append(start)
        best = math.inf
        for start in starts:
            candidate, steps, norm = solve(start)
            candidate_value = float(allocation_objective(problem, candidate, costs_t, objective))
            iterations += steps
            if candidate_value < best:
                best, fractions, gradient_norm = candidate_value, candidate, norm
    value = float(allocation_objective(problem, fractions, costs_t, objective))
    if not value <= uniform_value:       # never worse than the start (the solver only accepts descents)
        fractions, value = uniform.clone(), uniform_value
        notes.append("the solver did not improve on uniform fractions")
    continuous = fractions * total
    counts = largest_remainder_counts(fractions, total, minimum)
    counts_t = torch.tensor(counts, dtype=torch.float64)
    three = {name: float(function(f_values, pdf_values, counts_t, weights))
             for name, function in (("optimal", continuous_optimal_variance), ("balance", continuous_balance_variance),
                                    ("mixture", mixture_variance))}
    return Allocation(
        objective=objective, fractions=fractions.tolist(), objective_value=value, uniform_value=uniform_value,
        total=total, costs=costs_t.tolist(), continuous_counts=continuous.tolist(),
        variance=float(variance_of(f_values, pdf_values, continuous, weights)), counts=counts,
        rounded_variance=three["optimal" if objective == "optimal" else "mixture"],
        optimal_variance=three["optimal"], balance_variance=three["balance"], mixture_variance=three["mixture"],
        iterations=iterations, gradient_norm=gradient_norm, notes=notes)


def measure_costs(techniques: Sequence, integrand, samples: int = 1 << 16, repeats: int = 5,
                  generator: torch.Generator | None = None) -> list[float]:
    """Measured cost of one sample of each technique (seconds, the median of ``repeats`` timings): drawing
    ``samples`` points from technique i, evaluating every technique's pdf there (the MIS weights need all N)
    and the integrand, divided by ``samples``. Noisy on a shared machine; pass given costs for reproducible
    results."""
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    costs = []
    for technique in techniques:
        timings = []
        for _ in range(repeats):
            began = time.perf_counter()
            x = technique.sample((samples,), generator)
            for other in techniques:
                other.pdf(x)
            integrand(x)
            timings.append(time.perf_counter() - began)
        costs.append(sorted(timings)[len(timings) // 2] / samples)
    return costs


def allocation_report(problem: IntervalProblem, total: int, costs: Sequence[float] | Tensor | None = None,
                      minimum: int = 1) -> dict:
    """The comparison the 1-D lab reports (JSON-ready): the optimal-weight and He-Owen allocations for
    ``total`` samples per iteration, and at uniform fractions (continuous ``total / N`` each) V_opt, V_bal
    (Eq. 7) and V_mix; ``gain_optimal_over_uniform`` = V_opt x cost at uniform / at the optimum."""
    n_techniques = len(problem.techniques)
    uniform = torch.full((n_techniques,), total / n_techniques, dtype=torch.float64)
    args = (problem.f_values, problem.pdf_values, uniform, problem.quadrature_weights)
    optimal = optimal_counts(problem, total, costs, "optimal", minimum)
    balance = optimal_counts(problem, total, costs, "balance", minimum)
    at_balance = float(continuous_optimal_variance(problem.f_values, problem.pdf_values,
                                                   torch.tensor(balance.continuous_counts), problem.quadrature_weights))
    return {
        "total": int(total),
        "costs": optimal.costs,
        "uniform": {"counts": uniform.tolist(), "optimal_variance": float(continuous_optimal_variance(*args)),
                    "balance_variance": float(continuous_balance_variance(*args)),
                    "mixture_variance": float(mixture_variance(*args))},
        "optimal": optimal.as_dict(),
        "balance": balance.as_dict(),
        "optimal_variance_at_balance_optimum": at_balance,
        "optimal_objective_at_balance_optimum": float(allocation_objective(problem, torch.tensor(balance.fractions),
                                                                           costs, "optimal")),
        "gain_optimal_over_uniform": optimal.uniform_value / optimal.objective_value if optimal.objective_value > 0
        else None,
        "gain_balance_over_uniform": balance.uniform_value / balance.objective_value if balance.objective_value > 0
        else None,
    }
