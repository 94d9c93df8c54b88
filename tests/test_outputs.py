"""mislab.outputs: one non-finite policy (null) for every JSON file, strict JSON, atomic writes."""

from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest
import torch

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
           "methods": [{"method": "balance"}, {"method": "technique", "options": {"index": 0}}],
           "iterations": [2], "replicas": 10, "seed": 1, "charts": False}
    run_config(raw, tmp_path / "run")
    metrics = _strict((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["theory"]["variance"]["technique-0 (p1)"] is None
    assert metrics["methods"]["technique(index=0)"]["exact_variance_per_iteration"] is None
    assert metrics["methods"]["balance"]["exact_variance_per_iteration"] > 0
