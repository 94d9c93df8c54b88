"""What a scene builder returns: :class:`SceneDescription`, built from trimesh boxes and rectangles.

A builder (the ``build`` of a :class:`mislab.scenes.registry.SceneType`) fills a
:class:`SceneDescription`: a triangle soup with a material per triangle, the rectangular lights
(which :class:`mislab.scenes.scene.Scene` also adds as geometry, so emitters block rays) and the
camera. The options model of the scene type owns the default camera and the number of lights
(``count_lights``), so both are known without building. Units: metres, y is up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

__all__ = ["SceneDescription", "Material", "Light", "EmissiveMesh", "rotation_x", "rotation_y"]


@dataclass(frozen=True)
class Material:
    """albedo: RGB reflectance in [0, 1]; exponent: Phong exponent (0 = Lambertian)."""

    albedo: tuple[float, float, float]
    exponent: float = 0.0


@dataclass(frozen=True)
class Light:
    """One-sided rectangle corner + u*edge_u + v*edge_v, emitting on the side of edge_u x edge_v."""

    corner: np.ndarray
    edge_u: np.ndarray
    edge_v: np.ndarray
    radiance: tuple[float, float, float]


@dataclass(frozen=True)
class EmissiveMesh:
    """One-sided emitting triangles [T, 3, 3] (each emits on the side of (v1 - v0) x (v2 - v0), i.e.
    counter-clockwise seen from the lit side) with one RGB radiance: T triangle emitters."""

    triangles: np.ndarray
    radiance: tuple[float, float, float]


@dataclass
class SceneDescription:
    """Geometry before tracing structures: triangles [T, 3, 3], material index [T], lights, camera.

    ``lights`` are rectangles; ``emissive`` holds emissive triangle meshes. A scene with any emissive
    mesh has triangle emitters only (:class:`mislab.techniques.geometry.TriangleLights`): each rectangle
    becomes two triangle emitters, listed first, then the meshes' triangles in order
    (:meth:`emitter_count`). Without emissive meshes the emitters are the rectangles
    (:class:`~mislab.techniques.geometry.QuadLights`, which the compiled render path takes)."""

    triangles: list[np.ndarray] = field(default_factory=list)
    material_index: list[np.ndarray] = field(default_factory=list)
    materials: list[Material] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    camera: dict = field(default_factory=dict)
    emissive: list[EmissiveMesh] = field(default_factory=list)

    def emitter_count(self) -> int:
        """Number of emitters of the scene built from this description (see the class docstring)."""
        if not self.emissive:
            return len(self.lights)
        return 2 * len(self.lights) + sum(len(mesh.triangles) for mesh in self.emissive)

    def add_emissive_mesh(self, mesh: trimesh.Trimesh | np.ndarray, radiance) -> None:
        """An emissive mesh (a trimesh mesh or triangles [T, 3, 3]) with RGB ``radiance``: T emitters."""
        triangles = (np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
                     if isinstance(mesh, trimesh.Trimesh) else np.asarray(mesh, dtype=np.float64))
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or len(triangles) == 0:
            raise ValueError(f"mesh: expected triangles [T >= 1, 3, 3], got {triangles.shape}")
        self.emissive.append(EmissiveMesh(triangles, tuple(float(r) for r in radiance)))

    def material(self, albedo, exponent: float = 0.0) -> int:
        self.materials.append(Material(tuple(float(a) for a in albedo), float(exponent)))
        return len(self.materials) - 1

    def add_mesh(self, mesh: trimesh.Trimesh, material: int) -> None:
        triangles = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
        self.triangles.append(triangles)
        self.material_index.append(np.full(len(triangles), material, dtype=np.int64))

    def add_box(self, low, high, material: int, rotation: np.ndarray | None = None, pivot=None) -> None:
        """Axis-aligned box [low, high], optionally rotated by a 3x3 matrix about ``pivot``."""
        low, high = np.asarray(low, float), np.asarray(high, float)
        transform = np.eye(4)
        transform[:3, 3] = (low + high) / 2
        mesh = trimesh.creation.box(extents=high - low, transform=transform)
        if rotation is not None:
            pivot = (low + high) / 2 if pivot is None else np.asarray(pivot, float)
            rigid = np.eye(4)
            rigid[:3, :3] = rotation
            rigid[:3, 3] = pivot - rotation @ pivot
            mesh.apply_transform(rigid)
        self.add_mesh(mesh, material)

    def add_rectangle(self, corner, edge_u, edge_v, material: int) -> None:
        """Rectangle corner + [0,1]^2 (edge_u, edge_v) as two triangles (a trimesh mesh)."""
        corner, edge_u, edge_v = (np.asarray(x, float) for x in (corner, edge_u, edge_v))
        vertices = np.stack([corner, corner + edge_u, corner + edge_u + edge_v, corner + edge_v])
        self.add_mesh(trimesh.Trimesh(vertices, [[0, 1, 2], [0, 2, 3]], process=False), material)

    def add_light(self, center, normal, size_u: float, size_v: float, radiance, up_hint=(0.0, 1.0, 0.0)) -> None:
        """A size_u x size_v rectangle centred at ``center`` emitting towards ``normal``."""
        normal = np.asarray(normal, float)
        normal = normal / np.linalg.norm(normal)
        hint = np.asarray(up_hint, float)
        if abs(np.dot(hint, normal)) > 0.99:
            hint = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        axis_v = hint - np.dot(hint, normal) * normal
        axis_v /= np.linalg.norm(axis_v)
        axis_u = np.cross(axis_v, normal)  # so that axis_u x axis_v = normal
        edge_u, edge_v = axis_u * size_u, axis_v * size_v
        corner = np.asarray(center, float) - edge_u / 2 - edge_v / 2
        self.lights.append(Light(corner, edge_u, edge_v, tuple(float(r) for r in radiance)))


def rotation_x(degrees: float) -> np.ndarray:
    """3x3 rotation by ``degrees`` about the x axis (right-handed)."""
    angle = math.radians(degrees)
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def rotation_y(degrees: float) -> np.ndarray:
    """3x3 rotation by ``degrees`` about the y axis (right-handed)."""
    angle = math.radians(degrees)
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)
