"""``type: mitsuba`` -- a Mitsuba 3 scene file, loaded by Mitsuba's own XML loader; and the exporter.

    scene: {type: mitsuba, file: scenes/staircase/scene.xml}          # width / height: the film's

Needs the optional extra ``mitsuba`` (``pip install mitsuba``; the ``scalar_rgb`` variant is used, and
imported only when such a scene is validated). :func:`load_mitsuba_file` converts what Mitsuba loaded:

* every shape's triangle buffer (world space: meshes, ``rectangle``, ``cube``) becomes mislab geometry;
  ``sphere`` (320 triangles) and ``disk`` (64) are tessellated here, other analytic shapes are dropped
  (listed); a ``rectangle`` with an ``area`` emitter becomes a rectangular light (exact: its
  ``to_world``); any other shape with an ``area`` emitter becomes an emissive mesh (one triangle
  emitter per triangle) -- with any such mesh, every emitter is a triangle (as for ``type: mesh``);
  emitters are numbered in the natural order of their shape ids (Mitsuba does not keep the file order);
* BSDFs map to the nearest supported model: ``diffuse`` -> Lambertian; ``twosided`` -> its inner BSDF
  (mislab surfaces are two-sided); ``roughconductor`` / ``roughplastic``' specular part -> normalized
  Phong with exponent 2 / alpha^2 - 2 (the Beckmann-Phong correspondence, Walter et al. 2007) and the
  specular reflectance as albedo; ``conductor`` -> Phong exponent 1000; ``plastic`` / ``roughplastic``
  / ``principled`` -> Lambertian with the diffuse reflectance / base colour; a textured reflectance
  -> its mean; anything else -> black Lambertian. Every approximation made is listed
  (:attr:`MitsubaScene.approximations`) and printed once per loaded file;
* the ``perspective`` sensor (the first sensor) becomes the pinhole camera (position, look-at, up,
  vertical field of view from Mitsuba's ``x_fov`` and the film's aspect); emitters other than
  area emitters (point, spot, environment, ...) are dropped, and listed.

:func:`write_mitsuba_xml` writes a mislab scene as a Mitsuba 3 XML file (PLY meshes beside it; lights
as ``rectangle`` shapes with one-sided ``area`` emitters and a black BSDF; Phong surfaces as Beckmann
``roughconductor`` with alpha = sqrt(2 / (k + 2)), so that loading gives the exponent back; the
pinhole camera as ``perspective``): tests round-trip every procedural scene through it, and
``scripts/validate_mitsuba.py`` renders the same scenes with Mitsuba's ``direct`` integrator.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import re
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from mislab.scenes.description import Light, SceneDescription
from mislab.scenes.registry import SCENES, ReferenceSettings, SceneOptions, SceneType

__all__ = ["MitsubaSceneOptions", "MitsubaScene", "load_mitsuba_file", "write_mitsuba_xml", "build_mitsuba_scene"]

CONDUCTOR_EXPONENT = 1000.0
"""Phong exponent given to a smooth ``conductor`` (a mirror; mislab has no delta BSDF)."""


@dataclasses.dataclass(frozen=True)
class MitsubaScene:
    """What a Mitsuba file converts to: surfaces [(triangles [T, 3, 3], albedo, exponent)], rectangles
    (mislab Lights), emissive meshes [(triangles, radiance)], camera settings (position, look_at, up,
    vertical_fov, width, height) and the list of approximations made."""

    surfaces: tuple
    rectangles: tuple
    emissive: tuple
    camera: dict
    approximations: tuple

    def emitter_count(self) -> int:
        if not self.emissive:
            return len(self.rectangles)
        return 2 * len(self.rectangles) + sum(len(triangles) for triangles, _ in self.emissive)


def _mitsuba():
    try:
        import mitsuba as mi
    except ImportError:
        raise ValueError("type: a 'mitsuba' scene needs the optional Mitsuba 3 package: pip install mitsuba "
                         "(or the 'mitsuba' extra of mislab)") from None
    if mi.variant() != "scalar_rgb":
        mi.set_variant("scalar_rgb")
    return mi


def _class_names(obj) -> list[str]:
    """Mitsuba plugin class names in an object's description, outermost first (TwoSided, SmoothDiffuse)."""
    return re.findall(r"([A-Z][A-Za-z]+)\[", str(obj))


