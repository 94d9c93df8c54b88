"""Per-pixel sample allocation on scenes: a pilot pass, a rule, then the render (issue 13, item 2).

A rendering method with an ``allocation`` block (:class:`AllocationOptions`) is rendered in three steps
instead of one (:func:`render_allocated`, called by :meth:`mislab.experiments.runner.Experiment.render`
for such methods in every pass: equal samples, equal time, ladder):

1. **Pilot.** ``K0 = pilot_iterations`` iterations at the method's own counts ``n0`` (default one sample
   per technique) at every pixel. From them, for every candidate count vector ``n`` (``G`` of them), the
   optimal-weight variance of one iteration at counts ``n`` (Eq. 10-12, 16, with ``S_n = sum_k n_k p_k``)

       V_opt(n) = int (f - g_n)^2 / S_n = int f^2 / S_n - b(n) . alpha(n),   A(n) alpha(n) = b(n)

   is estimated by importance re-weighting: the pilot samples are the multi-sample balance-heuristic
   design of ``n0`` (Eq. 1 with w_i = n0_i p_i / S_n0), so ``sum over the pilot's samples of h(X) / S_n0(X)``
   is an unbiased estimate of ``int h`` per iteration (:func:`pilot_variances`), and with ``h = p_i p_k /
   S_n``, ``f p_i / S_n``, ``f^2 / S_n``:

       <A(n)>_ik = 1/K0 sum_X p_i p_k / (S_n S_n0),   <b(n)>_i = 1/K0 sum_X f p_i / (S_n S_n0),
       <c(n)>    = 1/K0 sum_X f^2 / (S_n S_n0),        <V_opt(n)> = <c(n)> - <b(n)> . <alpha(n)>

   (channels summed; ``max(0, .)``; per-light problems summed). At ``n = n0`` these are the Direct
   accumulators of Eq. 21-22 divided by K0. The estimate is consistent (tested against the exact
   :func:`mislab.allocation.continuous_optimal_variance`), biased low at small K0 (alpha fitted to the same
   samples) like every plug-in variance. ``rule: balance`` uses the balance heuristic's variance of Eq. 7
   instead, ``<c(n)> - sum_i n_i <b_i(n)>^2`` (for methods whose weights are not optimal).

2. **Rule.** Per pixel (or per square ``region`` of pixels: the pixels' estimates are summed) the candidate
   with the least ``<V(n)> x C(n)`` wins, ``C(n) = sum_i n_i c_i`` the cost of one iteration (``cost``:
   ``samples``, c = 1; ``measured``, seconds per sample of each technique timed on the first pilot chunk;
   or given numbers). ``V x C`` is the inverse efficiency, independent of the scale of n. Ties (e.g. a
   pixel whose pilot samples are all f = 0: every <V> is 0) keep ``n0``, the first candidate.

3. **Render.** The remaining budget ``R = (K - K0) C(n0)`` buys ``K_n = max(1, round(R / C(n)))``
   iterations at the chosen counts. Pixels with the same choice form one group, rendered by the
   ordinary runner path (one batch, its own generator seeds, independent of the pilot's), so the render
   is independent of the choice given the pilot: its estimate is conditionally unbiased whenever the
   weighting is (balance, power, control variates; Direct keeps its O(1/K) bias). ``reuse_pilot``
   (default): the pixel value is ``(K0 / K) <F>_pilot + (1 - K0 / K) <F>_render``, fixed weights (the cost
   shares), so the combination stays unbiased; otherwise the pilot's samples are discarded. Either way
   the method's ``time_s`` includes the pilot, the rule and every group.

Candidates have ``n_i >= 1`` (documented choice): a technique drawn 0 times is unbiased only where its pdf
support lies inside that of the drawn ones (Eq. 16 adds ``sum alpha_k`` = the integral of g over the whole
domain), which Trained / NoMax light selection breaks. Default candidates: every primitive integer vector
with entries 1..``max_count`` (directions: (2, 2) is (1, 1)), ``n0``'s direction first.

Degenerate input (tested): ``K = 1`` (the warm-up, a ladder of 1): the pilot is the whole render (K0 = 1,
no allocation); f = 0 everywhere at a pixel: every <V> is 0 and n0 is kept; a singular <A(n)> (one pilot
sample, a technique with pdf 0 at every pilot sample) is solved by :func:`mislab.estimators.solve.solve_alpha`
(pivots dropped: finite). Samples where ``S_n0 = 0`` (no technique can draw them; their f is 0 in a
consistent scene) add nothing.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from pydantic import Field, StrictBool, field_validator
from torch import Tensor

from mislab.estimators import numba_kernels
from mislab.experiments.combine import Combiner
from mislab.estimators.solve import default_rcond, solve_alpha
from mislab.registry import Options
from mislab.techniques.registry import seed_form

try:  # numba is a dependency (mislab.estimators.numba_kernels); without it the torch path runs
    import numba
except ImportError:  # pragma: no cover
    numba = None

if TYPE_CHECKING:  # pragma: no cover
    from mislab.experiments.runner import Experiment
    from mislab.experiments.schema import MethodConfig

__all__ = ["AllocationOptions", "candidate_counts", "pilot_variances", "PilotAccumulator", "choose_counts",
           "region_index", "Pilot", "pilot_pass", "render_allocated", "MAX_CANDIDATES"]

WARM_UP_PASS = "warm-up"
"""Name of the runner's untimed warm-up pass (:meth:`~mislab.experiments.runner.Experiment.warm_up`)."""

