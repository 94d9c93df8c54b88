"""Every run kind through the CLI: a run folder is all or nothing.

`mislab run` (1-D lab, rendering) and `mislab design` (oned, plane_orientation) on tiny configs:
a complete run carries its marker; a rerun into it is refused with one line unless --overwrite
(replaced once the new run is complete) or --resume (kept); a failure or an interrupt in the
middle of a rerun leaves the old run byte for byte and no staging folder; `mislab report` reads
the design run and refuses the 1-D kinds with one line.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import yaml

from design_configs import plane_design
from mislab.cli import main
from mislab.runs import MARKER, read_marker

LAB1D = {
    "name": "tiny-1d",
    "problem": {"domain": [0.0, 1.0],
                "integrand": {"terms": [{"type": "gaussian", "loc": 0.5, "scale": 0.1}]},
                "techniques": [{"type": "uniform", "low": 0.0, "high": 1.0},
                               {"type": "truncated_normal", "loc": 0.5, "scale": 0.15, "low": 0.0, "high": 1.0}],
                "counts": [1, 1]},
    "methods": [{"method": "balance"}, {"method": "direct"}],
    "iterations": [2, 4], "replicas": 40, "seed": 3, "charts": False,
}
RENDERING = {
    "scene": {"type": "staircase-1", "width": 24, "height": 18},
    "reference": {"light_samples": 4, "batches": 2},
    "seed": 1,
    "budget": {"samples_per_technique": 2, "ladder": [], "equal_time": False},
    "methods": [{"label": "balance", "techniques": [{"type": "light", "selection": "uniform", "point": "spherical"},
                                                    {"type": "bsdf"}], "weighting": {"method": "balance"}}],
}
DESIGN_ONED = {"design": "oned", "seed": 1, "show_progress": False, "threads": 1,
               "training": {"samples": 64, "steps": 2}}
DESIGN_PLANE = plane_design({"type": "quad-over-floor", "width": 16, "height": 12, "tilt": 60.0, "light_height": 1.2})
DESIGN_PLANE["methods"] = DESIGN_PLANE["methods"][2:]            # Direct Sp+Par and Direct Sp+Learned (a run
DESIGN_PLANE["comparisons"] = DESIGN_PLANE["comparisons"][:1]    # folder's files, not the comparisons, are tested)

# kind -> (command, config, a function called late in the run that a fault is injected into)
KINDS = {
    "lab1d": ("run", LAB1D, "mislab.lab1d.run._summary_text"),
    "rendering": ("run", RENDERING, "mislab.experiments.report_data.charts"),
    "design/oned": ("design", DESIGN_ONED, "mislab.design.run_oned._plot_oned"),
    "design/plane_orientation": ("design", DESIGN_PLANE, "mislab.design.run_scene.scene_summary"),
}


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path -> SHA-256 of every file under ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name not in (out.name, "config.yaml"))


def _one_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


@pytest.fixture(params=list(KINDS))
def kind_run(request, tmp_path):
    command, raw, late = KINDS[request.param]
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(raw))
    out = tmp_path / "run"
    assert main([command, str(config), "--out", str(out)]) == 0
    return request.param, command, config, out, late


def test_rerun_refused_overwrite_replaces_resume_keeps(kind_run, capsys):
    kind, command, config, out, _ = kind_run
    marker = read_marker(out)
    assert marker["kind"] == kind and (out / "metrics.json").is_file()
    assert set(marker["files"]) == set(snapshot(out)) - {MARKER}
    before = snapshot(out)
    capsys.readouterr()
    assert main([command, str(config), "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(out) in line and "--overwrite" in line and "--resume" in line
    assert main([command, str(config), "--out", str(out), "--resume"]) == 0
    assert "kept (--resume)" in capsys.readouterr().err
    assert snapshot(out) == before
    assert main([command, str(config), "--out", str(out), "--overwrite", "--set", "seed=7"]) == 0
    replaced = read_marker(out)
    assert replaced["run_id"] != marker["run_id"] and replaced["config_sha256"] != marker["config_sha256"]
    assert set(replaced["files"]) == set(snapshot(out)) - {MARKER}
    assert leftovers(out) == []


@pytest.mark.parametrize("fault", [RuntimeError("late failure"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_failing_rerun_leaves_the_old_run(kind_run, monkeypatch, capsys, fault):
    """A rerun that fails (or is interrupted) after writing most of its files into staging: the old
    run is byte-identical and complete, nothing is left next to it (before: the new config and
    images beside the old metrics.json, and the folder looked complete)."""
    _, command, config, out, late = kind_run
    before = snapshot(out)

    def fail(*args, **kwargs):
        raise fault

    monkeypatch.setattr(late, fail)
    argv = [command, str(config), "--out", str(out), "--overwrite", "--set", "seed=9"]
    if isinstance(fault, KeyboardInterrupt):
        assert main(argv) == 130
        assert "interrupted" in _one_line(capsys.readouterr().err)
    else:
        with pytest.raises(RuntimeError, match="late failure"):
            main(argv)
    assert snapshot(out) == before and leftovers(out) == []


def test_out_is_a_file(tmp_path, capsys):
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(LAB1D))
    target = tmp_path / "notes.txt"
    target.write_text("mine")
    for flags in ([], ["--overwrite"]):
        assert main(["run", str(config), "--out", str(target)] + flags) == 2
        line = _one_line(capsys.readouterr().err)
        assert "notes.txt" in line and "existing file" in line
    assert target.read_text() == "mine"


def test_report_reads_a_plane_design_run_and_refuses_1d_kinds(tmp_path, capsys):
    runs = {}
    for kind in ("design/plane_orientation", "lab1d", "design/oned"):
        command, raw, _ = KINDS[kind]
        config = tmp_path / f"{kind.replace('/', '-')}.yaml"
        config.write_text(yaml.safe_dump(raw))
        runs[kind] = tmp_path / kind.replace("/", "-")
        assert main([command, str(config), "--out", str(runs[kind])]) == 0
    capsys.readouterr()
    report = tmp_path / "report"
    assert main(["report", str(runs["design/plane_orientation"]), "--out", str(report)]) == 0
    text = (report / "report.md").read_text()
    metrics = json.loads((runs["design/plane_orientation"] / "metrics.json").read_text())
    comparison = next(c for c in metrics["comparisons"] if c["name"] == "learned-vs-parallel")
    assert "| learned-vs-parallel |" in text and f"{comparison['equal_sample_improvement']:.3g}x" in text
    assert "| Direct Sp+Learned | 2 | 4 |" in text and "objective.png" in text and "plane_angles.png" in text
    for kind, reason in (("lab1d", "1-D lab run"), ("design/oned", "1-D design run")):
        assert main(["report", str(runs[kind]), "--out", str(tmp_path / "other")]) == 2
        line = _one_line(capsys.readouterr().err)
        assert str(runs[kind]) in line and reason in line
    assert not (tmp_path / "other").exists()