def _rgb(value) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.repeat(array, 3) if array.size == 1 else array[:3]


def _parameter(params, suffix: str, where: str, notes: list[str]) -> np.ndarray | None:
    """RGB value of the first parameter ending in ``suffix`` + '.value' (a texture: its mean, noted)."""
    for key in params.keys():
        if key.endswith(suffix + ".value"):
            return _rgb(params[key])
    for key in params.keys():
        if key.endswith(suffix + ".data"):
            data = np.asarray(params[key], dtype=np.float64)
            notes.append(f"{where}: textured {suffix} replaced by its mean")
            return _rgb(data.reshape(-1, data.shape[-1]).mean(0) if data.ndim > 1 else data.mean())
    return None


def _material(bsdf, where: str, notes: list[str]) -> tuple[np.ndarray, float]:
    """(albedo [3], Phong exponent) of a Mitsuba BSDF (module docstring), notes appended."""
    mi = _mitsuba()
    names = [n for n in _class_names(bsdf) if n not in ("TwoSided", "UniformSpectrum", "SRGBReflectanceSpectrum",
                                                         "Bitmap", "BitmapTexture", "Transform")]
    params = mi.traverse(bsdf)
    kind = names[0] if names else "unknown"
    if kind == "SmoothDiffuse":
        albedo = _parameter(params, "reflectance", where, notes)
        return (np.zeros(3) if albedo is None else albedo), 0.0
    if kind == "RoughConductor":
        alpha = float(np.asarray(params[next(k for k in params.keys() if k.endswith("alpha.value"))]).reshape(-1)[0]) \
            if any(k.endswith("alpha.value") for k in params.keys()) else 0.1
        albedo = _parameter(params, "specular_reflectance", where, notes)
        exponent = max(2.0 / (alpha * alpha) - 2.0, 0.0)
        notes.append(f"{where}: rough conductor (alpha {alpha:.6g}) -> normalized Phong, exponent {exponent:.6g}")
        return (np.ones(3) if albedo is None else albedo), exponent
    if kind == "SmoothConductor":
        albedo = _parameter(params, "specular_reflectance", where, notes)
        notes.append(f"{where}: smooth conductor -> normalized Phong, exponent {CONDUCTOR_EXPONENT:g}")
        return (np.ones(3) if albedo is None else albedo), CONDUCTOR_EXPONENT
    if kind in ("SmoothPlastic", "RoughPlastic", "Principled", "PrincipledThin"):
        albedo = _parameter(params, "diffuse_reflectance" if "Plastic" in kind else "base_color", where, notes)
        notes.append(f"{where}: {kind} -> Lambertian with its diffuse reflectance (specular part dropped)")
        return (np.full(3, 0.5) if albedo is None else albedo), 0.0
    notes.append(f"{where}: BSDF {kind} is not supported -> black Lambertian")
    return np.zeros(3), 0.0


def _unit_sphere() -> np.ndarray:
    """Mitsuba's ``sphere`` (unit sphere at the origin, to_world holds centre and radius): 320 outward triangles."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return np.asarray(mesh.vertices)[np.asarray(mesh.faces)]


def _unit_disk(segments: int = 64) -> np.ndarray:
    """Mitsuba's ``disk`` (unit disk in the xy plane, normal +z): a fan of counter-clockwise triangles."""
    angle = np.linspace(0, 2 * np.pi, segments + 1)
    rim = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=-1)
    return np.stack([np.zeros((segments, 3)), rim[:-1], rim[1:]], axis=1)


_TESSELLATED = {"Sphere": _unit_sphere, "Disk": _unit_disk}
"""Mitsuba's analytic shapes without a triangle buffer that are tessellated (others are dropped, listed)."""


