"""mislab.report on hand-made metrics.json files (no rendering)."""

from __future__ import annotations

import json

import pytest

from mislab.cli import main
from mislab.report import load_run, weight_paragraph, write_report
from mislab.runs import MARKER, RunFolderError


def _complete(run, kind="rendering"):
    """Mark a hand-made run folder complete (the marker mislab.runs writes last)."""
    (run / MARKER).write_text(json.dumps({"marker_version": 1, "kind": kind}))
    return run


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
        runs.append(_complete(run))
    stress = tmp_path / "stress"
    stress.mkdir()
    (stress / "metrics.json").write_text(json.dumps(_metrics("s", 1.0, 1.0, stress="duplicate")))
    _complete(stress)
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
    with pytest.raises(RunFolderError, match="holds no run"):
        load_run(tmp_path)
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(RunFolderError, match="incomplete run"):
        load_run(tmp_path)
    _complete(tmp_path)
    with pytest.raises(RunFolderError, match="not valid JSON"):
        load_run(tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps({"name": "x", "methods": {}, "comparisons": []}))
    with pytest.raises(RunFolderError, match="lacks 'scene'"):
        load_run(tmp_path)
    with pytest.raises(RunFolderError, match="runs"):
        write_report([], tmp_path / "out")


def _case(tmp_path, name):
    """A folder that `mislab report` must refuse, and the reason it must give."""
    folder = tmp_path / name
    if name == "missing":
        return folder, "no such folder"
    if name == "file":
        folder.write_text("x")
        return folder, "a file"
    folder.mkdir()
    if name == "empty":
        return folder, "holds no run"
    if name == "other-files":
        (folder / "notes.txt").write_text("x")
        return folder, "holds no run"
    (folder / "metrics.json").write_text(json.dumps(_metrics(name, 2.0, 1.0)))
    if name == "incomplete":                         # killed before its marker: a half-written run
        return folder, "incomplete run"
    if name == "marker-garbled":
        (folder / MARKER).write_text("{")
        return folder, "incomplete run"
    if name == "lab1d":
        _complete(folder, "lab1d")
        return folder, "1-D lab run"
    if name == "design-oned":
        _complete(folder, "design/oned")
        return folder, "1-D design run"
    if name == "unknown-kind":
        _complete(folder, "sweep")
        return folder, "kind 'sweep'"
    if name == "staging":
        staged = tmp_path / ".run.staging.host.123.abc"
        folder.rename(staged)
        _complete(staged)
        return staged, "staging folder"
    raise AssertionError(name)


@pytest.mark.parametrize("name", ["missing", "file", "empty", "other-files", "incomplete", "marker-garbled", "lab1d",
                                  "design-oned", "unknown-kind", "staging"])
def test_report_refuses_with_one_line(tmp_path, capsys, name):
    """Before: KeyError / ValueError tracebacks, or a report from a half-written folder."""
    good = tmp_path / "good"
    good.mkdir()
    (good / "metrics.json").write_text(json.dumps(_metrics("good", 2.0, 1.0)))
    _complete(good)
    folder, reason = _case(tmp_path, name)
    out = tmp_path / "report"
    assert main(["report", str(good), str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(folder) in lines[0] and reason in lines[0], lines[0]
    assert not out.exists()


def test_report_out_must_be_a_report_folder(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps(_metrics("run", 2.0, 1.0)))
    _complete(run)
    target = tmp_path / "file.md"
    target.write_text("mine")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    for out, reason in ((target, "existing file"), (run, "is a run folder"), (other, "holds no report")):
        assert main(["report", str(run), "--out", str(out)]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and reason in lines[0], lines
    assert target.read_text() == "mine" and (other / "notes.txt").read_text() == "mine"
    report = tmp_path / "report"
    assert main(["report", str(run), "--out", str(report)]) == 0
    first = (report / "report.md").read_text()
    assert main(["report", str(run), "--out", str(report)]) == 0       # an earlier report is replaced whole
    assert (report / "report.md").read_text().splitlines()[4:] == first.splitlines()[4:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.md", "other", "report", "run"]


def test_report_tables_a_scene_design_run(tmp_path):
    """A scene design run has the rendering schema plus the design keys: the same Table-1 row and
    method table as a rendering run, and a paragraph on what was trained."""
    run = tmp_path / "design"
    run.mkdir()
    metrics = _metrics("nomax-design", 4.0, 3.7)
    metrics["schema_version"] = 1
    metrics["comparisons"][0]["equal_sample_improvement_ci95"] = [3.0, 5.0]
    metrics.update(design="light_selection", pixels={"training": 10, "held_out": 12},
                   training={"objective": "optimal", "steps": 3, "first": 2.0, "last": 1.0, "time_s": 0.5},
                   learned={"tv_distance_learned_to_nomax": 0.25, "tv_distance_learned_to_trained": 0.5,
                            "tv_distance_learned_to_uniform": 0.3, "cells_strongest_mostly_occluded": 7,
                            "mean_learned_over_trained_strongest_occluded_cells": 0.4})
    (run / "metrics.json").write_text(json.dumps(metrics))
    _complete(run, "design/light_selection")
    text = write_report([run], tmp_path / "out").read_text()
    assert "| nomax-design | Direct vs power | 4x | 3.7x | 3-5 | n/a |" in text
    assert "## nomax-design (design: light_selection)" in text
    assert ("Design `light_selection`: 10 training pixels, methods evaluated on the 12 held-out pixels; objective "
            "optimal, 3 Adam steps: 2 -> 1") in text
    assert "total-variation distance to NoMax 0.25" in text and "in the 7 cells" in text
    assert "| Direct | 20 | 40 | 1 |" in text                 # the rendering method table


def test_report_refuses_a_design_run_of_the_old_schema(tmp_path, capsys):
    run = tmp_path / "old-design"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps({"design": "light_selection", "name": "x", "methods": {},
                                                  "comparisons": []}))
    _complete(run, "design/light_selection")
    assert main(["report", str(run), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert "\n" not in error and str(run) in error and "run it again" in error


def test_report_refuses_metrics_that_are_not_strict_json(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps(_metrics("nan-run", 2.0, 1.0)).replace('"mse": 1.0', '"mse": NaN'))
    _complete(run)
    assert main(["report", str(run), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert "not valid JSON" in error and "NaN" in error