MAX_CANDIDATES = 256
"""At most this many candidate count vectors (more: list them explicitly)."""


class AllocationOptions(Options):
    """The ``allocation`` block of a rendering method (module docstring).

    pilot_iterations: K0 (iterations of the pilot at the method's counts); rule: ``optimal`` (V_opt of
    the optimal weights) or ``balance`` (Eq. 7); candidates: count vectors (each N integers >= 1), or null
    for all directions with entries 1..max_count; cost: ``samples`` | ``measured`` | [c_1..c_N] (cost of
    one sample of each technique, any unit); region: side in pixels of the square regions that share one
    choice (1: per pixel; ``image``: one choice for the whole image, from the summed estimates);
    reuse_pilot: combine the pilot's estimate with the render's (cost-share weights).
    """

    pilot_iterations: int = Field(4, ge=1)
    rule: Literal["optimal", "balance"] = "optimal"
    candidates: list[list[int]] | None = None
    max_count: int = Field(4, ge=1, le=16)
    cost: Literal["samples", "measured"] | list[float] = "samples"
    region: int | Literal["image"] = 1
    reuse_pilot: StrictBool = True

    @field_validator("region")
    @classmethod
    def _region(cls, region):
        if isinstance(region, int) and region < 1:
            raise ValueError(f"expected a tile side >= 1 (pixels) or 'image', got {region}")
        return region

    @field_validator("cost")
    @classmethod
    def _positive_costs(cls, cost):
        if isinstance(cost, list) and (not cost or any(not c > 0 for c in cost)):
            raise ValueError(f"per-technique costs must be positive numbers, got {cost}")
        return cost

    def problem(self, techniques: int, counts: list[int]) -> tuple[str, str] | None:
        """(option, message) when the options do not fit a method with ``techniques`` techniques, else None."""
        if isinstance(self.cost, list) and len(self.cost) != techniques:
            return "cost", f"{len(self.cost)} costs for {techniques} techniques (one per technique)"
        if self.candidates is not None:
            for index, candidate in enumerate(self.candidates):
                if len(candidate) != techniques:
                    return f"candidates[{index}]", f"{len(candidate)} counts for {techniques} techniques"
                if any(c < 1 for c in candidate):
                    return f"candidates[{index}]", f"counts must be integers >= 1 (see the module docs), got {candidate}"
        elif self.max_count ** techniques > 64 * MAX_CANDIDATES:
            return "max_count", (f"{self.max_count}^{techniques} count vectors are too many to search; "
                                 "list the candidates")
        if len(candidate_counts(self, counts)) > MAX_CANDIDATES:
            return "candidates", f"more than {MAX_CANDIDATES} candidate count vectors; list fewer"
        return None


