"""A traced scene: triangles with materials, quad lights (also geometry), bounds, pinhole camera.

:func:`build_scene` turns a scene config into a :class:`Scene`; :meth:`Scene.shading_points`
traces the primary rays (one through each pixel centre) and returns the paper's per-pixel
integration problems as :class:`mislab.techniques.geometry.ShadingPoints`.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mislab.scenes.camera import PinholeCamera
from mislab.scenes.config import SceneConfig, parse_scene_config
from mislab.scenes.description import SceneDescription
from mislab.scenes.tracing import MISS, RayTracer
from mislab.techniques.geometry import QuadLights, ShadingPoints, TriangleLights

__all__ = ["Scene", "PrimaryHits", "build_scene", "default_ray_workers", "RAY_WORKERS_VARIABLE", "DEFAULT_WORKERS"]

RAY_WORKERS_VARIABLE = "MISLAB_RAY_WORKERS"
"""Environment variable: ray-tracing processes per scene when the caller does not say (default 2)."""


def default_ray_workers(fallback: int = 2) -> int:
    """Ray-tracing processes per scene: ``$MISLAB_RAY_WORKERS`` if set, else ``fallback`` (the lab
    machine has 2 cores). Read at every call (not at import); an invalid value is a
    :class:`mislab.config.ConfigError` naming the variable."""
    text = os.environ.get(RAY_WORKERS_VARIABLE)
    if text is None or not text.strip():
        return fallback
    try:
        value = int(text.strip(), 10)
    except ValueError:
        value = 0
    if value < 1:
        from mislab.config import ConfigError

        raise ConfigError(f"environment variable {RAY_WORKERS_VARIABLE}={text!r}: expected an integer >= 1 "
                          "(ray-tracing processes per scene)")
    return value


def __getattr__(name: str):
    if name == "DEFAULT_WORKERS":  # kept for callers of the old constant: now read from the environment
        return default_ray_workers()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

RAY_OFFSET_SCALE = 2e-5
"""Shading points sit RAY_OFFSET_SCALE * |scene diagonal| above their surface (against self-hits)."""


@dataclass(frozen=True)
class PrimaryHits:
    """What the primary rays of an image see.

    points:        ShadingPoints [P] of the pixels whose primary ray hits a non-emitting surface
                   (normal flipped to face the camera; wo = unit direction to the camera). The
                   position lies ``Scene.ray_offset`` above the surface along that normal, so
                   secondary rays start there without self-intersection AND techniques, integrand
                   and closed forms all refer to the same point (offsetting only the ray origins
                   would bias grazing light samples).
    pixel_index:   [P] int64 flat row-major pixel index (row * width + column) of each point.
    shading_mask:  [H, W] bool, True where a shading point exists.
    emitter_mask:  [H, W] bool, True where the primary ray first hits a light (either side).
    emission:      [H, W, 3] radiance seen directly (light's front side; 0 elsewhere). Shown in
                   images, left out of error metrics.
    """

    points: ShadingPoints
    pixel_index: Tensor
    shading_mask: Tensor
    emitter_mask: Tensor
    emission: Tensor

    @property
    def height(self) -> int:
        return self.shading_mask.shape[0]

    @property
    def width(self) -> int:
        return self.shading_mask.shape[1]

    def to_image(self, values: Tensor, add_emission: bool = False, background: float = 0.0) -> Tensor:
        """Scatter per-point values [P, C] into an image [H, W, C] (other pixels ``background``,
        plus the directly seen emission if ``add_emission``)."""
        if values.ndim != 2 or values.shape[0] != self.pixel_index.shape[0]:
            raise ValueError(f"values: expected [P={self.pixel_index.shape[0]}, C], got {tuple(values.shape)}")
        image = torch.full((self.height * self.width, values.shape[1]), float(background), dtype=values.dtype)
        image[self.pixel_index] = values
        image = image.reshape(self.height, self.width, values.shape[1])
        if add_emission and values.shape[1] == 3:
            image = torch.where(self.emitter_mask[..., None], self.emission.to(values.dtype), image)
        return image


class Scene:
    """Triangle scene ready for ray queries.

    triangles:       [T, 3, 3] float64 world vertices (surfaces first, then 2 triangles per light).
    normals:         [T, 3] float64 unit geometric normals (orientation arbitrary for surfaces;
                     for light triangles, the emitting normal).
    material_index:  [T] int64 into ``albedo`` [Mat, 3] / ``exponent`` [Mat] (0 = Lambertian).
    triangle_light:  [T] int64 light index of a light triangle, -1 for a surface.
    lights:          QuadLights, or TriangleLights for a scene with emissive meshes (float64) - the
                     emitters, which are also geometry (they block rays).
    bounds:          [2, 3] float64 (min, max) box of all geometry.
    camera:          PinholeCamera.
    tracer:          RayTracer over ``triangles`` (float32 embree BVH).
    ray_offset:      metres; shading points are lifted this far off their surface along the normal
                     (secondary rays start there).
    """

    def __init__(self, description: SceneDescription, camera: PinholeCamera, config: SceneConfig | None = None,
                 workers: int | None = None, chunk_rays: int = 1 << 17) -> None:
        if not description.lights and not description.emissive:
            raise ValueError("description: a scene needs at least one light")
        surface_triangles = np.concatenate(description.triangles, axis=0) if description.triangles \
            else np.zeros((0, 3, 3))
        surface_material = np.concatenate(description.material_index, axis=0) if description.material_index \
            else np.zeros(0, dtype=np.int64)
        light_triangles, light_owner = [], []
        for light_number, light in enumerate(description.lights):
            c, u, v = light.corner, light.edge_u, light.edge_v
            # Winding (c, c+u, c+u+v) has normal u x v: the emitting side.
            light_triangles += [np.stack([c, c + u, c + u + v]), np.stack([c, c + u + v, c + v])]
            light_owner += [light_number, light_number]
        if description.emissive:  # triangle emitters: one per triangle (a rectangle is two)
            light_radiance = [light.radiance for light in description.lights for _ in range(2)]
            for mesh in description.emissive:
                light_triangles += list(mesh.triangles)
                light_radiance += [mesh.radiance] * len(mesh.triangles)
            light_owner = list(range(len(light_triangles)))
        self.triangles = np.concatenate([surface_triangles, np.stack(light_triangles)], axis=0)
        edge1 = self.triangles[:, 1] - self.triangles[:, 0]
        edge2 = self.triangles[:, 2] - self.triangles[:, 0]
        cross = np.cross(edge1, edge2)
        lengths = np.linalg.norm(cross, axis=1, keepdims=True)
        if np.any(lengths == 0):
            raise ValueError("description: contains degenerate (zero-area) triangles")
        self.normals = cross / lengths
        self.material_index = np.concatenate(
            [surface_material, np.zeros(len(light_triangles), dtype=np.int64)]).astype(np.int64)
        self.triangle_light = np.concatenate(
            [np.full(len(surface_triangles), -1, dtype=np.int64), np.asarray(light_owner, dtype=np.int64)])
        self.albedo = np.asarray([m.albedo for m in description.materials], dtype=np.float64).reshape(-1, 3)
        self.exponent = np.asarray([m.exponent for m in description.materials], dtype=np.float64)
        if description.emissive:
            emitters = torch.tensor(np.stack(light_triangles), dtype=torch.float64)  # [L, 3, 3]
            self.lights = TriangleLights(emitters[:, 0], emitters[:, 1] - emitters[:, 0], emitters[:, 2] - emitters[:, 0],
                                         torch.tensor(np.asarray(light_radiance), dtype=torch.float64))
        else:
            self.lights = QuadLights(
                torch.tensor(np.stack([l.corner for l in description.lights]), dtype=torch.float64),
                torch.tensor(np.stack([l.edge_u for l in description.lights]), dtype=torch.float64),
                torch.tensor(np.stack([l.edge_v for l in description.lights]), dtype=torch.float64),
                torch.tensor(np.asarray([l.radiance for l in description.lights]), dtype=torch.float64),
            )
        flat = self.triangles.reshape(-1, 3)
        self.bounds = torch.tensor(np.stack([flat.min(0), flat.max(0)]), dtype=torch.float64)
        diagonal = float(np.linalg.norm(flat.max(0) - flat.min(0)))
        self.ray_offset = RAY_OFFSET_SCALE * diagonal
        self.camera = camera
        self.config = config
        self.description = description
        workers = default_ray_workers() if workers is None else workers
        self.tracer = RayTracer(self.triangles.astype(np.float32), workers=workers, chunk_rays=chunk_rays)
        self._triangle_light_padded = np.append(self.triangle_light, -1)  # index -1 (a miss) -> -1
        self._light_normals_f32 = self.lights.normal.to(torch.float32)
        self._kernel_scene = None
        self._kernel_lock = threading.Lock()

    # -------------------------------------------------------------------------------- tracing
    @property
    def ray_workers(self) -> int:
        """Ray-tracing processes of the scene (the default number of pixel-block threads)."""
        return self.tracer.workers

    def prepare_concurrent_queries(self) -> None:
        """Get ready for up to ``ray_workers`` threads querying at once (one helper process each,
        :meth:`RayTracer.concurrent`)."""
        self.tracer.concurrent()

    def kernel_scene(self):
        """The :class:`mislab.scenes.compiled.KernelScene` of the compiled render path (its own embree scene
        of the same triangles, built on first use; identical hits to :attr:`tracer`), or None when the
        embree library cannot be loaded for compiled kernels. Quad and triangle emitters (the kernel's
        emitter table has a row layout for each; only uniform-area sampling and the BSDF have compiled
        forms for triangle emitters -- other techniques keep the scene on the torch path)."""
        with self._kernel_lock:
            if self._kernel_scene is None:
                from mislab.scenes import embree
                from mislab.scenes.compiled import KernelScene

                if not embree.available():
                    return None
                from mislab.scenes.compiled import emitter_query_triangles

                emitter_triangles, emitter_of_triangle = emitter_query_triangles(self.lights)
                self._kernel_scene = KernelScene(
                    embree=embree.EmbreeTriangles(self.triangles.astype(np.float32)),
                    triangle_light=np.ascontiguousarray(self.triangle_light, dtype=np.int64),
                    lights=self.lights,
                    emitter_normal32=np.ascontiguousarray(self._light_normals_f32.numpy()),
                    emitter_query=embree.EmbreeTriangles(emitter_triangles, collect_hits=True),
                    emitter_of_triangle=emitter_of_triangle)
            return self._kernel_scene

    def first_hit_light(self, position: Tensor, normal: Tensor, directions: Tensor, offset: float = 0.0) -> Tensor:
        """Which light the ray from each point first hits ON ITS EMITTING SIDE, or -1.

        position, normal: [P, 3] (normal: unit, facing the side the rays leave from);
        directions: [P, S, 3] unit. Rays start at position + offset * normal (metres); points from
        :meth:`shading_points` are already lifted off their surface, so the default offset is 0.
        Returns [P, S] int64. Rays with n . w <= 0 or non-finite directions return -1 (their cosine
        factor is 0 anyway). The closest hit decides: a light behind another surface (or behind
        another light) is not seen.

        Every ray is traced, without compaction (rays with n . w <= 0, a few percent, are traced along
        the normal and discarded), so no boolean indexing of [P, S, 3] tensors is needed.
        """
        points_count, sample_count = directions.shape[:2]
        directions32 = directions.to(torch.float32)
        normal32 = normal.to(torch.float32)
        traced = torch.bmm(directions, normal[:, :, None].to(directions.dtype)).squeeze(-1) > 0  # NaN: False
        origin = position + offset * normal if offset else position
        # rays are data for embree (a hit index carries no gradient): detached, so any grad mode works
        ray_directions = torch.where(traced[..., None], directions32, normal32[:, None, :]).reshape(-1, 3).detach()
        origins = origin.to(torch.float32)[:, None, :].expand(points_count, sample_count, 3).reshape(-1, 3)
        triangle = self.tracer.first_hit(origins.detach().numpy(), ray_directions.numpy())
        # MISS (-1) indexes the appended sentinel entry -1 of the padded table
        light = torch.from_numpy(self._triangle_light_padded[triangle].astype(np.int64, copy=False))
        light = light.reshape(points_count, sample_count)
        seen = light >= 0
        # emitting side only: w . n_light < 0 (float32)
        facing = (directions32 * self._light_normals_f32[light.clamp(min=0)]).sum(-1) < 0
        return torch.where(traced & seen & facing, light, torch.full((), -1, dtype=torch.int64))

    # ---------------------------------------------------------------------------- primary rays
    def shading_points(self, dtype: torch.dtype = torch.float64) -> PrimaryHits:
        """Trace one primary ray through each pixel centre; see :class:`PrimaryHits`.

        dtype: torch.float32 or torch.float64 for the returned tensors.
        """
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        origins, directions = self.camera.primary_rays()
        triangle, _ = self.tracer.hit_distance(origins.astype(np.float32), directions.astype(np.float32))
        triangle = triangle.astype(np.int64)
        hit = triangle != MISS
        safe = np.where(hit, triangle, 0)
        light = np.where(hit, self.triangle_light[safe], -1)
        emitter = light >= 0
        surface = hit & ~emitter
        # Hit position recomputed in float64 from the triangle plane (embree's t is float32).
        normal = self.normals[safe]
        denominator = np.einsum("rc,rc->r", directions, normal)
        denominator = np.where(np.abs(denominator) > 1e-12, denominator, 1e-12)
        distance = np.einsum("rc,rc->r", self.triangles[safe, 0] - origins, normal) / denominator
        facing_camera = np.where(denominator[:, None] < 0, normal, -normal)
        position = origins + distance[:, None] * directions + self.ray_offset * facing_camera
        emission = np.zeros_like(directions)
        front = emitter & (denominator < 0)
        emission[front] = self.lights.radiance.numpy()[light[front]]
        height, width = self.camera.height, self.camera.width
        pixel_index = np.nonzero(surface)[0]
        material = self.material_index[safe[pixel_index]]
        points = ShadingPoints(
            position=torch.tensor(position[pixel_index], dtype=dtype),
            normal=torch.tensor(facing_camera[pixel_index], dtype=dtype),
            wo=torch.tensor(-directions[pixel_index], dtype=dtype),
            albedo=torch.tensor(self.albedo[material], dtype=dtype),
            exponent=torch.tensor(self.exponent[material], dtype=dtype),
        )
        return PrimaryHits(
            points=points,
            pixel_index=torch.from_numpy(pixel_index.astype(np.int64)),
            shading_mask=torch.from_numpy(surface.reshape(height, width)),
            emitter_mask=torch.from_numpy(emitter.reshape(height, width)),
            emission=torch.tensor(emission.reshape(height, width, 3), dtype=dtype),
        )

    def close(self) -> None:
        """Stop the ray-tracing helper processes and release the compiled path's embree scene."""
        self.tracer.close()
        with self._kernel_lock:
            if self._kernel_scene is not None:
                self._kernel_scene.embree.close()
                self._kernel_scene.emitter_query.close()
                self._kernel_scene = None


def build_scene(config: Mapping[str, Any] | str | SceneConfig, workers: int | None = None) -> Scene:
    """Scene from a scene config (see :mod:`mislab.scenes.config`; any registered scene type, plugins
    included); ConfigError names a bad key.

    workers: ray-tracing processes (1 = trace in the calling process only; default
    :func:`default_ray_workers`, i.e. ``$MISLAB_RAY_WORKERS`` or 2).
    """
    model = parse_scene_config(config)
    description = model.entry.build(model.options)
    if description.emitter_count() != model.count_lights():  # the options model must know its lights
        raise RuntimeError(f"scene {model.type!r}: built {description.emitter_count()} lights, its options model "
                           f"reports {model.count_lights()}")
    camera = PinholeCamera(**model.camera_settings())
    return Scene(description, camera, config=model, workers=workers)
