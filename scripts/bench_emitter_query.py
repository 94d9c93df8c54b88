"""Many emitters: the render kernel's walk over every emitter vs the embree emitter query, by emitter count.

Usage:
    .venv/bin/python scripts/bench_emitter_query.py [--grids 2 3 4 6 8] [--iterations 8] [--rounds 3]

A floor under a grid x grid array of small downward lights (L = grid^2), four techniques (power x
spherical, uniform x uniform-area, uniform x parallel, BSDF), one sample each per iteration, float64,
one thread. Prints ns per technique sample of the compiled path with the walk and with the query (best
of ``--rounds``, thread CPU time), so :data:`mislab.scenes.compiled.EMITTER_QUERY_FROM` can be set at
the crossover.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mislab.scenes import make_scene_techniques  # noqa: E402
from mislab.scenes.compiled import compiled_plan  # noqa: E402
from mislab.scenes.scene import Scene  # noqa: E402
from mislab.testing.scenes import many_emitters_scene  # noqa: E402


def grid_scene(grid: int) -> Scene:
    """``grid`` x ``grid`` small lights over a floor, 96x72 (:func:`mislab.testing.scenes.many_emitters_scene`)."""
    return many_emitters_scene(grid, width=96, height=72)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grids", type=int, nargs="+", default=[2, 3, 4, 6, 8])
    parser.add_argument("--iterations", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    specs = [{"type": "light", "selection": "power", "point": "spherical"},
             {"type": "light", "selection": "uniform", "point": "uniform-area"},
             {"type": "light", "selection": "uniform", "point": "parallel"}, {"type": "bsdf"}]
    counts = [1, 1, 1, 1]
    print("emitters   walk ns/sample   query ns/sample   query/walk")
    for grid in args.grids:
        scene = grid_scene(grid)
        try:
            techniques = make_scene_techniques(scene, specs, dtype=torch.float64)
            points = scene.shading_points(torch.float64).points
            samples = points.count * args.iterations * sum(counts)
            best = {}
            for name, query in (("walk", False), ("query", True)):
                plan = compiled_plan(scene, techniques, emitter_query=query)
                plan.sample_block(points.index(slice(0, 64)), counts, 1, torch.Generator().manual_seed(0))
                times = []
                for _ in range(args.rounds):
                    start = time.thread_time()
                    plan.sample_block(points, counts, args.iterations, torch.Generator().manual_seed(1))
                    times.append(time.thread_time() - start)
                best[name] = min(times) / samples * 1e9
            print(f"{scene.lights.count:8d}   {best['walk']:14.0f}   {best['query']:15.0f}   "
                  f"{best['query'] / best['walk']:10.2f}")
        finally:
            scene.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
