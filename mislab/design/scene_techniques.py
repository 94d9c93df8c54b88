"""Parametric direct-illumination techniques for design (Sec. 8.3 generalized), in SOLID ANGLE.

Both families plug into :mod:`mislab.techniques` unchanged, so sampling, pdfs and the integrand
assembly are the techniques' own code; only the parameters are new:

* :class:`LearnedGridSelection` -- a light selection with a free probability table per grid cell
  and light, ``P(l | cell) = softmax_l(logits[cell, l])``. Initialised at *Uniform* (logits 0) or
  at *Trained* (logits = log Trained table); ``logits - log(Trained)`` are the learned log-factors
  on top of Trained. Used inside :class:`~mislab.techniques.light_selection.LightTechnique`, whose
  pdf ``sum_l P_eff(l|x) p_l(w)`` is then differentiable in the logits. *NoMax* is the special
  table "Trained with the strongest light at 0".
* :class:`LearnedPlaneSampler` -- plane-projection light-point sampling
  (:class:`~mislab.techniques.light_points.ParallelSampler` with another plane normal). The plane
  normal is a rotation from the light-facing normal ``m0 = -n_light`` towards the shading normal
  ``n`` along their great circle: ``m(t) = cos(t theta) m0 + sin(t theta) u`` with
  ``theta = angle(m0, n)``, ``u`` the unit tangent from m0 towards n. ``t = 0`` is *Uniform area*
  (projection onto a plane parallel to the light is a uniform rescaling of the light), ``t = 1`` is
  *Parallel*; ``t`` is learnable, one global value or one per grid region (past the paper).
  ``p(w) = 1 / (A_proj(m) (m . w)^3)`` is differentiable in ``t`` through ``m``.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

from mislab.techniques.geometry import QuadLights, ShadingPoints, safe_normalize
from mislab.techniques.light_points import ParallelSampler
from mislab.techniques.light_selection import GridLightSelection, LightSelection

__all__ = ["LearnedGridSelection", "LearnedPlaneSampler", "effective_selection", "slerp_towards"]


def effective_selection(probabilities: Tensor, can_sample: Tensor) -> Tensor:
    """Selection restricted to samplable lights, renormalised (as LightTechnique does): [P, L] -> [P, L].

    probabilities: [P, L] (differentiable); can_sample: [P, L] bool. Rows with no samplable light are 0.
    """
    masked = probabilities * can_sample.to(probabilities.dtype)
    total = masked.sum(-1, keepdim=True)
    safe_total = torch.where(total > 0, total, torch.ones_like(total))
    return torch.where(total > 0, masked / safe_total, torch.zeros_like(masked))


class LearnedGridSelection(nn.Module, LightSelection):
    """Free per-cell light selection on the grid of ``base`` (a Trained :class:`GridLightSelection`).

    base: the Trained selection whose grid (bounds, resolution, cell lookup) and table [cells, L]
    are reused; init: "uniform" (logits 0) or "trained" (logits log(max(table, tiny))).
    ``probabilities(points) -> [P, L]``; ``table -> [cells, L]`` (softmax of the logits).
    """

    def __init__(self, base: GridLightSelection, init: str = "uniform", name: str = "learned"):
        nn.Module.__init__(self)
        if not isinstance(base, GridLightSelection):
            raise ValueError(f"base: expected a GridLightSelection (Trained), got {type(base).__name__}")
        if init not in ("uniform", "trained"):
            raise ValueError(f"init: expected 'uniform' or 'trained', got {init!r}")
        self.base = base
        self.light_count = base.light_count
        self.name = name
        table = base.table.double()
        if init == "uniform":
            logits = torch.zeros_like(table)
        else:
            logits = torch.log(table.clamp_min(torch.finfo(torch.float64).tiny))
        self.logits = nn.Parameter(logits)

    @property
    def table(self) -> Tensor:
        """[cells, L] selection probability of every light in every cell (rows sum to 1)."""
        return torch.softmax(self.logits, dim=-1)

    def cell_index(self, positions: Tensor) -> Tensor:
        """[P] long cell of world positions [P, 3] (the Trained grid's lookup)."""
        return self.base.cell_index(positions)

    def probabilities(self, points: ShadingPoints) -> Tensor:
        """[P, L] the learned row of each point's cell (differentiable in the logits)."""
        return self.table.to(points.position.dtype)[self.cell_index(points.position)]

    def log_factors(self) -> Tensor:
        """[cells, L] log(learned / Trained): the learned reweighting on top of Trained."""
        base = self.base.table.double().clamp_min(torch.finfo(torch.float64).tiny)
        return torch.log(self.table.clamp_min(torch.finfo(torch.float64).tiny)) - torch.log(base)


def slerp_towards(start: Tensor, target: Tensor, fraction: Tensor) -> Tensor:
    """Unit vectors a fraction of the way from unit ``start`` to unit ``target`` along the great circle.

    start, target: [..., 3] unit; fraction: [...] (any real; 0 -> start, 1 -> target, beyond 1
    keeps rotating). Where start and target are (anti)parallel the rotation axis is undefined and
    ``start`` is returned for fraction 0..1 in the parallel case (angle 0); in the antiparallel
    case a fixed tangent is used. Differentiable in ``fraction``.
    """
    cosine = (start * target).sum(-1).clamp(-1.0, 1.0)
    tangent_raw = target - cosine.unsqueeze(-1) * start
    fallback_axis = torch.where(start[..., :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0], dtype=start.dtype),
                                torch.tensor([0.0, 1.0, 0.0], dtype=start.dtype))
    fallback = safe_normalize(fallback_axis - (fallback_axis * start).sum(-1, keepdim=True) * start, start)
    tangent = safe_normalize(tangent_raw, fallback)
    angle = torch.atan2(tangent_raw.norm(dim=-1), cosine)                       # theta in [0, pi]
    turn = (fraction * angle).unsqueeze(-1)
    return torch.cos(turn) * start + torch.sin(turn) * tangent


