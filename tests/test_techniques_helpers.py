"""Shared fixtures and independent numerical tools for the technique tests (no tests in here).

The tools are deliberately independent of the code under test: the clipping of a light by a plane is
done in the light's (u, v) square (2-D Sutherland-Hodgman in numpy), integrals over a light use
Gauss-Legendre rules on triangles in (u, v) with the area -> solid angle Jacobian A cos_l / d^2.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from mislab.techniques import QuadLights, ShadingPoints


def rectangle(center, normal, size_u, size_v, spin=0.0):
    """Corner, edge_u, edge_v (numpy) of a rectangle with emitting normal ``normal``."""
    normal = np.asarray(normal, float)
    normal = normal / np.linalg.norm(normal)
    helper = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    axis_u = np.cross(helper, normal)
    axis_u /= np.linalg.norm(axis_u)
    axis_v = np.cross(normal, axis_u)  # axis_u x axis_v = normal
    axis_u, axis_v = (math.cos(spin) * axis_u + math.sin(spin) * axis_v,
                      -math.sin(spin) * axis_u + math.cos(spin) * axis_v)
    edge_u, edge_v = size_u * axis_u, size_v * axis_v
    corner = np.asarray(center, float) - 0.5 * edge_u - 0.5 * edge_v
    return corner, edge_u, edge_v


def make_lights(dtype=torch.float64) -> QuadLights:
    """0: ceiling light facing down; 1: tilted light; 2: tiny light (solid angle ~1e-6 sr)."""
    specs = [
        (rectangle([0.0, 0.0, 2.0], [0, 0, -1], 1.0, 0.8), [4.0, 4.0, 4.0]),
        (rectangle([1.5, 0.0, 1.2], [-1.0, 0.2, -0.7], 0.7, 0.5, spin=0.4), [2.0, 3.0, 1.0]),
        (rectangle([0.9, 0.9, 2.5], [0, 0, -1], 0.003, 0.003), [50.0, 50.0, 50.0]),
    ]
    corner = torch.tensor(np.stack([s[0][0] for s in specs]), dtype=dtype)
    edge_u = torch.tensor(np.stack([s[0][1] for s in specs]), dtype=dtype)
    edge_v = torch.tensor(np.stack([s[0][2] for s in specs]), dtype=dtype)
    radiance = torch.tensor([s[1] for s in specs], dtype=dtype)
    return QuadLights(corner, edge_u, edge_v, radiance)


def make_points(dtype=torch.float64) -> ShadingPoints:
    """0: floor point; 1: tilted glossy point; 2: wall point whose tangent plane cuts light 0 in two;
    3: point facing down (every light lies behind its tangent plane)."""
    position = torch.tensor([[0.1, -0.2, 0.0], [0.3, 0.2, 0.4], [0.0, 0.1, 0.0], [0.2, 0.1, 0.5]], dtype=dtype)
    normal = torch.nn.functional.normalize(
        torch.tensor([[0.0, 0.0, 1.0], [0.4, 0.1, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], dtype=dtype), dim=-1)
    wo = torch.nn.functional.normalize(
        torch.tensor([[0.3, 0.0, 1.0], [-0.5, 0.2, 1.0], [1.0, 0.3, 0.2], [0.1, 0.0, -1.0]], dtype=dtype), dim=-1)
    albedo = torch.tensor([[0.8, 0.5, 0.2]] * 4, dtype=dtype)
    exponent = torch.tensor([0.0, 30.0, 0.0, 5.0], dtype=dtype)
    return ShadingPoints(position, normal, wo, albedo, exponent)


def clip_square(height00: float, grad_u: float, grad_v: float, box=(0.0, 1.0, 0.0, 1.0)):
    """Polygon (list of (u, v)) of the box where h(u, v) = height00 + grad_u u + grad_v v >= 0."""
    u0, u1, v0, v1 = box
    square = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
    def height(p):
        return height00 + grad_u * p[0] + grad_v * p[1]
    out = []
    for i, p in enumerate(square):
        q = square[(i + 1) % 4]
        hp, hq = height(p), height(q)
        if hp >= 0:
            out.append(p)
        if (hp >= 0) != (hq >= 0):
            t = hp / (hp - hq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def triangle_rule(polygon, order: int):
    """Gauss nodes (u, v) [n, 2] and weights [n] integrating over a convex (u, v) polygon."""
    if len(polygon) < 3:
        return np.zeros((0, 2)), np.zeros(0)
    x, w = np.polynomial.legendre.leggauss(order)
    s, ws = 0.5 * (x + 1), 0.5 * w
    S, T = np.meshgrid(s, s, indexing="ij")
    W = np.outer(ws, ws)
    nodes, weights = [], []
    a = np.asarray(polygon[0])
    for k in range(1, len(polygon) - 1):
        b, c = np.asarray(polygon[k]), np.asarray(polygon[k + 1])
        B, C = b - a, c - a
        twice_area = abs(B[0] * C[1] - B[1] * C[0])
        # Duffy map: a + s((1 - t) B + t C), dA = s * twice_area ds dt
        pts = a + S[..., None] * ((1 - T)[..., None] * B + T[..., None] * C)
        nodes.append(pts.reshape(-1, 2))
        weights.append((W * S * twice_area).reshape(-1))
    return np.concatenate(nodes), np.concatenate(weights)


def light_directions(position, corner, edge_u, edge_v, uv):
    """Directions [n, 3] from x to y(u, v) and the Jacobian d omega / du dv = A cos_l / d^2 [n] (numpy)."""
    y = corner + uv[:, :1] * edge_u + uv[:, 1:] * edge_v
    offset = y - position
    dist = np.linalg.norm(offset, axis=-1)
    direction = offset / dist[:, None]
    cross = np.cross(edge_u, edge_v)
    area = np.linalg.norm(cross)
    cos_light = np.abs(direction @ (cross / area))
    return direction, area * cos_light / dist**2


def integrate_boxes(pdf_fn, position, light, boxes, clip=None, order=24):
    """Integrals [len(boxes)] of the solid-angle density pdf_fn(directions [n, 3]) -> [n] over the parts of
    light ``light`` (corner, edge_u, edge_v numpy) inside each (u0, u1, v0, v1) box and inside the
    half-space clip = (normal, eps): (y - x) . normal >= eps; Gauss rule of ``order`` per triangle,
    one pdf call for all boxes."""
    corner, edge_u, edge_v = light
    nodes, weights, owner = [], [], []
    for number, box in enumerate(boxes):
        if clip is None:
            polygon = [(box[0], box[2]), (box[1], box[2]), (box[1], box[3]), (box[0], box[3])]
        else:
            normal, eps = clip
            polygon = clip_square(float((corner - position) @ normal - eps), float(edge_u @ normal),
                                  float(edge_v @ normal), box)
        box_nodes, box_weights = triangle_rule(polygon, order)
        nodes.append(box_nodes)
        weights.append(box_weights)
        owner.append(np.full(len(box_weights), number))
    nodes, weights, owner = np.concatenate(nodes), np.concatenate(weights), np.concatenate(owner)
    if len(weights) == 0:
        return np.zeros(len(boxes))
    direction, jacobian = light_directions(position, corner, edge_u, edge_v, nodes)
    return np.bincount(owner, weights=pdf_fn(direction) * jacobian * weights, minlength=len(boxes))


def integrate_over_light(pdf_fn, position, light, clip=None, box=(0.0, 1.0, 0.0, 1.0), order=48):
    """Integral of pdf_fn over (the clipped part of) the light, at Gauss orders ``order`` and ``order // 2``
    (the difference estimates the error). Returns (high, low)."""
    return tuple(float(integrate_boxes(pdf_fn, position, light, [box], clip, n)[0]) for n in (order, order // 2))


def light_arrays(lights: QuadLights, index: int):
    return tuple(t[index].double().numpy() for t in (lights.corner, lights.edge_u, lights.edge_v))


def point_pdf_fn(technique, points: ShadingPoints, index: int):
    """pdf at point ``index`` as a numpy function of directions [n, 3]."""
    one = points.index(slice(index, index + 1))
    def pdf(direction):
        d = torch.tensor(direction, dtype=points.position.dtype)[None]
        return technique.pdf(one, d)[0].double().numpy()
    return pdf


def quadrature_tolerance(high: float, low: float) -> float:
    """|error of the high-order value| <= 10 x the difference to the half-order rule (plus roundoff)."""
    return 10 * abs(high - low) + 1e-9
