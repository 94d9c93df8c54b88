"""Render (or load from the cache) the reference image of each scene and check its accuracy.

Usage:
    .venv/bin/python scripts/make_references.py [configs/scenes/*.yaml ...] [--force] [--workers 2]
        [--check-samples 20] [--root FOLDER]

For every scene it prints and writes to ``<cache entry>/check.json`` (the entry is
``reference_root() / <type>-<scene hash>-r<settings hash>``, the cache every run uses):
  * the reference time and sample settings,
  * ``rmse_40spp``: RMSE over shading pixels (all channels) of an equal-sample balance-heuristic
    render (``--check-samples`` per technique per pixel with the scene's paper technique pair:
    staircases Trained + Uniform, dining room Spherical + Parallel, Veach per light Light + BSDF,
    quad-over-floor Uniform-area + Spherical) against the reference,
  * ``stderr_rms``: RMS of the reference's per-pixel standard error, and their ratio (target
    <= 0.05), plus the 99th percentile of per-pixel stderr / RMSE.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mislab.config import load_config  # noqa: E402
from mislab.scenes import (build_scene, make_per_light_techniques, make_scene_techniques,  # noqa: E402
                           sample_direct_illumination, sample_per_light_problems)
from mislab.scenes.reference import default_reference_settings, load_or_make_reference  # noqa: E402

CHECK_TECHNIQUES = {
    "staircase-1": ([{"type": "light", "selection": {"type": "trained", "seed": 1}, "point": "spherical"},
                     {"type": "light", "selection": "uniform", "point": "spherical"}], False),
    "staircase-2": ([{"type": "light", "selection": {"type": "trained", "seed": 1}, "point": "spherical"},
                     {"type": "light", "selection": "uniform", "point": "spherical"}], False),
    "dining-room": ([{"type": "light", "selection": "uniform", "point": "spherical"},
                     {"type": "light", "selection": "uniform", "point": "parallel"}], False),
    "veach-mis": ([{"type": "light", "point": "spherical"}, {"type": "bsdf"}], True),
    "quad-over-floor": ([{"type": "light", "selection": "uniform", "point": "uniform-area"},
                         {"type": "light", "selection": "uniform", "point": "spherical"}], False),
}


def balance_render(scene, hits, scene_type: str, samples: int, seed: int = 7, chunk: int = 2048) -> torch.Tensor:
    """Balance-heuristic estimate [P, 3] with ``samples`` per technique per pixel (per light for Veach)."""
    from mislab.estimators import estimate

    specs, per_light = CHECK_TECHNIQUES[scene_type]
    generator = torch.Generator().manual_seed(seed)
    make = make_per_light_techniques if per_light else make_scene_techniques
    techniques = make(scene, specs, generator)
    values = []
    for first in range(0, hits.points.count, chunk):
        points = hits.points.index(slice(first, first + chunk))
        sample = sample_per_light_problems if per_light else sample_direct_illumination
        f, pdf, counts = sample(scene, points, techniques, [1, 1], samples, generator)
        result = estimate("balance", f, pdf, counts)  # [P, 3] or [P, L, 3]
        values.append(result.sum(1) if per_light else result)
    return torch.cat(values)


def check(scene_config: dict, reference, samples: int, workers: int) -> dict:
    scene = build_scene(scene_config, workers=workers)
    try:
        hits = scene.shading_points(torch.float64)
        start = time.perf_counter()
        values = balance_render(scene, hits, scene.config.type, samples)
        seconds = time.perf_counter() - start
    finally:
        scene.close()
    mask = reference.shading_mask
    reference_values = reference.image[mask]
    rendered = hits.to_image(values)[mask]
    rmse = float((rendered - reference_values).square().mean().sqrt())
    stderr = reference.standard_error[mask]
    stderr_rms = float(stderr.square().mean().sqrt())
    return {
        "check_samples_per_technique": samples,
        "check_seconds": seconds,
        "rmse_40spp": rmse,
        "stderr_rms": stderr_rms,
        "stderr_over_rmse": stderr_rms / rmse if rmse > 0 else math.inf,
        "stderr_p99_over_rmse": float(torch.quantile(stderr.reshape(-1), 0.99)) / rmse if rmse > 0 else math.inf,
        "reference_mean": float(reference_values.mean()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("configs", nargs="*", type=Path,
                        default=sorted((ROOT / "configs" / "scenes").glob("*.yaml")))
    parser.add_argument("--root", type=lambda text: Path(text).absolute(), default=None,
                        help="reference cache folder (default: the one runs use, mislab.scenes.reference.reference_root)")
    parser.add_argument("--force", action="store_true", help="re-render even if a matching cache exists")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--check-samples", type=int, default=20)
    parser.add_argument("--no-check", action="store_true")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scene key for every config, e.g. --set width=64")
    args = parser.parse_args(argv)
    summary = {}
    for path in args.configs:
        config = load_config(path, args.overrides)
        start = time.perf_counter()
        reference = load_or_make_reference(config, root=args.root, force=args.force, progress=True,
                                           workers=args.workers)
        wall = time.perf_counter() - start
        entry = {"directory": str(reference.directory), "settings": default_reference_settings(config["type"]).as_dict(),
                 "reference_seconds": reference.meta.get("seconds", reference.seconds), "wall_seconds": wall}
        if not args.no_check:
            entry.update(check(config, reference, args.check_samples, args.workers))
            (reference.directory / "check.json").write_text(json.dumps(entry, indent=2))
        summary[path.stem] = entry
        print(json.dumps({path.stem: entry}, indent=2), flush=True)
    print("\nscene             ref s   RMSE(40spp)   stderr RMS   ratio   p99 ratio")
    for name, entry in summary.items():
        if "rmse_40spp" in entry:
            print(f"{name:16s} {entry['reference_seconds']:6.1f}   {entry['rmse_40spp']:.4e}   {entry['stderr_rms']:.4e}"
                  f"   {entry['stderr_over_rmse']:.3f}   {entry['stderr_p99_over_rmse']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