def candidate_counts(options: AllocationOptions, pilot_counts: list[int]) -> list[list[int]]:
    """The candidate count vectors [G][N], the pilot's counts ``n0`` first (ties keep it), duplicates dropped."""
    if options.candidates is not None:
        listed = [list(c) for c in options.candidates]
    else:
        listed = [list(c) for c in itertools.product(range(1, options.max_count + 1), repeat=len(pilot_counts))
                  if math.gcd(*c) == 1]
    result = [list(pilot_counts)]
    for candidate in listed:
        if candidate not in result:
            result.append(candidate)
    return result


# ----------------------------------------------------------------------------------------------
# pilot statistics (Eq. 10-12, 16 at other counts, by re-weighting)
# ----------------------------------------------------------------------------------------------
def _pilot_sums(f: Tensor, pdf: Tensor, pilot_counts: Tensor, candidates: Tensor) -> Tensor:
    """Sums over the block's samples of ``(p_i p_j, p_i f_c, f_c^2) / (S_n S_n0)`` per candidate n:
    [*batch, G, N*N + N*C + C] float64 (torch path; f, pdf float64)."""
    pilot_mixture = pdf @ pilot_counts                                      # S_n0 [*b, k, M]
    mixtures = pdf @ candidates.T                                           # S_n  [*b, k, M, G]
    product = pilot_mixture.unsqueeze(-1) * mixtures
    weight = torch.where(product > 0, 1.0 / torch.where(product > 0, product, 1.0), 0.0)   # 1 / (S_n S_n0)
    # one batched matmul over the samples: features [*b, kM, F] (p_i p_j, p_i f_c, f_c^2) x weight [*b, kM, G]
    features = torch.cat([(pdf.unsqueeze(-1) * pdf.unsqueeze(-2)).flatten(-2),
                          (pdf.unsqueeze(-1) * f.unsqueeze(-2)).flatten(-2), f * f], dim=-1)
    batch = features.shape[:-3]
    sums = features.reshape(*batch, -1, features.shape[-1]).transpose(-1, -2) @ weight.reshape(
        *batch, -1, weight.shape[-1])                                       # [*b, F, G]
    return sums.transpose(-1, -2)


if numba is not None:
    @numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})
    def _pilot_sums_kernel(f, pdf, pilot_counts, candidates, out):          # pragma: no cover - compiled
        problems, samples, techniques = pdf.shape
        channels = f.shape[2]
        groups = candidates.shape[0]
        features = out.shape[2]
        feature = np.zeros(features)
        weight = np.zeros(groups)
        for problem in range(problems):
            for sample in range(samples):
                pilot_mixture = 0.0
                for i in range(techniques):
                    pilot_mixture += pilot_counts[i] * pdf[problem, sample, i]
                if not pilot_mixture > 0.0:
                    continue
                any_weight = False
                for g in range(groups):                                   # 1 / (S_n S_n0) per candidate
                    mixture = 0.0
                    for i in range(techniques):
                        mixture += candidates[g, i] * pdf[problem, sample, i]
                    product = mixture * pilot_mixture
                    weight[g] = 1.0 / product if product > 0.0 else 0.0
                    any_weight = any_weight or product > 0.0
                if not any_weight:
                    continue
                column = 0                                                # (p_i p_j, p_i f_c, f_c^2)
                for i in range(techniques):
                    for j in range(techniques):
                        feature[column] = pdf[problem, sample, i] * pdf[problem, sample, j]
                        column += 1
                for i in range(techniques):
                    for c in range(channels):
                        feature[column] = pdf[problem, sample, i] * f[problem, sample, c]
                        column += 1
                for c in range(channels):
                    feature[column] = f[problem, sample, c] * f[problem, sample, c]
                    column += 1
                for g in range(groups):
                    w = weight[g]
                    for column in range(features):
                        out[problem, g, column] += w * feature[column]


