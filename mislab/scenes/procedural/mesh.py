"""``type: mesh`` -- a scene of your own from mesh files (OBJ, PLY, glTF/GLB, STL, through trimesh).

Not procedural: the geometry comes from files, everything else from the YAML block::

    scene:
      type: mesh
      width: 96
      height: 72
      meshes:
        - {file: room.obj, materials: {walls: {albedo: [0.7, 0.7, 0.7]},
                                      floor: {albedo: [0.5, 0.4, 0.3]},
                                      metal: {albedo: [0.6, 0.6, 0.6], exponent: 60}}}
        - {file: table.ply, material: {albedo: [0.4, 0.3, 0.2]}}
        - {file: lamp.ply, radiance: [12, 11, 9]}             # an emissive mesh: one emitter per triangle
      lights:                                                 # rectangles (optional)
        - {center: [0, 2.4, 0], normal: [0, -1, 0], size: [0.4, 0.4], radiance: [8, 8, 8]}
      camera: {position: [0, 1.2, 3.5], look_at: [0, 0.8, 0], vertical_fov: 55}

* ``file``: a path, relative to the config file's directory (:func:`mislab.config.load_config` makes
  every ``file`` of a scene block absolute; from Python, relative to ``base_directory`` or the current
  directory). Every node of the file's
  scene graph is placed with its transform, then ``scale`` and ``translate`` of the entry apply.
* A material per mesh (``material``) or per material name in the file (``materials``: OBJ ``usemtl``
  names, glTF material names; every name in the file must be in the map). A material is Lambertian
  ``albedo`` (RGB, each <= 1) with an optional normalized Phong ``exponent`` (0 = Lambertian). Colours
  and textures in the files are not read.
* ``radiance`` makes the mesh an emitter instead: each triangle is a one-sided diffuse emitter on the
  side of (v1 - v0) x (v2 - v0) (counter-clockwise seen from the lit side: the usual outward normal).
* ``lights``: rectangles (centre, emitting normal, size u x v, radiance), as the procedural scenes have.
* ``camera``: ``position`` and ``look_at`` are required (``up`` defaults to +y, ``vertical_fov`` to 50).

Emitters: without emissive meshes the rectangles are the emitters (quad lights, compiled render
path). With any emissive mesh every emitter is a triangle (:class:`~mislab.techniques.geometry.TriangleLights`):
each rectangle becomes two triangles, listed first, then the meshes' triangles in file order; such a
scene renders through the torch path (the compiled kernel has no triangle emitters yet).

Errors name the key or the file and come at validation, before any work: a missing file, a file
trimesh cannot load (or with no triangles), a material name not in the map, a degenerate
(zero-area) triangle of an emissive mesh, a scene without emitters. Degenerate triangles of surface
meshes are dropped (they cannot be hit). Validation loads every file once (cached by path, size and
modification time) and records the files' sha256 in ``digest``, so a changed file gets a new
reference image.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from mislab.registry import Options
from mislab.scenes.description import SceneDescription
from mislab.scenes.registry import RGB, SCENES, ReferenceSettings, SceneOptions, SceneType, Vector3

__all__ = ["MeshSceneOptions", "MeshEntry", "MeshMaterial", "RectangleLight", "build_mesh_scene", "load_mesh_file"]


class MeshMaterial(Options):
    """A surface material: Lambertian albedo, optional normalized Phong exponent."""

    albedo: RGB = Field(description="RGB reflectance, each in [0, 1]")
    exponent: Annotated[float, Field(ge=0)] = Field(0.0, description="normalized Phong exponent (0: Lambertian)")

    @model_validator(mode="after")
    def _albedo_at_most_one(self) -> "MeshMaterial":
        if any(a > 1 for a in self.albedo):
            raise ValueError("albedo: components must be <= 1")
        return self


class MeshEntry(Options):
    """One mesh file: a surface (``material`` or ``materials``) or an emitter (``radiance``)."""

    file: str = Field(description="mesh file (OBJ, PLY, glTF/GLB, STL), relative to the config file")
    material: MeshMaterial | None = Field(None, description="one material for every triangle of the file")
    materials: dict[str, MeshMaterial] | None = Field(None, description="material per material name in the file")
    radiance: RGB | None = Field(None, description="RGB radiance: the mesh is an emitter (one per triangle)")
    scale: Annotated[float, Field(gt=0)] = Field(1.0, description="uniform scale applied after the file's transforms")
    translate: Vector3 = Field((0.0, 0.0, 0.0), description="translation applied after the scale, metres")

    @model_validator(mode="after")
    def _one_role(self) -> "MeshEntry":
        given = [name for name in ("material", "materials", "radiance") if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(f"material: give exactly one of material, materials (surfaces) or radiance "
                             f"(an emitter); got {given or 'none'}")
        if self.radiance is not None and not any(r > 0 for r in self.radiance):
            raise ValueError("radiance: an emissive mesh needs a positive radiance in some channel")
        return self


class RectangleLight(Options):
    """A one-sided rectangular emitter."""

    center: Vector3 = Field(description="centre, metres")
    normal: Vector3 = Field(description="emitting direction (any length > 0)")
    size: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = Field(
        description="extent (u, v), metres")
    radiance: RGB = Field(description="RGB radiance, W/(m^2 sr)")
    up: Vector3 = Field((0.0, 1.0, 0.0), description="hint for the v axis (replaced when parallel to the normal)")

    @model_validator(mode="after")
    def _emitting(self) -> "RectangleLight":
        if float(np.linalg.norm(self.normal)) == 0:
            raise ValueError("normal: must not be zero")
        if not any(r > 0 for r in self.radiance):
            raise ValueError("radiance: a light needs a positive radiance in some channel")
        return self


@functools.lru_cache(maxsize=32)
def _load_cached(path: str, size: int, mtime: int) -> tuple[tuple[np.ndarray, str | None], ...]:
    import trimesh

    scene = trimesh.load(path, force="scene", process=False)
    groups = []
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        geometry = scene.geometry[geometry_name]
        if not hasattr(geometry, "faces") or len(geometry.faces) == 0:
            continue
        vertices = np.asarray(geometry.vertices, dtype=np.float64) @ transform[:3, :3].T + transform[:3, 3]
        triangles = vertices[np.asarray(geometry.faces, dtype=np.int64)]
        material = getattr(getattr(geometry, "visual", None), "material", None)
        name = getattr(material, "name", None)
        triangles.setflags(write=False)
        groups.append((triangles, name if isinstance(name, str) and name else None))
    return tuple(groups)


def load_mesh_file(path: Path, where: str) -> tuple[tuple[np.ndarray, str | None], ...]:
    """The triangle groups of a mesh file: ((triangles [T, 3, 3] world, material name or None), ...),
    one per placed geometry of the file's scene graph. ValueError naming ``where`` when the file is
    missing, cannot be loaded or holds no triangles."""
    if not path.is_file():
        raise ValueError(f"{where}: file '{path}' does not exist")
    stat = path.stat()
    try:
        groups = _load_cached(str(path), stat.st_size, stat.st_mtime_ns)
    except Exception as error:  # trimesh raises many types for a bad file
        raise ValueError(f"{where}: cannot load '{path}' as a mesh ({type(error).__name__}: {error})") from None
    if not groups:
        raise ValueError(f"{where}: '{path}' holds no triangles (is it a mesh file?)")
    return groups


def _area(triangles: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)


class MeshSceneOptions(SceneOptions):
    """A scene from mesh files: materials per mesh or per material name, emissive meshes, rectangle lights."""

    meshes: list[MeshEntry] = Field(min_length=1, description="mesh files with a material or a radiance each")
    lights: list[RectangleLight] = Field([], description="rectangular emitters")
    base_directory: str | None = Field(None, description="directory relative files are resolved against (default: "
                                       "the current directory; a config file's own paths are made absolute against "
                                       "its directory when it is loaded)")
    digest: str = Field("", description="sha256 of the mesh files (computed at validation; keys the reference cache)")

    def _path(self, number: int) -> Path:
        path = Path(os.path.expanduser(self.meshes[number].file))
        if not path.is_absolute():
            path = Path(self.base_directory or os.getcwd()) / path
        return path

    def _groups(self, number: int):
        return load_mesh_file(self._path(number), f"meshes[{number}].file")

    def _emissive_triangles(self, number: int) -> np.ndarray:
        entry = self.meshes[number]
        triangles = np.concatenate([group[0] for group in self._groups(number)]) * entry.scale \
            + np.asarray(entry.translate, dtype=np.float64)
        return triangles

    def count_lights(self) -> int:
        emissive = [n for n, entry in enumerate(self.meshes) if entry.radiance is not None]
        if not emissive:
            return len(self.lights)
        return 2 * len(self.lights) + sum(len(self._emissive_triangles(n)) for n in emissive)

    def default_camera(self) -> dict[str, Any]:
        return dict(position=(0.0, 0.0, 1.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), vertical_fov=50.0)

    @model_validator(mode="after")
    def _files(self) -> "MeshSceneOptions":
        for key in ("position", "look_at"):
            if getattr(self.camera, key) is None:
                raise ValueError(f"camera.{key}: required for a mesh scene")
        digest = hashlib.sha256()
        emitters = len(self.lights)
        for number, entry in enumerate(self.meshes):
            groups = self._groups(number)  # errors name meshes[i].file
            digest.update(self._path(number).read_bytes())
            if entry.radiance is not None:
                triangles = self._emissive_triangles(number)
                area = _area(triangles)
                degenerate = np.nonzero(~(area > 1e-12 * max(1.0, float(np.abs(triangles).max())) ** 2))[0]
                if degenerate.size:
                    raise ValueError(f"meshes[{number}].radiance: the emissive mesh '{entry.file}' has "
                                     f"{degenerate.size} degenerate (zero-area) triangle(s), first: triangle "
                                     f"{int(degenerate[0])}; remove them from the file")
                emitters += len(triangles)
            elif entry.materials is not None:
                names = sorted({name for _, name in groups if name is not None})
                if any(name is None for _, name in groups):
                    raise ValueError(f"meshes[{number}].materials: '{entry.file}' has triangles without a material "
                                     "name; give one material (material: {albedo: ...}) instead")
                missing = [name for name in names if name not in entry.materials]
                if missing:
                    raise ValueError(f"meshes[{number}].materials: material name(s) {missing} of '{entry.file}' "
                                     f"are not in the map (it has {sorted(entry.materials)}; the file has {names})")
        if emitters == 0:
            raise ValueError("lights: the scene has no emitter: add a rectangle under lights or give a mesh a radiance")
        object.__setattr__(self, "digest", digest.hexdigest()[:16])
        return self


def build_mesh_scene(options: MeshSceneOptions) -> SceneDescription:
    scene = SceneDescription()
    for number, entry in enumerate(options.meshes):
        if entry.radiance is not None:
            scene.add_emissive_mesh(options._emissive_triangles(number), entry.radiance)  # noqa: SLF001 (own options)
            continue
        one = scene.material(entry.material.albedo, entry.material.exponent) if entry.material is not None else None
        by_name = {}
        for triangles, name in options._groups(number):  # noqa: SLF001
            triangles = triangles * entry.scale + np.asarray(entry.translate, dtype=np.float64)
            triangles = triangles[_area(triangles) > 0]  # degenerate surface triangles cannot be hit
            if len(triangles) == 0:
                continue
            if one is None:
                if name not in by_name:
                    material = entry.materials[name]
                    by_name[name] = scene.material(material.albedo, material.exponent)
                material_index = by_name[name]
            else:
                material_index = one
            scene.triangles.append(triangles)
            scene.material_index.append(np.full(len(triangles), material_index, dtype=np.int64))
    for light in options.lights:
        scene.add_light(light.center, light.normal, light.size[0], light.size[1], light.radiance, up_hint=light.up)
    scene.camera = options.camera_settings()
    return scene


EXAMPLE_DIRECTORY = Path(__file__).resolve().parents[1] / "data" / "mesh_example"
"""The shipped example meshes (scripts/make_mesh_example.py): room.obj (materials floor, walls, wood), lamp.ply."""

EXAMPLE_MESHES = [
    {"file": "room.obj", "materials": {"floor": {"albedo": [0.55, 0.45, 0.35]}, "walls": {"albedo": [0.7, 0.7, 0.7]},
                                       "wood": {"albedo": [0.5, 0.35, 0.2], "exponent": 20.0}}},
    {"file": "lamp.ply", "radiance": [30.0, 27.0, 22.0]},
]

SCENES.register(SceneType(
    name="mesh", options=MeshSceneOptions, build=build_mesh_scene,
    summary="your own scene from mesh files (OBJ, PLY, glTF/GLB, STL): materials, emissive meshes, rectangles",
    reference=ReferenceSettings(light_samples=16, batches=4),
    examples=({"width": 32, "height": 24, "base_directory": str(EXAMPLE_DIRECTORY), "meshes": EXAMPLE_MESHES,
               "lights": [{"center": [-1.98, 1.5, -0.6], "normal": [1, 0, 0], "size": [0.8, 0.6],
                           "radiance": [3.0, 3.0, 3.5]}],
               "camera": {"position": [0.0, 1.4, 3.4], "look_at": [0.0, 0.9, -0.6], "vertical_fov": 60.0}},
              {"width": 24, "height": 18, "base_directory": str(EXAMPLE_DIRECTORY),
               "meshes": [{"file": "room.obj", "material": {"albedo": [0.6, 0.6, 0.6]}}],
               "lights": [{"center": [0.0, 2.55, -0.5], "normal": [0, -1, 0], "size": [0.5, 0.5],
                           "radiance": [8.0, 8.0, 8.0]}],
               "camera": {"position": [0.0, 1.4, 3.4], "look_at": [0.0, 0.9, -0.6]}}),
))
