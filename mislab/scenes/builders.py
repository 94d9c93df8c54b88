"""Procedural geometry of the five scenes, built from trimesh boxes and rectangles.

Each builder returns a :class:`SceneDescription`: a triangle soup with a material per triangle,
the rectangular lights (which :class:`mislab.scenes.scene.Scene` also adds as geometry, so
emitters block rays) and the default camera. The config model of the scene type
(:mod:`mislab.scenes.config`) owns the default camera and the number of lights
(``count_lights``), so both are known without building. Units: metres, y is up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

__all__ = ["SceneDescription", "Material", "Light", "BUILDERS"]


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


@dataclass
class SceneDescription:
    """Geometry before tracing structures: triangles [T, 3, 3], material index [T], lights, camera."""

    triangles: list[np.ndarray] = field(default_factory=list)
    material_index: list[np.ndarray] = field(default_factory=list)
    materials: list[Material] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    camera: dict = field(default_factory=dict)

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


def _rotation_x(degrees: float) -> np.ndarray:
    angle = math.radians(degrees)
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def _rotation_y(degrees: float) -> np.ndarray:
    angle = math.radians(degrees)
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


# ----------------------------------------------------------------------------------- staircase
_STAIR_LIGHT_SLOTS = [
    # (centre, emitting normal, tint): the first two are staircase-1's lights.
    ((1.2, 2.99, 0.6), (0, -1, 0), (1.0, 0.85, 0.65)),      # ceiling, warm
    ((-0.6, 0.7, -2.99), (0, 0, 1), (0.65, 0.8, 1.0)),      # back wall under the stairs, cool
    ((-2.99, 1.9, 0.8), (1, 0, 0), (1.0, 0.95, 0.85)),      # left wall
    ((1.3, 1.4, -2.99), (0, 0, 1), (0.9, 1.0, 0.8)),        # back wall under the upper stairs
    ((-1.4, 2.99, 2.2), (0, -1, 0), (1.0, 0.9, 0.8)),       # ceiling, front left
    ((2.99, 0.45, -0.6), (-1, 0, 0), (1.0, 0.75, 0.6)),     # right wall, low, behind the cabinet
    ((-1.8, 0.25, -2.99), (0, 0, 1), (0.8, 0.9, 1.0)),      # back wall, floor level, under the stairs
    ((2.2, 2.99, 2.4), (0, -1, 0), (0.95, 0.95, 1.0)),      # ceiling, front right
]
_STAIR_POWER_FACTORS = (1.0, 0.6, 1.6, 0.8, 1.3, 0.5, 1.1, 0.9)


def _staircase_room(scene: SceneDescription) -> None:
    wall = scene.material((0.75, 0.72, 0.68))
    floor = scene.material((0.45, 0.38, 0.30))
    ceiling = scene.material((0.8, 0.8, 0.8))
    stair = scene.material((0.65, 0.55, 0.45))
    cabinet = scene.material((0.35, 0.45, 0.55))
    # Room x in [-3, 3], y in [0, 3], z in [-3, 4]; open towards the camera side (+z).
    scene.add_rectangle((-3, 0, -3), (0, 0, 7), (6, 0, 0), floor)
    scene.add_rectangle((-3, 3, -3), (6, 0, 0), (0, 0, 7), ceiling)
    scene.add_rectangle((-3, 0, -3), (6, 0, 0), (0, 3, 0), wall)
    scene.add_rectangle((-3, 0, -3), (0, 3, 0), (0, 0, 7), wall)
    scene.add_rectangle((3, 0, -3), (0, 0, 7), (0, 3, 0), wall)
    # Nine floating slab steps cantilevered from the back wall, rising from left to right.
    for step in range(9):
        x0 = -2.6 + 0.5 * step
        top = 0.3 * (step + 1)
        scene.add_box((x0, top - 0.06, -3.0), (x0 + 0.52, top, -1.9), stair)
    # A side stringer under the steps' front edge would hide the lights below; a low cabinet instead.
    scene.add_box((1.7, 0.0, -1.2), (2.6, 0.9, -0.3), cabinet)
    scene.add_box((-2.2, 0.0, 0.6), (-1.5, 0.5, 1.3), cabinet)


def _staircase(config, light_count: int) -> SceneDescription:
    scene = SceneDescription()
    _staircase_room(scene)
    rng = np.random.default_rng(config.seed)
    factors = np.asarray(_STAIR_POWER_FACTORS[:light_count])
    if light_count > 2 and config.seed != 0:
        factors = rng.permutation(factors)
    for slot in range(light_count):
        center, normal, tint = _STAIR_LIGHT_SLOTS[slot]
        radiance = np.asarray(tint) * config.light_radiance * factors[slot]
        scene.add_light(center, normal, config.light_size, config.light_size, radiance)
    scene.camera = config.default_camera()
    return scene


def build_staircase_one(config) -> SceneDescription:
    return _staircase(config, 2)


def build_staircase_two(config) -> SceneDescription:
    return _staircase(config, config.light_count)


# --------------------------------------------------------------------------------- dining room
def _chair(scene: SceneDescription, center_x: float, center_z: float, facing: float, material: int) -> None:
    """A chair whose seat is centred at (center_x, 0.46, center_z), backrest on the side away
    from the table; facing = +1 (faces +z) or -1 (faces -z)."""
    half = 0.22
    for dx in (-half + 0.02, half - 0.02):
        for dz in (-half + 0.02, half - 0.02):
            scene.add_box((center_x + dx - 0.02, 0.0, center_z + dz - 0.02),
                          (center_x + dx + 0.02, 0.44, center_z + dz + 0.02), material)
    scene.add_box((center_x - half, 0.44, center_z - half), (center_x + half, 0.48, center_z + half), material)
    back_z = center_z - facing * (half - 0.02)
    # Backrest tilted 12 degrees away from the table (not parallel to the light).
    tilt = _rotation_x(-12.0 * facing)
    scene.add_box((center_x - half, 0.48, back_z - 0.02), (center_x + half, 1.0, back_z + 0.02), material,
                  rotation=tilt, pivot=(center_x, 0.48, back_z))


def build_dining_room(config) -> SceneDescription:
    scene = SceneDescription()
    wall = scene.material((0.78, 0.74, 0.66))
    side_wall = scene.material((0.55, 0.65, 0.6))
    floor = scene.material((0.42, 0.3, 0.2))
    ceiling = scene.material((0.85, 0.85, 0.85))
    table = scene.material((0.5, 0.33, 0.2))
    chair = scene.material((0.6, 0.25, 0.18))
    # Room x in [-2.5, 2.5], y in [0, 2.6], z in [-2.5, 3].
    scene.add_rectangle((-2.5, 0, -2.5), (0, 0, 5.5), (5, 0, 0), floor)
    scene.add_rectangle((-2.5, 2.6, -2.5), (5, 0, 0), (0, 0, 5.5), ceiling)
    scene.add_rectangle((-2.5, 0, -2.5), (5, 0, 0), (0, 2.6, 0), wall)
    scene.add_rectangle((-2.5, 0, -2.5), (0, 2.6, 0), (0, 0, 5.5), side_wall)
    scene.add_rectangle((2.5, 0, -2.5), (0, 0, 5.5), (0, 2.6, 0), side_wall)
    # Table 1.8 x 0.95 at 0.75 m, legs 6 cm square.
    scene.add_box((-0.9, 0.72, -0.95), (0.9, 0.77, 0.0), table)
    for x in (-0.84, 0.78):
        for z in (-0.89, -0.12):
            scene.add_box((x, 0.0, z), (x + 0.06, 0.72, z + 0.06), table)
    # Four chairs, two per long side; one turned a little.
    _chair(scene, -0.45, -1.35, +1, chair)
    _chair(scene, 0.45, -1.35, +1, chair)
    _chair(scene, -0.45, 0.42, -1, chair)
    _chair(scene, 0.5, 0.42, -1, chair)
    # A sideboard against the left wall with a sloped top board (not parallel to the light).
    scene.add_box((-2.5, 0.0, -1.6), (-2.05, 0.9, -0.2), table)
    scene.add_box((-2.45, 0.9, -1.5), (-2.3, 1.4, -0.3), wall, rotation=_rotation_y(0) @ np.eye(3))
    scene.add_light((0.0, config.light_height, -0.475), (0, -1, 0), config.light_width, config.light_depth,
                    (config.light_radiance, 0.93 * config.light_radiance, 0.82 * config.light_radiance),
                    up_hint=(0, 0, -1))
    scene.camera = config.default_camera()
    return scene


# ---------------------------------------------------------------------------------- Veach MIS
def build_veach_mis(config) -> SceneDescription:
    scene = SceneDescription()
    floor = scene.material((0.25, 0.25, 0.25))
    wall = scene.material((0.3, 0.3, 0.32))
    scene.add_rectangle((-8, 0, -6), (0, 0, 14), (16, 0, 0), floor)
    scene.add_rectangle((-8, 0, -6), (16, 0, 0), (0, 8, 0), wall)
    camera_position = np.array(config.default_camera()["position"], dtype=float)  # the default, not an override
    light_row = np.array([0.0, 3.2, -2.5])
    # Plates front (roughest) to back (smoothest) like steps; each tilted so the camera sees the
    # light row in its mirror direction (normal = half vector of the directions to camera and lights).
    plate_centres = [np.array([0.0, 0.35 + 0.3 * i, 1.9 - 0.85 * i]) for i in range(4)]
    for centre, exponent in zip(plate_centres, config.exponents):
        to_camera = camera_position - centre
        to_lights = light_row - centre
        half = to_camera / np.linalg.norm(to_camera) + to_lights / np.linalg.norm(to_lights)
        half /= np.linalg.norm(half)
        tilt = math.degrees(math.atan2(half[2], half[1]))  # rotation about x taking +y to `half`
        material = scene.material(config.plate_albedo, exponent)
        scene.add_box(centre - np.array([3.6, 0.012, 0.32]), centre + np.array([3.6, 0.012, 0.32]), material,
                      rotation=_rotation_x(tilt), pivot=centre)
    tints = [(1.0, 0.6, 0.5), (0.9, 0.9, 0.55), (0.55, 0.9, 0.6), (0.55, 0.65, 1.0)]
    target = np.mean(plate_centres, axis=0)
    for i, (size, tint) in enumerate(zip(config.light_sizes, tints)):
        centre = light_row + np.array([-3.0 + 2.0 * i, 0.0, 0.0])
        # Equal power: radiance inversely proportional to area, as in Veach's figure.
        radiance = np.asarray(tint) * config.light_power / (size * size)
        scene.add_light(centre, target - centre, size, size, radiance)
    scene.camera = config.default_camera()
    return scene


# ----------------------------------------------------------------------------- quad over floor
def build_quad_over_floor(config) -> SceneDescription:
    scene = SceneDescription()
    floor = scene.material(config.floor_albedo)
    half = config.floor_size / 2
    scene.add_rectangle((-half, 0, -half), (0, 0, 2 * half), (2 * half, 0, 0), floor)
    rotation = _rotation_x(config.tilt)
    edge_u = np.array([config.light_width, 0.0, 0.0])
    edge_v = rotation @ np.array([0.0, 0.0, config.light_depth])  # edge_u x edge_v points down at tilt 0
    centre = np.array([0.0, config.light_height, 0.0])
    scene.lights.append(Light(centre - edge_u / 2 - edge_v / 2, edge_u, edge_v, tuple(config.light_radiance)))
    scene.camera = config.default_camera()
    return scene


BUILDERS = {
    "staircase-1": build_staircase_one,
    "staircase-2": build_staircase_two,
    "dining-room": build_dining_room,
    "veach-mis": build_veach_mis,
    "quad-over-floor": build_quad_over_floor,
}