if numba is not None:
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def _variances_kernel(sums, techniques, channels, candidates, iterations, optimal, rcond, out):  # pragma: no cover
        """<V(n)> per problem and candidate from the sums (Eq. 16 with a pivot-dropping LDL^T solve of
        Eq. 12, as :func:`mislab.estimators.solve.solve_alpha` does; or Eq. 7 for the balance rule)."""
        problems, groups, _ = sums.shape
        split = techniques * techniques
        matrix = np.zeros((techniques, techniques))
        alpha = np.zeros((techniques, channels))
        pivots = np.zeros(techniques)
        for problem in range(problems):
            for g in range(groups):
                variance = 0.0
                for c in range(channels):
                    variance += sums[problem, g, split + techniques * channels + c]
                if optimal:
                    largest = 0.0
                    for i in range(techniques):
                        for j in range(techniques):
                            matrix[i, j] = sums[problem, g, i * techniques + j]
                        largest = max(largest, abs(matrix[i, i]))
                        for c in range(channels):
                            alpha[i, c] = sums[problem, g, split + i * channels + c]
                    # LDL^T elimination; a pivot below rcond x the largest diagonal entry is dropped (alpha_i = 0)
                    for k in range(techniques):
                        pivot = matrix[k, k]
                        if not pivot > rcond * largest:
                            pivots[k] = 0.0
                            continue
                        pivots[k] = pivot
                        for i in range(k + 1, techniques):
                            factor = matrix[i, k] / pivot
                            for j in range(k + 1, techniques):
                                matrix[i, j] -= factor * matrix[k, j]
                            for c in range(channels):
                                alpha[i, c] -= factor * alpha[k, c]
                            matrix[i, k] = factor
                    for k in range(techniques - 1, -1, -1):      # back substitution (L^T)
                        for c in range(channels):
                            if pivots[k] == 0.0:
                                alpha[k, c] = 0.0
                                continue
                            value = alpha[k, c] / pivots[k]
                            for i in range(k + 1, techniques):
                                value -= matrix[i, k] * alpha[i, c]
                            alpha[k, c] = value
                    for i in range(techniques):
                        for c in range(channels):
                            variance -= sums[problem, g, split + i * channels + c] * alpha[i, c]
                else:
                    for i in range(techniques):
                        for c in range(channels):
                            value = sums[problem, g, split + i * channels + c]
                            variance -= candidates[g, i] * value * value / iterations
                variance /= iterations
                out[problem, g] = variance if variance > 0.0 else 0.0


def _pilot_sums_compiled(f: Tensor, pdf: Tensor, pilot_counts: Tensor, candidates: Tensor,
                         into: Tensor | None = None) -> Tensor:
    """The sums of :func:`_pilot_sums` by one fused pass per problem (numba; float64 accumulation), added
    to ``into`` ([*batch, G, F] float64, contiguous) in place when given."""
    batch, channels, techniques = f.shape[:-3], f.shape[-1], pdf.shape[-1]
    flat_f = f.detach().reshape(-1, f.shape[-3] * f.shape[-2], channels).contiguous().numpy()
    flat_pdf = pdf.detach().reshape(-1, pdf.shape[-3] * pdf.shape[-2], techniques).to(f.dtype).contiguous().numpy()
    features = techniques * techniques + techniques * channels + channels
    if into is None:
        into = torch.zeros(*batch, candidates.shape[0], features, dtype=torch.float64)
    _pilot_sums_kernel(flat_f, flat_pdf, pilot_counts.numpy(), candidates.contiguous().numpy(),
                       into.view(-1, candidates.shape[0], features).numpy())
    return into


