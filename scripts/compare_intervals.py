"""Do two runs of the same experiment agree statistically? (For changes that alter random streams.)

Usage:
    .venv/bin/python scripts/compare_intervals.py RUN_A RUN_B [RUN_A2 RUN_B2 ...]

For every comparison of ``metrics.json`` (same names in both runs) it prints the equal-sample MSE
improvement of each run with its 95% interval, whether each estimate lies inside the other run's
interval, and the z-score of the difference of the log improvements (each run's standard error taken
from its interval, (log hi - log lo) / 3.92): two independent runs of the same experiment agree within
their 95% intervals when the interval of the difference contains 0, |z| < 1.96 (with many comparisons a
few near 2 are expected). For every method: its MSE in each run with the z-score of the difference.
Exit status 1 if any comparison has |z| > 3.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path


def _load(folder: str) -> dict:
    return json.loads((Path(folder) / "metrics.json").read_text())


def _inside(value, interval) -> bool:
    return interval is not None and value is not None and interval[0] <= value <= interval[1]


def compare(first: dict, second: dict) -> tuple[list[str], bool]:
    lines, disagree = [], False
    second_comparisons = {c["name"]: c for c in second.get("comparisons", [])}
    for a in first.get("comparisons", []):
        b = second_comparisons.get(a["name"])
        if b is None:
            continue
        ia, ib = a.get("equal_sample_improvement_ci95"), b.get("equal_sample_improvement_ci95")
        va, vb = a.get("equal_sample_improvement"), b.get("equal_sample_improvement")
        a_in_b, b_in_a = _inside(va, ib), _inside(vb, ia)
        se_a = (math.log(ia[1]) - math.log(ia[0])) / 3.92
        se_b = (math.log(ib[1]) - math.log(ib[0])) / 3.92
        z = (math.log(va) - math.log(vb)) / math.sqrt(se_a ** 2 + se_b ** 2)
        disagree |= abs(z) > 3
        lines.append(f"  {a['name']:45s} {va:8.3f} [{ia[0]:.3f}, {ia[1]:.3f}]  vs  {vb:8.3f} [{ib[0]:.3f}, {ib[1]:.3f}]"
                     f"   z(log) = {z:+.2f}   A in B's CI: {'yes' if a_in_b else 'no '}  B in A's CI: "
                     f"{'yes' if b_in_a else 'no'}")
    methods_a, methods_b = first.get("methods", {}), second.get("methods", {})
    for label, a in methods_a.items():
        b = methods_b.get(label)
        if not isinstance(a, dict) or not isinstance(b, dict):
            continue
        mse_a, mse_b, se_a, se_b = a.get("mse"), b.get("mse"), a.get("mse_stderr"), b.get("mse_stderr")
        if None in (mse_a, mse_b, se_a, se_b):
            continue
        z = (mse_a - mse_b) / math.sqrt(se_a ** 2 + se_b ** 2) if se_a or se_b else 0.0
        lines.append(f"  MSE {label:41s} {mse_a:.4g} +- {se_a:.2g}  vs  {mse_b:.4g} +- {se_b:.2g}   z = {z:+.2f}"
                     f"   time {a.get('time_s', math.nan):.3f} s vs {b.get('time_s', math.nan):.3f} s")
    return lines, disagree


def main(argv: list[str]) -> int:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__, file=sys.stderr)
        return 2
    status = 0
    for first, second in zip(argv[0::2], argv[1::2]):
        lines, disagree = compare(_load(first), _load(second))
        print(f"{first}  vs  {second}")
        print("\n".join(lines))
        status |= int(disagree)
    return status


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
