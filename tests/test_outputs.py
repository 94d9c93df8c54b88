"""mislab.outputs: one non-finite policy (null) for every JSON file, strict JSON, atomic writes.

The writer itself, then every run kind (1-D lab, rendering, oned and scene design) through the CLI
under umask 027: non-finite numbers reach metrics.json as null, every JSON file parses with a
strict parser, no temporary file is left, files and folders get the umask's modes; and a source
scan: no module but mislab.outputs writes a file except through its atomic writer.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

import mislab
from mislab.outputs import dumps_json, json_value, read_json, write_json, write_npz, write_text, write_yaml


def _strict(text: str):
    def reject(token):
        raise ValueError(f"{token} is not JSON")
    return json.loads(text, parse_constant=reject)


def test_every_non_finite_number_is_null():
    data = {"nan": float("nan"), "inf": math.inf, "-inf": -math.inf, "np": np.float32("nan"), "np64": np.float64(2.5),
            "int": np.int64(3), "bool": np.bool_(True), "tensor": torch.tensor([1.0, float("inf")]),
            "scalar": torch.tensor(float("-inf")), "array": np.array([[np.nan, 1.0]]), "tuple": (math.inf, 1),
            "keys": {1: math.nan}}
    assert json_value(data) == {"nan": None, "inf": None, "-inf": None, "np": None, "np64": 2.5, "int": 3,
                                "bool": True, "tensor": [1.0, None], "scalar": None, "array": [[None, 1.0]],
                                "tuple": [None, 1], "keys": {"1": None}}
    assert _strict(dumps_json(data))["tensor"] == [1.0, None]


def test_read_json_rejects_nan_and_infinity(tmp_path):
    for token in ("NaN", "Infinity", "-Infinity"):
        path = tmp_path / "bad.json"
        path.write_text('{"mse": %s}' % token)
        with pytest.raises(ValueError, match=token):
            read_json(path)
    write_json(tmp_path / "good.json", {"mse": math.nan})
    assert read_json(tmp_path / "good.json") == {"mse": None}


def test_writers_are_atomic_with_ordinary_permissions(tmp_path):
    paths = [write_json(tmp_path / "a.json", {"x": 1}), write_yaml(tmp_path / "b.yaml", {"x": math.inf}),
             write_text(tmp_path / "c.md", "text"), write_npz(tmp_path / "d.npz", values=np.arange(3))]
    assert (tmp_path / "b.yaml").read_text() == "x: null\n"
    with np.load(paths[3]) as data:
        assert data["values"].tolist() == [0, 1, 2]
    umask = os.umask(0)
    os.umask(umask)
    for path in paths:                       # 0644 with umask 022 (mkstemp would give 0600)
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.yaml", "c.md", "d.npz"]   # no temporaries


def test_a_lab1d_run_writes_infinite_variances_as_null(tmp_path):
    """A technique that does not cover f has exact variance inf: metrics.json says null (lab1d wrote the
    string 'inf' before the one output module, experiments null, design a bare NaN/Infinity token)."""
    from mislab.lab1d import run_config

    raw = {"name": "inf", "problem": {"domain": [0.0, 1.0],
                                      "integrand": {"terms": [{"type": "gaussian", "loc": 0.75, "scale": 0.1}]},
                                      "techniques": [{"type": "uniform", "low": 0.0, "high": 0.5},
                                                     {"type": "uniform", "low": 0.0, "high": 1.0}],
                                      "counts": [1, 1]},
           "methods": [{"method": "balance"}, {"method": "technique", "index": 0}],
           "iterations": [2], "replicas": 10, "seed": 1, "charts": False}
    run_config(raw, tmp_path / "run")
    metrics = _strict((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["theory"]["variance"]["technique-0 (p1)"] is None
    assert metrics["methods"]["technique(index=0)"]["exact_variance_per_iteration"] is None
    assert metrics["methods"]["balance"]["exact_variance_per_iteration"] > 0


# ------------------------------------------------------------------------------------------ every run kind
# The policy holds for every run kind's files, not only for the writer: each kind runs on a tiny config
# through the CLI under a restrictive umask, with a non-finite number reaching its metrics.json.

def _walk(folder):
    return sorted(folder.rglob("*"))


def _check_run_folder(out, umask):
    """Every JSON file of the run parses strictly; no temporary file is left; modes follow the umask."""
    paths = _walk(out)
    assert not [p.name for p in paths if ".tmp" in p.name or p.name.startswith(".")], paths
    for path in paths:
        expected = (0o777 if path.is_dir() else 0o666) & ~umask
        assert stat.S_IMODE(path.stat().st_mode) == expected, (path, oct(path.stat().st_mode))
        if path.suffix == ".json":
            _strict(path.read_text())   # raises on NaN / Infinity tokens
    assert not [p.name for p in out.parent.iterdir() if p != out and p.name != "config.yaml"]   # no staging left
    return _strict((out / "metrics.json").read_text())


@pytest.fixture
def restrictive_umask():
    """umask 027 during the test: files 0640, folders 0750 (not 0644 hard-coded, not mkstemp's 0600)."""
    previous = os.umask(0o027)
    try:
        yield 0o027
    finally:
        os.umask(previous)


def _run_cli(tmp_path, command, raw):
    import yaml

    from mislab.cli import main

    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(raw))
    out = tmp_path / "run"
    assert main([command, str(config), "--out", str(out)]) == 0
    return out