class PilotAccumulator:
    """Streams pilot blocks into the re-weighted <A(n)>, <b(n)>, <c(n)> of every candidate n.

    pilot_counts: n0 [N] (the counts the pilot drew with); candidates: [G, N] count vectors. Blocks:
    f [*batch, k, M, C], pdf [*batch, k, M, N] (M = sum n0, all pdfs in one measure). Memory:
    O(batch x G x N x (N + C)), independent of the number of blocks; sums in float64.
    """

    def __init__(self, pilot_counts, candidates):
        self.pilot_counts = torch.as_tensor(pilot_counts, dtype=torch.float64)
        self.candidates = torch.as_tensor(candidates, dtype=torch.float64)
        if self.candidates.dim() != 2 or self.candidates.shape[1] != self.pilot_counts.numel():
            raise ValueError(f"candidates: expected [G, {self.pilot_counts.numel()}] count vectors, got shape "
                             f"{tuple(self.candidates.shape)}")
        if bool((self.candidates <= 0).any()) or bool((self.pilot_counts <= 0).any()):
            raise ValueError("candidates, pilot_counts: every count must be >= 1 (see mislab.experiments.allocation)")
        self.iterations = 0
        self.sums: Tensor | None = None      # [*batch, G, N*N + N*C + C], x K0

    def update(self, f: Tensor, pdf: Tensor) -> None:
        """Add one block: f [*batch, k, M, C], pdf [*batch, k, M, N]."""
        if pdf.shape[-1] != self.pilot_counts.numel() or f.shape[:-1] != pdf.shape[:-1]:
            raise ValueError(f"f, pdf: shapes {tuple(f.shape)}, {tuple(pdf.shape)} do not match "
                             f"[*batch, k, M, C] and [*batch, k, M, {self.pilot_counts.numel()}]")
        techniques, channels = pdf.shape[-1], f.shape[-1]
        if numba is not None and numba_kernels.usable(f, pdf):
            self.sums = _pilot_sums_compiled(f, pdf, self.pilot_counts, self.candidates, into=self.sums)  # [*b, G, F]
        else:
            sums = _pilot_sums(f.double(), pdf.double(), self.pilot_counts, self.candidates)
            self.sums = sums if self.sums is None else self.sums + sums
        self.shape = techniques, channels
        self.iterations += f.shape[-3]

    def result(self, rule: str = "optimal") -> Tensor:
        """<V(n)> [*batch, G] (one iteration at counts n; channels summed; >= 0, finite)."""
        if self.sums is None:
            raise ValueError("PilotAccumulator.result: no samples were added")
        techniques, channels = self.shape
        if rule not in ("optimal", "balance"):
            raise ValueError(f"rule: expected 'optimal' or 'balance', got {rule!r}")
        if numba is not None and numba_kernels.usable(self.sums):
            sums = self.sums.reshape(-1, *self.sums.shape[-2:]).contiguous()
            out = torch.empty(sums.shape[:2], dtype=torch.float64)
            _variances_kernel(sums.numpy(), techniques, channels, self.candidates.contiguous().numpy(),
                              float(self.iterations), rule == "optimal", default_rcond(torch.float64), out.numpy())
            variance = out.reshape(self.sums.shape[:-1])
            return torch.where(torch.isfinite(variance), variance, torch.full_like(variance, math.inf))
        sums, split = self.sums, techniques * techniques
        matrix = sums[..., :split].reshape(*sums.shape[:-1], techniques, techniques)           # Eq. 10 at n, x K0
        vector = sums[..., split:split + techniques * channels].reshape(*sums.shape[:-1], techniques, channels)
        square = sums[..., split + techniques * channels:]                    # int f^2 / S_n, x K0 (alpha: scale-free)
        if rule == "optimal":
            alpha = solve_alpha(matrix.contiguous(), vector.contiguous())        # Eq. 12 per candidate, [*b, G, N, C]
            variance = square - (vector * alpha).sum(-2)                         # int f^2/S - b.alpha (Eq. 16)
        elif rule == "balance":
            variance = square - (self.candidates[:, :, None] * vector ** 2).sum(-2) / self.iterations   # Eq. 7
        else:
            raise ValueError(f"rule: expected 'optimal' or 'balance', got {rule!r}")
        variance = variance / self.iterations
        variance = variance.sum(-1).clamp_min(0.0)
        return torch.where(torch.isfinite(variance), variance, torch.full_like(variance, math.inf))