def _convert(mi, scene, path: Path) -> MitsubaScene:
    notes: list[str] = []
    surfaces, rectangles, emissive = [], [], []
    def natural(shape):  # shape ids in natural order ('light_2' before 'light_10'): the emitters' order
        return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", shape.id() or "")]

    for number, shape in enumerate(sorted(scene.shapes(), key=natural)):
        where = f"shape {shape.id() or number}"
        kind = _class_names(shape)[0] if _class_names(shape) else "shape"
        if hasattr(shape, "vertex_positions_buffer"):
            vertices = np.asarray(shape.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
            faces = np.asarray(shape.faces_buffer(), dtype=np.int64).reshape(-1, 3)
            triangles = vertices[faces]
        elif kind in _TESSELLATED:
            matrix = np.asarray(mi.traverse(shape)["to_world"].matrix, dtype=np.float64)
            local = _TESSELLATED[kind]()
            triangles = local @ matrix[:3, :3].T + matrix[:3, 3]
            if np.linalg.det(matrix[:3, :3]) < 0:  # a mirroring transform: keep the outward winding
                triangles = triangles[:, [0, 2, 1]]
            notes.append(f"{where}: {kind} tessellated into {len(triangles)} triangles")
        else:
            notes.append(f"{where}: {kind} has no triangle buffer -> dropped")
            continue
        if shape.is_emitter():
            emitter = shape.emitter()
            params = mi.traverse(emitter)
            radiance = _parameter(params, "radiance", where, notes)
            radiance = np.zeros(3) if radiance is None else radiance
            if kind == "Rectangle":
                matrix = np.asarray(mi.traverse(shape)["to_world"].matrix, dtype=np.float64)
                corner = matrix[:3, :3] @ np.array([-1.0, -1.0, 0.0]) + matrix[:3, 3]
                edge_u, edge_v = 2 * matrix[:3, 0], 2 * matrix[:3, 1]
                normal = np.linalg.inv(matrix[:3, :3]).T @ np.array([0.0, 0.0, 1.0])  # Mitsuba's emitting side
                if np.dot(np.cross(edge_u, edge_v), normal) < 0:  # mislab emits towards edge_u x edge_v
                    corner, edge_u, edge_v = corner, edge_v, edge_u
                rectangles.append(Light(corner, edge_u, edge_v, tuple(float(r) for r in radiance)))
            else:
                emissive.append((triangles, tuple(float(r) for r in radiance)))
            continue
        albedo, exponent = _material(shape.bsdf(), where, notes)
        if (albedo > 1).any():
            notes.append(f"{where}: albedo {albedo.tolist()} clamped to 1")
            albedo = np.minimum(albedo, 1.0)
        surfaces.append((triangles, tuple(float(a) for a in albedo), float(exponent)))
    for emitter in scene.emitters():
        names = _class_names(emitter)
        if names and names[0] != "AreaLight":
            notes.append(f"emitter {emitter.id() or names[0]}: {names[0]} is not supported -> dropped")
    sensors = scene.sensors()
    if not sensors:
        raise ValueError(f"file: '{path}' has no sensor (mislab needs a perspective camera)")
    sensor = sensors[0]
    sensor_kind = _class_names(sensor)[0] if _class_names(sensor) else "sensor"
    params = mi.traverse(sensor)
    if "x_fov" not in params.keys():
        raise ValueError(f"file: '{path}': sensor {sensor_kind} is not a perspective camera")
    if sensor_kind != "PerspectiveCamera":
        notes.append(f"sensor: {sensor_kind} -> pinhole camera (depth of field dropped)")
    matrix = np.asarray(params["to_world"].matrix, dtype=np.float64)
    width, height = (int(v) for v in sensor.film().size())
    x_fov = math.radians(float(np.asarray(params["x_fov"]).reshape(-1)[0]))
    vertical = math.degrees(2 * math.atan(math.tan(x_fov / 2) * height / width))
    position = matrix[:3, 3]
    camera = dict(position=tuple(position.tolist()), look_at=tuple((position + matrix[:3, 2]).tolist()),
                  up=tuple(matrix[:3, 1].tolist()), vertical_fov=vertical, width=width, height=height)
    return MitsubaScene(tuple(surfaces), tuple(rectangles), tuple(emissive), camera, tuple(notes))


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, size: int, mtime: int) -> MitsubaScene:
    mi = _mitsuba()
    try:
        scene = mi.load_file(path)
    except Exception as error:  # Mitsuba raises RuntimeError with its parser's message
        raise ValueError(f"file: Mitsuba cannot load '{path}': {str(error).strip().splitlines()[-1]}") from None
    converted = _convert(mi, scene, Path(path))
    if converted.approximations:
        print(f"mislab: {path}: approximations made converting the Mitsuba scene:\n  "
              + "\n  ".join(converted.approximations), file=sys.stderr)
    return converted


