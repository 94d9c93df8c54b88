"""Closed-form direct illumination from a polygonal Lambertian emitter (Lambert's formula).

For a point x with normal n and a convex polygon with vertices v_1..v_m lying entirely above
x's tangent plane, the cosine-weighted solid angle of the polygon is

    integral over the polygon's solid angle of (n . w) dw = 1/2 * sum_i theta_i * n . (r_i x r_{i+1}) / |r_i x r_{i+1}|,

with r_i = (v_i - x)/|v_i - x| and theta_i = angle(r_i, r_{i+1}) (the vertex-edge form; Arvo 1995).
With uniform radiance Le the irradiance is E = Le * that, and the reflected radiance of a
Lambertian surface of albedo rho is rho / pi * E.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["polygon_cosine_solid_angle", "quad_irradiance", "quad_over_floor_radiance"]


def polygon_cosine_solid_angle(position: Tensor, normal: Tensor, vertices: Tensor) -> Tensor:
    """Lambert's formula. position, normal (unit): [P, 3]; vertices: [V, 3] of one planar convex
    polygon (either winding). Returns [P] = integral of max(0, n . w) over the polygon's solid angle,
    valid where the polygon lies entirely on the positive side of every point's tangent plane.
    """
    if position.shape != normal.shape or position.ndim != 2 or position.shape[1] != 3:
        raise ValueError(f"position/normal: expected matching [P, 3], got {tuple(position.shape)} / {tuple(normal.shape)}")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] < 3:
        raise ValueError(f"vertices: expected [V >= 3, 3], got {tuple(vertices.shape)}")
    r = torch.nn.functional.normalize(vertices[None, :, :] - position[:, None, :], dim=-1)  # [P, V, 3]
    r_next = torch.roll(r, shifts=-1, dims=1)
    cross = torch.linalg.cross(r, r_next)
    sine = cross.norm(dim=-1)
    cosine = (r * r_next).sum(-1)
    theta = torch.atan2(sine, cosine)
    unit_cross = cross / sine.clamp(min=torch.finfo(sine.dtype).tiny)[..., None]
    total = 0.5 * (theta * (unit_cross * normal[:, None, :]).sum(-1)).sum(-1)
    return total.abs()


def quad_irradiance(position: Tensor, normal: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor,
                    radiance: Tensor) -> Tensor:
    """Irradiance [P, C] at points [P, 3] (normal [P, 3]) from a one-sided quad light (corner, edge_u,
    edge_v: [3]; radiance [C]) emitting towards edge_u x edge_v; 0 for points behind the light's
    plane. The light must lie above every point's tangent plane (no horizon clipping)."""
    vertices = torch.stack([corner, corner + edge_u, corner + edge_u + edge_v, corner + edge_v])
    cosine_solid_angle = polygon_cosine_solid_angle(position, normal, vertices)
    light_normal = torch.linalg.cross(edge_u, edge_v)
    in_front = ((position - corner) * light_normal).sum(-1) > 0
    cosine_solid_angle = torch.where(in_front, cosine_solid_angle, torch.zeros_like(cosine_solid_angle))
    return cosine_solid_angle[:, None] * radiance[None, :]


def quad_over_floor_radiance(scene, points) -> Tensor:
    """Exact reflected radiance [P, 3] of the ``quad-over-floor`` scene's floor points:
    albedo / pi * E (Lambert's formula; the floor is unoccluded by construction)."""
    if scene.lights.count != 1:
        raise ValueError(f"scene: expected the one-light quad-over-floor scene, got {scene.lights.count} lights")
    dtype = points.position.dtype
    lights = scene.lights.to(dtype)
    irradiance = quad_irradiance(points.position, points.normal, lights.corner[0], lights.edge_u[0],
                                 lights.edge_v[0], lights.radiance[0])
    return points.albedo / torch.pi * irradiance
