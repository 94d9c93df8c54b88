"""BRDFs of mislab's scenes and BSDF sampling (the *BSDF* technique of the Veach scene, Sec. 8.4).

Per shading point (``ShadingPoints.exponent`` e):

* e == 0: Lambertian, ``f = albedo / pi`` for directions above the surface (n . w > 0), else 0.
  Sampling: cosine-weighted hemisphere, ``p(w) = max(0, n . w) / pi``.
* e > 0: normalized modified Phong (Lafortune & Willems 1994), energy conserving:
  ``f = albedo (e + 2) / (2 pi) max(0, r . w)^e`` for n . w > 0 (else 0), r = 2 (n . wo) n - wo the
  mirror direction of wo. Sampling: the lobe around r, ``p(w) = (e + 1) / (2 pi) max(0, r . w)^e``
  over the whole sphere. Part of the lobe may lie below the surface: such directions are LEGAL
  samples (pdf > 0) with f = 0; they are not resampled or dropped.

Both are "power-cosine lobes": axis a (n or r), exponent k (1 or e), p(w) = (k + 1)/(2 pi) (a . w)^k,
so mixed batches are handled by ``torch.where`` on (a, k), without loops over points.

All densities are in SOLID ANGLE at the shading point. ``evaluate_brdf`` returns only the BRDF
(RGB); the integrand assembler multiplies by Le and max(0, n . w).
"""

from __future__ import annotations

import math

import torch
from pydantic import Field
from torch import Tensor

from mislab.techniques.geometry import ShadingPoints, orthonormal_basis, safe_normalize
from mislab.techniques.kernel_forms import TECHNIQUE_BSDF, KernelForm
from mislab.techniques.registry import TECHNIQUES, BuildContext, DirectionTechniqueEntry, TechniqueOptions

__all__ = ["reflect", "evaluate_brdf", "brdf_lobe", "bsdf_pdf", "sample_bsdf", "BSDFTechnique"]


def reflect(wo: Tensor, normal: Tensor) -> Tensor:
    """Mirror direction r = 2 (n . wo) n - wo; wo, normal [..., 3] unit -> [..., 3] unit."""
    return 2 * (wo * normal).sum(-1, keepdim=True) * normal - wo


def _check_points(points: ShadingPoints) -> None:
    if points.exponent.shape != (points.count,):
        raise ValueError(f"points.exponent must be [P] = [{points.count}], got {tuple(points.exponent.shape)}")
    if bool((points.exponent < 0).any()) or not bool(torch.isfinite(points.exponent).all()):
        raise ValueError("points.exponent must be finite and >= 0 (0 = Lambertian)")


def _check_directions(points: ShadingPoints, directions: Tensor) -> None:
    if directions.ndim != 3 or directions.shape[0] != points.count or directions.shape[-1] != 3:
        raise ValueError(f"directions must be [P, S, 3] with P = {points.count}, got {tuple(directions.shape)}")


def _lobe(points: ShadingPoints) -> tuple[Tensor, Tensor]:
    """Sampling lobe per point: axis [P, 3] (n or r) and exponent k [P] (1 or e)."""
    glossy = points.exponent > 0
    mirror = safe_normalize(reflect(points.wo, points.normal), points.normal)
    axis = torch.where(glossy[:, None], mirror, points.normal)
    exponent = torch.where(glossy, points.exponent, torch.ones_like(points.exponent))
    return axis, exponent


def evaluate_brdf(points: ShadingPoints, directions: Tensor) -> Tensor:
    """BRDF f(wo, w) [1/sr] per colour channel: directions [P, S, 3] unit -> [P, S, 3] RGB.

    Lambertian albedo/pi, or normalized Phong albedo (e+2)/(2 pi) max(0, r.w)^e; 0 where n . w <= 0.
    No cosine, no emitted radiance.
    """
    _check_points(points)
    _check_directions(points, directions)
    exponent = points.exponent[:, None]
    above = (directions * points.normal[:, None]).sum(-1) > 0
    mirror = safe_normalize(reflect(points.wo, points.normal), points.normal)
    cos_alpha = (directions * mirror[:, None]).sum(-1).clamp(min=0)
    glossy_value = (exponent + 2) / (2 * math.pi) * cos_alpha**exponent
    value = torch.where(exponent > 0, glossy_value, torch.full_like(glossy_value, 1 / math.pi))
    value = torch.where(above, value, torch.zeros_like(value))
    return value[..., None] * points.albedo[:, None, :]