def load_mitsuba_file(path: str | os.PathLike) -> MitsubaScene:
    """The :class:`MitsubaScene` of a Mitsuba 3 scene file (cached by path, size and modification time).
    ValueError naming ``file`` when it is missing or Mitsuba cannot load it."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"file: '{path}' does not exist")
    stat = path.stat()
    return _load_cached(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


class MitsubaSceneOptions(SceneOptions):
    """A Mitsuba 3 scene file (XML), loaded by Mitsuba's own loader (the optional ``mitsuba`` package)."""

    file: str = Field(description="the Mitsuba 3 scene file (XML), relative to the config file")
    width: Annotated[int, Field(ge=1, le=4096)] | None = Field(None, description="image width (default: the film's)")
    height: Annotated[int, Field(ge=1, le=4096)] | None = Field(None, description="image height (default: the film's)")
    base_directory: str | None = Field(None, description="directory relative files are resolved against (default: "
                                       "the current directory; a config file's own paths are made absolute against "
                                       "its directory when it is loaded)")
    digest: str = Field("", description="sha256 of the scene file (computed at validation; keys the reference cache)")

    def path(self) -> Path:
        path = Path(os.path.expanduser(self.file))
        return path if path.is_absolute() else Path(self.base_directory or os.getcwd()) / path

    def loaded(self) -> MitsubaScene:
        return load_mitsuba_file(self.path())

    def count_lights(self) -> int:
        return self.loaded().emitter_count()

    def default_camera(self) -> dict[str, Any]:
        camera = dict(self.loaded().camera)
        camera.pop("width"), camera.pop("height")
        return camera

    def camera_settings(self) -> dict[str, Any]:
        settings = super().camera_settings()
        film = self.loaded().camera
        settings["width"] = self.width if self.width is not None else film["width"]
        settings["height"] = self.height if self.height is not None else film["height"]
        return settings

    @model_validator(mode="before")
    @classmethod
    def _load_first(cls, values: Any) -> Any:
        # the camera check of SceneOptions needs the file: load it (errors name 'file') before the fields
        if isinstance(values, dict) and isinstance(values.get("file"), str):
            path = Path(os.path.expanduser(values["file"]))
            if not path.is_absolute():
                path = Path(values.get("base_directory") or os.getcwd()) / path
            load_mitsuba_file(path)
        return values

    @model_validator(mode="after")
    def _emitters(self) -> "MitsubaSceneOptions":
        loaded = self.loaded()
        if loaded.emitter_count() == 0:
            raise ValueError(f"file: '{self.path()}' has no area emitter mislab can use")
        if not loaded.surfaces:
            raise ValueError(f"file: '{self.path()}' has no surfaces")
        object.__setattr__(self, "digest", hashlib.sha256(self.path().read_bytes()).hexdigest()[:16])
        return self


def build_mitsuba_scene(options: MitsubaSceneOptions) -> SceneDescription:
    loaded = options.loaded()
    description = SceneDescription()
    for triangles, albedo, exponent in loaded.surfaces:
        triangles = triangles[np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0],
                                                      triangles[:, 2] - triangles[:, 0]), axis=1) > 0]
        if len(triangles):
            material = description.material(albedo, exponent)
            description.triangles.append(triangles)
            description.material_index.append(np.full(len(triangles), material, dtype=np.int64))
    description.lights.extend(loaded.rectangles)
    for triangles, radiance in loaded.emissive:
        description.add_emissive_mesh(triangles, radiance)
    description.camera = options.camera_settings()
    return description


SCENES.register(SceneType(
    name="mitsuba", options=MitsubaSceneOptions, build=build_mitsuba_scene,
    summary="a Mitsuba 3 scene file through Mitsuba's own XML loader (optional mitsuba package)",
    reference=ReferenceSettings(light_samples=16, batches=4),
    examples=(),
))


# ------------------------------------------------------------------------------------------ exporter


def _vector(values) -> str:
    return ", ".join(repr(float(v)) for v in values)


