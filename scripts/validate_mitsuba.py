"""Cross-check mislab's reference images against Mitsuba 3's ``direct`` integrator.

Usage:
    .venv/bin/python scripts/validate_mitsuba.py [configs/scenes/X.yaml ...] [--spp 256] [--out runs/mitsuba]
        [--root FOLDER] [--set width=80 --set height=60]

Per scene: the package's exporter (``mislab.scenes.procedural.mitsuba_xml.write_mitsuba_xml``) writes a
Mitsuba 3 XML file, loaded by Mitsuba's XML loader: the triangle soup as PLY meshes (one per material), the
lights as Mitsuba ``rectangle`` shapes with one-sided ``area`` emitters (black BSDF, as in mislab), the same pinhole
camera (vertical field of view, look-at), Lambertian materials as ``diffuse``. Mitsuba has no
normalized Phong BRDF, so Phong surfaces (the veach-mis plates) are exported as black diffuse and
their pixels are LEFT OUT of the comparison (stated in the output). Mitsuba integrates each pixel
over its area (box filter) while mislab shades the pixel centre, so pixels on geometric edges are
left out too (3x3 neighbourhood must see one plane and one material). Emitter pixels are left out.

Reported (stdout + ``<out>/<scene>/agreement.json``), over the compared pixels:
  * ``relative_difference_of_means``: sum(mitsuba) / sum(mislab) - 1 (noise averages out: the bias),
  * ``mean_relative_difference``: mean over pixels of (mitsuba - mislab) / mislab (pixels with
    mislab value > 1% of the mean), and ``mean_abs_relative_difference`` (includes Mitsuba's noise),
  * the same restricted to ``unoccluded`` pixels (every light's test points visible),
and an error-map PNG ``error_map.png`` (relative difference, blue -20% .. red +20%) beside both images.
Mitsuba is optional (``pip install mitsuba``); it is imported here only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mislab.config import load_config  # noqa: E402
from mislab.outputs import write_exr, write_png  # noqa: E402
from mislab.scenes import build_scene  # noqa: E402
from mislab.scenes.procedural.mitsuba_xml import write_mitsuba_xml  # noqa: E402
from mislab.scenes.reference import load_or_make_reference  # noqa: E402


def export_scene(scene, folder: Path) -> Path:
    """The Mitsuba XML scene of ``scene`` in ``folder`` (mislab's exporter,
    :func:`mislab.scenes.procedural.mitsuba_xml.write_mitsuba_xml`; Phong surfaces black)."""
    return write_mitsuba_xml(scene, folder / "scene.xml", phong="black")


def comparison_mask(scene, hits) -> tuple[np.ndarray, np.ndarray]:
    """(compare [H, W], unoccluded [H, W]): interior Lambertian shading pixels; and those of them
    that see 16 test points on every light they face."""
    height, width = hits.height, hits.width
    plane = np.full((height * width, 4), np.nan)
    material = np.full(height * width, -1)
    normal = hits.points.normal.numpy()
    position = hits.points.position.numpy()
    index = hits.pixel_index.numpy()
    plane[index, :3] = normal
    plane[index, 3] = np.einsum("pc,pc->p", normal, position)
    _, directions = scene.camera.primary_rays()
    triangle = scene.tracer.first_hit(*(a.astype(np.float32) for a in scene.camera.primary_rays()))
    material[triangle >= 0] = scene.material_index[triangle[triangle >= 0]] + 1000 * (scene.triangle_light[triangle[triangle >= 0]] >= 0)
    plane = plane.reshape(height, width, 4)
    material = material.reshape(height, width)
    compare = hits.shading_mask.numpy().copy()
    lambertian = np.zeros(height * width, dtype=bool)
    lambertian[index] = hits.points.exponent.numpy() == 0
    compare &= lambertian.reshape(height, width)
    padded_plane = np.pad(plane, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    padded_material = np.pad(material, 1, constant_values=-2)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            neighbour_plane = padded_plane[1 + dy:1 + dy + height, 1 + dx:1 + dx + width]
            neighbour_material = padded_material[1 + dy:1 + dy + height, 1 + dx:1 + dx + width]
            same = (neighbour_material == material) & (np.abs(neighbour_plane - plane).max(-1) < 1e-3)
            compare &= same
    # Unoccluded: 4x4 grid of points on each light in front of the point is visible.
    lights = scene.lights
    grid = (torch.arange(4, dtype=torch.float64) + 0.5) / 4
    u, v = torch.meshgrid(grid, grid, indexing="ij")
    visible_all = torch.ones(hits.points.count, dtype=torch.bool)
    for light in range(lights.count):
        targets = lights.corner[light] + u.reshape(-1, 1) * lights.edge_u[light] + v.reshape(-1, 1) * lights.edge_v[light]
        to_target = targets[None] - hits.points.position[:, None]
        w = torch.nn.functional.normalize(to_target, dim=-1)
        facing = ((w * hits.points.normal[:, None]).sum(-1) > 0) & ((w * lights.normal[light]).sum(-1) < 0)
        seen = scene.first_hit_light(hits.points.position, hits.points.normal, w) == light
        visible_all &= (seen | ~facing).all(-1)
    unoccluded = np.zeros(height * width, dtype=bool)
    unoccluded[index] = visible_all.numpy()
    return compare, compare & unoccluded.reshape(height, width)


def agreement(mitsuba_image: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> dict:
    m, r = mitsuba_image[mask], reference[mask]
    significant = r > 0.01 * r.mean()
    relative = (m[significant] - r[significant]) / r[significant]
    return {
        "pixels": int(mask.sum()),
        "relative_difference_of_means": float(m.sum() / r.sum() - 1) if r.sum() > 0 else math.nan,
        "mean_relative_difference": float(relative.mean()) if relative.size else math.nan,
        "mean_abs_relative_difference": float(np.abs(relative).mean()) if relative.size else math.nan,
    }


def error_map(mitsuba_image, reference, mask, limit: float = 0.2) -> np.ndarray:
    import matplotlib

    relative = np.where(mask[..., None], (mitsuba_image - reference) / np.maximum(reference, 1e-12), 0).mean(-1)
    colours = matplotlib.colormaps["coolwarm"]((np.clip(relative, -limit, limit) + limit) / (2 * limit))[..., :3]
    colours[~mask] = 0.15
    return colours


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    default = [ROOT / "configs" / "scenes" / f"{name}.yaml" for name in ("staircase-1", "staircase-2", "dining-room",
                                                                           "veach-mis")]
    parser.add_argument("configs", nargs="*", type=Path, default=default)
    parser.add_argument("--spp", type=int, default=256)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "mitsuba")
    parser.add_argument("--root", type=lambda text: Path(text).absolute(), default=None,
                        help="reference cache folder (default: the one runs use, mislab.scenes.reference.reference_root)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    try:
        import mitsuba as mi
    except ImportError:
        print("validate_mitsuba: mitsuba is not installed (pip install mitsuba)", file=sys.stderr)
        return 2
    mi.set_variant("scalar_rgb")
    results = {}
    for path in args.configs:
        config = load_config(path, args.overrides)
        name = path.stem
        folder = args.out / name
        reference = load_or_make_reference(config, root=args.root, workers=args.workers, progress=True)
        scene = build_scene(config, workers=args.workers)
        try:
            hits = scene.shading_points(torch.float64)
            compare, unoccluded = comparison_mask(scene, hits)
            mitsuba_scene = mi.load_file(str(export_scene(scene, folder)))
        finally:
            scene.close()
        image = np.asarray(mi.render(mitsuba_scene, spp=args.spp), dtype=np.float64)[..., :3]
        ours = reference.image.numpy()
        write_exr(folder / "mitsuba.exr", image)
        write_png(folder / "mitsuba.png", image)
        write_png(folder / "mislab.png", ours)
        write_png(folder / "error_map.png", error_map(image, ours, compare), tonemap=False)
        glossy_pixels = int((hits.points.exponent > 0).sum())
        result = {
            "spp": args.spp,
            "all_compared": agreement(image, ours, compare),
            "unoccluded": agreement(image, ours, unoccluded),
            "left_out_glossy_pixels": glossy_pixels,
            "note": "Phong pixels left out (no Mitsuba equivalent); edge and emitter pixels left out",
        }
        (folder / "agreement.json").write_text(json.dumps(result, indent=2))
        results[name] = result
        print(json.dumps({name: result}, indent=2), flush=True)
    print("\nscene          pixels  rel.diff of means   mean rel.diff   mean |rel.diff|   (unoccluded: means, pixels)")
    for name, result in results.items():
        a, u = result["all_compared"], result["unoccluded"]
        print(f"{name:14s} {a['pixels']:6d}   {a['relative_difference_of_means']:+.4f}   {a['mean_relative_difference']:+.4f}"
              f"   {a['mean_abs_relative_difference']:.4f}   ({u['relative_difference_of_means']:+.4f}, {u['pixels']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
