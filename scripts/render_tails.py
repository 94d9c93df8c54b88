"""Per-pixel tails of the optimal estimators on a Table-1 scene: MSE, largest error and outlier pixels.

One set of samples (the config's technique pair, K samples per technique per pixel) and every
estimator on it, against the cached reference (``mislab.scenes.load_or_make_reference``: rendered and
cached when missing). Default: staircase-2 at 128x96, Train+NoMax, K = 20, float64 -- the render where
Direct and Progressive showed heavy tails (two light selections proportional on most lights but not
all of them; the 1-D analogue is scripts/progressive_tails.py's proportional-on-most).

    PYTHONPATH=$PWD .venv/bin/python scripts/render_tails.py
    PYTHONPATH=$PWD .venv/bin/python scripts/render_tails.py --method "Direct Train+Uni" --samples 16 --seed 3
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from bench_vs_mitsuba import MislabRenderer  # noqa: E402

from mislab.config import load_config  # noqa: E402
from mislab.scenes import build_scene, load_or_make_reference  # noqa: E402

ESTIMATORS = [("power", "power", {"beta": 2.0}), ("balance", "balance", {}), ("direct", "direct", {}),
              ("direct safeguard", "direct", {"safeguard": True}),
              ("progressive U=1", "progressive", {"update_step": 1}),
              ("progressive U=2", "progressive", {"update_step": 2}),
              ("progressive U=4", "progressive", {"update_step": 4}), ("cross-fit", "cross-fit", {})]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default="staircase-2", help="a configs/table1 config name")
    parser.add_argument("--method", default="Direct Train+NoMax", help="the config method whose techniques are used")
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--samples", type=int, default=20, help="K: samples per technique per pixel")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--outlier", type=float, default=0.1, help="count pixels with |error| above this")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_config(ROOT / "configs" / "table1" / f"{args.scene}.yaml",
                         [f"scene.width={args.width}", f"scene.height={args.height}", "dtype=float64"])
    labels = [m["label"] for m in config["methods"]]
    if args.method not in labels:
        raise SystemExit(f"--method: {args.method!r} is not a method of {args.scene}; choose one of {labels}")
    config["comparisons"][0]["method"] = args.method  # MislabRenderer uses the first comparison's techniques
    next(m for m in config["methods"] if m["label"] == args.method)["samples_per_technique"] = args.samples
    scene = build_scene(config["scene"], workers=2)
    try:
        renderer = MislabRenderer(config, scene)
        f, pdf = renderer.render(2, seed=args.seed)
    finally:
        scene.close()
    reference = load_or_make_reference(config["scene"]).image.to(torch.float64)
    reference = reference.reshape(-1, reference.shape[-1])  # [pixels, 3]
    print(f"{args.scene} {args.width}x{args.height}, {args.method}'s techniques, K = {args.samples}, seed {args.seed}")
    for label, method, options in ESTIMATORS:
        values = renderer.estimate(method, options, f, pdf)
        image = renderer.hits.to_image(values.double(), add_emission=True).reshape(reference.shape)
        error = image - reference
        ratio = image.abs().sum(-1) / reference.abs().sum(-1).clamp(min=1e-12)
        print(f"  {label:18s} MSE {float((error**2).mean()):.3e}   max|err| {float(error.abs().max()):8.3g}   "
              f"pixels |err| > {args.outlier}: {int((error.abs().amax(-1) > args.outlier).sum()):4d}   "
              f"largest value/reference {float(ratio.max()):.3g}")


if __name__ == "__main__":
    main()
