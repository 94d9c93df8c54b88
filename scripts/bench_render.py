"""Render benchmark on staircase-2: raw embreex throughput vs the end-to-end sampling path.

Usage:
    .venv/bin/python scripts/bench_render.py [--pixels 4096] [--iterations 16] [--rounds 5]
                                             [--dtype float64] [--block-samples 32768] [--path compiled|torch]
                                             [--fresh-outputs] [--repeats 3] [--json out.json]

On the SAME rays (the samples of one run of Trained + Uniform spherical light sampling, one sample
per technique per iteration, 6 lights) it measures, for 1 and 2 workers:
  * raw embreex occlusion throughput (``RayTracer.occluded`` on the sample rays, rays/s; 2 workers:
    the caller and one helper process),
  * raw embreex closest-hit throughput (``RayTracer.first_hit``),
  * end-to-end ``sample_direct_illumination`` (light selection + point sampling + every pdf + the
    rays + f) in samples/s, into the same output tensors every call (``--fresh-outputs``: new ones);
    workers = pipeline threads (``workers=W``, torch intra-op threads 1). The
    compiled path (default) traces in the threads themselves (GIL released); ``--path torch`` times the
    torch reference path (``MISLAB_RENDER_PATH=torch``: closest-hit rays on W helper processes),
  * a control: the speed-up of 2 threads over 1 on a trivially parallel compiled loop, measured in the
    same round (what the machine offers then: ~2 idle, ~1 with another process on a core), and the
    end-to-end speed-up over it,
  * the process CPU time per end-to-end sample (all threads) for 1 and 2 workers and its ratio (about 1:
    the 2 workers do no more work than 1, so their wall-clock speed-up is limited by the free cores only),
and, on 1 worker, the split by stage over the same pixel blocks as the pipeline (ns per sample, thread
CPU time). Compiled path: ``prepare`` (the block's seed, light selections, array conversions),
``sampling+pdfs`` (the kernel without rays), ``rays+f`` (the rest of the kernel). Torch path:
sampling, pdfs, closest-hit rays (with their conversions), f.
Each round measures everything ``--repeats`` times (default 3), 1 worker and 2 workers alternately, and keeps
the best of each quantity (the control too: its 1-thread and 2-thread times, alternately): a timing of one
render (~30-70 ms here) is at the mercy of a burst of work elsewhere on a shared host, which the best of a few
interleaved repeats filters out (as ``timeit`` does), while a round whose repeats were all disturbed still shows
in the spread. ``--rounds`` rounds give the best and the spread (min..max); ``--repeats 1`` gives the single
timings of the script before the option. The load average is printed: on a shared machine only the ratios
within a round mean something. "Over the run" gives each ratio once more from the best timing of each of its
two quantities over all rounds and repeats (every round measures both, interleaved): a round's own ratio is
inflated past the cores when a burst elsewhere slowed all its 1-worker repeats (best 2.31-2.39 seen), and
deflated when it slowed the 2-worker ones; the run's best timings are the least disturbed of each. It also
counts the rounds whose 2-over-1 speed-up reached 1.8 (the target of issue 10), and the rounds in which the control
itself reached 1.8 (what the machine allowed).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mislab.scenes import build_scene, make_scene_techniques, sample_direct_illumination  # noqa: E402
from mislab.scenes import integrand as integrand_module  # noqa: E402


def wall(function) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def _control_work(count: int) -> float:
    """A trivially parallel compiled loop (GIL released): what 2 threads can gain on this machine now."""
    from numba import njit

    global _CONTROL
    if _CONTROL is None:
        @njit(nogil=True, cache=True)
        def spin(n):
            total = 0.0
            for i in range(n):
                total += math.sin(i * 1e-3)
            return total
        _CONTROL = spin
    return _CONTROL(count)


_CONTROL = None


def control_times(count: int = 2_000_000, items: int = 8, repeats: int = 1) -> tuple[float, float]:
    """(1-thread, 2-thread) wall-clock seconds of ``items`` equal pieces of :func:`_control_work`; their ratio
    is the parallelism the machine offers at the moment (about 2 on an idle 2-core machine, ~1 when another
    process keeps a core busy). ``repeats``: 1 thread and 2 threads timed alternately this many times,
    the best time of each."""
    from concurrent.futures import ThreadPoolExecutor

    _control_work(10)
    one = two = math.inf
    with ThreadPoolExecutor(2) as pool:
        for _ in range(repeats):
            one = min(one, wall(lambda: [_control_work(count) for _ in range(items)]))
            two = min(two, wall(lambda: list(pool.map(_control_work, [count] * items))))
    return one, two


def compiled_stage_split(scene, points, techniques, counts, iterations, block_samples, generator) -> dict:
    """Thread CPU seconds per stage of the compiled path, summed over the pipeline's pixel blocks."""
    from mislab.scenes.compiled import compiled_plan

    plan = compiled_plan(scene, techniques)
    block_pixels = max(1, block_samples // (iterations * sum(counts)))
    with_rays, without_rays = {}, {}
    for start in range(0, points.count, block_pixels):
        sub = points.index(slice(start, start + block_pixels))
        plan.sample_block(sub, counts, iterations, generator, timings=with_rays)
        plan.sample_block(sub, counts, iterations, generator, trace=False, timings=without_rays)
    return {"prepare": with_rays["prepare"], "sampling+pdfs": without_rays["kernel"],
            "rays+f": with_rays["kernel"] - without_rays["kernel"]}


def stage_split(scene, points, techniques, counts, iterations, block_samples, generator) -> dict:
    """CPU seconds per stage of the torch path, summed over the pipeline's pixel blocks (1 worker)."""
    block_pixels = max(1, block_samples // (iterations * sum(counts)))
    seconds = {"sampling": 0.0, "pdfs": 0.0, "rays": 0.0, "f": 0.0}
    for start in range(0, points.count, block_pixels):
        sub = points.index(slice(start, start + block_pixels))
        t0 = time.process_time()
        directions = integrand_module._draw(techniques, sub, counts, iterations, generator)
        t1 = time.process_time()
        integrand_module._all_pdfs(techniques, sub, directions)
        t2 = time.process_time()
        flat = directions.reshape(sub.count, -1, 3)
        light = scene.first_hit_light(sub.position, sub.normal, flat)
        t3 = time.process_time()
        integrand_module._integrand_from_hits(scene, sub, flat, light)
        t4 = time.process_time()
        for key, value in zip(seconds, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            seconds[key] += value
    return seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pixels", type=int, default=4096)
    parser.add_argument("--iterations", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3,
                        help="within a round, 1 and 2 workers timed alternately this many times, the best of each "
                             "(1: one timing each, the figures of the rounds before this option)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    parser.add_argument("--block-samples", type=int, default=32768)
    parser.add_argument("--path", choices=("compiled", "torch"), default="compiled")
    parser.add_argument("--fresh-outputs", action="store_true",
                        help="end to end into new output tensors every call instead of the same ones")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.rounds < 1:
        parser.error("--repeats and --rounds: expected integers >= 1")
    os.environ["MISLAB_RENDER_PATH"] = args.path
    dtype = getattr(torch, args.dtype)
    torch.set_num_threads(1)

    scene = build_scene({"type": "staircase-2"}, workers=2)
    hits = scene.shading_points(dtype)
    generator = torch.Generator().manual_seed(0)
    specs = [{"type": "light", "selection": {"type": "trained", "seed": 1}, "point": "spherical"},
             {"type": "light", "selection": "uniform", "point": "spherical"}]
    techniques = make_scene_techniques(scene, specs, generator, dtype=dtype)
    selection = torch.randperm(hits.points.count, generator=generator)[: args.pixels]
    points = hits.points.index(selection)
    counts = [1, 1]
    samples = points.count * args.iterations * sum(counts)

    # The rays of one run (same directions for the raw embree timings).
    directions = integrand_module._draw(techniques, points, counts, args.iterations, generator).reshape(
        points.count, -1, 3)
    traced = (directions * points.normal[:, None]).sum(-1) > 0
    origins = points.position[:, None].expand_as(directions)[traced].to(torch.float32).numpy()
    ray_directions = directions[traced].to(torch.float32).numpy()
    far = np.full(len(origins), 1e3, dtype=np.float32)

    # the pipeline renders into the same outputs every time (out=, as a renderer into its framebuffer), unless
    # --fresh-outputs: new tensors are newly mapped memory, a page fault per 4 KiB on first write (~0.75 us each
    # here), taken by both workers at once
    outputs = None if args.fresh_outputs else (
        torch.zeros(points.count, args.iterations, sum(counts), 3, dtype=dtype),
        torch.zeros(points.count, args.iterations, sum(counts), len(techniques), dtype=dtype))

    def end_to_end(workers):
        return sample_direct_illumination(scene, points, techniques, counts, args.iterations,
                                          torch.Generator().manual_seed(1), block_samples=args.block_samples,
                                          workers=workers, out=outputs)

    for workers in (1, 2):  # warm-up: helpers started, caches and allocator warm
        scene.tracer.set_workers(workers)
        scene.tracer.occluded(origins, ray_directions, far)
        end_to_end(workers)
    rounds = []
    control = []  # per round: the control's best 1-thread and 2-thread seconds
    for _ in range(args.rounds):
        control_one, control_two = control_times(repeats=args.repeats)
        row = {"load_average_1min": os.getloadavg()[0], "control_speedup_2_over_1": control_one / control_two}
        control.append((control_one, control_two))
        # --repeats: 1 and 2 workers measured alternately, each quantity the best of its repeats
        for _ in range(args.repeats):
            for workers in (1, 2):
                scene.tracer.set_workers(workers)
                scene.tracer.occluded(origins[:20000], ray_directions[:20000], far[:20000])  # helpers awake
                measured = {
                    f"raw_occluded_rays_per_s_{workers}": len(origins) / wall(
                        lambda: scene.tracer.occluded(origins, ray_directions, far)),
                    f"raw_first_hit_rays_per_s_{workers}": len(origins) / wall(
                        lambda: scene.tracer.first_hit(origins, ray_directions))}
                if args.path == "torch":
                    scene.tracer.concurrent()  # (the pipeline calls it too; here its helper start-up is not timed)
                cpu_start = time.process_time()
                measured[f"end_to_end_samples_per_s_{workers}"] = samples / wall(lambda: end_to_end(workers))
                for key, value in measured.items():
                    row[key] = max(row.get(key, 0.0), value)
                # CPU time of the whole process (every thread) per sample: 2 workers costing the CPU time of 1
                # means the wall-clock speed-up is bounded only by the free cores (on a loaded machine)
                cpu = (time.process_time() - cpu_start) / samples * 1e9
                key = f"end_to_end_cpu_ns_per_sample_{workers}"
                row[key] = min(row.get(key, math.inf), cpu)
        scene.tracer.set_workers(1)
        split = (compiled_stage_split if args.path == "compiled" else stage_split)(
            scene, points, techniques, counts, args.iterations, args.block_samples, torch.Generator().manual_seed(2))
        row["ns_per_sample_1"] = {key: value / samples * 1e9 for key, value in split.items()}
        for workers in (1, 2):
            row[f"end_to_end_over_raw_occluded_{workers}"] = (row[f"end_to_end_samples_per_s_{workers}"]
                                                              / row[f"raw_occluded_rays_per_s_{workers}"])
        for name in ("raw_occluded_rays_per_s", "raw_first_hit_rays_per_s", "end_to_end_samples_per_s"):
            row[f"speedup_2_over_1_{name}"] = row[f"{name}_2"] / row[f"{name}_1"]
        row["speedup_2_over_1_end_to_end_over_control"] = (row["speedup_2_over_1_end_to_end_samples_per_s"]
                                                           / row["control_speedup_2_over_1"])
        row["cpu_time_2_over_1_end_to_end"] = (row["end_to_end_cpu_ns_per_sample_2"]
                                               / row["end_to_end_cpu_ns_per_sample_1"])
        rounds.append(row)
    scene.close()

    scalar_keys = [key for key in rounds[0] if not isinstance(rounds[0][key], dict)]
    lower_is_better = ("load_average_1min", "end_to_end_cpu_ns_per_sample_1", "end_to_end_cpu_ns_per_sample_2",
                       "cpu_time_2_over_1_end_to_end")
    summary = {key: {"best": (min if key in lower_is_better else max)(r[key] for r in rounds),
                     "min": min(r[key] for r in rounds), "max": max(r[key] for r in rounds)}
               for key in scalar_keys}
    # over the run: each quantity from the best timing of ALL rounds' repeats (the least disturbed one, as timeit's
    # minimum), e.g. the 2-over-1 speed-up from the fastest 1-worker and the fastest 2-worker render of the run. A
    # round's own ratio can exceed the cores when a burst of work elsewhere slowed all of its 1-worker repeats
    best = {key: summary[key]["best"] for key in scalar_keys}
    over_run = {f"speedup_2_over_1_{name}": best[f"{name}_2"] / best[f"{name}_1"]
                for name in ("raw_occluded_rays_per_s", "raw_first_hit_rays_per_s", "end_to_end_samples_per_s")}
    over_run["control_speedup_2_over_1"] = min(one for one, _ in control) / min(two for _, two in control)
    over_run["speedup_2_over_1_end_to_end_over_control"] = (over_run["speedup_2_over_1_end_to_end_samples_per_s"]
                                                            / over_run["control_speedup_2_over_1"])
    over_run["cpu_time_2_over_1_end_to_end"] = (best["end_to_end_cpu_ns_per_sample_2"]
                                                / best["end_to_end_cpu_ns_per_sample_1"])
    for workers in (1, 2):
        over_run[f"end_to_end_over_raw_occluded_{workers}"] = (best[f"end_to_end_samples_per_s_{workers}"]
                                                               / best[f"raw_occluded_rays_per_s_{workers}"])
    speedups = [r["speedup_2_over_1_end_to_end_samples_per_s"] for r in rounds]
    over_run["rounds_with_speedup_at_least_1.8"] = sum(value >= 1.8 for value in speedups)
    # the machine's own: rounds in which the trivially parallel control itself reached 1.8 (on the shared 2-core VM
    # 33 of 70 rounds did in fourteen runs on 2026-12-17 05:38-05:58 UTC: the end-to-end count can hardly be higher)
    over_run["rounds_with_control_speedup_at_least_1.8"] = sum(r["control_speedup_2_over_1"] >= 1.8 for r in rounds)
    summary["over_the_run"] = over_run
    stage_keys = list(rounds[0]["ns_per_sample_1"])
    summary["ns_per_sample_1"] = {key: {"best": min(r["ns_per_sample_1"][key] for r in rounds),
                                        "max": max(r["ns_per_sample_1"][key] for r in rounds)} for key in stage_keys}
    result = {"scene": "staircase-2", "path": args.path, "dtype": args.dtype, "fresh_outputs": args.fresh_outputs,
              "pixels": points.count, "iterations": args.iterations,
              "repeats": args.repeats, "samples": samples, "rays_above_horizon": int(len(origins)), "block_samples": args.block_samples,
              "cpu_count": os.cpu_count(), "rounds": rounds, "summary": summary}

    print(f"staircase-2 ({scene.lights.count} lights), {args.path} path, {args.dtype}, {points.count} pixels x {args.iterations} "
          f"iterations x 2 techniques = {samples} samples ({len(origins)} rays above the horizon), "
          f"{args.rounds} rounds of {args.repeats} repeats; load average (1 min) during the rounds "
          f"{summary['load_average_1min']['min']:.2f}..{summary['load_average_1min']['max']:.2f} "
          f"on {os.cpu_count()} CPUs")
    print("quantity                              best        spread (min..max over rounds)")
    for key in scalar_keys[1:]:
        s = summary[key]
        print(f"{key:40s} {s['best']:10.3g}   {s['min']:.3g}..{s['max']:.3g}")
    print(f"over the run (best timing of all {args.rounds * args.repeats} repeats of each quantity): " + ", ".join(
        f"{key} {value:.3g}" if isinstance(value, float) else f"{key} {value} of {args.rounds}"
        for key, value in over_run.items()))
    print("1-worker split, ns/sample (best..worst): " + ", ".join(
        f"{key} {summary['ns_per_sample_1'][key]['best']:.0f}..{summary['ns_per_sample_1'][key]['max']:.0f}"
        for key in stage_keys))
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
