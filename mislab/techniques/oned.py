"""One-dimensional sampling techniques for the 1-D lab and the exact theory (paper Sec. 4, 7.4).

Each technique is a small object in the style of ``torch.distributions``: it draws exact
samples by inverting its CDF and evaluates its probability density. All densities are in
the **Lebesgue measure on the real line** (1/length), so pdfs of different techniques can be
mixed freely in MIS (the one-measure rule).

Common interface (``Technique1D``)
----------------------------------
- ``batch_shape``: the broadcast shape of the parameters (``()`` for a single technique).
- ``sample(sample_shape=(), generator=None) -> [*sample_shape, *batch_shape]`` exact samples
  (inverse CDF of ``torch.rand`` uniforms drawn from ``generator``).
- ``pdf(x) -> [*broadcast(x.shape, batch_shape)]`` density (1/length); 0 outside the support.
- ``cdf(x)`` cumulative distribution, same shapes as ``pdf``.
- ``support -> (low, high)`` tensors of ``batch_shape``: the interval holding all mass.
- ``breakpoints() -> [B]`` float64, sorted: points where the pdf is discontinuous or kinked
  or changes scale (ends of the support, histogram edges, a normal's centre +- a few sigma).
  The exact theory (:mod:`mislab.theory`) puts quadrature panel boundaries there.

Parameters may be Python numbers or tensors (broadcast against each other). ``dtype`` is
inferred from tensor parameters, else ``torch.get_default_dtype()``; float32 and float64 work.
Invalid parameters raise ``ValueError`` naming the argument.

Specs (``TECHNIQUES_1D``, :mod:`mislab.techniques.registry`; entries at the end of this module):
``{type: uniform, low: 0, high: 1}``, ``{type: truncated_normal, loc: 0.5, scale: 0.1}``,
``{type: piecewise_constant, edges: [...], values: [...]}``, ``{type: linear_ramp, start: 0, end: 1}``,
``{type: mixture, components: [spec, ...], weights: [...]}``; :func:`make_technique` builds one.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import re

import torch
from pydantic import Field, ValidationError, model_validator
from torch import Tensor

from mislab.config import ConfigError, validation_error
from mislab.techniques.registry import TECHNIQUES_1D, Technique1DEntry, TechniqueOptions

__all__ = [
    "Technique1D",
    "Uniform",
    "TruncatedNormal",
    "PiecewiseConstant",
    "LinearRamp",
    "Mixture",
    "make_technique",
]


def _resolve_dtype(values: Sequence[object], dtype: torch.dtype | None) -> torch.dtype:
    if dtype is not None:
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        return dtype
    for value in values:
        if isinstance(value, Tensor) and value.is_floating_point():
            return value.dtype
    return torch.get_default_dtype()


def _parameter(name: str, value: object, dtype: torch.dtype) -> Tensor:
    """A finite float tensor from ``value``; ValueError naming ``name`` otherwise."""
    try:
        tensor = torch.as_tensor(value, dtype=dtype)
    except (TypeError, ValueError, RuntimeError) as error:
        raise ValueError(f"{name}: expected a number or a tensor, got {value!r}") from error
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return tensor


class Technique1D:
    """Base class: a probability density on an interval of the real line (see module doc)."""

    dtype: torch.dtype
    batch_shape: torch.Size

    # -- to implement -------------------------------------------------------------------
    def _pdf(self, x: Tensor) -> Tensor:  # x already broadcast to [*S, *batch_shape]
        raise NotImplementedError

    def _cdf(self, x: Tensor) -> Tensor:
        raise NotImplementedError

    def _icdf(self, u: Tensor) -> Tensor:  # u in [0, 1), shape [*S, *batch_shape]
        raise NotImplementedError

    @property
    def support(self) -> tuple[Tensor, Tensor]:
        raise NotImplementedError

    def breakpoints(self) -> Tensor:
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------
    def _broadcast(self, x: Tensor | float) -> Tensor:
        x = torch.as_tensor(x, dtype=self.dtype)
        shape = torch.broadcast_shapes(x.shape, self.batch_shape)
        return x.expand(shape)

    def pdf(self, x: Tensor | float) -> Tensor:
        """Density (1/length) at ``x``; shape ``broadcast(x.shape, batch_shape)``; 0 off support."""
        return self._pdf(self._broadcast(x))

    def cdf(self, x: Tensor | float) -> Tensor:
        """P(X <= x); shape ``broadcast(x.shape, batch_shape)``."""
        return self._cdf(self._broadcast(x))

    def sample(self, sample_shape: Sequence[int] | torch.Size = (),
               generator: torch.Generator | None = None) -> Tensor:
        """Exact samples by inverse CDF: ``[*sample_shape, *batch_shape]`` in ``dtype``."""
        shape = torch.Size(tuple(sample_shape)) + self.batch_shape
        u = torch.rand(shape, generator=generator, dtype=self.dtype)
        low, high = self.support
        return torch.minimum(torch.maximum(self._icdf(u), low), high)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(batch_shape={tuple(self.batch_shape)}, dtype={self.dtype})"


class Uniform(Technique1D):
    """Uniform density ``1 / (high - low)`` on ``[low, high]``."""

    def __init__(self, low: float | Tensor = 0.0, high: float | Tensor = 1.0, dtype: torch.dtype | None = None):
        self.dtype = _resolve_dtype((low, high), dtype)
        low_t, high_t = torch.broadcast_tensors(_parameter("low", low, self.dtype), _parameter("high", high, self.dtype))
        if not bool((high_t > low_t).all()):
            raise ValueError(f"high: must be greater than low, got low={low!r}, high={high!r}")
        self.low, self.high = low_t, high_t
        self.batch_shape = low_t.shape

    @property
    def support(self) -> tuple[Tensor, Tensor]:
        return self.low, self.high

    def _pdf(self, x: Tensor) -> Tensor:
        inside = (x >= self.low) & (x <= self.high)
        return torch.where(inside, 1.0 / (self.high - self.low), torch.zeros((), dtype=x.dtype))

    def _cdf(self, x: Tensor) -> Tensor:
        return ((x - self.low) / (self.high - self.low)).clamp(0.0, 1.0)

    def _icdf(self, u: Tensor) -> Tensor:
        return self.low + u * (self.high - self.low)

    def breakpoints(self) -> Tensor:
        return torch.unique(torch.cat([self.low.reshape(-1), self.high.reshape(-1)]).double())


class TruncatedNormal(Technique1D):
    """Normal density N(loc, scale^2) restricted to ``[low, high]`` and renormalised.

    CDF arithmetic runs in float64 internally (``torch.special.ndtr`` / ``ndtri``) and is cast
    back to ``dtype``; truncation far in a tail (mass below ~1e-300) raises ValueError.
    """

    def __init__(self, loc: float | Tensor, scale: float | Tensor, low: float | Tensor = 0.0,
                 high: float | Tensor = 1.0, dtype: torch.dtype | None = None):
        self.dtype = _resolve_dtype((loc, scale, low, high), dtype)
        params = [_parameter(n, v, self.dtype) for n, v in (("loc", loc), ("scale", scale), ("low", low), ("high", high))]
        self.loc, self.scale, self.low, self.high = torch.broadcast_tensors(*params)
        if not bool((self.scale > 0).all()):
            raise ValueError(f"scale: must be positive, got {scale!r}")
        if not bool((self.high > self.low).all()):
            raise ValueError(f"high: must be greater than low, got low={low!r}, high={high!r}")
        self.batch_shape = self.loc.shape
        loc64, scale64 = self.loc.double(), self.scale.double()
        self._cdf_low = torch.special.ndtr((self.low.double() - loc64) / scale64)
        self._cdf_high = torch.special.ndtr((self.high.double() - loc64) / scale64)
        self._mass = self._cdf_high - self._cdf_low
        if not bool((self._mass > 1e-300).all()):
            raise ValueError("low/high: the interval holds no normal mass (truncation too far in a tail)")

    @property
    def support(self) -> tuple[Tensor, Tensor]:
        return self.low, self.high

    def _pdf(self, x: Tensor) -> Tensor:
        z = (x.double() - self.loc.double()) / self.scale.double()
        density = torch.exp(-0.5 * z * z) / (math.sqrt(2.0 * math.pi) * self.scale.double() * self._mass)
        inside = (x >= self.low) & (x <= self.high)
        return torch.where(inside, density, torch.zeros((), dtype=torch.float64)).to(self.dtype)

    def _cdf(self, x: Tensor) -> Tensor:
        z = (x.double() - self.loc.double()) / self.scale.double()
        return ((torch.special.ndtr(z) - self._cdf_low) / self._mass).clamp(0.0, 1.0).to(self.dtype)

    def _icdf(self, u: Tensor) -> Tensor:
        level = self._cdf_low + u.double() * self._mass
        x = self.loc.double() + self.scale.double() * torch.special.ndtri(level.clamp(1e-300, 1.0 - 1e-16))
        return x.to(self.dtype)

    def breakpoints(self) -> Tensor:
        # ends of the support (jumps) plus scale markers so quadrature panels resolve the bell.
        offsets = torch.tensor([-8.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0, 8.0], dtype=torch.float64)
        marks = self.loc.double().reshape(-1, 1) + offsets * self.scale.double().reshape(-1, 1)
        low, high = self.low.double().reshape(-1, 1), self.high.double().reshape(-1, 1)
        marks = torch.where((marks > low) & (marks < high), marks, low)
        return torch.unique(torch.cat([low.reshape(-1), high.reshape(-1), marks.reshape(-1)]))


class PiecewiseConstant(Technique1D):
    """Histogram density: ``values[j]`` (unnormalised, >= 0) on bin ``[edges[j], edges[j+1])``.

    edges: [*batch, B+1] strictly increasing; values: [*batch, B] non-negative, positive sum.
    The pdf is ``values[j] / sum_k values[k] (edges[k+1]-edges[k])``.
    """

    def __init__(self, edges: Sequence[float] | Tensor, values: Sequence[float] | Tensor, dtype: torch.dtype | None = None):
        self.dtype = _resolve_dtype((edges, values), dtype)
        edges_t = _parameter("edges", edges, self.dtype)
        values_t = _parameter("values", values, self.dtype)
        if edges_t.dim() < 1 or edges_t.shape[-1] < 2:
            raise ValueError(f"edges: need at least 2 edges along the last axis, got shape {tuple(edges_t.shape)}")
        if values_t.dim() < 1 or values_t.shape[-1] != edges_t.shape[-1] - 1:
            raise ValueError(f"values: expected {edges_t.shape[-1] - 1} bins on the last axis (one fewer than edges), "
                             f"got shape {tuple(values_t.shape)}")
        if not bool((edges_t[..., 1:] > edges_t[..., :-1]).all()):
            raise ValueError("edges: must be strictly increasing")
        if not bool((values_t >= 0).all()):
            raise ValueError("values: must be non-negative")
        batch = torch.broadcast_shapes(edges_t.shape[:-1], values_t.shape[:-1])
        self.edges = edges_t.expand(batch + edges_t.shape[-1:])
        widths = self.edges[..., 1:] - self.edges[..., :-1]
        values_t = values_t.expand(batch + values_t.shape[-1:])
        mass = (values_t * widths).sum(-1, keepdim=True)
        if not bool((mass > 0).all()):
            raise ValueError("values: must have a positive total mass")
        self.density = values_t / mass                     # [*batch, B] normalised bin densities
        self.batch_shape = torch.Size(batch)
        zero = torch.zeros(batch + (1,), dtype=self.dtype)
        self._cumulative = torch.cat([zero, torch.cumsum(self.density * widths, -1)], -1)  # [*batch, B+1]
        self._cumulative = self._cumulative / self._cumulative[..., -1:]

    @property
    def support(self) -> tuple[Tensor, Tensor]:
        return self.edges[..., 0], self.edges[..., -1]

    def _sample_dims_last(self, x: Tensor) -> tuple[Tensor, torch.Size]:
        sample_shape = x.shape[: x.dim() - len(self.batch_shape)]
        flat = x.reshape((-1,) + self.batch_shape)                 # [S, *batch]
        return flat.movedim(0, -1).contiguous(), sample_shape      # [*batch, S]

    def _restore(self, y: Tensor, sample_shape: torch.Size) -> Tensor:
        return y.movedim(-1, 0).reshape(sample_shape + self.batch_shape)

    def _pdf(self, x: Tensor) -> Tensor:
        xs, sample_shape = self._sample_dims_last(x)
        bins = torch.searchsorted(self.edges.contiguous(), xs, right=True) - 1
        inside = (bins >= 0) & (bins < self.density.shape[-1])
        # a point exactly on the last edge belongs to the last bin (closed support)
        at_end = xs == self.edges[..., -1:]
        bins = torch.where(at_end, self.density.shape[-1] - 1, bins)
        inside = inside | at_end
        values = torch.gather(self.density, -1, bins.clamp(0, self.density.shape[-1] - 1))
        return self._restore(torch.where(inside, values, torch.zeros((), dtype=self.dtype)), sample_shape)

    def _cdf(self, x: Tensor) -> Tensor:
        xs, sample_shape = self._sample_dims_last(x)
        nbins = self.density.shape[-1]
        bins = (torch.searchsorted(self.edges.contiguous(), xs, right=True) - 1).clamp(0, nbins - 1)
        left = torch.gather(self.edges, -1, bins)
        below = torch.gather(self._cumulative, -1, bins)
        value = below + torch.gather(self.density, -1, bins) * (xs - left)
        low, high = self.edges[..., :1], self.edges[..., -1:]
        value = torch.where(xs < low, 0.0, torch.where(xs >= high, 1.0, value))
        return self._restore(value.clamp(0.0, 1.0), sample_shape)

    def _icdf(self, u: Tensor) -> Tensor:
        us, sample_shape = self._sample_dims_last(u)
        nbins = self.density.shape[-1]
        bins = (torch.searchsorted(self._cumulative.contiguous(), us, right=True) - 1).clamp(0, nbins - 1)
        # skip empty bins: searchsorted(right=True) already lands on the last bin whose cumulative <= u,
        # which has positive mass unless u equals a plateau; a zero-density bin then maps to its left edge.
        left = torch.gather(self.edges, -1, bins)
        density = torch.gather(self.density, -1, bins)
        below = torch.gather(self._cumulative, -1, bins)
        offset = torch.where(density > 0, (us - below) / torch.where(density > 0, density, 1.0), 0.0)
        return self._restore(left + offset, sample_shape)

    def breakpoints(self) -> Tensor:
        return torch.unique(self.edges.double().reshape(-1))


class LinearRamp(Technique1D):
    """Linear density on ``[low, high]`` proportional to ``start + (end - start) t``,
    ``t = (x - low)/(high - low)``; ``start, end >= 0`` (not both 0) are the unnormalised
    densities at the two ends. Sampling inverts the quadratic CDF in a stable form
    (as pbrt-v4 ``SampleLinear``)."""

    def __init__(self, low: float | Tensor = 0.0, high: float | Tensor = 1.0, start: float | Tensor = 0.0,
                 end: float | Tensor = 1.0, dtype: torch.dtype | None = None):
        self.dtype = _resolve_dtype((low, high, start, end), dtype)
        params = [_parameter(n, v, self.dtype) for n, v in (("low", low), ("high", high), ("start", start), ("end", end))]
        self.low, self.high, self.start, self.end = torch.broadcast_tensors(*params)
        if not bool((self.high > self.low).all()):
            raise ValueError(f"high: must be greater than low, got low={low!r}, high={high!r}")
        if not bool(((self.start >= 0) & (self.end >= 0)).all()):
            raise ValueError(f"start/end: must be non-negative, got start={start!r}, end={end!r}")
        if not bool((self.start + self.end > 0).all()):
            raise ValueError("start/end: must not both be zero")
        self.batch_shape = self.low.shape

    @property
    def support(self) -> tuple[Tensor, Tensor]:
        return self.low, self.high

    def _t(self, x: Tensor) -> Tensor:
        return (x - self.low) / (self.high - self.low)

    def _pdf(self, x: Tensor) -> Tensor:
        t = self._t(x)
        density = 2.0 * (self.start * (1 - t) + self.end * t) / ((self.start + self.end) * (self.high - self.low))
        inside = (t >= 0) & (t <= 1)
        return torch.where(inside, density, torch.zeros((), dtype=x.dtype))

    def _cdf(self, x: Tensor) -> Tensor:
        t = self._t(x).clamp(0.0, 1.0)
        return ((2 * self.start * t + (self.end - self.start) * t * t) / (self.start + self.end)).clamp(0.0, 1.0)

    def _icdf(self, u: Tensor) -> Tensor:
        # solve (end-start) t^2 + 2 start t - u (start+end) = 0 without cancellation
        s, e = self.start, self.end
        t = u * (s + e) / (s + torch.sqrt(torch.lerp(s * s, e * e, u)))
        return self.low + t.clamp(0.0, 1.0) * (self.high - self.low)

    def breakpoints(self) -> Tensor:
        return torch.unique(torch.cat([self.low.reshape(-1), self.high.reshape(-1)]).double())


class Mixture(Technique1D):
    """Convex mixture ``sum_c weights[c] p_c(x)`` of techniques with equal ``batch_shape``.

    weights: [*batch, C] or [C], non-negative, normalised internally. Sampling picks a component
    per sample by inverse CDF of the weights and returns that component's sample.
    """

    def __init__(self, components: Sequence[Technique1D], weights: Sequence[float] | Tensor,
                 dtype: torch.dtype | None = None):
        if len(components) == 0 or not all(isinstance(c, Technique1D) for c in components):
            raise ValueError("components: expected a non-empty list of Technique1D objects")
        self.components = list(components)
        self.dtype = dtype or self.components[0].dtype
        if any(c.dtype != self.dtype for c in self.components):
            raise ValueError("components: all components must share one dtype")
        weights_t = _parameter("weights", weights, self.dtype)
        if weights_t.dim() < 1 or weights_t.shape[-1] != len(self.components):
            raise ValueError(f"weights: expected {len(self.components)} weights on the last axis, got shape {tuple(weights_t.shape)}")
        if not bool((weights_t >= 0).all()) or not bool((weights_t.sum(-1) > 0).all()):
            raise ValueError("weights: must be non-negative with a positive sum")
        try:
            batch = torch.broadcast_shapes(weights_t.shape[:-1], *[c.batch_shape for c in self.components])
        except RuntimeError as error:
            raise ValueError("components: batch shapes do not broadcast") from error
        self.batch_shape = torch.Size(batch)
        self.weights = (weights_t / weights_t.sum(-1, keepdim=True)).expand(batch + weights_t.shape[-1:])

    @property
    def support(self) -> tuple[Tensor, Tensor]:
        lows = torch.stack([c.support[0].expand(self.batch_shape) for c in self.components], -1)
        highs = torch.stack([c.support[1].expand(self.batch_shape) for c in self.components], -1)
        return lows.min(-1).values, highs.max(-1).values

    def _pdf(self, x: Tensor) -> Tensor:
        return sum(self.weights[..., c] * comp.pdf(x) for c, comp in enumerate(self.components))

    def _cdf(self, x: Tensor) -> Tensor:
        return sum(self.weights[..., c] * comp.cdf(x) for c, comp in enumerate(self.components))

    def sample(self, sample_shape: Sequence[int] | torch.Size = (),
               generator: torch.Generator | None = None) -> Tensor:
        shape = torch.Size(tuple(sample_shape)) + self.batch_shape
        u = torch.rand(shape, generator=generator, dtype=self.dtype)
        cumulative = torch.cumsum(self.weights, -1)[..., :-1]                    # [*batch, C-1]
        choice = (u.unsqueeze(-1) >= cumulative).sum(-1)                         # [*S, *batch]
        draws = torch.stack([c.sample(sample_shape, generator).expand(shape) for c in self.components], -1)
        return torch.gather(draws, -1, choice.unsqueeze(-1)).squeeze(-1)

    def breakpoints(self) -> Tensor:
        return torch.unique(torch.cat([c.breakpoints() for c in self.components]))


# ------------------------------------------------------------------------------------ registry


class _IntervalOptions(TechniqueOptions):
    low: float = Field(0.0, description="left end of the interval")
    high: float = Field(1.0, description="right end of the interval (> low)")

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high > self.low:
            raise ValueError(f"high: must be greater than low = {self.low}, got {self.high}")
        return self


class UniformOptions(_IntervalOptions):
    pass


class TruncatedNormalOptions(_IntervalOptions):
    loc: float = Field(description="mean of the normal before truncation")
    scale: float = Field(gt=0, description="standard deviation of the normal before truncation")


class PiecewiseConstantOptions(TechniqueOptions):
    edges: list[float] = Field(min_length=2, description="bin edges, strictly increasing")
    values: list[float] = Field(min_length=1, description="unnormalised density of each bin (>= 0, one fewer "
                                "than edges, positive total mass)")

    @model_validator(mode="after")
    def _bins(self):
        if len(self.values) != len(self.edges) - 1:
            raise ValueError(f"values: expected {len(self.edges) - 1} bins (one fewer than edges), got "
                             f"{len(self.values)}")
        if any(b <= a for a, b in zip(self.edges, self.edges[1:])):
            raise ValueError("edges: must be strictly increasing")
        if any(v < 0 for v in self.values):
            raise ValueError("values: must be non-negative")
        if sum(v * (b - a) for v, a, b in zip(self.values, self.edges, self.edges[1:])) <= 0:
            raise ValueError("values: must have a positive total mass")
        return self


class LinearRampOptions(_IntervalOptions):
    start: float = Field(0.0, ge=0, description="unnormalised density at low")
    end: float = Field(1.0, ge=0, description="unnormalised density at high (start and end not both 0)")

    @model_validator(mode="after")
    def _not_zero(self):
        if self.start + self.end <= 0:
            raise ValueError("start: start and end must not both be zero")
        return self


class MixtureOptions(TechniqueOptions):
    components: list[TECHNIQUES_1D.field()] = Field(min_length=1, description="the mixed techniques (1-D "
                                                    "technique specs)")
    weights: list[float] | None = Field(None, description="non-negative weights, one per component, positive "
                                        "sum (normalised; default equal)")

    @model_validator(mode="after")
    def _weights(self):
        if self.weights is not None:
            if len(self.weights) != len(self.components):
                raise ValueError(f"weights: expected {len(self.components)} weights (one per component), got "
                                 f"{len(self.weights)}")
            if any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
                raise ValueError("weights: must be non-negative with a positive sum")
        return self


def _build_mixture(options: MixtureOptions, dtype: torch.dtype | None) -> Mixture:
    components = [component.entry.build(component.options, dtype) for component in options.components]
    weights = options.weights if options.weights is not None else [1.0] * len(components)
    return Mixture(components, weights, dtype=dtype)


TECHNIQUES_1D.register(Technique1DEntry(
    name="uniform", options=UniformOptions, summary="uniform density 1 / (high - low) on [low, high]",
    examples=({"low": -1.0, "high": 2.0},),
    build=lambda options, dtype: Uniform(options.low, options.high, dtype=dtype)))
TECHNIQUES_1D.register(Technique1DEntry(
    name="truncated_normal", options=TruncatedNormalOptions,
    summary="normal N(loc, scale^2) restricted to [low, high] and renormalised",
    examples=({"loc": 0.3, "scale": 0.1}, {"loc": -0.5, "scale": 0.3}),
    build=lambda options, dtype: TruncatedNormal(options.loc, options.scale, options.low, options.high, dtype=dtype)))
TECHNIQUES_1D.register(Technique1DEntry(
    name="piecewise_constant", options=PiecewiseConstantOptions, summary="histogram density on bins [edges]",
    examples=({"edges": [0.0, 0.2, 0.5, 0.6, 1.0], "values": [1.0, 0.0, 3.0, 0.5]},),
    build=lambda options, dtype: PiecewiseConstant(options.edges, options.values, dtype=dtype)))
TECHNIQUES_1D.register(Technique1DEntry(
    name="linear_ramp", options=LinearRampOptions,
    summary="linear density on [low, high] from start (at low) to end (at high), normalised",
    examples=({"low": 0.0, "high": 2.0, "start": 0.0, "end": 1.0}, {"start": 3.0, "end": 0.5},
              {"start": 1.0, "end": 1.0}),
    build=lambda options, dtype: LinearRamp(options.low, options.high, options.start, options.end, dtype=dtype)))
TECHNIQUES_1D.register(Technique1DEntry(
    name="mixture", options=MixtureOptions, summary="convex mixture of 1-D techniques",
    examples=({"components": [{"type": "uniform"}, {"type": "truncated_normal", "loc": 0.7, "scale": 0.05}],
               "weights": [0.3, 0.7]},),
    build=_build_mixture))


def make_technique(spec: Any, dtype: torch.dtype | None = None, path: str = "") -> Technique1D:
    """Build a 1-D technique from a spec of ``TECHNIQUES_1D`` (a mapping with a ``type`` key, a name,
    or a validated Spec), e.g. ``{"type": "truncated_normal", "loc": 0.5, "scale": 0.1}``. A top-level
    ``name`` key (the 1-D lab's label) is ignored. A bad spec is a ConfigError (a ValueError) listing
    the valid choices: ``config: key '<path>.<key>': ...`` with a ``path``, else ``<key>: ...`` (for
    callers that put their own key path in front)."""
    if isinstance(spec, dict) and "name" in spec:
        spec = {key: value for key, value in spec.items() if key != "name"}
    try:
        parsed = TECHNIQUES_1D.validate(spec)
    except ValidationError as error:
        text = str(validation_error(error, source="config", prefix=path))
        raise ConfigError(text if path else re.sub(r"config: key '([^']*)': ", r"\1: ", text)) from None
    try:
        return parsed.entry.build(parsed.options, dtype)
    except ConfigError:
        raise
    except ValueError as error:
        raise ConfigError(f"config: key '{path}': {error}" if path else str(error)) from None
