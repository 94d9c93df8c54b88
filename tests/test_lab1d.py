"""1-D lab: config validation names the key, tiny end-to-end runs write metrics.json and charts."""

import copy
import json
import math
import re
from pathlib import Path

import pytest
import yaml

from mislab.cli import main
from mislab.config import ConfigError
from mislab.lab1d import parse_config, run_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

TINY = {
    "name": "tiny",
    "problem": {
        "domain": [0.0, 1.0],
        "integrand": {"terms": [{"type": "gaussian", "loc": 0.5, "scale": 0.1},
                                {"type": "polynomial", "coefficients": [0.1, 0.2]},
                                {"type": "step", "low": 0.7, "high": 0.9, "value": 0.3}]},
        "techniques": [{"type": "uniform", "low": 0.0, "high": 1.0},
                       {"name": "bump", "type": "truncated_normal", "loc": 0.5, "scale": 0.15, "low": 0.0, "high": 1.0}],
        "counts": [1, 2],
    },
    "methods": [{"method": "balance"}, {"method": "power", "beta": 2}, {"method": "control-variate", "alpha": "exact"},
                {"method": "direct"}, {"method": "direct-uncorrelated"}],
    "iterations": [2, 8],
    "replicas": 200,
    "seed": 3,
}


def _with(path, value):
    raw = copy.deepcopy(TINY)
    node = raw
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return raw


@pytest.mark.parametrize("path, value, key", [
    (("problem", "counts"), [1], "problem.counts"),
    (("problem", "counts"), [1, 0], "problem.counts"),
    (("problem", "domain"), [1.0, 0.0], "problem.domain"),
    (("problem", "domain"), KeyError, "problem.domain"),
    (("methods",), [{"method": "bogus"}], "methods[0].method': unknown weighting method 'bogus'; choose one of"),
    (("methods",), [{"method": "balance", "colour": 1}], "methods[0].colour': unknown option of weighting method"),
    (("replicas",), 1, "replicas"),
    (("iterations",), [0, 2], "iterations"),
    (("dtype",), "float16", "dtype"),
    (("problem", "integrand", "terms"), [{"type": "gaussian", "loc": 0.5, "scale": -1}], "problem.integrand.terms[0]"),
    (("problem", "integrand", "terms"), [{"type": "wave"}], "problem.integrand.terms[0]"),
    (("problem", "integrand", "integral"), float("nan"), "problem.integrand.integral"),
    # method options are validated by the method's registry entry and checked against the problem at every K
    (("methods",), [{"method": "progressive", "update_step": 0}], "methods[0].update_step': Input should be greater"),
    (("methods",), [{"method": "balance"}, {"method": "power", "beta": -1}], "methods[1].beta': Input should be"),
    (("methods",), [{"method": "fan2006", "batch_size": 5}], "methods[0].batch_size': 5 is not a multiple of M"),
    (("methods",), [{"method": "fan2006", "batch_size": 9}], "methods[0].batch_size': K = 2 is not a multiple of the "
                                                             "fan2006 batch (3 iterations)"),
    (("methods",), [{"method": "control-variate", "alpha": [1.0]}], "methods[0].alpha': 1 numbers, expected 2"),
    (("methods",), [{"method": "balance", "beta": 2}], "methods[0].beta': unknown option of weighting method 'balance'"),
    (("methods",), [{"method": "technique", "index": 2}], "methods[0].index': 2 is not a technique index"),
    (("methods",), [{"method": "technique"}], "methods[0].index': Field required"),
    # the old forms say what to write now
    (("methods",), [{"method": "power", "options": {"beta": 2}}], "methods[0].options': write the method's options "
                                                                  "next to method: {method: power, beta: 2}"),
    (("methods",), [{"method": "optimal"}], "methods[0].method': the lab's 'optimal' is now {method: "
                                            "control-variate, alpha: exact}"),
])
def test_config_errors_name_the_key(path, value, key):
    with pytest.raises(ConfigError, match=re.escape(f"'{key}")):
        parse_config(_with(path, value))


def test_bad_technique_spec_names_the_key(tmp_path):
    raw = _with(("problem", "techniques"), [{"type": "uniform", "low": 0.0, "high": 1.0},
                                            {"type": "truncated_normal", "loc": 0.5, "scale": -0.1}])
    with pytest.raises(ConfigError, match=r"problem\.techniques\[1\].*scale"):
        run_config(raw, tmp_path / "run")
    raw = _with(("problem", "techniques"), [{"type": "uniform", "low": 0.0, "high": 2.0},
                                            {"type": "uniform", "low": 0.0, "high": 1.0}])
    with pytest.raises(ConfigError, match=r"problem\.techniques\[0\].*domain"):
        run_config(raw, tmp_path / "run")


