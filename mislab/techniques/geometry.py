"""Geometric inputs that sampling techniques read: shading points and quad lights.

Scenes produce these; techniques (Sec. 8) only sample directions and evaluate pdfs from them;
estimators never see them. Everything is a plain torch tensor (float32 or float64), batched
over the leading dimension, so one technique call serves a whole chunk of pixels.

The common measure of the direct-illumination integrands in mislab is **solid angle at the
shading point** (steradians). It is the one measure in which light samples, BSDF samples and BSDF
samples that miss every light all live; an area density on a light converts as
``p_solid_angle = p_area * distance**2 / |cos(theta_light)|``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class ShadingPoints:
    """A batch of P shading points (one per pixel).

    position: [P, 3] world position.
    normal:   [P, 3] unit geometric normal, facing the viewer.
    wo:       [P, 3] unit direction towards the viewer (camera).
    albedo:   [P, 3] diffuse/specular reflectance in [0, 1] (RGB).
    exponent: [P]    Phong exponent of the glossy lobe; 0 means a Lambertian surface.
    """

    position: Tensor
    normal: Tensor
    wo: Tensor
    albedo: Tensor
    exponent: Tensor

    @property
    def count(self) -> int:
        return self.position.shape[0]

    def index(self, selection: Tensor | slice) -> "ShadingPoints":
        """Sub-batch of the points (selection: index tensor, boolean mask or slice)."""
        return ShadingPoints(
            self.position[selection],
            self.normal[selection],
            self.wo[selection],
            self.albedo[selection],
            self.exponent[selection],
        )


@dataclass(frozen=True)
class QuadLights:
    """L one-sided diffuse parallelogram lights y = corner + u*edge_u + v*edge_v, (u, v) in [0,1]^2.

    corner, edge_u, edge_v: [L, 3] world-space corner and edges.
    radiance: [L, 3] emitted RGB radiance, emitted on the side of normal = normalize(edge_u x edge_v).
    """

    corner: Tensor
    edge_u: Tensor
    edge_v: Tensor
    radiance: Tensor

    @property
    def count(self) -> int:
        return self.corner.shape[0]

    @property
    def normal(self) -> Tensor:
        """[L, 3] unit emitting normal."""
        return torch.nn.functional.normalize(torch.linalg.cross(self.edge_u, self.edge_v), dim=-1)

    @property
    def area(self) -> Tensor:
        """[L] surface area."""
        return torch.linalg.cross(self.edge_u, self.edge_v).norm(dim=-1)

    @property
    def power(self) -> Tensor:
        """[L] emitted power pi * area * mean(radiance) (luminance-free RGB mean)."""
        return torch.pi * self.area * self.radiance.mean(dim=-1)

    def to(self, dtype: torch.dtype) -> "QuadLights":
        return QuadLights(*(t.to(dtype) for t in (self.corner, self.edge_u, self.edge_v, self.radiance)))
