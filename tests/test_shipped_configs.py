"""Guard: every YAML under configs/ runs end to end through the CLI, AS SHIPPED apart from sizes.

Discovery is by file (``configs/**/*.yaml``) and the override set is chosen by the config's KIND,
read from its top-level keys, never by its name, so a new config file is covered without editing
this module:

* ``problem``  -> a 1-D lab run (``mislab run``): fewer replicas, K values capped at 16;
* ``scene``    -> a rendering experiment (``mislab run``): a tiny image, a tiny reference in a
  temporary cache, the shipped K with a short ladder, small pixel blocks, Trained / NoMax tables
  trained on 4 samples per cell;
* ``design``   -> ``mislab design``: tiny image / sample sets, two training steps, no weight maps
  and no equal-time pass (the rendering configs run that evaluation code with both);
* ``type``     -> a scene block (configs/scenes): run inside a small rendering experiment.

Every scene run uses TWO ray workers (``MISLAB_RAY_WORKERS=2``, the setting every kind reads when
the config does not set ``ray_workers``) and pixel blocks small enough that each chunk has several
of them: the combination that crashed ``configs/design/parallel*.yaml`` on main (grad mode not
carried into the block threads). Checked: the CLI exits 0, the kind's outputs exist and every
number in ``metrics.json`` (and every EXR image) is finite.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from mislab.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").rglob("*.yaml"))

pytestmark = pytest.mark.usefixtures("single_torch_thread")

TINY_IMAGE = ["scene.width=20", "scene.height=15"]
BLOCK_SAMPLES = 512     # a 20x15 chunk of 8 iterations x 2 samples (~4800 samples) -> ~9 pixel blocks


def kind_of(raw: dict) -> str:
    for key, kind in (("problem", "lab1d"), ("design", "design"), ("scene", "render"), ("type", "scene-block")):
        if key in raw:
            return kind
    raise AssertionError(f"unknown config kind, top-level keys {sorted(raw)}: teach this guard the new kind")


def _render_overrides(raw: dict, reference_root: Path) -> list[str]:
    budget = raw.get("budget", {})
    ladder = [k for k in budget.get("ladder", []) if k <= 4] or budget.get("ladder", [])[:1]
    overrides = TINY_IMAGE + [
        f"reference.root={reference_root}", "reference.light_samples=4", "reference.batches=2",
        f"budget.ladder={json.dumps(ladder)}", f"block_samples={BLOCK_SAMPLES}",
    ]
    return overrides + _trained_overrides(raw)


def _trained_overrides(raw: dict, prefix: str = "methods") -> list[str]:
    """Trained / NoMax tables of every method's techniques: a short training (4 samples per cell)."""
    overrides = []
    for i, method in enumerate(raw.get("methods", [])):
        where = f"{prefix}.{i}.techniques" if prefix == "methods" else prefix
        for j, spec in enumerate(method.get("techniques", [])):
            selection = spec.get("selection") if isinstance(spec, dict) else None
            if isinstance(selection, dict) and selection.get("type") in ("trained", "nomax"):
                overrides.append(f"{where}.{j}.selection.training_samples=4")
            elif selection in ("trained", "nomax"):
                overrides.append(f"{where}.{j}.selection={{type: {selection}, training_samples: 4}}")
    return overrides


def _design_overrides(raw: dict, reference_root: Path) -> list[str]:
    if raw["design"] == "oned":
        return ["training.samples=64", "training.steps=2", "show_progress=false"]
    ladder = [k for k in raw.get("budget", {}).get("ladder", []) if k <= 4][:1]
    overrides = TINY_IMAGE + [
        "training.steps=2", "training.max_pixels=64", "training.samples_per_pixel=6", "training.held_out_pixels=160",
        "training.chunk_pixels=32",       # 64 training pixels -> 2 chunks
        "budget.samples_per_technique=4", f"budget.ladder={json.dumps(ladder)}",
        f"reference.root={reference_root}", "reference.light_samples=4", "reference.batches=2",
        f"block_samples={BLOCK_SAMPLES}", "show_progress=false",
    ]
    # no weight maps (a replay pass and a PNG per method) and no equal-time pass: the evaluation of a
    # design is the rendering runs' code, which the rendering configs run with both
    overrides += [f"methods.{i}.weight_map=false" for i in range(len(raw.get("methods", [])))]
    overrides.append("budget.equal_time=false")
    overrides += _trained_overrides(raw)
    for key in ("proposal", "fixed"):
        overrides += _trained_overrides({"methods": [{"techniques": raw["training"][key]}]}, f"training.{key}")
    return overrides


