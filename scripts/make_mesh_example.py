"""Write the small mesh files of configs/scenes/mesh-example.yaml (shipped in mislab/scenes/data/mesh_example).

    python scripts/make_mesh_example.py [OUT_DIR]

room.obj + room.mtl: a 4 x 2.6 x 4 m room open towards the camera (floor, back and side walls, ceiling)
with a table (a top on four legs), three OBJ material groups ``floor``, ``walls``, ``wood``, all
faces wound counter-clockwise seen from inside the room / from outside the table. lamp.ply: an
icosahedron (20 triangles, outward normals) hanging under the ceiling: the emissive triangle mesh.
Deterministic; the files total a few kB.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh


def _quad(corner, edge_u, edge_v):
    """Two triangles of the rectangle corner + [0,1]^2 (edge_u, edge_v), normal edge_u x edge_v."""
    c, u, v = (np.asarray(x, float) for x in (corner, edge_u, edge_v))
    return [np.stack([c, c + u, c + u + v]), np.stack([c, c + u + v, c + v])]


def _box(low, high):
    mesh = trimesh.creation.box(extents=np.subtract(high, low))
    mesh.apply_translation((np.asarray(low) + np.asarray(high)) / 2)
    return list(np.asarray(mesh.vertices)[np.asarray(mesh.faces)])


def room_groups() -> dict[str, list[np.ndarray]]:
    half, height = 2.0, 2.6
    floor = _quad((-half, 0, half), (2 * half, 0, 0), (0, 0, -2 * half))               # normal +y
    ceiling = _quad((-half, height, -half), (2 * half, 0, 0), (0, 0, 2 * half))       # normal -y
    back = _quad((-half, 0, -half), (2 * half, 0, 0), (0, height, 0))                 # normal +z
    left = _quad((-half, 0, half), (0, 0, -2 * half), (0, height, 0))                 # normal +x
    right = _quad((half, 0, -half), (0, 0, 2 * half), (0, height, 0))                 # normal -x
    wood = _box((-0.6, 0.7, -0.9), (0.6, 0.76, -0.1))
    for x in (-0.55, 0.5):
        for z in (-0.85, -0.2):
            wood += _box((x, 0.0, z), (x + 0.05, 0.7, z + 0.05))
    return {"floor": floor, "walls": ceiling + back + left + right, "wood": wood}


def write_obj(path: Path, groups: dict[str, list[np.ndarray]]) -> None:
    lines = [f"mtllib {path.with_suffix('.mtl').name}"]
    vertex = 1
    for name, triangles in groups.items():
        lines.append(f"o {name}")
        lines.append(f"usemtl {name}")
        for triangle in triangles:
            lines += [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in triangle]
            lines.append(f"f {vertex} {vertex + 1} {vertex + 2}")
            vertex += 3
    path.write_text("\n".join(lines) + "\n")
    path.with_suffix(".mtl").write_text("".join(f"newmtl {name}\nKd 0.5 0.5 0.5\n" for name in groups))


def lamp() -> trimesh.Trimesh:
    mesh = trimesh.creation.icosahedron()
    mesh.apply_scale(0.12)
    mesh.apply_translation((0.0, 2.05, -0.5))
    return mesh


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / "room.obj", room_groups())
    lamp().export(out / "lamp.ply", encoding="ascii")
    for name in ("room.obj", "room.mtl", "lamp.ply"):
        print(f"{out / name}: {(out / name).stat().st_size} bytes")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else
         Path(__file__).resolve().parents[1] / "mislab" / "scenes" / "data" / "mesh_example")
