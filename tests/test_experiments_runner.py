"""The runner and report end to end on a synthetic 1-D 'scene' (its scene/technique calls replaced, no ray tracing).

Every pixel p integrates f_p(x) = a_p 3 x^2 over [0, 1] (integral a_p, known exactly) with two
techniques: uniform (pdf 1) and linear (pdf 2x, x = sqrt(u)). This exercises grouping, shared
samples, streaming, equal-time and ladder passes, weight maps, outputs and the report without
depending on a scene.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mislab.config import ConfigError
from mislab.experiments import run_config, runner
from mislab.report import write_report

HEIGHT, WIDTH = 16, 20


class _Points:
    def __init__(self, amplitude):
        self.amplitude = amplitude

    @property
    def count(self):
        return self.amplitude.shape[0]

    def index(self, selection):
        return _Points(self.amplitude[selection])


def _fake_sample(scene, points, techniques, counts, iterations, generator, per_light, block_samples=32768):
    """'light' specs sample x uniformly (pdf 1), 'bsdf' specs linearly (pdf 2x)."""
    count = points.count
    draws = []
    for spec, n in zip(techniques, counts):
        u = torch.rand(count, iterations, n, generator=generator, dtype=torch.float64)
        draws.append(u if spec.name == "light" else u.sqrt())
    x = torch.cat(draws, dim=-1)                                       # [P, k, M] technique by technique
    pdf = torch.stack([torch.ones_like(x) if spec.name == "light" else 2 * x for spec in techniques], dim=-1)
    f = (points.amplitude[:, None, None, None] * 3 * x[..., None] ** 2).expand(-1, -1, -1, 3).clone()
    return f, pdf


@pytest.fixture()
def fake_backend(monkeypatch):
    amplitude = torch.linspace(0.5, 2.0, HEIGHT * WIDTH - 4, dtype=torch.float64)
    pixel_index = torch.arange(4, HEIGHT * WIDTH)
    valid = torch.zeros(HEIGHT, WIDTH, dtype=torch.bool)
    valid.view(-1)[pixel_index] = True
    emitter = torch.zeros(HEIGHT, WIDTH, 3, dtype=torch.float64)
    emitter.view(-1, 3)[:4] = 5.0
    reference = emitter.clone()
    reference.view(-1, 3)[pixel_index] = amplitude[:, None]
    scene = SimpleNamespace(lights=SimpleNamespace(count=1), close=lambda: None)
    built = []

    def build(config):
        built.append(config)
        return scene

    monkeypatch.setattr(runner, "build_scene", lambda config, workers=2: build(config))
    monkeypatch.setattr(runner, "scene_light_count", lambda config: None)
    monkeypatch.setattr(runner, "primary_view", lambda s, dtype: runner.View(_Points(amplitude), pixel_index, emitter,
                                                                             valid, HEIGHT, WIDTH))
    monkeypatch.setattr(runner, "load_reference", lambda s, r, progress=True: (reference.numpy(), np.zeros((HEIGHT, WIDTH, 3))))
    monkeypatch.setattr(runner, "make_techniques", lambda specs, s, g, per_light=False, dtype=None: list(specs))
    monkeypatch.setattr(runner, "draw_samples", _fake_sample)
    return built


def _config():
    techniques = [{"type": "light", "selection": "uniform"}, {"type": "bsdf"}]
    methods = [{"label": name, "techniques": techniques, "weighting": weighting} for name, weighting in (
        ("balance", {"method": "balance"}), ("power", {"method": "power"}), ("direct", {"method": "direct"}),
        ("progressive U=2", {"method": "progressive", "update_step": 2}),
        ("fan skip 0", {"method": "fan2006", "skip": 0, "batch_size": 8}))]
    methods.append({"label": "linear alone", "techniques": [techniques[1]], "samples_per_technique": 16,
                    "weighting": {"method": "technique", "index": 0}})
    return {"name": "synthetic", "scene": {"type": "fake"}, "seed": 3, "chunk_pixels": 67, "iteration_block": 3,
            "budget": {"samples_per_technique": 8, "ladder": [4, 8], "equal_time": True, "ladder_stride": 2, "equal_time_stride": 3},
            "methods": methods,
            "comparisons": [{"name": "direct vs power", "method": "direct", "baseline": "power", "paper": 2.0},
                            {"name": "direct vs linear", "method": "direct", "baseline": "linear alone"}]}


def test_run_writes_parsable_outputs_and_report(fake_backend, tmp_path):
    out = tmp_path / "run"
    path = run_config(_config(), out)
    data = json.loads(Path(path).read_text())
    assert set(data["methods"]) == {"balance", "power", "direct", "progressive U=2", "fan skip 0", "linear alone"}
    for label, entry in data["methods"].items():
        assert entry["nonfinite_pixels"] == 0
        assert entry["mse"] > 0 and entry["time_s"] > 0
        assert (out / entry["files"]["png"]).is_file() and (out / entry["files"]["exr"]).is_file()
    assert data["methods"]["linear alone"]["total_samples_per_pixel"] == 16 == data["methods"]["direct"][
        "total_samples_per_pixel"]
    assert "weights_png" in data["methods"]["direct"]["files"]
    stats = data["methods"]["balance"]["weight_stats"]["techniques"]
    assert sum(entry["mean"] for entry in stats.values()) == pytest.approx(1.0)
    comparison = data["comparisons"][0]
    for key in ("name", "method", "baseline", "equal_sample_improvement", "equal_time_speedup", "overhead", "paper"):
        assert key in comparison
    assert comparison["paper"] == 2.0 and comparison["equal_time_speedup"] is not None
    assert comparison["equal_sample_improvement"] == pytest.approx(
        data["methods"]["power"]["mse"] / data["methods"]["direct"]["mse"])
    assert [p["samples_per_technique"] for p in data["ladder"]["direct"]] == [4, 8]
    assert [p["samples_per_technique"] for p in data["ladder"]["linear alone"]] == [8, 16]
    assert data["ladder"]["direct"][1]["mse"] == data["methods"]["direct"]["mse"]       # reused, same samples
    for chart in data["charts"].values():
        assert (out / chart).is_file()
    assert (out / "config.resolved.yaml").is_file()
    info = json.loads((out / "run_info.json").read_text())
    assert info["mislab_version"] and info["git_commit"]
    # 3x^2 is not in the span of {1, 2x}, but alpha_1 + alpha_2 2x fits it much better than the power
    # heuristic's combination: over 316 independent pixels Direct's MSE is lower by > 5 standard errors.
    power, direct = data["methods"]["power"], data["methods"]["direct"]
    assert power["mse"] - direct["mse"] > 5 * (power["mse_stderr"] ** 2 + direct["mse_stderr"] ** 2) ** 0.5
    # reproducible: same seed, same numbers (main pass only)
    again = json.loads(Path(run_config(_config() | {"budget": {"samples_per_technique": 8, "equal_time": False}},
                                       tmp_path / "again")).read_text())
    assert again["methods"]["direct"]["mse"] == data["methods"]["direct"]["mse"]
    report = write_report([out], tmp_path / "report")
    text = report.read_text()
    assert "Table 1 analogue" in text and "direct vs power" in text and "What the weight maps show" in text
    assert (tmp_path / "report" / "synthetic" / "images" / "direct.png").is_file()


def test_invalid_config_fails_before_any_work(fake_backend, tmp_path):
    raw = _config()
    raw["methods"][2]["weighting"]["update_step"] = 0
    with pytest.raises(ConfigError, match=r"methods\[2\]\.weighting\.update_step': unknown option of weighting method 'direct'"):
        run_config(raw, tmp_path / "bad")
    assert fake_backend == [] and not (tmp_path / "bad").exists()


def test_per_light_problems_are_summed(fake_backend, monkeypatch, tmp_path):
    """Veach-style runs: problems [P, L] (here L = 2 copies of the 1-D problem with half the
    amplitude each) are estimated separately and summed; weight maps sum over lights."""
    def per_light_sample(scene, points, techniques, counts, iterations, generator, per_light, block_samples=32768):
        assert per_light and len(techniques) == 2 and all(len(group) == 2 for group in techniques)
        blocks = [_fake_sample(scene, points, group, counts, iterations, generator, False) for group in techniques]
        return torch.stack([b[0] for b in blocks], dim=1) / 2, torch.stack([b[1] for b in blocks], dim=1)

    monkeypatch.setattr(runner, "draw_samples", per_light_sample)
    monkeypatch.setattr(runner, "make_techniques",
                        lambda specs, s, g, per_light=False, dtype=None: [list(specs), list(specs)])
    monkeypatch.setattr(runner, "build_scene",
                        lambda config, workers=2: SimpleNamespace(lights=SimpleNamespace(count=2), close=lambda: None))
    raw = _config()
    raw["methods"] = raw["methods"][:3]
    raw["comparisons"] = raw["comparisons"][:1]
    raw.update(per_light=True, budget={"samples_per_technique": 8, "equal_time": False})
    data = json.loads(Path(run_config(raw, tmp_path / "veach")).read_text())
    direct = data["methods"]["direct"]
    assert direct["total_samples_per_pixel"] == 8 * 2 * 2 and direct["nonfinite_pixels"] == 0
    balance = data["methods"]["balance"]     # unbiased: the summed per-light estimates match the reference
    assert abs(balance["bias"]) < 5 * balance["bias_stderr"]
    maps = np.load(tmp_path / "veach" / direct["files"]["weights_npz"])["maps"]
    assert maps.shape == (HEIGHT, WIDTH, 2)
    stats = data["methods"]["balance"]["weight_stats"]["techniques"]
    assert sum(entry["mean"] for entry in stats.values()) == pytest.approx(1.0)
