"""MSE and largest errors of Progressive and Progressive-uncorrelated (U = 1, 2, 4), Direct (plain and with
its safeguard) and cross-fit
(default F = 8, F = 4, and F = 8 without the safeguard) against exact theory on 1-D problems (the uncorrelated variant with an independent sample set for <A>, as the 1-D lab runs it).

The Sec. 4 rows (configs/1d/sec4-row1.yaml, sec4-row2.yaml), three harder three-technique problems
whose <A> from one or two iterations is nearly singular (near-duplicate techniques, very different
scales), and two techniques proportional on most of the support but not all of it (its <A> is nearly
singular whenever the bin where they differ gets few samples, at any K). Per problem: R replicas of K iterations (one sample per technique per iteration), the
exact V_opt from mislab.theory, and for each method

    MSE / (V_opt / K)  +- its standard error,   max |error|,   bias z = mean error / SE(mean).

Judge by the MSE and the largest error, not the median. The estimators only see (f, pdf), so the
script measures whatever rule mislab.estimators implements (run it on two checkouts to compare).

    PYTHONPATH=$PWD .venv/bin/python scripts/progressive_tails.py                # 20,000 replicas, K = 16
    PYTHONPATH=$PWD .venv/bin/python scripts/progressive_tails.py --replicas 4000 --problems sec4-row2
    PYTHONPATH=$PWD .venv/bin/python scripts/progressive_tails.py --replicas 4000 --iterations 256
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch
import yaml

from mislab.estimators import estimate
from mislab.lab1d.config import Problem
from mislab.lab1d.problem import build_problem, draw


def _normal(loc: float, scale: float) -> dict:
    return {"type": "truncated_normal", "loc": loc, "scale": scale, "low": 0.0, "high": 1.0}


def _bump(loc: float, scale: float) -> dict:
    return {"terms": [{"type": "gaussian", "loc": loc, "scale": scale}], "integral": 0.866}


_SIX_BINS = [i / 6 for i in range(7)]


def _steps(edges: list[float], values: list[float]) -> dict:
    return {"terms": [{"type": "step", "low": low, "high": high, "value": value}
                      for low, high, value in zip(edges[:-1], edges[1:], values)]}


def _bins(masses: list[float]) -> dict:
    return {"type": "piecewise_constant", "edges": _SIX_BINS, "values": masses}


_PROPORTIONAL_P0 = [0.08, 0.11, 0.15, 0.16, 0.24, 0.26]
_PROPORTIONAL_P1 = [mass * 1.3 * (1 + eps) for mass, eps in zip(_PROPORTIONAL_P0, [0.01, -0.012, 0.004, 0.008, -0.006])]
_PROPORTIONAL_P1.append(1.0 - sum(_PROPORTIONAL_P1))


HARD_PROBLEMS = {
    # two near-duplicate techniques whose difference (a derivative in the scale) is a USEFUL control
    "near-duplicates-useful": dict(domain=[0.0, 1.0], integrand=_bump(0.5, 0.06), counts=[1, 1, 1],
                                   techniques=[_normal(0.5, 0.1), _normal(0.5, 0.101), _normal(0.3, 0.2)]),
    # near-duplicates whose difference is mostly noise at K = 16 (cond(A) = 3e5)
    "near-duplicates-noise": dict(domain=[0.0, 1.0], integrand=_bump(0.45, 0.08), counts=[1, 1, 1],
                                  techniques=[_normal(0.5, 0.1), _normal(0.5, 0.1005), _normal(0.5, 0.3)]),
    # very different scales: a narrow, a broad and a uniform technique
    "different-scales": dict(domain=[0.0, 1.0], integrand=_bump(0.55, 0.05), counts=[1, 1, 1],
                             techniques=[_normal(0.5, 0.01), _normal(0.5, 0.3), {"type": "uniform", "low": 0.0, "high": 1.0}]),
    # two techniques proportional on most of the support but not all of it (a renderer's light selection
    # trained from two random sets): p1 = 1.3 (1 + eps_i) p0 on bins 1-5, the rest of p1's mass on bin 6,
    # where f = 0. cond(A) = 10 only, but when bin 6 gets no or few samples <A> is nearly singular along a
    # null vector whose components do not sum to 0 (V_bal/V_opt = 1.56)
    "proportional-on-most": dict(domain=[0.0, 1.0], integrand=_steps(_SIX_BINS, [1.3, 8.1, 8.8, 3.7, 7.9, 0.0]),
                                 counts=[1, 1], techniques=[_bins(_PROPORTIONAL_P0), _bins(_PROPORTIONAL_P1)]),
}


def load_problems(names: list[str] | None) -> dict[str, Problem]:
    problems = {}
    for row in ("sec4-row1", "sec4-row2"):
        raw = yaml.safe_load(Path(__file__).resolve().parents[1].joinpath(f"configs/1d/{row}.yaml").read_text())
        problems[row] = Problem.model_validate(raw["problem"])
    problems.update({name: Problem.model_validate(spec) for name, spec in HARD_PROBLEMS.items()})
    return {name: problem for name, problem in problems.items() if not names or name in names}


METHODS = [("balance", "balance", {}), ("direct", "direct", {"safeguard": False}),
           ("direct safeguard", "direct", {"safeguard": True})] + [
    (f"progressive U={u}", "progressive", {"update_step": u}) for u in (1, 2, 4)
] + [(f"prog-uncorr U={u}", "progressive-uncorrelated", {"update_step": u}) for u in (1, 2, 4)] + [
    ("cross-fit", "cross-fit", {}), ("cross-fit F=4", "cross-fit", {"folds": 4}),
    ("cross-fit plain", "cross-fit", {"safeguard": False}),
]


def measure(problem: Problem, replicas: int, iterations: int, seed: int) -> dict:
    lab = build_problem(problem, torch.float64)
    theory = lab.theory
    integral, optimal = theory.integral(), theory.optimal_variance()
    generator = torch.Generator().manual_seed(seed)
    f, pdf = draw(lab, replicas, iterations, generator)
    _, matrix_pdf = draw(lab, replicas, iterations, generator, with_f=False)   # independent <A> set
    rows = {}
    for label, method, options in METHODS:
        if method.endswith("-uncorrelated"):
            options = dict(options, matrix_pdf=matrix_pdf)
        errors = estimate(method, f, pdf, lab.counts, **options) - integral
        squared = errors**2
        unit = optimal / iterations
        rows[label] = dict(
            mse_over_vopt_k=float(squared.mean()) / unit,
            standard_error=float(squared.std()) / math.sqrt(replicas) / unit,
            max_abs_error=float(errors.abs().max()),
            bias_z=float(errors.mean() / (errors.std() / math.sqrt(replicas))),
        )
    return dict(integral=integral, optimal_variance=optimal, balance_over_optimal=theory.variance("balance") / optimal,
                condition=theory.summary()["technique_matrix_condition"], methods=rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--replicas", type=int, default=20_000)
    parser.add_argument("--iterations", type=int, default=16)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--problems", nargs="*", default=None)
    parser.add_argument("--output", type=Path, default=None, help="also write the numbers as JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for name, problem in load_problems(args.problems).items():
        result = measure(problem, args.replicas, args.iterations, args.seed)
        results[name] = result
        print(f"{name} (K = {args.iterations}, {args.replicas} replicas): V_bal/V_opt = {result['balance_over_optimal']:.2f}, cond(A) = {result['condition']:.1e}")
        for label, row in result["methods"].items():
            print(f"  {label:16s} MSE/(V_opt/K) {row['mse_over_vopt_k']:10.3g} +- {row['standard_error']:8.2g}"
                  f"   max|err| {row['max_abs_error']:9.3g}   bias z {row['bias_z']:6.2f}")
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
