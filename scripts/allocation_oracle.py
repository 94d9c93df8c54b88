"""How much can per-pixel sample allocation gain on a scene? A long pilot as a near-oracle.

For each rendering config (default: configs/table1-allocation/*.yaml) and the first method with an
``allocation`` block, a pilot of ``--iterations`` iterations (default 64) at the method's counts estimates the
one-iteration variance <V(n)> of every candidate count vector at every pixel
(:func:`mislab.experiments.allocation.pilot_pass`, optimal weights -- V_opt -- and the balance heuristic,
Eq. 7). Printed per rule: the gain of the per-pixel optimum, ``sum_p V_p(n0) C(n0) / sum_p min_n V_p(n) C(n)``
(the equal-cost MSE ratio an allocation with exact knowledge would reach; with estimated V it is optimistic,
the winner's curse), the gain of the best single count vector for the whole image, and that vector.
No render, no reference needed beyond the experiment's (the config's reference block is used as is).

    .venv/bin/python scripts/allocation_oracle.py                    # the four Table-1 scenes, ~3 min
    .venv/bin/python scripts/allocation_oracle.py configs/table1-allocation/staircase-1.yaml --iterations 128
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import yaml

from mislab.experiments import runner
from mislab.experiments.allocation import candidate_counts, pilot_pass

ROOT = Path(__file__).resolve().parents[1]


def oracle(path: Path, iterations: int) -> list[str]:
    config = runner.parse_config(yaml.safe_load(path.read_text()))
    method = next((m for m in config.methods if m.allocation is not None), None)
    if method is None:
        return [f"{path}: no method with an allocation block"]
    torch.set_num_threads(config.threads)
    experiment = runner.Experiment(config, show_progress=False)
    rows = []
    try:
        candidates = candidate_counts(method.allocation, list(method.counts))
        costs = torch.tensor(candidates, dtype=torch.float64).sum(-1)     # cost: samples
        for rule in ("optimal", "balance"):
            options = method.allocation.model_copy(update={"rule": rule})
            pilot = pilot_pass(experiment, method, options, candidates, iterations, False, f"oracle|{iterations}")
            objective = pilot.variances * costs                              # [P, G]
            total = objective.sum(0)
            best = int(total.argmin())
            rows.append(f"| {config.name} | {rule} | {iterations} | {len(candidates)} | "
                        f"{float(total[0] / objective.min(-1).values.sum()):.3f} | "
                        f"{float(total[0] / total[best]):.3f} {candidates[best]} |")
    finally:
        experiment.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="*", type=Path)
    parser.add_argument("--iterations", type=int, default=64)
    args = parser.parse_args()
    paths = args.configs or sorted((ROOT / "configs" / "table1-allocation").glob("*.yaml"))
    print("| config | rule | pilot K0 | candidates | per-pixel optimum gain | best single counts: gain (n) |")
    print("|---|---|---|---|---|---|")
    for path in paths:
        for row in oracle(path, args.iterations):
            print(row, flush=True)


if __name__ == "__main__":
    main()
