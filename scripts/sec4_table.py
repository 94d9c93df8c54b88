"""Exact Sec. 4 numbers of OUR problems (configs/1d/sec4-row*.yaml) beside the paper's Fig. 2 values.

The paper does not publish its functions; ours are tuned to show the same relations. Exact
values come from mislab.theory (composite Gauss-Legendre, float64); no sampling involved.

    .venv/bin/python scripts/sec4_table.py            # Markdown table on stdout
"""

from __future__ import annotations

from pathlib import Path

import torch
import yaml

from mislab.lab1d import parse_config
from mislab.lab1d.problem import build_problem

ROOT = Path(__file__).resolve().parents[1]
PAPER = {  # Sec. 4.1 and 4.3 of Kondapaneni et al. 2019 ("~" values read from the text)
    "sec4-row1": {"balance": "~0.158", "power": "~0.123", "best technique": "~0.0442", "optimal": "lower (Fig. 2e)"},
    "sec4-row2": {"balance": "~1.3", "Veach bound (Eq. 6)": "~0.5", "non-negative floor": "~0.8", "optimal": "~0.3"},
}


def main() -> None:
    for name in ("sec4-row1", "sec4-row2"):
        config = parse_config(yaml.safe_load((ROOT / "configs" / "1d" / f"{name}.yaml").read_text()))
        theory = build_problem(config.problem, torch.float64).theory.summary()
        v = theory["variance"]
        ours = {
            "balance": v["balance"], "power": v["power"], "maximum": v["maximum"], "cutoff": v["cutoff"],
            "best technique": theory["best_technique"]["variance"], "optimal": v["optimal"],
            "Veach bound (Eq. 6)": theory["veach_bound"], "non-negative floor": theory["veach_nonnegative_floor"],
            "Eq. 18 V_bal - V[G_b]": theory["optimal_variance_eq18"],
        }
        print(f"\n### {name} (F = {theory['integral']:.4f}, counts {theory['counts']}, "
              f"best technique p{theory['best_technique']['index'] + 1}, alpha = "
              + ", ".join(f"{a:.3f}" for a in theory["alpha"]) + ")\n")
        print("| quantity | ours (exact) | paper |\n|---|---|---|")
        for key, value in ours.items():
            print(f"| {key} | {value:.4g} | {PAPER[name].get(key, '')} |")


if __name__ == "__main__":
    main()
