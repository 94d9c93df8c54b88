"""Many techniques: what the block-diagonal Direct (``direct-block``) saves and loses against full Direct.

Two parts, printed in one run:

1. **Scene** (the many-light scene ``staircase-many``, :mod:`mislab.scenes.procedural.many_lights`):
   for each light count L (default 31 and 63), N = L + 1 techniques -- BSDF plus one ``single-light``
   technique per light (spherical point sampling) -- or with ``--pairs`` N = 2L (spherical AND
   uniform-area sampling per light, adjacent). ``--pixels`` shading points spread over the image,
   each repeated ``--replicas`` times (independent samples), K = ``--iterations``, n_i = 1. On the
   SAME samples: Direct, direct-block for every ``--blocks`` B, power and balance. Reported: the
   variance across the replicas (per pixel and channel, averaged over pixels) relative to Direct's,
   and the estimator's CPU time per pixel (best of ``--repeats``; the sampling is not timed).
2. **Synthetic** (bench_estimators-style, :func:`bench_estimators.synthetic_chunk`: K = 16, M = N,
   random pdfs): CPU time per problem of Direct and direct-block B against N, and the streaming
   state per problem (numbers in the combiners' tensors after one block).

    .venv/bin/python scripts/bench_many_techniques.py                  # both parts (a few minutes)
    .venv/bin/python scripts/bench_many_techniques.py --quick          # smoke run

Times are process CPU time with one torch thread (the estimators run single-threaded inside the
render path's workers); on a shared machine prefer the ratios, which are measured in one run.
Writes JSON to ``--output`` (default runs/bench/many_techniques.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_estimators import tensors_held_by, synthetic_chunk  # noqa: E402

from mislab.estimators import estimate  # noqa: E402
from mislab.estimators.registry import WEIGHTINGS, WeightingContext  # noqa: E402


def _cpu_time(function, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        function()
        best = min(best, time.process_time() - start)
    return best


def _methods(blocks: list[int]) -> list[tuple[str, str, dict]]:
    return ([("Direct", "direct", {})] + [(f"direct-block B={b}", "direct-block", {"block_size": b}) for b in blocks]
            + [("power", "power", {"beta": 2}), ("balance", "balance", {})])


def scene_part(lights: int, pairs: bool, pixels: int, replicas: int, iterations: int, blocks: list[int],
               repeats: int, seed: int) -> dict:
    from mislab.experiments.runner import primary_view
    from mislab.scenes.integrand import make_scene_techniques, sample_direct_illumination
    from mislab.scenes.scene import build_scene

    scene = build_scene({"type": "staircase-many", "light_count": lights, "width": 96, "height": 72}, workers=1)
    view = primary_view(scene, torch.float64)
    chosen = torch.linspace(0, view.points.count - 1, pixels).round().long()
    points = view.points.index(chosen.repeat(replicas))  # replica r of pixel p at r * P + p
    if pairs:
        specs = [{"type": "single-light", "light": l, "point": point} for l in range(lights)
                 for point in ("spherical", "uniform-area")]
    else:
        specs = [{"type": "bsdf"}] + [{"type": "single-light", "light": l, "point": "spherical"} for l in range(lights)]
    techniques = make_scene_techniques(scene, specs, dtype=torch.float64)
    counts = [1] * len(techniques)
    generator = torch.Generator().manual_seed(seed)
    start = time.perf_counter()
    f, pdf, _ = sample_direct_illumination(scene, points, techniques, counts, iterations, generator)
    sampling = time.perf_counter() - start
    rows = {}
    for label, method, options in _methods(blocks):
        values = estimate(method, f, pdf, counts, validate=False, **options)  # [R P, 3]
        per_pixel = values.reshape(replicas, pixels, 3)
        seconds = _cpu_time(lambda: estimate(method, f, pdf, counts, validate=False, **options), repeats)
        rows[label] = {"variance": float(per_pixel.var(0).mean()), "mean": float(per_pixel.mean()),
                       "cpu_us_per_pixel": 1e6 * seconds / (replicas * pixels)}
    direct = rows["Direct"]
    for row in rows.values():
        row["variance_vs_direct"] = row["variance"] / direct["variance"]
        row["time_vs_direct"] = row["cpu_us_per_pixel"] / direct["cpu_us_per_pixel"]
    return {"lights": lights, "techniques": len(techniques), "pairs": pairs, "pixels": pixels, "replicas": replicas,
            "iterations": iterations, "sampling_wall_s": sampling, "methods": rows}


def _state_numbers(raw: dict, techniques: int, channels: int = 3) -> int:
    f, pdf = synthetic_chunk(4, 2, techniques, torch.float64)
    spec = WEIGHTINGS.parse(raw)
    combiner = spec.entry.combiner(spec, WeightingContext(techniques=techniques, counts=(1,) * techniques))
    combiner.update(f[..., None].expand(*f.shape, channels), pdf)
    return sum(value.numel() for value in tensors_held_by(combiner) if value.shape[:1] == (4,)) // 4


def synthetic_part(techniques: int, blocks: list[int], iterations: int, problems: int, repeats: int) -> dict:
    f, pdf = synthetic_chunk(problems, iterations, techniques, torch.float64)
    f = f[..., None].expand(*f.shape, 3).contiguous()
    counts = [1] * techniques
    rows = {}
    for label, method, options in _methods([b for b in blocks if b < techniques]):
        estimate(method, f[:2], pdf[:2], counts, validate=False, **options)  # compile / warm up
        seconds = _cpu_time(lambda: estimate(method, f, pdf, counts, validate=False, **options), repeats)
        rows[label] = {"cpu_us_per_problem": 1e6 * seconds / problems}
        if method in ("direct", "direct-block"):  # the heuristics' block-mean combiner keeps one [*, C] sum
            rows[label]["state_numbers"] = _state_numbers({"method": method, **options}, techniques)
    for row in rows.values():
        row["time_vs_direct"] = row["cpu_us_per_problem"] / rows["Direct"]["cpu_us_per_problem"]
    return {"techniques": techniques, "iterations": iterations, "problems": problems, "methods": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lights", type=int, nargs="+", default=[31, 63])
    parser.add_argument("--pairs", action="store_true", help="two techniques per light (spherical, uniform-area)")
    parser.add_argument("--pixels", type=int, default=256)
    parser.add_argument("--replicas", type=int, default=8)
    parser.add_argument("--iterations", type=int, default=8)
    parser.add_argument("--blocks", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--techniques", type=int, nargs="+", default=[8, 16, 32, 64])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", default="runs/bench/many_techniques.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.quick:
        args.lights, args.pixels, args.replicas, args.techniques, args.repeats = [7], 16, 2, [8, 16], 1
    result = {"load_average": os.getloadavg(), "scene": [], "synthetic": []}
    for lights in args.lights:
        part = scene_part(lights, args.pairs, args.pixels, args.replicas, args.iterations, args.blocks, args.repeats,
                          args.seed)
        result["scene"].append(part)
        print(f"\nscene staircase-many, L = {lights}, N = {part['techniques']} ({'pairs' if args.pairs else 'BSDF + lights'}), "
              f"{args.pixels} pixels x {args.replicas} replicas, K = {args.iterations}")
        print(f"  {'method':18s} {'variance/Direct':>16s} {'CPU us/pixel':>13s} {'time/Direct':>12s}")
        for label, row in part["methods"].items():
            print(f"  {label:18s} {row['variance_vs_direct']:16.4f} {row['cpu_us_per_pixel']:13.1f} {row['time_vs_direct']:12.3f}")
    for techniques in args.techniques:
        problems = max(64, int(2**14 * (8 / techniques) ** 3)) if techniques > 8 else 2**14
        part = synthetic_part(techniques, args.blocks, 16, problems, args.repeats)
        result["synthetic"].append(part)
        print(f"\nsynthetic N = {techniques}, K = 16, M = N, {problems} problems")
        print(f"  {'method':18s} {'CPU us/problem':>15s} {'time/Direct':>12s} {'state numbers':>14s}")
        for label, row in part["methods"].items():
            print(f"  {label:18s} {row['cpu_us_per_problem']:15.2f} {row['time_vs_direct']:12.3f} "
                  f"{row.get('state_numbers', '-'):>14}")
    print(f"\nload average before: {result['load_average']}, after: {os.getloadavg()}")
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
