"""End to end on a real scene at tiny resolution: `mislab run` -> files that parse -> `mislab report`,
invalid configs rejected before any work, and optimal weights beating the power heuristic."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from mislab.cli import main
from mislab.imageio import read_exr

TECHNIQUES = [{"type": "light", "selection": {"type": "trained", "grid": 4}, "point": "spherical"},
              {"type": "light", "selection": "uniform", "point": "spherical"}]


def _config(tmp_path: Path, **changes) -> Path:
    raw = {
        "name": "tiny-staircase-1",
        "scene": {"type": "staircase-1", "width": 40, "height": 30},
        "reference": {"light_samples": 36, "batches": 4, "root": str(tmp_path / "references")},
        "seed": 5,
        "budget": {"samples_per_technique": 8, "ladder": [2, 8], "equal_time": True},
        "methods": [
            {"label": "power", "techniques": TECHNIQUES, "weighting": {"method": "power"}},
            {"label": "balance", "techniques": TECHNIQUES, "weighting": {"method": "balance"}},
            {"label": "Direct", "techniques": TECHNIQUES, "weighting": {"method": "direct"}},
            {"label": "Progressive U=2", "techniques": TECHNIQUES, "weighting": {"method": "progressive",
                                                                                 "update_step": 2}},
        ],
        "comparisons": [{"name": "Direct vs power", "method": "Direct", "baseline": "power", "paper": 9.56}],
    }
    raw.update(changes)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("scene")
    out = tmp_path / "run"
    assert main(["run", str(_config(tmp_path)), "--out", str(out)]) == 0
    return tmp_path, out, json.loads((out / "metrics.json").read_text())


def test_outputs_exist_and_parse(tiny_run):
    tmp_path, out, data = tiny_run
    assert data["resolution"] == [40, 30] and data["pixels_evaluated"] > 500
    for label, entry in data["methods"].items():
        assert entry["nonfinite_pixels"] == 0, label
        image = read_exr(out / entry["files"]["exr"])
        assert image.shape == (30, 40, 3) and np.isfinite(image).all()
        assert Image.open(out / entry["files"]["png"]).size == (40, 30)
    maps = np.load(out / data["methods"]["Direct"]["files"]["weights_npz"])
    assert maps["maps"].shape == (30, 40, 2) and np.isfinite(maps["maps"]).all()
    comparison = data["comparisons"][0]
    assert comparison["paper"] == 9.56 and comparison["equal_time"]["method_samples_per_technique"] >= 1
    assert set(data["charts"]) >= {"mse_vs_time", "mse_vs_samples", "bias_vs_samples"}
    info = json.loads((out / "run_info.json").read_text())
    assert info["mislab_version"] and info["git_commit"]
    assert yaml.safe_load((out / "config.resolved.yaml").read_text())["budget"]["samples_per_technique"] == 8
    report_dir = tmp_path / "report"
    assert main(["report", str(out), "--out", str(report_dir)]) == 0
    text = (report_dir / "report.md").read_text()
    assert "Direct vs power" in text and "9.56x" in text


def test_optimal_weights_beat_power_on_staircase_1(tiny_run):
    """Direct (optimal weights) has a lower MSE than the power heuristic at equal samples by more
    than 5 combined standard errors (pixels are independent problems)."""
    _, _, data = tiny_run
    power, direct = data["methods"]["power"], data["methods"]["Direct"]
    margin = power["mse"] - direct["mse"]
    assert margin > 5 * (power["mse_stderr"] ** 2 + direct["mse_stderr"] ** 2) ** 0.5


@pytest.mark.parametrize("changes, key", [
    ({"budget": {"samples_per_technique": -3}}, "budget.samples_per_technique"),
    ({"scene": {"type": "staircase-1", "width": 0}}, "width"),
    ({"scene": {"type": "staircase-9"}}, "type"),
    ({"methods": [{"label": "x", "techniques": [{"type": "light", "point": "cubic"}],
                   "weighting": {"method": "balance"}}], "comparisons": []}, "methods[0].techniques[0]"),
    ({"reference": {"light_samples": 10}}, "reference"),
])
def test_invalid_config_fails_before_work(tmp_path, capsys, changes, key):
    out = tmp_path / "never"
    assert main(["run", str(_config(tmp_path, **changes)), "--out", str(out)]) == 2
    assert key in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "references").exists()
