"""mislab.report on hand-made metrics.json files (no rendering)."""

from __future__ import annotations

import json

import pytest

from mislab.report import load_run, weight_paragraph, write_report


def _metrics(name, improvement, paper, stress=None):
    method = {"samples_per_technique": 20, "total_samples_per_pixel": 40, "mse": 1.0, "mse_stderr": 0.1,
              "rel_mse": 0.1, "bias": 0.01, "bias_stderr": 0.02, "nonfinite_pixels": 0, "time_s": 2.0,
              "mse_worst_share": 0.5, "files": {}}
    baseline = dict(method, mse=improvement)
    return {"name": name, "stress": stress, "scene": {"type": "staircase-1"}, "resolution": [4, 3],
            "pixels_evaluated": 12, "reference": {"noise_mse": 0.2}, "timing": {"total_s": 1.0, "setup_s": 0.5},
            "methods": {"Direct": method, "power": baseline},
            "comparisons": [{"name": "Direct vs power", "method": "Direct", "baseline": "power",
                             "equal_sample_improvement": improvement, "equal_time_speedup": None, "overhead": 0.05,
                             "paper": paper, "paper_equal_time": None, "paper_overhead": None, "target": paper,
                             "target_reached": improvement >= paper,
                             "shortfall_factor": paper / improvement if improvement < paper else None}],
            "ladder": {}, "charts": {}, "own_pdf_zero_samples": 0}


def test_table_and_misses(tmp_path):
    runs = []
    for name, improvement in (("good", 12.0), ("short", 2.0)):
        run = tmp_path / name
        run.mkdir()
        (run / "metrics.json").write_text(json.dumps(_metrics(name, improvement, 9.56)))
        runs.append(run)
    stress = tmp_path / "stress"
    stress.mkdir()
    (stress / "metrics.json").write_text(json.dumps(_metrics("s", 1.0, 1.0, stress="duplicate")))
    text = write_report(runs + [stress], tmp_path / "out").read_text()
    assert "| good | Direct vs power | 12x | 9.56x |" in text
    assert "| short | Direct vs power | 2x | 9.56x |" in text
    assert "short by a factor 4.78" in text                    # 9.56 / 2
    assert "reference noise is 20.0% of the method's MSE (the ratio is capped by reference noise)" in text
    assert "## Stability" in text and "duplicate (s)" in text
    assert "Non-finite pixels over all stress runs and sample counts: 0." in text


def test_weight_paragraph_states_the_measured_numbers():
    stats = {"pixels": 100, "pixels_mostly_zero": 10, "pixels_mostly_nonzero": 80, "techniques": {
        "1: light uniform/spherical": {"index": 1, "mean": -0.25, "fraction_negative": 0.625, "p05": -1.5,
                                       "p50": -0.2, "p95": 0.75, "mean_mostly_zero": 0.4,
                                       "mean_mostly_nonzero": -0.3}}}
    text = weight_paragraph("Direct", stats)
    assert "62.5% of pixels have a negative weight" in text
    assert "mean 0.4 in mostly-zero pixels vs -0.3 in mostly-non-zero pixels" in text


def test_load_run_names_the_problem(tmp_path):
    with pytest.raises(ValueError, match="no metrics.json"):
        load_run(tmp_path)
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_run(tmp_path)
    with pytest.raises(ValueError, match="runs"):
        write_report([], tmp_path / "out")
