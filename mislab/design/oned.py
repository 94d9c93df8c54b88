"""1-D parametric techniques and a family of 1-D integration problems for technique design.

The learnable technique is a ``torch.nn.Module`` whose pdf is differentiable in its parameters
and whose sampler is exact (inverse CDF of :class:`mislab.techniques.oned.TruncatedNormal`, not
differentiable). Densities are in the Lebesgue measure on the line (1/length), like every
technique of :mod:`mislab.techniques.oned`.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

from mislab.techniques.oned import Mixture, TruncatedNormal

__all__ = ["LearnedTruncatedNormalMixture", "BumpIntegrands"]


class LearnedTruncatedNormalMixture(nn.Module):
    """Mixture of C truncated normals on ``[low, high]`` with learnable means, widths and weights.

    Parameters (unconstrained): ``raw_loc`` [C] (loc = low + (high-low) sigmoid(raw_loc)),
    ``log_scale`` [C] (scale = min_scale + exp(log_scale), so a component never collapses),
    ``logits`` [C] (weights = softmax(logits)).
    """

    def __init__(self, loc: Sequence[float], scale: Sequence[float], weights: Sequence[float] | None = None,
                 low: float = 0.0, high: float = 1.0, min_scale: float = 1e-3, dtype: torch.dtype = torch.float64):
        super().__init__()
        if not high > low:
            raise ValueError(f"high: must be greater than low, got low={low}, high={high}")
        loc_t = torch.as_tensor(list(loc), dtype=dtype)
        scale_t = torch.as_tensor(list(scale), dtype=dtype)
        if loc_t.dim() != 1 or loc_t.numel() == 0 or scale_t.shape != loc_t.shape:
            raise ValueError(f"loc/scale: expected equal-length non-empty lists, got {list(loc)} and {list(scale)}")
        if not bool(((loc_t > low) & (loc_t < high)).all()):
            raise ValueError(f"loc: every mean must lie strictly inside ({low}, {high}), got {list(loc)}")
        if not bool((scale_t > min_scale).all()):
            raise ValueError(f"scale: every width must exceed min_scale={min_scale}, got {list(scale)}")
        weights_t = torch.ones_like(loc_t) if weights is None else torch.as_tensor(list(weights), dtype=dtype)
        if weights_t.shape != loc_t.shape or not bool((weights_t > 0).all()):
            raise ValueError(f"weights: expected {loc_t.numel()} positive weights, got {weights}")
        self.low, self.high, self.min_scale = float(low), float(high), float(min_scale)
        fraction = (loc_t - low) / (high - low)
        self.raw_loc = nn.Parameter(torch.log(fraction / (1 - fraction)))
        self.log_scale = nn.Parameter(torch.log(scale_t - min_scale))
        self.logits = nn.Parameter(torch.log(weights_t / weights_t.sum()))

    @property
    def loc(self) -> Tensor:
        """[C] component means."""
        return self.low + (self.high - self.low) * torch.sigmoid(self.raw_loc)

    @property
    def scale(self) -> Tensor:
        """[C] component widths."""
        return self.min_scale + torch.exp(self.log_scale)

    @property
    def weights(self) -> Tensor:
        """[C] mixture weights (sum to one)."""
        return torch.softmax(self.logits, dim=0)

    def components(self) -> TruncatedNormal:
        return TruncatedNormal(self.loc, self.scale, self.low, self.high)

    def pdf(self, x: Tensor) -> Tensor:
        """Density (1/length) at ``x`` [...] -> [...]; differentiable in the parameters; 0 off [low, high]."""
        per_component = self.components().pdf(x.unsqueeze(-1))                   # [..., C]
        return (per_component * self.weights).sum(-1)

    def forward(self, x: Tensor) -> Tensor:
        return self.pdf(x)

    @torch.no_grad()
    def sample(self, count: int, generator: torch.Generator | None = None) -> Tensor:
        """[count] exact samples: pick a component by its weight, then invert its CDF."""
        if count < 0:
            raise ValueError(f"count: expected >= 0, got {count}")
        choice = torch.multinomial(self.weights, count, replacement=True, generator=generator)  # [count]
        draws = self.components().sample((count,), generator)                                   # [count, C]
        return draws.gather(-1, choice.unsqueeze(-1)).squeeze(-1)

    def to_technique(self):
        """Detached copy as a :class:`mislab.techniques.oned.Mixture` of truncated normals (for the
        exact theory :class:`mislab.theory.IntervalProblem` and fresh evaluation samples)."""
        with torch.no_grad():
            parts = [TruncatedNormal(float(m), float(s), self.low, self.high, dtype=self.raw_loc.dtype)
                     for m, s in zip(self.loc.tolist(), self.scale.tolist())]
            return Mixture(parts, self.weights.detach().clone(), dtype=self.raw_loc.dtype)

    def describe(self) -> dict:
        """Plain-number summary for JSON."""
        return {"loc": self.loc.tolist(), "scale": self.scale.tolist(), "weights": self.weights.tolist(),
                "low": self.low, "high": self.high}


class BumpIntegrands:
    """P integrands on ``[low, high]``: ``f_j(x) = offset + sum_b heights[j,b] exp(-(x - centres[j,b])^2 / (2 widths[b]^2))``.

    centres, heights: [P, B]; widths: [B] (positive). A 1-D analogue of many pixels whose integrands
    differ (e.g. the same two bumps with one of them switched off = "occluded" in some problems).
    :meth:`sweep` builds one bump moving across the interval. ``__call__(x)``: x [S] or [P, S] -> [P, S].
    """

    def __init__(self, centres, heights, widths, offset: float = 0.1, low: float = 0.0, high: float = 1.0,
                 dtype: torch.dtype = torch.float64):
        self.centres = torch.as_tensor(centres, dtype=dtype)
        self.heights = torch.as_tensor(heights, dtype=dtype)
        self.widths = torch.as_tensor(widths, dtype=dtype).reshape(-1)
        if self.centres.dim() != 2 or self.centres.shape[0] < 1:
            raise ValueError(f"centres: expected [P, B] with P >= 1, got shape {tuple(self.centres.shape)}")
        if self.heights.shape != self.centres.shape:
            raise ValueError(f"heights: expected shape {tuple(self.centres.shape)}, got {tuple(self.heights.shape)}")
        if self.widths.numel() != self.centres.shape[1] or not bool((self.widths > 0).all()):
            raise ValueError(f"widths: expected {self.centres.shape[1]} positive widths, got {widths}")
        if not bool((self.heights >= 0).all()) or offset < 0:
            raise ValueError("heights/offset: must be non-negative")
        if not high > low:
            raise ValueError(f"high: must be greater than low, got low={low}, high={high}")
        self.offset, self.low, self.high, self.dtype = float(offset), float(low), float(high), dtype

    @classmethod
    def sweep(cls, count: int, centre_low: float, centre_high: float, width: float, height: float = 1.0,
              offset: float = 0.1, low: float = 0.0, high: float = 1.0, dtype: torch.dtype = torch.float64):
        """``count`` integrands with one bump at centres evenly spaced in [centre_low, centre_high]."""
        if count < 1:
            raise ValueError(f"count: expected >= 1, got {count}")
        centres = torch.linspace(centre_low, centre_high, count, dtype=dtype).unsqueeze(-1)
        return cls(centres, torch.full_like(centres, height), [width], offset, low, high, dtype)

    @property
    def count(self) -> int:
        return self.centres.shape[0]

    def __call__(self, x: Tensor) -> Tensor:
        x = torch.as_tensor(x, dtype=self.dtype)
        if x.dim() == 1:
            x = x.unsqueeze(0)
        z = (x.unsqueeze(-1) - self.centres.unsqueeze(-2)) / self.widths               # [P, S, B]
        value = self.offset + (self.heights.unsqueeze(-2) * torch.exp(-0.5 * z * z)).sum(-1)
        inside = (x >= self.low) & (x <= self.high)
        return torch.where(inside, value, torch.zeros((), dtype=self.dtype))

    def breakpoints(self) -> Tensor:
        """Points where the integrands change fast (for quadrature panels)."""
        offsets = torch.tensor([-4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0], dtype=torch.float64)
        marks = (self.centres.double().unsqueeze(-1) + offsets * self.widths.double().unsqueeze(-1)).reshape(-1)
        marks = marks[(marks > self.low) & (marks < self.high)]
        return torch.unique(torch.cat([torch.tensor([self.low, self.high], dtype=torch.float64), marks]))

    def integral(self) -> Tensor:
        """[P] closed-form integrals over [low, high]."""
        scale = self.widths * math.sqrt(2.0)
        erf_part = torch.erf((self.high - self.centres) / scale) - torch.erf((self.low - self.centres) / scale)
        bumps = (self.heights * self.widths * math.sqrt(math.pi / 2) * erf_part).sum(-1)
        return self.offset * (self.high - self.low) + bumps
