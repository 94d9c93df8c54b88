"""Optimal sample allocation on the shipped 1-D problems (configs/1d/*.yaml): exact theory, no sampling.

For each distinct problem (configs sharing a problem are shown once) and each total of samples per
iteration: V_opt at uniform counts (total / N each, continuous), at the optimal fractions of
:func:`mislab.allocation.optimal_counts` (and the fractions), at the rounded counts (each >= 1, as the lab
needs), V_opt x cost (scale free: V(lambda) x (c . lambda), the variance x cost of ONE sample) at uniform
and optimal fractions, and the balance heuristic -- He and Owen's mixture variance and the multi-sample Eq. 7 variance --
at uniform counts and at He and Owen's optimum. With ``--costs`` the objective is variance x cost.

    .venv/bin/python scripts/allocation_table.py                      # totals 3 and 12, unit costs
    .venv/bin/python scripts/allocation_table.py --totals 12 --costs 1 4 1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import yaml

from mislab.allocation import allocation_report
from mislab.lab1d import parse_config
from mislab.lab1d.problem import build_problem

ROOT = Path(__file__).resolve().parents[1]


def _fractions(values) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--totals", type=int, nargs="+", default=[3, 12])
    parser.add_argument("--costs", type=float, nargs="+", default=None, help="per-technique costs (default: all 1)")
    args = parser.parse_args()
    groups: dict[str, list] = {}     # one row set per distinct problem (counts aside), named by its configs
    for path in sorted((ROOT / "configs" / "1d").glob("*.yaml")):
        config = parse_config(yaml.safe_load(path.read_text()), source=str(path))
        key = json.dumps(config.problem.model_dump(mode="json", exclude={"counts"}), sort_keys=True)
        groups.setdefault(key, [config, []])[1].append(path.stem)
    print("| problem (configs) | total | V_opt uniform | V_opt optimal (fractions) | rounded counts: V_opt "
          "| V_opt x cost: uniform -> optimal (gain) | V_mix uniform -> He-Owen opt (fractions) | V_bal Eq. 7 uniform "
          "| V_opt at He-Owen opt (x cost) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for config, names in groups.values():
        theory = build_problem(config.problem, torch.float64).theory
        if args.costs is not None and len(args.costs) != len(theory.techniques):
            continue
        for total in args.totals:
            if total < len(theory.techniques):
                continue
            report = allocation_report(theory, total, args.costs, minimum=1)
            optimal, balance, uniform = report["optimal"], report["balance"], report["uniform"]
            print(f"| {', '.join(names)} | {total} | {uniform['optimal_variance']:.4g} | {optimal['variance']:.4g} "
                  f"{_fractions(optimal['fractions'])} | {optimal['counts']}: {optimal['optimal_variance']:.4g} | "
                  f"{optimal['uniform_value']:.4g} -> {optimal['objective_value']:.4g} "
                  f"({report['gain_optimal_over_uniform']:.3g}x) | {uniform['mixture_variance']:.4g} -> "
                  f"{balance['variance']:.4g} {_fractions(balance['fractions'])} | {uniform['balance_variance']:.4g} | "
                  f"{report['optimal_variance_at_balance_optimum']:.4g} "
                  f"({report['optimal_objective_at_balance_optimum']:.4g}) |")

if __name__ == "__main__":
    main()
