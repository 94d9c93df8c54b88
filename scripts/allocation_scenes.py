"""Sample allocation on the Table-1 scenes: equal-sample MSE ratios and efficiency from median times.

For each rendering config (default: configs/table1-allocation/*.yaml) every method is rendered at its main
budget ``--repeats`` times in one process (same seeds: the same image every time; the order of the methods
rotates each round), and per comparison of the config this prints the equal-sample MSE ratio (baseline /
method, with its 95% interval over pixels), the ratio of the MEDIAN CPU times (method / baseline) and their
quotient, the efficiency gain ``(MSE_b T_b) / (MSE_m T_m)`` -- the equal-time improvement for estimators whose
MSE falls as 1/K (Direct only approximately: alpha's noise adds an O(1/K^2) term). Medians of repeated
renders are far steadier on a shared machine than the runner's equal-time pass, which times one render per
K. Also printed: what the allocated methods chose (share of pixels per count vector) and the pilot's share
of their time.

    .venv/bin/python scripts/allocation_scenes.py                       # four scenes, 7 repeats, ~2 min
    .venv/bin/python scripts/allocation_scenes.py configs/table1-allocation/staircase-1.yaml --repeats 11
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

import torch
import yaml

from mislab.experiments import metrics, runner

ROOT = Path(__file__).resolve().parents[1]


def measure(path: Path, repeats: int) -> list[str]:
    config = runner.parse_config(yaml.safe_load(path.read_text()))
    torch.set_num_threads(config.threads)
    experiment = runner.Experiment(config, show_progress=False)
    try:
        experiment.warm_up(config.methods)
        times = {m.label: [] for m in config.methods}
        rendered = {}
        for round_index in range(repeats):
            shift = round_index % len(config.methods)
            for method in config.methods[shift:] + config.methods[:shift]:
                samples = config.samples_of(method)
                run = experiment.render([(method, samples)], "allocation-timing")[(method.label, samples)]
                times[method.label].append(run.time_s)
                rendered[method.label] = run
        figures = {label: experiment.metrics(run.image) for label, run in rendered.items()}
    finally:
        experiment.close()
    median = {label: statistics.median(values) for label, values in times.items()}
    rows = []
    for comparison in config.comparisons:
        method, baseline = figures[comparison.method], figures[comparison.baseline]
        improvement = metrics.ratio(baseline["mse"], method["mse"])
        low, high = metrics.ratio_interval(baseline["mse"], baseline["mse_stderr"], method["mse"], method["mse_stderr"])
        time_ratio = median[comparison.method] / median[comparison.baseline]
        rows.append(f"| {config.name} | {comparison.name} | {improvement:.2f} [{low:.2f}, {high:.2f}] | "
                    f"{time_ratio:.2f} | {improvement / time_ratio:.2f} |")
    for label, run in rendered.items():
        if run.allocation is None:
            continue
        total = sum(g["pixels"] for g in run.allocation["groups"]) or 1
        shares = ", ".join(f"{tuple(g['counts'])} {g['pixels'] / total:.0%}"
                           for g in sorted(run.allocation["groups"], key=lambda g: -g["pixels"])[:3])
        rows.append(f"|   | {label}: chose {shares}; pilot {run.allocation['pilot_time_share']:.0%} of its time; "
                    f"median time {median[label]:.3f} s | | | |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="*", type=Path)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    paths = args.configs or sorted((ROOT / "configs" / "table1-allocation").glob("*.yaml"))
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    print("| config | comparison | equal-sample MSE ratio [95%] | median time ratio (method / baseline) | "
          "efficiency gain |")
    print("|---|---|---|---|---|")
    for path in paths:
        for row in measure(path, args.repeats):
            print(row, flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
