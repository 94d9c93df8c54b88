"""Sweep throughput and overhead (issue 11): not a timed test; prints measured figures.

1. Throughput: 16 small 1-D runs (configs/1d/demo.yaml, fewer replicas) on the local engine with 1
   and with 2 worker processes; the ratio of runs per second (target >= 1.7x on 2 idle cores).
2. Scheduling overhead per run of both engines: 16 tiny runs (a few ms of work each);
   overhead = (wall time x workers - sum of the runs' own times) / runs, pool / cluster start included.
3. Memory: the largest resident set of any worker process (its ru_maxrss, reported by each run), after a
   sweep of 4 and of 16 runs: bounded, it does not grow with the number of runs.

    PYTHONPATH=$PWD python scripts/bench_sweep.py [--replicas 4000] [--runs 16]

Every sweep writes into a fresh temporary folder and cache. Besides the wall-clock figures it prints
the load average (1, 5, 15 min) before and after each throughput sweep and the CPU time per run
(each worker's process CPU time during the run, all threads): on an idle machine the CPU time per
run is the same with 1 and 2 workers and so is a run's wall time; when other jobs hold the cores, a
run's wall time grows while its CPU time does not, and the throughput ratio says nothing about the
engine. Run it when the load average is well below the core count.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mislab.sweep import run_sweep  # noqa: E402


def sweep(folder: Path, name: str, overrides: list[str], runs: int, engine: str, workers: int) -> dict:
    started = time.perf_counter()
    outcome = run_sweep(ROOT / "configs/1d/demo.yaml", folder / name, overrides, [f"seed={','.join(map(str, range(runs)))}"],
                        engine=engine, workers=workers)
    wall = time.perf_counter() - started
    if outcome.count("done") != runs:
        raise SystemExit(f"{name}: {outcome.summary()}")
    own = sum(result["seconds"] for result in outcome.results)
    cpu = sum(result.get("cpu_seconds") or 0.0 for result in outcome.results)
    return {"wall": wall, "own": own, "overhead": (wall * workers - own) / runs,
            "maxrss_mb": max(result.get("max_rss_mb") or 0 for result in outcome.results),
            "wall_per_run": own / runs, "cpu_per_run": cpu / runs}


def load() -> str:
    return "/".join(f"{value:.2f}" for value in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicas", type=int, default=4000)
    parser.add_argument("--runs", type=int, default=16)
    args = parser.parse_args()
    os.environ.setdefault("MISLAB_CACHE_DIR", tempfile.mkdtemp(prefix="mislab-bench-cache-"))
    small = [f"replicas={args.replicas}", "charts=false"]
    tiny = ["replicas=10", "iterations=[1]", "charts=false"]
    with tempfile.TemporaryDirectory(prefix="mislab-bench-sweep-") as temporary:
        folder = Path(temporary)
        print(f"cpus: {os.cpu_count()}; load average (1/5/15 min) before: {load()}")
        # warm-up: the pool's fork server (torch imported once) starts once per process; without this the
        # first timed sweep pays its start and the 1-worker figure looks worse than it is
        sweep(folder, "warm-up", tiny, 2, "local", 2)
        one = sweep(folder, "one", small, args.runs, "local", 1)
        print(f"load average after the 1-worker sweep: {load()}")
        two = sweep(folder, "two", small, args.runs, "local", 2)
        print(f"load average after the 2-worker sweep: {load()}")
        print(f"throughput, {args.runs} runs of demo.yaml with {args.replicas} replicas: 1 worker {one['wall']:.1f} s, "
              f"2 workers {two['wall']:.1f} s -> {one['wall'] / two['wall']:.2f}x (target >= 1.7x on 2 idle cores)")
        print(f"per run: wall {one['wall_per_run']:.2f} s, CPU {one['cpu_per_run']:.2f} s with 1 worker; wall "
              f"{two['wall_per_run']:.2f} s, CPU {two['cpu_per_run']:.2f} s with 2 (on free cores the wall times are "
              "equal and close to the CPU times)")
        rss_few = sweep(folder, "few", small, 4, "local", 2)["maxrss_mb"]
        for engine in ("local", "dask"):
            figures = sweep(folder, f"tiny-{engine}", tiny, args.runs, engine, 2)
            print(f"overhead {engine:5s}: {figures['overhead'] * 1000:.0f} ms per run ({args.runs} tiny runs, 2 workers, "
                  f"wall {figures['wall']:.1f} s incl. start, runs' own time {figures['own']:.2f} s)")
        print(f"memory: largest worker RSS {rss_few:.0f} MB after 4 runs; {two['maxrss_mb']:.0f} MB after "
              f"{args.runs} (every run streams; workers keep nothing between runs)")


if __name__ == "__main__":
    main()