def write_mitsuba_xml(scene, path: str | os.PathLike, phong: str = "roughconductor", sample_count: int = 16) -> Path:
    """Write ``scene`` (a :class:`mislab.scenes.scene.Scene` with quad lights) as a Mitsuba 3 XML file at
    ``path``, one binary PLY per material beside it (module docstring). ``phong``: ``roughconductor``
    (Beckmann, alpha = sqrt(2 / (k + 2)): loads back as the same exponent) or ``black`` (black diffuse:
    Mitsuba has no normalized Phong, for image comparisons that leave those pixels out). Numbers are
    written with 17 digits (Mitsuba stores float32). Returns the path."""
    import trimesh

    from mislab.outputs import atomic_write, write_text
    from mislab.techniques.geometry import QuadLights

    if not isinstance(scene.lights, QuadLights):
        raise ValueError("scene: the exporter writes rectangular lights; this scene has triangle emitters")
    if phong not in ("roughconductor", "black"):
        raise ValueError(f"phong: expected 'roughconductor' or 'black', got {phong!r}")
    path = Path(path)
    lines = ['<scene version="3.0.0">']
    surface = scene.triangle_light < 0
    for material in np.unique(scene.material_index[surface]):
        chosen = surface & (scene.material_index == material)
        triangles = scene.triangles[chosen]
        mesh = trimesh.Trimesh(triangles.reshape(-1, 3), np.arange(len(triangles) * 3).reshape(-1, 3), process=False)
        mesh_name = f"{path.stem}_material_{material}.ply"
        atomic_write(path.parent / mesh_name, mesh.export)  # binary PLY (from the suffix)
        albedo, exponent = scene.albedo[material], float(scene.exponent[material])
        if exponent == 0:
            bsdf = (f'<bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="{_vector(albedo)}"/>'
                    '</bsdf></bsdf>')
        elif phong == "black":
            bsdf = '<bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>'
        else:
            bsdf = ('<bsdf type="twosided"><bsdf type="roughconductor"><string name="distribution" value="beckmann"/>'
                    f'<float name="alpha" value="{math.sqrt(2.0 / (exponent + 2.0))!r}"/>'
                    f'<rgb name="specular_reflectance" value="{_vector(albedo)}"/></bsdf></bsdf>')
        lines += [f'  <shape type="ply" id="material_{material}">',
                  f'    <string name="filename" value="{mesh_name}"/>',
                  '    <boolean name="face_normals" value="true"/>', f"    {bsdf}", "  </shape>"]
    lights = scene.lights
    for index in range(lights.count):
        corner, edge_u, edge_v = (t[index].double().numpy() for t in (lights.corner, lights.edge_u, lights.edge_v))
        normal = lights.normal[index].double().numpy()
        matrix = np.eye(4)
        # rectangle: [-1, 1]^2 in the xy plane, normal +z -> columns edge_u / 2, edge_v / 2, normal
        matrix[:3, 0], matrix[:3, 1], matrix[:3, 2] = edge_u / 2, edge_v / 2, normal
        matrix[:3, 3] = corner + edge_u / 2 + edge_v / 2
        lines += [f'  <shape type="rectangle" id="light_{index:04d}">',
                  f'    <transform name="to_world"><matrix value="{" ".join(repr(float(v)) for v in matrix.reshape(-1))}"/>'
                  "</transform>",
                  f'    <emitter type="area"><rgb name="radiance" value="{_vector(lights.radiance[index].tolist())}"/>'
                  "</emitter>",
                  '    <bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>', "  </shape>"]
    camera = scene.camera
    lines += ['  <sensor type="perspective">',
              f'    <float name="fov" value="{float(camera.vertical_fov)!r}"/><string name="fov_axis" value="y"/>',
              f'    <transform name="to_world"><lookat origin="{_vector(camera.position)}" '
              f'target="{_vector(camera.look_at)}" up="{_vector(camera.up)}"/></transform>',
              f'    <sampler type="independent"><integer name="sample_count" value="{int(sample_count)}"/></sampler>',
              f'    <film type="hdrfilm"><integer name="width" value="{camera.width}"/>'
              f'<integer name="height" value="{camera.height}"/><rfilter type="box"/>'
              '<string name="pixel_format" value="rgb"/></film>',
              "  </sensor>",
              '  <integrator type="direct"><integer name="emitter_samples" value="1"/>'
              '<integer name="bsdf_samples" value="1"/></integrator>',
              "</scene>"]
    return write_text(path, "\n".join(lines) + "\n")