class LearnedPlaneSampler(nn.Module, ParallelSampler):
    """Plane-projection light-point sampler with a learned plane orientation (module docstring).

    lights: the scene's QuadLights; reference_light: the light whose facing normal is ``m0``
    (default: the most powerful one); regions: None for one global fraction ``t``, or a
    :class:`GridLightSelection`-style grid (anything with ``cell_index(positions) -> [P]`` and
    ``cell_count``) for one ``t`` per cell; initial_fraction: starting ``t`` (0 = Uniform area,
    1 = Parallel, 0.5 = halfway). ``plane_normal(points) -> [P, 3]``.
    """

    def __init__(self, lights: QuadLights, initial_fraction: float = 0.0, regions=None,
                 reference_light: int | None = None, clip_epsilon: float = 1e-3, name: str = "learned-plane"):
        nn.Module.__init__(self)
        ParallelSampler.__init__(self, lights, clip_epsilon)
        if not math.isfinite(initial_fraction):
            raise ValueError(f"initial_fraction: must be finite, got {initial_fraction}")
        if reference_light is None:
            reference_light = int(torch.argmax(lights.power))
        if not 0 <= reference_light < lights.count:
            raise ValueError(f"reference_light: must lie in [0, {lights.count}), got {reference_light}")
        self.reference_light = int(reference_light)
        self.regions = regions
        count = 1 if regions is None else int(regions.cell_count)
        self.fraction = nn.Parameter(torch.full((count,), float(initial_fraction), dtype=torch.float64))
        self.name = name

    def point_fraction(self, points: ShadingPoints) -> Tensor:
        """[P] the learned fraction t at each point (its region's, or the global one)."""
        if self.regions is None:
            return self.fraction.expand(points.count)
        return self.fraction[self.regions.cell_index(points.position)]

    def light_facing_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] m0 = -n of the reference light (the plane parallel to the light, facing x)."""
        normal = self._lights_for(points).normal[self.reference_light]
        return (-normal).expand(points.count, 3)

    def plane_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] unit plane normal m(t) between the light-facing normal (t=0) and the shading normal (t=1)."""
        fraction = self.point_fraction(points).to(points.position.dtype)
        return slerp_towards(self.light_facing_normal(points), points.normal, fraction)

    def angle_to_shading_normal(self, points: ShadingPoints) -> Tensor:
        """[P] angle (radians) between the learned plane normal and the shading normal."""
        cosine = (self.plane_normal(points) * points.normal).sum(-1).clamp(-1.0, 1.0)
        return torch.arccos(cosine)