def test_tiny_run_writes_metrics_and_charts(tmp_path):
    out = tmp_path / "run"
    summary = run_config(TINY, out)
    assert "balance" in summary
    metrics = json.loads((out / "metrics.json").read_text())
    assert yaml.safe_load((out / "config.yaml").read_text())["replicas"] == 200
    for name in ("problem.png", "difference.png", "variances.png", "convergence.png"):
        assert (out / name).stat().st_size > 1000
    assert not list(out.glob("*.tmp"))
    theory = metrics["theory"]
    assert len(theory["technique_matrix"]) == 2 and len(theory["alpha"]) == 2
    assert theory["eq18_abs_difference"] < 1e-10
    assert abs(theory["counts_dot_b"] - theory["integral"]) < 1e-10
    assert theory["variance"]["optimal"] <= theory["variance"]["balance"]
    for name, result in metrics["methods"].items():
        assert [row["iterations"] for row in result["by_iterations"]] == [2, 8]
        for row in result["by_iterations"]:
            assert row["all_finite"] and math.isfinite(row["mse"]) and row["seconds"] >= 0
    balance = metrics["methods"]["balance"]
    assert balance["exact_variance_kind"] == "exact"
    assert abs(balance["by_iterations"][1]["exact_variance"] - theory["variance"]["balance"] / 8) < 1e-12
    assert metrics["methods"]["direct"]["exact_variance_kind"] == "asymptotic"
    # 200 replicas: the balance mean is within 5 standard errors of the exact integral
    row = balance["by_iterations"][1]
    assert abs(row["mean"] - theory["integral"]) < 5 * math.sqrt(row["exact_variance"] / 200)


def test_float32_run_and_cli(tmp_path, capsys):
    raw = _with(("dtype",), "float32")
    raw["charts"] = False
    raw["methods"] = [{"method": "balance"}, {"method": "progressive", "update_step": 2}]
    config = tmp_path / "f32.yaml"
    config.write_text(yaml.safe_dump(raw))
    assert main(["run", str(config), "--out", str(tmp_path / "run32"), "--set", "replicas=50"]) == 0
    metrics = json.loads((tmp_path / "run32" / "metrics.json").read_text())
    assert metrics["dtype"] == "float32" and metrics["replicas"] == 50
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_with(("replicas",), 1)))
    assert main(["run", str(bad), "--out", str(tmp_path / "bad")]) == 2
    assert "replicas" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["1d/sec4-row1.yaml", "1d/sec4-row2.yaml", "1d/fig5-row1.yaml", "1d/fig5-row2.yaml",
                                  "1d/demo.yaml"])
def test_shipped_configs_validate(name):
    config = parse_config(yaml.safe_load((CONFIGS / name).read_text()))
    assert config.problem.counts == [1, 1, 1]


def test_sec4_problems_show_the_paper_relations():
    """Exact theory of the shipped Sec. 4 problems (our functions) has the paper's qualitative relations."""
    from mislab.lab1d.problem import build_problem
    import torch

    row1 = build_problem(parse_config(yaml.safe_load((CONFIGS / "1d/sec4-row1.yaml").read_text())).problem,
                         torch.float64).theory.summary()
    v = row1["variance"]
    assert v["optimal"] < row1["best_technique"]["variance"] < v["power"] < v["balance"]
    assert row1["best_technique"]["index"] == 1
    row2 = build_problem(parse_config(yaml.safe_load((CONFIGS / "1d/sec4-row2.yaml").read_text())).problem,
                         torch.float64).theory.summary()
    assert row2["variance"]["optimal"] < row2["veach_nonnegative_floor"] < row2["variance"]["balance"]
    assert min(row2["alpha"]) < 0


def test_fan2006_gets_no_asymptotic_reference(tmp_path):
    """Fan et al. average fixed-size batch estimates: not consistent, so no V_opt / K reference."""
    raw = _with(("methods",), [{"method": "direct"}, {"method": "fan2006"}])
    raw["charts"] = False
    run_config(raw, tmp_path / "run")
    methods = json.loads((tmp_path / "run" / "metrics.json").read_text())["methods"]
    assert methods["direct"]["exact_variance_kind"] == "asymptotic"
    assert methods["fan2006"]["exact_variance_kind"] == "none"
    assert all(row["exact_variance"] is None for row in methods["fan2006"]["by_iterations"])
