"""Render benchmark on staircase-2: raw embreex throughput vs the end-to-end sampling path.

Usage:
    .venv/bin/python scripts/bench_render.py [--pixels 4096] [--iterations 16] [--repeats 3] [--json out.json]

For 1 and 2 workers (torch intra-op threads = ray-tracing processes = workers) it measures, on
the SAME rays (the samples of one run of Trained + Uniform spherical light sampling, one sample
per technique per iteration):
  * raw embreex occlusion throughput (``RayTracer.occluded`` on the sample rays, rays/s),
  * raw embreex closest-hit throughput (``RayTracer.first_hit``, what the integrand uses),
  * end-to-end ``sample_direct_illumination`` (light selection + point sampling + every pdf +
    rays + f) in samples/s, and its breakdown (sampling, pdfs, integrand incl. rays).
Prints a table and a JSON document. Best of ``--repeats`` (the machine may be shared: ratios
within one run are what count).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mislab.scenes import build_scene, make_scene_techniques, sample_direct_illumination  # noqa: E402
from mislab.scenes import integrand as integrand_module  # noqa: E402


def best_time(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pixels", type=int, default=4096)
    parser.add_argument("--iterations", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    scene = build_scene({"type": "staircase-2"}, workers=2)
    hits = scene.shading_points(torch.float64)
    generator = torch.Generator().manual_seed(0)
    specs = [{"type": "light", "selection": "trained", "point": "spherical", "seed": 1},
             {"type": "light", "selection": "uniform", "point": "spherical"}]
    techniques = make_scene_techniques(scene, specs, generator)
    selection = torch.randperm(hits.points.count, generator=generator)[: args.pixels]
    points = hits.points.index(selection)
    counts = [1, 1]
    samples = points.count * args.iterations * sum(counts)

    # The rays of one run (same directions for the raw embree timings).
    directions = integrand_module._draw(techniques, points, counts, args.iterations, generator).reshape(points.count, -1, 3)
    cosine = (directions * points.normal[:, None]).sum(-1)
    traced = cosine > 0
    origins = points.position[:, None].expand_as(directions)[traced].to(torch.float32).numpy()
    ray_directions = directions[traced].to(torch.float32).numpy()
    far = np.full(len(origins), 1e3, dtype=np.float32)

    rows = []
    for workers in (1, 2):
        torch.set_num_threads(workers)
        scene.tracer.set_workers(workers)
        scene.tracer.occluded(origins[:1000], ray_directions[:1000], far[:1000])  # warm up helpers
        scene.tracer.first_hit(origins, ray_directions)
        occluded_time = best_time(lambda: scene.tracer.occluded(origins, ray_directions, far), args.repeats)
        hit_time = best_time(lambda: scene.tracer.first_hit(origins, ray_directions), args.repeats)
        run_generator = torch.Generator().manual_seed(1)
        end_to_end = best_time(lambda: sample_direct_illumination(scene, points, techniques, counts, args.iterations,
                                                                  run_generator), args.repeats)
        draw = best_time(lambda: integrand_module._draw(techniques, points, counts, args.iterations, run_generator),
                         args.repeats)
        drawn = integrand_module._draw(techniques, points, counts, args.iterations, run_generator)
        pdfs = best_time(lambda: integrand_module._all_pdfs(techniques, points, drawn), args.repeats)
        flat = drawn.reshape(points.count, -1, 3)
        f_time = best_time(lambda: integrand_module.evaluate_direct_integrand(scene, points, flat), args.repeats)
        rows.append({
            "workers": workers,
            "rays": int(len(origins)),
            "samples": samples,
            "raw_occluded_rays_per_s": len(origins) / occluded_time,
            "raw_first_hit_rays_per_s": len(origins) / hit_time,
            "end_to_end_samples_per_s": samples / end_to_end,
            "seconds": {"end_to_end": end_to_end, "sampling": draw, "pdfs": pdfs, "integrand_with_rays": f_time,
                        "raw_occluded": occluded_time, "raw_first_hit": hit_time},
        })
    scene.close()
    for row in rows:
        row["end_to_end_over_raw_occluded"] = row["end_to_end_samples_per_s"] / row["raw_occluded_rays_per_s"]
    speedup = {key: rows[1][key] / rows[0][key] for key in
               ("raw_occluded_rays_per_s", "raw_first_hit_rays_per_s", "end_to_end_samples_per_s")}
    result = {"scene": "staircase-2", "pixels": points.count, "iterations": args.iterations, "rows": rows,
              "speedup_2_over_1": speedup}
    print(f"staircase-2, {points.count} pixels x {args.iterations} iterations x 2 techniques = {samples} samples "
          f"({rows[0]['rays']} rays above the horizon)")
    print("workers  raw occluded/s  raw first-hit/s  end-to-end samples/s  e2e/raw   (sampling, pdfs, f+rays) s")
    for row in rows:
        s = row["seconds"]
        print(f"{row['workers']:7d}  {row['raw_occluded_rays_per_s']:14.3e}  {row['raw_first_hit_rays_per_s']:15.3e}"
              f"  {row['end_to_end_samples_per_s']:20.3e}  {row['end_to_end_over_raw_occluded']:7.3f}"
              f"   ({s['sampling']:.3f}, {s['pdfs']:.3f}, {s['integrand_with_rays']:.3f})")
    print("speedup 2/1: " + ", ".join(f"{k} {v:.2f}x" for k, v in speedup.items()))
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