def _lab1d_overrides(raw: dict) -> list[str]:
    shipped = raw.get("iterations", 1)
    shipped = [shipped] if isinstance(shipped, int) else list(shipped)
    iterations = [k for k in shipped if k <= 16] or [min(shipped)]
    return [f"iterations={json.dumps(iterations)}", "replicas=40"]


def _scene_block_experiment(block: dict, path: Path, reference_root: Path) -> Path:
    """A small rendering experiment around a scene block (every scene type has lights and a BSDF)."""
    techniques = [{"type": "light", "selection": "uniform", "point": "spherical"}, {"type": "bsdf"}]
    config = {
        "name": f"scene-block-{block['type']}", "scene": dict(block), "seed": 1,
        "budget": {"samples_per_technique": 4, "ladder": [2], "equal_time": False},
        "methods": [{"label": "balance", "techniques": techniques, "weighting": {"method": "balance"}},
                    {"label": "Direct", "techniques": techniques, "weighting": {"method": "direct"}}],
        "comparisons": [{"name": "Direct vs balance", "method": "Direct", "baseline": "balance"}],
    }
    path.write_text(yaml.safe_dump(config))
    return path


def _numbers(value, where="metrics"):
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        yield where, float(value)
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _numbers(item, f"{where}.{key}")
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _numbers(item, f"{where}[{index}]")


def _strict_json(path: Path):
    """Parse with a parser that rejects NaN / Infinity (the JSON standard; mislab writes null)."""
    def reject(token):
        raise AssertionError(f"{path}: {token} is not JSON")
    return json.loads(path.read_text(), parse_constant=reject)


def _check_outputs(out: Path, kind: str) -> None:
    metrics_path = out / "metrics.json"
    assert metrics_path.is_file(), f"{out}: no metrics.json"
    for path in sorted(out.rglob("*.json")):      # metrics, run_info, learned, the marker: strict JSON
        _strict_json(path)
    data = _strict_json(metrics_path)
    bad = [(where, number) for where, number in _numbers(data) if not math.isfinite(number)]
    assert not bad, f"non-finite numbers in {metrics_path}: {bad[:5]}"
    if kind in ("render", "scene-block"):
        from mislab.imageio import read_exr

        images = sorted((out / "images").glob("*.exr"))
        assert images and any(p.stem == "reference" for p in images), f"{out}: images missing"
        for image in images:
            assert np.isfinite(read_exr(image)).all(), f"{image}: non-finite pixels"
        assert data["methods"] and all(entry.get("mse") is not None for entry in data["methods"].values())
    elif kind == "design":
        assert (out / "summary.md").is_file()
        if data.get("design") != "oned":       # a scene design: the rendering schema, on the held-out pixels
            assert (out / "learned.pt").is_file() and data["methods"] and data["schema_version"] == 1
            assert all(math.isfinite(entry["mse"]) for entry in data["methods"].values())
            assert data["pixels_evaluated"] == data["pixels"]["held_out"] and (out / "images/reference.exr").is_file()
    elif kind == "lab1d":
        assert data, f"{metrics_path}: empty"


@pytest.mark.parametrize("config_path", CONFIGS, ids=[str(p.relative_to(ROOT / "configs")) for p in CONFIGS])
def test_shipped_config_runs_end_to_end(config_path, tmp_path, monkeypatch, capsys):
    from mislab.config import load_config

    raw = load_config(config_path)   # the shipped file itself, through the package's loader
    kind = kind_of(raw)
    cache = tmp_path / "cache"
    monkeypatch.setenv("MISLAB_CACHE_DIR", str(cache))
    monkeypatch.setenv("MISLAB_RAY_WORKERS", "2")
    monkeypatch.chdir(tmp_path)          # any relative default (runs/, references/) lands in the tmp dir
    out = tmp_path / "run"
    if kind == "lab1d":
        argv = ["run", str(config_path), *sum((["--set", s] for s in _lab1d_overrides(raw)), [])]
    elif kind == "render":
        argv = ["run", str(config_path), *sum((["--set", s] for s in _render_overrides(raw, cache)), [])]
    elif kind == "design":
        argv = ["design", str(config_path), *sum((["--set", s] for s in _design_overrides(raw, cache)), [])]
    else:
        experiment = _scene_block_experiment(raw, tmp_path / "experiment.yaml", cache)
        argv = ["run", str(experiment), *sum((["--set", s] for s in _render_overrides({}, cache)), [])]
    status = main(argv + ["--out", str(out)])
    assert status == 0, f"{config_path}: exit {status}: {capsys.readouterr().err[-2000:]}"
    _check_outputs(out, kind)
