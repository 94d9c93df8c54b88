"""Plugins (mislab.plugins) by both routes, run_info records, and `mislab list` (mislab.listing).

The plugin package is tests/plugins/mislab_test_plugin (it registers the scene type plugin-box).
Route 1, a config's `plugins:` key, runs in this process; route 2, the `mislab.plugins` entry-point
group, runs in fresh interpreters that see a temporary `*.dist-info` folder on their path -- the
real `importlib.metadata` discovery, nothing installed, nothing faked.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mislab.cli import main
from mislab.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[1]
PLUGIN_DIR = ROOT / "tests" / "plugins"
PLUGIN = "mislab_test_plugin"

pytestmark = pytest.mark.usefixtures("single_torch_thread")

PLUGIN_CONFIG = PLUGIN_DIR / "plugin-render.yaml"
"""The rendering config that uses the plugin's entries (its ``plugins:`` key names the plugin)."""
RENDER = {key: value for key, value in load_config(PLUGIN_CONFIG).items() if key != "plugins"}


@pytest.fixture()
def plugin_path(monkeypatch):
    """tests/plugins on sys.path (what PYTHONPATH would do for a user's own package)."""
    monkeypatch.syspath_prepend(str(PLUGIN_DIR))
    return PLUGIN_DIR


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _plugin_record(info: dict) -> dict:
    records = [record for record in info["plugins"] if record["module"] == PLUGIN]
    assert len(records) == 1, info["plugins"]
    return records[0]


# ------------------------------------------------------------------------ route 1: the config key
def test_a_rendering_config_naming_a_plugin_runs_end_to_end(plugin_path, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(PLUGIN_CONFIG), "--out", str(out)]) == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scene"]["type"] == "plugin-box" and metrics["pixels_evaluated"] > 0
    assert metrics["methods"]["balance"]["mse"] > 0
    blend = metrics["methods"]["blend"]                                    # the plugin's weighting method
    assert blend["mse"] > 0 and blend["weighting"] == {"method": "plugin-blend", "mix": 0.5, "beta": 2.0}
    assert (out / blend["files"]["weights_npz"]).is_file()                 # a heuristic: it has weight maps
    record = _plugin_record(json.loads((out / "run_info.json").read_text()))
    assert record["route"] == "config" and record["version"] == "0.1.0"
    assert Path(record["file"]) == PLUGIN_DIR / PLUGIN / "__init__.py"
    resolved = yaml.safe_load((out / "config.resolved.yaml").read_text())
    assert resolved["plugins"] == [PLUGIN]                                 # the resolved config runs again
    assert main(["run", str(out / "config.resolved.yaml"), "--out", str(out), "--resume"]) == 0   # same config


def test_a_1d_config_runs_the_plugins_weighting_against_exact_theory(plugin_path, tmp_path, capsys):
    out = tmp_path / "lab"
    assert main(["run", str(PLUGIN_DIR / "plugin-1d.yaml"), "--out", str(out)]) == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    blend = metrics["methods"]["plugin-blend(mix=0.5)"]
    assert blend["method"] == "plugin-blend" and blend["exact_variance_kind"] == "exact"
    for row in blend["by_iterations"]:   # unbiased, with the exact variance of its weights
        assert abs(row["bias"]) < 5 * row["bias_standard_error"] and 0.8 < row["mse_over_exact"] < 1.25
    as_power, power = metrics["methods"]["blend as power"], metrics["methods"]["power(beta=2)"]   # mix 1: power
    assert as_power["exact_variance_per_iteration"] == pytest.approx(power["exact_variance_per_iteration"], rel=1e-12)
    for mine, theirs in zip(as_power["by_iterations"], power["by_iterations"]):
        assert mine["mean"] == pytest.approx(theirs["mean"], rel=1e-12)


def test_a_plugin_author_checks_a_weighting_in_one_call(plugin_path):
    import mislab_test_plugin  # noqa: F401  (registers plugin-blend)

    from mislab.testing import check_weighting

    report = check_weighting({"method": "plugin-blend", "mix": 0.3})
    assert "streaming" in report.measured and "weights" in report.measured and not report.failures


def test_every_config_kind_accepts_the_key_and_records_it(plugin_path, tmp_path, capsys):
    lab = tmp_path / "lab"
    assert main(["run", str(ROOT / "configs/1d/demo.yaml"), "--out", str(lab), "--set", f"plugins=[{PLUGIN}]",
                 "--set", "replicas=20", "--set", "iterations=[1, 2]", "--set", "charts=false"]) == 0
    assert _plugin_record(json.loads((lab / "run_info.json").read_text()))["route"] == "config"
    assert yaml.safe_load((lab / "config.yaml").read_text())["plugins"] == [PLUGIN]
    design = tmp_path / "design"
    assert main(["design", str(ROOT / "configs/design/oned.yaml"), "--out", str(design), "--set",
                 f"plugins=[{PLUGIN}]", "--set", "training.samples=64", "--set", "training.steps=1",
                 "--set", "show_progress=false"]) == 0, capsys.readouterr().err
    assert _plugin_record(json.loads((design / "run_info.json").read_text()))["route"] == "config"
    from mislab.design.config import parse_design_config

    raw = load_config(ROOT / "configs/design/nomax.yaml")
    assert parse_design_config(dict(raw, plugins=[PLUGIN])).plugins == [PLUGIN]


