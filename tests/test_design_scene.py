"""End-to-end scene design runs on tiny scenes: training, evaluation through the experiments layer,
the rendering schema of metrics.json, `mislab report`, reuse of the learned parameters."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from design_configs import LEARNED_PLANE, LEARNED_SELECTION, plane_design, selection_design
from mislab.cli import main
from mislab.config import ConfigError
from mislab.design.run import run_config
from mislab.outputs import read_json

TILTED_QUAD = {"type": "quad-over-floor", "width": 24, "height": 18, "tilt": 60.0, "light_height": 1.2}
STAIRCASE = {"type": "staircase-2", "width": 24, "height": 18}


def test_plane_design_run_on_tilted_quad(tmp_path):
    # one light tilted 60 degrees over a floor: the floor is not parallel to the light
    raw = plane_design(TILTED_QUAD)
    raw["training"].update(max_pixels=128, samples_per_pixel=18, steps=12, learning_rate=0.05, chunk_pixels=48)
    metrics = run_config(raw, tmp_path / "run")
    # the training path of the runner before design runs were evaluated by the experiments layer gave,
    # for this config, t = 1.0132226067560877 and a last objective 4.6034179890309807e-07
    learned = torch.load(tmp_path / "run" / "learned.pt")["fraction"]
    assert learned.tolist() == [1.0132226067560877]
    # the objective after the last step is evaluated without gradients, where the estimators' numba kernels
    # reassociate sums (equal to the eager path to rounding): pinned to 1e-12, the parameters bit-identical
    assert metrics["training"]["last"] == pytest.approx(4.6034179890309807e-07, rel=1e-12)
    assert metrics["training"]["last"] < metrics["training"]["first"]
    # the rendering schema: methods with MSEs and times, comparisons with 95% intervals, images, charts
    assert metrics["schema_version"] == 1 and metrics["design"] == "plane_orientation"
    assert metrics["pixels_evaluated"] == metrics["pixels"]["held_out"] == 64
    for label in ("Spherical alone", "Direct Sp+UniArea", "Direct Sp+Par", "Direct Sp+Learned"):
        entry = metrics["methods"][label]
        assert math.isfinite(entry["mse"]) and entry["mse"] >= 0 and entry["time_s"] > 0
        assert entry["pixels"] == 64 and (tmp_path / "run" / entry["files"]["png"]).is_file()
    comparison = next(c for c in metrics["comparisons"] if c["name"] == "learned-vs-parallel")
    expected = metrics["methods"]["Direct Sp+Par"]["mse"] / metrics["methods"]["Direct Sp+Learned"]["mse"]
    assert comparison["equal_sample_improvement"] == pytest.approx(expected)
    low, high = comparison["equal_sample_improvement_ci95"]
    assert low < expected < high
    assert math.isfinite(metrics["learned"]["mean_angle_to_shading_normal_deg"])
    assert metrics["learned"]["fraction"] == learned.tolist()
    for name in ("metrics.json", "summary.md", "learned.pt", "learned.json", "objective.png", "plane_angles.png",
                 "config.resolved.yaml", "run_info.json", "images/reference.png", "charts/equal_sample_mse.png"):
        assert (tmp_path / "run" / name).is_file(), name
    assert read_json(tmp_path / "run" / "metrics.json") == metrics      # strict JSON, as returned

    # the learned parameters in a rendering config: the technique of the trained fraction
    from mislab.scenes import build_scene, make_scene_techniques

    scene = build_scene(TILTED_QUAD, workers=1)
    try:
        spec = dict(LEARNED_PLANE, parameters=str(tmp_path / "run" / "learned.pt"))
        technique = make_scene_techniques(scene, [spec])[0]
    finally:
        scene.close()
    assert technique.point_sampler.fraction.tolist() == learned.tolist()


def test_selection_design_run_and_report(tmp_path, capsys):
    raw = selection_design(STAIRCASE, trained_seed=4)
    raw["training"].update(steps=5, chunk_pixels=48)
    metrics = run_config(raw, tmp_path / "run")
    logits = torch.load(tmp_path / "run" / "learned.pt")["logits"]
    # the training path of the runner before design runs were evaluated by the experiments layer gave,
    # for this config (its Trained seed was the design seed + 1 = 4), these logits and last objective
    assert logits.shape == (64, 6)
    assert logits.sum().item() == -16.699863955386583 and logits.abs().sum().item() == 53.21362903222686
    assert logits[0].tolist() == [0.4656504846909493, 0.46923105025744594, -0.11441165781672392, -0.2906349567461825,
                                  -0.46790624793418656, -0.45174304352655]
    assert metrics["training"]["last"] == pytest.approx(5.312263515914012e-05, rel=1e-12)  # see above
    assert set(metrics["methods"]) == {"Direct Train+Uni", "Direct Train+NoMax", "Direct Train+Learned"}
    assert metrics["learned"]["cells_with_training_samples"] > 0
    report = tmp_path / "report"
    assert main(["report", str(tmp_path / "run"), "--out", str(report)]) == 0
    text = (report / "report.md").read_text()
    comparison = next(c for c in metrics["comparisons"] if c["name"] == "learned-vs-nomax")
    low, high = comparison["equal_sample_improvement_ci95"]
    assert (f"| run | learned-vs-nomax | {comparison['equal_sample_improvement']:.3g}x | n/a | {low:.3g}-{high:.3g} |"
            in text)                                 # the Table-1 analogue, as for a rendering run
    assert "| Direct Train+Learned | 2 | 4 |" in text   # the rendering method table (K, samples per pixel)
    assert "(design: light_selection)" in text and "learned_factors.png" in text and "objective.png" in text


@pytest.mark.parametrize("change, message", [
    ({"training": {"pixel_fraction": 1.5}}, r"key 'training.pixel_fraction'"),
    ({"scene": {"width": 4}}, r"key 'scene': .*'type'"),
    ({"methods": [{"label": "m", "techniques": [{"type": "light"}], "weighting": {"method": "balance"}}],
      "comparisons": []}, r"key 'methods': no method uses the learned technique"),
    ({"learned": {"technique": LEARNED_SELECTION}}, r"key 'learned.technique': the plane_orientation design trains"),
    ({"learned": {"technique": LEARNED_PLANE, "scan": [float("nan")]}}, r"key 'learned.scan\[0\]'"),
    ({"per_light": True}, r"key 'per_light'"),
    ({"training": {"proposal": [{"type": "single-light", "light": 3}]}}, r"key 'training.proposal\[0\]\.light'"),
])
def test_plane_config_errors_name_the_key(tmp_path, change, message):
    raw = plane_design(TILTED_QUAD)
    for key, value in change.items():
        raw[key] = dict(raw[key], **value) if key == "training" else value     # training: merged, else replaced
    with pytest.raises(ConfigError, match=message):
        run_config(raw, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("fixed, message", [
    ([{"type": "light", "selection": "uniform", "point": "spherical"}], r"key 'training.fixed\[0\]': the learned table"),
    ([{"type": "light", "selection": {"type": "trained", "grid": 2}, "point": "spherical"}],
     r"key 'training.fixed\[0\]': .*grid: \[4, 4, 4\]|grid: 4"),
])
def test_selection_design_needs_a_trained_table_on_its_grid(tmp_path, fixed, message):
    raw = selection_design(STAIRCASE)
    raw["training"]["fixed"] = fixed
    with pytest.raises(ConfigError, match=message):
        run_config(raw, tmp_path / "run")


def test_unused_learned_technique_is_named_in_a_selection_design(tmp_path):
    raw = selection_design(STAIRCASE)
    raw["learned"] = {"technique": copy.deepcopy(LEARNED_SELECTION) | {"selection": {"type": "learned", "grid": 2}}}
    with pytest.raises(ConfigError, match="no method uses the learned technique"):
        run_config(raw, tmp_path / "run")
