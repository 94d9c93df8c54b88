"""Run the same configs at two commits and compare their metrics (timings aside).

Shows that a refactoring keeps every number: each commit is checked out into a temporary git
worktree, each config runs there as that commit ships it (``mislab run`` / ``mislab design``, same
``--set`` overrides for both), and the two ``metrics.json`` are compared key by key. Keys that are
timings or provenance (``time``, ``seconds``, ``run_info``, ...) are skipped; numbers must agree to
``--rtol`` (default 0: bit-identical) and strings, booleans and list lengths exactly.

    .venv/bin/python scripts/compare_commits.py --base HEAD~5 --head HEAD \
        configs/table1/*.yaml configs/1d/*.yaml --set scene.width=96 --set scene.height=72

Both worktrees share one reference cache (``MISLAB_CACHE_DIR``, a temporary folder unless given) so
each reference is rendered once when both commits key it the same way. Exit status 1 if any config
differs or fails at either commit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

SKIPPED_KEYS = ("time", "seconds", "run_info", "timing", "started", "elapsed", "wall", "cpu", "throughput",
                "overhead", "equal_time", "calibration", "version", "commit", "path", "png", "exr", "charts")
"""A key containing one of these words is not compared (timings, their consequences, provenance, file names).
Equal-time figures depend on measured times, so they differ between any two runs."""


def _skipped(key: str) -> bool:
    key = key.lower()
    return any(word in key for word in SKIPPED_KEYS)


def compare(a, b, rtol: float, path: str = "") -> list[str]:
    """Differences between two JSON values (skipping timing keys); each a line naming the key path."""
    if isinstance(a, dict) and isinstance(b, dict):
        lines = []
        for key in sorted(set(a) | set(b)):
            if _skipped(str(key)):
                continue
            where = f"{path}.{key}" if path else str(key)
            if key not in a or key not in b:
                lines.append(f"{where}: only in {'head' if key not in a else 'base'}")
            else:
                lines += compare(a[key], b[key], rtol, where)
        return lines
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [line for index, (x, y) in enumerate(zip(a, b)) for line in compare(x, y, rtol, f"{path}[{index}]")]
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        if a == b or (math.isfinite(a) and math.isfinite(b) and abs(a - b) <= rtol * max(abs(a), abs(b))):
            return []
        return [f"{path}: {a!r} != {b!r} (relative difference {abs(a - b) / max(abs(a), abs(b), 1e-300):.3g})"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def _worktree(commit: str, root: Path) -> Path:
    sha = subprocess.run(["git", "rev-parse", "--short", commit], capture_output=True, text=True, check=True).stdout.strip()
    target = root / sha
    if not target.exists():
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(target), sha], check=True)
    return target


def _run(tree: Path, config: str, out: Path, overrides: list[str], env: dict[str, str]) -> tuple[bool, str]:
    text = (tree / config).read_text(errors="replace") if (tree / config).is_file() else ""
    command = "design" if "\ndesign:" in "\n" + text else "run"
    arguments = [sys.executable, "-m", "mislab", command, config, "--out", str(out)]
    arguments += [item for override in overrides for item in ("--set", override)]
    result = subprocess.run(arguments, cwd=tree, env=dict(env, PYTHONPATH=str(tree)), capture_output=True, text=True)
    lines = (result.stderr or result.stdout).strip().splitlines()
    return result.returncode == 0, lines[-1] if lines else ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("configs", nargs="+", help="config paths relative to the repository root")
    parser.add_argument("--base", required=True, help="commit to compare against")
    parser.add_argument("--head", default="HEAD", help="commit under test (default HEAD)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="override passed to every run at both commits (e.g. a smaller resolution)")
    parser.add_argument("--rtol", type=float, default=0.0, help="relative tolerance for numbers (default 0)")
    parser.add_argument("--workdir", type=Path, default=None, help="folder for worktrees and runs (default: temporary)")
    parser.add_argument("--cache", type=Path, default=None, help="reference cache shared by both commits")
    args = parser.parse_args(argv)

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="mislab-compare-"))
    workdir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, MISLAB_CACHE_DIR=str(args.cache or workdir / "cache"))
    trees = {name: _worktree(commit, workdir / "trees") for name, commit in (("base", args.base), ("head", args.head))}
    failures = 0
    try:
        for config in args.configs:
            outputs = {}
            for name, tree in trees.items():
                out = workdir / "runs" / name / Path(config).with_suffix("").as_posix().replace("/", "_")
                ok, message = _run(tree, config, out, args.overrides, env)
                if not ok:
                    print(f"{config}: FAILED at {name}: {message}")
                    break
                outputs[name] = json.loads((out / "metrics.json").read_text())
            if len(outputs) < 2:
                failures += 1
                continue
            differences = compare(outputs["base"], outputs["head"], args.rtol)
            print(f"{config}: {'identical' if not differences else f'{len(differences)} differences'}"
                  + ("" if args.rtol == 0 or differences else f" (rtol {args.rtol})"))
            for line in differences[:20]:
                print(f"    {line}")
            failures += bool(differences)
    finally:
        for tree in trees.values():
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], capture_output=True)
    print(f"{len(args.configs) - failures} of {len(args.configs)} configs agree")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