def test_a_config_without_plugins_dumps_as_before():
    from mislab.experiments.runner import parse_config
    from mislab.lab1d import parse_config as parse_lab

    assert "plugins" not in parse_config(RENDER | {"scene": {"type": "quad-over-floor"}}).model_dump(mode="json")
    assert "plugins" not in parse_lab(load_config(ROOT / "configs/1d/demo.yaml")).model_dump(mode="json")
    # no plugins: the run records an empty list
    from mislab.runs import run_info

    assert run_info("x")["plugins"] == []


@pytest.mark.parametrize("plugins, message", [
    (["no_such_plugin_module"], r"key 'plugins\[0\]': cannot import 'no_such_plugin_module': no module named "
                                r"'no_such_plugin_module'"),
    ([PLUGIN, "broken_plugin_module"], r"key 'plugins\[1\]': importing 'broken_plugin_module' failed: "
                                       r"RuntimeError: the plugin's own bug"),
    ([3], r"key 'plugins\[0\]': expected a module name"),
    (PLUGIN, r"key 'plugins': expected a list of module names"),
])
def test_a_bad_plugin_is_one_line_naming_the_key_before_any_work(plugin_path, tmp_path, monkeypatch, capsys,
                                                                 plugins, message):
    (tmp_path / "broken_plugin_module.py").write_text("raise RuntimeError(\"the plugin's own bug\\nsecond line\")\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    config = _write(tmp_path / "bad.yaml", {"plugins": plugins, **RENDER})
    assert main(["run", str(config), "--out", str(tmp_path / "run")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and error.startswith("mislab: invalid config: config: key 'plugins"), error
    assert re.search(message, error), error
    assert not (tmp_path / "run").exists()
    from mislab.lab1d import parse_config as parse_lab

    with pytest.raises(ConfigError, match=message):   # the same from Python, for another config kind
        parse_lab(dict(load_config(ROOT / "configs/1d/demo.yaml"), plugins=plugins))


# ------------------------------------------------------------------ route 2: entry points
def _distribution(folder: Path, entry_point: str) -> Path:
    """A `*.dist-info` folder declaring one `mislab.plugins` entry point (what pip would install)."""
    info = folder / "mislab_test_plugin-0.2.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mislab-test-plugin\nVersion: 0.2.0\n")
    (info / "entry_points.txt").write_text(f"[mislab.plugins]\nbox = {entry_point}\n")
    return folder


def _mislab(arguments: list[str], path: list[Path], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(p) for p in [ROOT, *path]))
    return subprocess.run([sys.executable, "-m", "mislab", *arguments], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def test_an_installed_entry_point_is_loaded_before_list_and_before_validation(tmp_path):
    site = _distribution(tmp_path / "site", PLUGIN)
    listed = _mislab(["list", "scenes", "--json"], [PLUGIN_DIR, site], tmp_path)
    assert listed.returncode == 0, listed.stderr
    document = json.loads(listed.stdout)
    assert [p["route"] for p in document["plugins"]] == ["entry point box"]
    assert document["plugins"][0]["version"] == "0.2.0"     # the distribution's version, not __version__
    entries = {entry["name"]: entry for registry in document["registries"] for entry in registry["entries"]}
    assert entries["plugin-box"]["origin"] == "mislab_test_plugin.scene"
    # a config that does NOT name the plugin uses its scene: the entry point was loaded before validation
    config = _write(tmp_path / "box.yaml", RENDER)
    run = _mislab(["run", str(config), "--out", str(tmp_path / "run")], [PLUGIN_DIR, site], tmp_path)
    assert run.returncode == 0, run.stderr
    record = _plugin_record(json.loads((tmp_path / "run" / "run_info.json").read_text()))
    assert record["route"] == "entry point box" and record["version"] == "0.2.0"


def test_a_broken_entry_point_is_one_line_naming_it(tmp_path):
    site = _distribution(tmp_path / "site", "no_such_plugin_module_ep")
    listed = _mislab(["list"], [site], tmp_path)
    assert listed.returncode == 2
    assert listed.stderr.count("\n") == 1, listed.stderr
    assert "entry point 'box' = 'no_such_plugin_module_ep' (group mislab.plugins, distribution " \
           "mislab-test-plugin 0.2.0): loading failed: ModuleNotFoundError" in listed.stderr


def test_a_broken_entry_point_fails_config_validation_naming_it(monkeypatch):
    from mislab import plugins
    from mislab.experiments.runner import parse_config

    def broken():
        raise plugins.PluginError("entry point 'box' = 'gone' (group mislab.plugins): loading failed: ImportError: x")

    monkeypatch.setattr(plugins, "load_entry_point_plugins", broken)
    with pytest.raises(ConfigError, match=r"^config: key 'plugins': an installed plugin failed: entry point 'box'"):
        parse_config(RENDER | {"scene": {"type": "quad-over-floor"}})


def test_load_entry_points_imports_modules_and_calls_named_objects(tmp_path, monkeypatch):
    from mislab.plugins import PluginError, load_entry_points

    (tmp_path / "counting_plugin.py").write_text("CALLS = []\ndef register():\n    CALLS.append(1)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    points = [importlib.metadata.EntryPoint(name="count", value="counting_plugin:register", group="mislab.plugins")]
    (plugin,) = load_entry_points(points)
    assert sys.modules["counting_plugin"].CALLS == [1] and plugin.module == "counting_plugin"
    assert plugin.route == "entry point count" and plugin.version is None
    bad = [importlib.metadata.EntryPoint(name="bad", value="counting_plugin:missing", group="mislab.plugins")]
    with pytest.raises(PluginError, match=r"entry point 'bad' = 'counting_plugin:missing' \(group mislab.plugins\): "
                                          r"loading failed: AttributeError"):
        load_entry_points(bad)


# ------------------------------------------------------------------------------- mislab list
def test_mislab_list_shows_every_registry_and_what_the_plugin_registers(plugin_path, capsys):
    import mislab_test_plugin

    from mislab.plugins import load_all_entries
    from mislab.registry import registries

    assert main(["list", "--json", "--plugin", PLUGIN]) == 0
    document = json.loads(capsys.readouterr().out)
    load_all_entries()
    listed = {registry["concept"]: registry for registry in document["registries"]}
    assert set(listed) == set(registries())                       # generic: every registry appears
    for concept, name in mislab_test_plugin.REGISTERED.items():   # and each entry the plugin registers
        (entry,) = [entry for entry in listed[concept]["entries"] if entry["name"] == name]
        assert entry["origin"].startswith(PLUGIN) and entry["summary"]
    scene = {entry["name"]: entry for entry in listed["scene"]["entries"]}["staircase-2"]
    options = {row["option"]: row for row in scene["options"]}
    assert options["light_count"] == {"option": "light_count", "type": "int >= 2, <= 8", "required": False,
                                      "default": 6, "description": "number of lights (slots in a fixed order)",
                                      "nested": False}
    assert options["camera.up"]["type"] == "3 x float or null"
    assert scene["attributes"]["reference"] == {"light_samples": 64, "bsdf_samples": 0, "batches": 8, "seed": 12345}
    assert scene["callables"]["build"] == "mislab.scenes.procedural.staircase:build_staircase_two"
    assert scene["examples_resolved"][2]["light_count"] == 8 and scene["json_schema"]["properties"]["light_count"]


def test_mislab_list_text_names_every_scene_option_and_topics_select(capsys):
    from mislab.listing import select
    from mislab.scenes import SCENES

    assert main(["list", "scenes"]) == 0
    text = capsys.readouterr().out
    for entry in SCENES:
        assert f"  {entry.name} -- {entry.summary}" in text
        for option in entry.options.model_fields:
            assert f" {option} " in text, (entry.name, option)
    assert "options of every scene:" in text and "camera.vertical_fov" in text
    assert select("scenes") == select("scene") == [SCENES]
    with pytest.raises(ValueError, match=r"nothing registered matches 'kitchens'; choose a package \(.*scenes"):
        select("kitchens")
    assert main(["list", "kitchens"]) == 2 and "mislab list: topic:" in capsys.readouterr().err


def test_type_text_reads_constraints_and_nested_specs():
    from typing import Annotated, Literal

    from pydantic import Field

    from mislab.listing import type_text
    from mislab.registry import Entry, Options, Registry

    class _Plain(Options):
        pass

    registry = Registry("listing test selection")
    registry.register(Entry(name="plain", options=_Plain, summary=""))

    class _Holder(Options):
        selection: registry.field() = "plain"

    field = _Holder.model_fields["selection"]
    assert type_text(field.annotation, field.metadata) == "a listing test selection (type: plain)"
    assert type_text(Annotated[int, Field(ge=1)]) == "int >= 1"
    assert type_text(Literal["float32", "float64"]) == "one of 'float32', 'float64'"
    assert type_text(list[int] | int) == "list of int or int"
    assert type_text(tuple[Annotated[float, Field(gt=0)], ...]) == "tuple of float > 0"


def test_a_plugin_author_checks_a_scene_type_with_one_call(plugin_path):
    import mislab_test_plugin  # noqa: F401  (registers plugin-box)

    from mislab.testing.scenes import check_scene_type

    check_scene_type("plugin-box")