def _inject_non_finite(monkeypatch):
    """The rendering evaluation (used by rendering and scene-design runs alike) gets method entries
    with non-finite figures in Python, NumPy and torch form, as a degenerate image would give."""
    from mislab.experiments import report_data

    real = report_data.method_entries

    def method_entries(*args, **kwargs):
        entries = real(*args, **kwargs)
        for entry in entries.values():
            entry.update(injected_nan=math.nan, injected_inf=np.float64(math.inf), injected_list=[1.0, -math.inf],
                         injected_tensor=torch.tensor([float("nan"), 2.0], dtype=torch.float32))
        return entries

    monkeypatch.setattr(report_data, "method_entries", method_entries)


def test_a_rendering_run_writes_non_finite_figures_as_null(tmp_path, monkeypatch, restrictive_umask):
    from test_run_folders import RENDERING

    _inject_non_finite(monkeypatch)
    metrics = _check_run_folder(_run_cli(tmp_path, "run", RENDERING), restrictive_umask)
    entry = metrics["methods"]["balance"]
    assert (entry["injected_nan"], entry["injected_inf"], entry["injected_list"], entry["injected_tensor"]) == \
        (None, None, [1.0, None], [None, 2.0])
    assert entry["mse"] > 0


def test_a_scene_design_run_writes_non_finite_figures_as_null(tmp_path, monkeypatch, restrictive_umask):
    from test_run_folders import DESIGN_PLANE

    _inject_non_finite(monkeypatch)
    metrics = _check_run_folder(_run_cli(tmp_path, "design", DESIGN_PLANE), restrictive_umask)
    assert set(metrics["methods"]) == {"Direct Sp+Par", "Direct Sp+Learned"}
    for entry in metrics["methods"].values():
        assert (entry["injected_nan"], entry["injected_inf"], entry["injected_list"], entry["injected_tensor"]) == \
            (None, None, [1.0, None], [None, 2.0])
    _strict((tmp_path / "run" / "learned.json").read_text())


def test_a_oned_design_run_writes_an_infinite_variance_as_null(tmp_path, restrictive_umask):
    """The fixed technique covers only [0, 0.5] of f's support [0, 1]: the fixed set alone has exact
    variance +inf (null in metrics.json); with the learned mixture (which covers [0, 1]) it is finite."""
    raw = {"design": "oned", "seed": 1, "show_progress": False, "threads": 1,
           "fixed": [{"type": "uniform", "low": 0.0, "high": 0.5}], "counts": [1, 1],
           "training": {"samples": 64, "steps": 2}}
    metrics = _check_run_folder(_run_cli(tmp_path, "design", raw), restrictive_umask)
    results = metrics["results"]
    text = json.dumps(results)
    assert "null" in text
    assert results["fixed_alone"] == {"optimal": None, "balance": None}, results["fixed_alone"]
    assert all(value is not None and value > 0 for value in results["trained"]["optimal"]["exact"].values())


def test_a_lab1d_run_folder_follows_the_policy(tmp_path, restrictive_umask):
    from test_run_folders import LAB1D

    raw = dict(LAB1D, charts=True, methods=[{"method": "balance"}, {"method": "technique", "index": 0}])
    raw["problem"] = dict(LAB1D["problem"], techniques=[{"type": "uniform", "low": 0.0, "high": 0.5},
                                                        LAB1D["problem"]["techniques"][1]])
    metrics = _check_run_folder(_run_cli(tmp_path, "run", raw), restrictive_umask)
    assert metrics["methods"]["technique(index=0)"]["exact_variance_per_iteration"] is None
    assert metrics["charts"]


# ------------------------------------------------------------------------------------------ one writer
_WRITES = re.compile(r"\.write_text\(|\.write_bytes\(|savefig\(|torch\.save\(|np\.save|json\.dump\(|yaml\.(safe_)?dump\("
                     r"[^)]*,|\bopen\([^)]*[\"'][wax]b?\+?[\"']|O_WRONLY|O_CREAT|imwrite|\.to_csv\(")


def test_every_file_is_written_by_the_one_atomic_writer():
    """No module but mislab.outputs writes a file except through its atomic_write (a writer handed to it)."""
    package = Path(mislab.__file__).parent
    offenders = []
    for path in sorted(package.rglob("*.py")):
        if path.name == "outputs.py" and path.parent == package:
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#")[0]
            if _WRITES.search(code) and "atomic_write(" not in code and not code.lstrip().startswith(("``", "\"")):
                offenders.append(f"{path.relative_to(package)}:{number}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