def brdf_lobe(points: ShadingPoints, directions: Tensor, cosine: Tensor | None = None) -> Tensor:
    """Scalar factor of :func:`evaluate_brdf` (the BRDF is ``brdf_lobe[..., None] * albedo``): [P, S] [1/sr].

    1/pi (Lambertian) or (e+2)/(2 pi) max(0, r . w)^e (Phong), 0 where n . w <= 0. ``cosine`` [P, S]
    optionally passes n . w if the caller has it. Batches of Lambertian points only skip the lobe.
    """
    _check_points(points)
    _check_directions(points, directions)
    dtype = directions.dtype
    if cosine is None:
        cosine = torch.bmm(directions, points.normal[:, :, None].to(dtype)).squeeze(-1)
    above = cosine > 0
    if not bool((points.exponent > 0).any()):
        return torch.where(above, torch.full((), 1 / math.pi, dtype=dtype), torch.zeros((), dtype=dtype))
    exponent = points.exponent[:, None]
    mirror = safe_normalize(reflect(points.wo, points.normal), points.normal)
    cos_alpha = torch.bmm(directions, mirror[:, :, None].to(dtype)).squeeze(-1).clamp(min=0)
    glossy_value = (exponent + 2) / (2 * math.pi) * cos_alpha**exponent
    value = torch.where(exponent > 0, glossy_value, torch.full_like(glossy_value, 1 / math.pi))
    return torch.where(above, value, torch.zeros_like(value))


def bsdf_pdf(points: ShadingPoints, directions: Tensor) -> Tensor:
    """Solid-angle density [1/sr] of :func:`sample_bsdf`: directions [P, S, 3] -> [P, S]."""
    _check_points(points)
    _check_directions(points, directions)
    axis, exponent = _lobe(points)
    cosine = (directions * axis[:, None]).sum(-1).clamp(min=0)
    return (exponent[:, None] + 1) / (2 * math.pi) * cosine ** exponent[:, None]


def sample_bsdf(points: ShadingPoints, u: Tensor) -> Tensor:
    """Directions [P, S, 3] from the power-cosine lobe, u [P, S, 2] uniforms in [0, 1).

    cos(alpha) = (1 - u0)^(1/(k+1)) about the lobe axis, azimuth 2 pi u1 (inverse CDF of (k+1)/(2 pi) cos^k).
    """
    _check_points(points)
    if u.ndim != 3 or u.shape[0] != points.count or u.shape[-1] != 2:
        raise ValueError(f"u must be [P, S, 2] with P = {points.count}, got {tuple(u.shape)}")
    axis, exponent = _lobe(points)
    cos_alpha = (1 - u[..., 0]) ** (1 / (exponent[:, None] + 1))
    sin_alpha = (1 - cos_alpha * cos_alpha).clamp(min=0).sqrt()
    phi = 2 * math.pi * u[..., 1]
    tangent, bitangent = orthonormal_basis(axis)
    directions = (sin_alpha * torch.cos(phi))[..., None] * tangent[:, None] \
        + (sin_alpha * torch.sin(phi))[..., None] * bitangent[:, None] + cos_alpha[..., None] * axis[:, None]
    return safe_normalize(directions, axis[:, None])


class BSDFTechnique:
    """*BSDF* sampling as a DirectionTechnique: sample [P, count, 3], pdf [P, S] in solid angle."""

    def __init__(self, name: str = "bsdf"):
        self.name = name

    def kernel_uniforms(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] the uniforms of :meth:`sample` (word 0 unused: 0; words 1, 2: the lobe's)."""
        if int(count) < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        u = torch.rand(points.count, count, 2, generator=generator, dtype=points.position.dtype)
        return torch.cat([torch.zeros_like(u[..., :1]), u], dim=-1)

    def kernel_form(self) -> KernelForm | None:
        """TECHNIQUE_BSDF for this class (a subclass keeps its own torch code)."""
        return KernelForm(TECHNIQUE_BSDF) if type(self) is BSDFTechnique else None

    def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] unit directions from each point's BRDF lobe."""
        return sample_bsdf(points, self.kernel_uniforms(points, count, generator)[..., 1:])

    def pdf(self, points: ShadingPoints, directions: Tensor) -> Tensor:
        """[P, S] solid-angle density at directions [P, S, 3]."""
        return bsdf_pdf(points, directions)


class BSDFOptions(TechniqueOptions):
    name: str | None = Field(None, description="display name (default 'bsdf')")


def _build_bsdf(options: BSDFOptions, context: BuildContext) -> BSDFTechnique:
    return BSDFTechnique(name=options.name or "bsdf")


TECHNIQUES.register(DirectionTechniqueEntry(
    name="bsdf", options=BSDFOptions, summary="a direction from the BRDF lobe (cosine or normalized Phong)",
    build=_build_bsdf))
