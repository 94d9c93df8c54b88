"""End-to-end scene design runs on a tiny scene (pipeline, outputs, metrics schema)."""

from __future__ import annotations

import json
import math

import pytest

from mislab.config import ConfigError
from mislab.design.run import run_config

TINY_EVALUATION = {"samples_per_technique": 4, "max_pixels": 256, "reference_samples_per_technique": 16,
                   "chunk_pixels": 256}


def test_plane_design_run_on_tilted_quad(tmp_path):
    # one light tilted 60 degrees over a floor: the floor is not parallel to the light
    raw = {"design": "plane_orientation", "seed": 3, "show_progress": False, "threads": 1,
           "scene": {"type": "quad-over-floor", "width": 24, "height": 18, "tilt": 60.0, "light_height": 1.2},
           "learned": {"initial_fraction": 0.5},
           "training": {"max_pixels": 128, "samples_per_pixel": 18, "steps": 12, "learning_rate": 0.05},
           "evaluation": TINY_EVALUATION}
    metrics = run_config(raw, tmp_path)
    assert metrics["training"]["last"] <= metrics["training"]["first"]
    for label in ("Spherical alone", "Direct Sp+UniArea", "Direct Sp+Par", "Direct Sp+Learned"):
        entry = metrics["methods"][label]
        assert math.isfinite(entry["mse"]) and entry["mse"] >= 0 and entry["time_s"] > 0
    names = {c["name"] for c in metrics["comparisons"]}
    assert {"learned-vs-parallel", "learned-vs-spherical"} <= names
    comparison = next(c for c in metrics["comparisons"] if c["name"] == "learned-vs-parallel")
    expected = metrics["methods"]["Direct Sp+Par"]["mse"] / metrics["methods"]["Direct Sp+Learned"]["mse"]
    assert comparison["equal_sample_improvement"] == pytest.approx(expected)
    assert math.isfinite(metrics["learned"]["mean_angle_to_shading_normal_deg"])
    for name in ("metrics.json", "summary.md", "learned.pt", "learned.json", "objective.png", "plane_angles.png"):
        assert (tmp_path / name).is_file()
    assert json.loads((tmp_path / "metrics.json").read_text())["design"] == "plane_orientation"


def test_scene_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="training.pixel_fraction"):
        run_config({"design": "light_selection", "scene": {"type": "staircase-2"},
                    "training": {"pixel_fraction": 1.5}}, tmp_path)
    with pytest.raises(ConfigError, match="scene"):
        run_config({"design": "plane_orientation", "scene": {"width": 4}}, tmp_path)