def pilot_variances(f: Tensor, pdf: Tensor, pilot_counts, candidates, rule: str = "optimal") -> Tensor:
    """Estimated one-iteration variance <V(n)> [*batch, G] of each candidate count vector from pilot samples.

    f [*batch, K0, M, C] and pdf [*batch, K0, M, N] drawn with counts ``pilot_counts`` n0 [N] (M = sum n0);
    candidates [G, N] (integers >= 1). ``rule``: ``optimal`` (V_opt of Eq. 16 at the re-weighted alpha) or
    ``balance`` (Eq. 7). Units of f^2 (x measure^2). See the module docstring for the estimator.
    """
    accumulator = PilotAccumulator(pilot_counts, candidates)
    accumulator.update(f, pdf)
    return accumulator.result(rule)


def region_index(pixel_index: Tensor, width: int, region: int) -> Tensor:
    """[P] region id of every pixel (flat index into H x W): square tiles of ``region`` x ``region`` pixels."""
    if region < 1:
        raise ValueError(f"region: expected a positive tile side, got {region}")
    rows, columns = pixel_index // width, pixel_index % width
    tiles_per_row = -(-width // region)
    return (rows // region) * tiles_per_row + columns // region


def choose_counts(variances: Tensor, costs: Tensor, regions: Tensor | None = None) -> Tensor:
    """Index [P] of the candidate with the least <V(n)> x C(n) per pixel (or per region, summing <V>).

    variances [P, G] (:func:`pilot_variances`); costs [G] (C(n) of each candidate, > 0); regions [P] long
    region ids or None (per pixel). Ties and rows without a finite value pick candidate 0 (n0).
    """
    if variances.dim() != 2 or costs.shape != variances.shape[-1:]:
        raise ValueError(f"variances, costs: expected [P, G] and [G], got {tuple(variances.shape)}, {tuple(costs.shape)}")
    if not bool((costs > 0).all()):
        raise ValueError(f"costs: every candidate's cost must be positive, got {costs.tolist()}")
    pooled = variances.double()
    if regions is not None:
        _, inverse = torch.unique(regions, return_inverse=True)
        sums = torch.zeros(int(inverse.max()) + 1 if inverse.numel() else 0, pooled.shape[1], dtype=torch.float64)
        sums.index_add_(0, inverse, torch.where(torch.isfinite(pooled), pooled, 0.0))
        pooled = sums[inverse]
    objective = pooled * costs.double()
    objective = torch.where(torch.isfinite(objective), objective, torch.full_like(objective, math.inf))
    choice = objective.argmin(-1)                    # first minimum: ties keep candidate 0
    return torch.where(torch.isfinite(objective.amin(-1)), choice, torch.zeros_like(choice))


# ----------------------------------------------------------------------------------------------
# the render
# ----------------------------------------------------------------------------------------------
@dataclass
class Pilot:
    """What :func:`pilot_pass` measured: variances [P, G] (<V(n)> per shading point and candidate, per-light
    problems summed), estimate [P, 3] (the method's own estimate from the pilot samples, or None), time /
    sampling_time / estimator_time (wall, cpu) seconds, measured_costs [N] (seconds per sample, or None)."""

    variances: Tensor          # [P, G]
    estimate: Tensor | None    # [P, C] the method's pilot estimate (reuse_pilot)
    time: np.ndarray           # (wall, cpu)
    sampling_time: np.ndarray
    estimator_time: np.ndarray
    measured_costs: list[float] | None


def pilot_pass(experiment: "Experiment", method: "MethodConfig", options: AllocationOptions, candidates: list[list[int]],
           iterations: int, reuse: bool, seed_key: str) -> Pilot:
    """The pilot of ``method`` on the experiment's current view: ``iterations`` iterations at the method's
    counts, streamed in blocks per chunk of points (memory bounded per chunk), into :class:`PilotAccumulator`
    (rule ``options.rule``) and, with ``reuse``, the method's own combiner. ``seed_key`` names the pilot's
    generator streams (derived from the run seed, independent of every render's)."""
    config = experiment.config
    counts = list(method.counts)
    techniques = experiment.techniques(method.techniques)
    points = experiment.view.points
    per_light = config.per_light
    light_count = int(experiment.scene.lights.count) if per_light else 1
    chunk = max(1, config.chunk_pixels // light_count)
    variances = torch.zeros(points.count, len(candidates), dtype=torch.float64)
    estimate = torch.zeros(points.count, 3, dtype=torch.float64) if reuse else None
    sampling, estimating = np.zeros(2), np.zeros(2)
    measured = None
    for chunk_index, start in enumerate(range(0, points.count, chunk)):
        stop = min(start + chunk, points.count)
        chunk_points = points.index(slice(start, stop))
        generator = torch.Generator().manual_seed(experiment.derive_seed("allocation-pilot", seed_key, chunk_index))
        accumulator = PilotAccumulator(counts, candidates)
        combiner = Combiner(method.weighting, counts, iterations) if reuse else None
        multiple = combiner.batch_iterations if combiner is not None else 1
        block = max(multiple, config.iteration_block // multiple * multiple)
        remaining = iterations
        while remaining > 0:
            step = min(block, remaining)
            tick = experiment.clock()
            f, pdf = experiment.draw(chunk_points, techniques, counts, step, generator)
            sampling += experiment.clock() - tick
            tick = experiment.clock()
            accumulator.update(f, pdf)
            if combiner is not None:
                combiner.update(f, pdf)
            estimating += experiment.clock() - tick
            remaining -= step
            del f, pdf
        tick = experiment.clock()
        chunk_variances = accumulator.result(options.rule)
        variances[start:stop] = chunk_variances.sum(1) if per_light else chunk_variances
        if combiner is not None:
            value = combiner.result()
            estimate[start:stop] = (value.sum(1) if per_light else value).double()
        estimating += experiment.clock() - tick
        if options.cost == "measured" and chunk_index == 0:
            tick = experiment.clock()
            measured = []
            for technique in range(len(counts)):        # one technique alone: cost of its samples (+ all pdfs)
                alone = [0] * len(counts)
                alone[technique] = sum(counts)
                began = time.perf_counter()
                experiment.draw(chunk_points, techniques, alone, iterations, generator)
                measured.append((time.perf_counter() - began) / (chunk_points.count * iterations * sum(counts)
                                                                  * light_count))
            sampling += experiment.clock() - tick
    return Pilot(variances, estimate, sampling + estimating, sampling, estimating, measured)


def render_allocated(experiment: "Experiment", method: "MethodConfig", samples: int, pass_name: str) -> dict[str, Any]:
    """Render ``method`` (it has an ``allocation`` block) with the budget of ``samples`` iterations at its
    counts, on the experiment's current view: pilot, per-pixel rule, one render per chosen count vector.

    Returns the fields of a :class:`~mislab.experiments.runner.Rendered` (the runner builds it: this module
    uses only the experiment's public methods, no runner import) whose times include the pilot and every group
    and whose ``allocation`` dict says what was chosen (JSON-ready: candidates, pixels per candidate,
    iterations per candidate, costs, the pilot's time share, the mean samples per pixel).
    """
    options: AllocationOptions = method.allocation
    config = experiment.config
    view = experiment.view
    counts = list(method.counts)
    candidates = candidate_counts(options, counts)
    if pass_name == WARM_UP_PASS:   # untimed: every candidate's counts once, so no timed group pays first calls
        experiment.render([(method.model_copy(update={"counts": list(c), "allocation": None}), 1)
                           for c in candidates], pass_name, salt="|allocation")
    pilot_iterations = min(options.pilot_iterations, max(1, samples - 1))
    remaining = samples - pilot_iterations
    reuse = options.reuse_pilot or remaining == 0
    seed_key = json.dumps([method.label, [seed_form(spec) for spec in method.techniques], counts, samples, pass_name])
    pilot = pilot_pass(experiment, method, options, candidates, pilot_iterations, reuse, seed_key)
    if isinstance(options.cost, list):
        technique_costs = list(options.cost)
    elif options.cost == "measured":
        technique_costs = pilot.measured_costs
    else:
        technique_costs = [1.0] * len(counts)
    per_technique = torch.tensor(technique_costs, dtype=torch.float64)
    candidate_costs = torch.tensor(candidates, dtype=torch.float64) @ per_technique
    tick = experiment.clock()
    if options.region == "image":
        regions = torch.zeros(view.points.count, dtype=torch.long)
    else:
        regions = region_index(view.pixel_index, view.width, options.region) if options.region > 1 else None
    choice = choose_counts(pilot.variances, candidate_costs, regions) if remaining > 0 \
        else torch.zeros(view.points.count, dtype=torch.long)
    rule_time = experiment.clock() - tick
    pick = 0 if config.clock == "wall" else 1                       # the configured clock of time_s
    total_time = pilot.time + rule_time                              # (wall, cpu)
    sampling_time, estimator_time = float(pilot.sampling_time[pick]), float((pilot.estimator_time + rule_time)[pick])
    estimate = pilot.estimate.clone() if remaining == 0 else torch.zeros(view.points.count, 3, dtype=torch.float64)
    budget = remaining * float(candidate_costs[0])                   # cost units left after the pilot
    groups = []
    emitter = view.emitter.reshape(-1, 3)
    for index in (torch.unique(choice).tolist() if remaining > 0 else []):
        members = torch.nonzero(choice == index).squeeze(-1)
        group_iterations = max(1, int(round(budget / float(candidate_costs[index]))))
        group_method = method.model_copy(update={"counts": list(candidates[index]), "allocation": None})
        with experiment.points_subset(members):
            rendered = experiment.render([(group_method, group_iterations)], pass_name, salt="|allocation")
        run = rendered[(method.label, group_iterations)]
        if run.skipped:
            return dict(label=method.label, samples_per_technique=samples, image=np.full((1,), np.nan),
                        time_s=math.nan, sampling_time_s=math.nan, estimator_time_s=math.nan,
                        skipped=f"counts {candidates[index]}: {run.skipped}")
        pixels = view.pixel_index[members]
        estimate[members] = torch.as_tensor(run.image.reshape(-1, 3))[pixels] - emitter[pixels]
        total_time += np.array([run.wall_time_s, run.cpu_time_s])
        sampling_time += run.sampling_time_s
        estimator_time += run.estimator_time_s
        groups.append({"counts": list(candidates[index]), "pixels": int(members.numel()),
                       "iterations": group_iterations})
    if remaining > 0 and options.reuse_pilot:
        share = pilot_iterations / samples                               # the pilot's (fixed) cost share
        estimate = share * pilot.estimate + (1.0 - share) * estimate
    image = torch.zeros(view.height * view.width, 3, dtype=torch.float64)
    image[view.pixel_index] = estimate
    image = (image.reshape(view.height, view.width, 3) + view.emitter).numpy()
    spent = sum(g["pixels"] * g["iterations"] * sum(g["counts"]) for g in groups)
    info = {
        "rule": options.rule, "pilot_iterations": pilot_iterations, "pilot_counts": counts,
        "reuse_pilot": bool(options.reuse_pilot), "region": options.region,
        "cost": options.cost if isinstance(options.cost, str) else "given", "technique_costs": technique_costs,
        "candidates": candidates, "groups": groups,
        "pilot_time_share": float(pilot.time[pick] / total_time[pick]) if total_time[pick] > 0 else None,
        "mean_samples_per_pixel": (pilot_iterations * sum(counts) + spent / max(1, view.points.count)) * (
            int(experiment.scene.lights.count) if config.per_light else 1),
    }
    return dict(label=method.label, samples_per_technique=samples, image=image, time_s=float(total_time[pick]),
                sampling_time_s=sampling_time, estimator_time_s=estimator_time, wall_time_s=float(total_time[0]),
                cpu_time_s=float(total_time[1]), allocation=info)

