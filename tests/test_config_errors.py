"""Config mistakes are one-line ConfigErrors naming the key, raised before expensive work (issue 8)."""

from __future__ import annotations

import copy

import pytest
import yaml

from design_configs import plane_design, selection_design
from mislab.config import ConfigError
from mislab.experiments import runner
from mislab.experiments.runner import parse_config, ray_workers, run_config

TECHNIQUES = [{"type": "light", "selection": "uniform", "point": "spherical"}, {"type": "bsdf"}]
RENDER = {
    "name": "tiny", "scene": {"type": "quad-over-floor", "width": 16, "height": 12}, "seed": 1,
    "reference": {"light_samples": 4, "batches": 2},
    "budget": {"samples_per_technique": 2, "equal_time": False},
    "methods": [{"label": "balance", "techniques": TECHNIQUES, "weighting": {"method": "balance"}}],
}


def render_config(**scene_changes):
    raw = copy.deepcopy(RENDER)
    raw["scene"].update(scene_changes)
    return raw


@pytest.fixture()
def no_scene(monkeypatch):
    """Fail the test if anything expensive starts (a scene is built or a reference rendered)."""
    def forbidden(*args, **kwargs):
        raise AssertionError("expensive work started before the config error")

    monkeypatch.setattr(runner, "build_scene", forbidden)
    monkeypatch.setattr(runner, "load_reference", forbidden)


@pytest.mark.parametrize("camera, key, message", [
    ({"up": [0, 0, 0]}, "camera.up", "must not be the zero vector"),
    ({"position": [0, 3, 0], "look_at": [0, 0, 0], "up": [0, 1, 0]}, "camera.up", "parallel to the viewing"),
    ({"up": [0, -2.4, -3.6]}, "camera.up", "parallel to the viewing"),   # parallel to the DEFAULT view
    ({"position": [1, 1, 1], "look_at": [1, 1, 1]}, "camera.look_at", "must differ from position"),
])
def test_a_degenerate_camera_frame_is_an_error_at_validation(no_scene, camera, key, message):
    with pytest.raises(ConfigError, match=rf"config: key 'scene.{key}': .*{message}"):
        parse_config(render_config(camera=camera))


@pytest.mark.parametrize("scene, light", [
    ({"type": "staircase-2", "light_count": 3}, 3),
    ({"type": "staircase-1"}, 2),
    ({"type": "veach-mis"}, 4),
    ({"type": "dining-room"}, 1),
])
def test_a_light_index_out_of_range_names_its_config_path(no_scene, scene, light):
    raw = copy.deepcopy(RENDER)
    raw["scene"] = dict(scene, width=8, height=6)
    raw["methods"].append({"label": "single", "techniques": [TECHNIQUES[1], {"type": "single-light", "light": light}],
                           "weighting": {"method": "balance"}})
    with pytest.raises(ConfigError, match=rf"key 'methods\[1\]\.techniques\[1\]\.light': light index {light} out of range"):
        parse_config(raw)
    raw["methods"][1]["techniques"][1]["light"] = light - 1
    parse_config(raw)


def test_every_scene_model_reports_the_lights_its_builder_makes():
    """Every registered scene type, built from its first example (the defaults for the procedural
    scenes; the file-based types need files: the mesh type's example uses the shipped meshes, and a
    type without examples -- mitsuba -- is covered by tests/test_mitsuba_scenes.py)."""
    from mislab.scenes import SCENES, build_scene
    from mislab.scenes.config import parse_scene_config

    for entry in SCENES:
        if not entry.examples:
            continue
        example = dict(entry.examples[0])
        scene = build_scene({"type": entry.name, **example, "width": 4, "height": 3}, workers=1)   # checks the count
        try:
            assert scene.lights.count == parse_scene_config({"type": entry.name, **example}).count_lights()
        finally:
            scene.close()


def test_a_camera_that_sees_no_shading_point_fails_before_the_reference(monkeypatch, tmp_path):
    def forbidden(*args, **kwargs):
        raise AssertionError("the reference was rendered")

    monkeypatch.setattr(runner, "load_reference", forbidden)
    with pytest.raises(ConfigError, match=r"key 'scene.camera': no primary ray hits a shading surface"):
        run_config(render_config(camera={"look_at": [0, 5, 10]}), tmp_path / "run")


@pytest.mark.parametrize("key, value, message", [
    ("light_samples", "abc", "expected an integer, got 'abc'"),
    ("bogus", 3, "unknown key"),
    ("batches", 1, "expected >= 2"),
    ("light_samples", 3, "expected a perfect square"),
])
def test_reference_keys_are_named(no_scene, key, value, message):
    raw = copy.deepcopy(RENDER)
    raw["reference"][key] = value
    with pytest.raises(ConfigError, match=rf"key 'reference\.{key}': {message}"):
        parse_config(raw)


@pytest.mark.parametrize("change, message", [
    ({"budget": {"samples_per_technique": 2, "equal_time": "yes"}}, r"key 'budget.equal_time': Input should be a valid boolean"),
    ({"methods": [{"label": "b", "techniques": TECHNIQUES, "counts": [0, 1], "weighting": {"method": "balance"}}]},
     r"key 'methods\[0\].counts': samples per technique per iteration must be integers >= 1"),
    ({"methods": [{"label": "b", "techniques": [{"type": "laser"}], "weighting": {"method": "balance"}}]},
     r"key 'methods\[0\].techniques\[0\].type': unknown technique 'laser'"),
    ({"methods": [{"label": "b", "techniques": [{"type": "light", "selection": {"type": "trained", "grid": 0}}],
                   "weighting": {"method": "balance"}}]},
     r"key 'methods\[0\].techniques\[0\].selection.grid': expected an integer >= 1"),
    ({"methods": [{"label": "b", "techniques": [{"type": "light", "selection": "trained", "grid": 8}],
                   "weighting": {"method": "balance"}}]},
     r"key 'methods\[0\].techniques\[0\].grid': not an option here .* write selection: \{type: trained, grid: ...\}"),
    ({"methods": [{"label": "b", "techniques": [{"type": "light", "selection": {"type": "uniform", "floor": 0}}],
                   "weighting": {"method": "balance"}}]},
     r"key 'methods\[0\].techniques\[0\].selection.floor': unknown option of light selection 'uniform'; choose one of \[\]"),
    ({"methods": [{"label": "b", "techniques": [{"type": "light", "point": "cosine"}],
                   "weighting": {"method": "balance"}}]},
     r"key 'methods\[0\].techniques\[0\].point.type': unknown point sampler 'cosine'; choose one of \['uniform-area', "
     r"'spherical', 'parallel'"),
    ({"ray_workers": 0}, r"key 'ray_workers'"),
    ({"block_samples": 0}, r"key 'block_samples'"),
])
def test_schema_errors_name_the_key_path(no_scene, change, message):
    raw = copy.deepcopy(RENDER)
    raw.update(change)
    with pytest.raises(ConfigError, match=message):
        parse_config(raw)


# ------------------------------------------------------------------------------------ ray workers
@pytest.mark.parametrize("text", ["abc", "0", "-2", "1.5"])
def test_an_invalid_ray_workers_variable_is_named_before_any_work(no_scene, monkeypatch, text):
    monkeypatch.setenv("MISLAB_RAY_WORKERS", text)
    with pytest.raises(ConfigError, match=rf"environment variable MISLAB_RAY_WORKERS='{text}': expected an integer >= 1"):
        parse_config(copy.deepcopy(RENDER))


@pytest.mark.parametrize("environment, clock, setting, expected", [
    (None, "cpu", None, 1), (None, "wall", None, 2),
    ("1", "wall", None, 1),           # main started 2 for clock: wall whatever the variable said
    ("2", "cpu", None, 2), ("1", "wall", 3, 3),
])
def test_ray_workers_setting(monkeypatch, environment, clock, setting, expected):
    if environment is None:
        monkeypatch.delenv("MISLAB_RAY_WORKERS", raising=False)
    else:
        monkeypatch.setenv("MISLAB_RAY_WORKERS", environment)
    raw = dict(copy.deepcopy(RENDER), clock=clock, ray_workers=setting)
    assert ray_workers(parse_config(raw)) == expected
    built = []

    def build(config, workers=None):
        built.append(workers)
        raise RuntimeError("stop")

    monkeypatch.setattr(runner, "build_scene", build)
    from mislab.experiments.runner import Experiment

    with pytest.raises(RuntimeError, match="stop"):
        Experiment(parse_config(raw))
    assert built == [expected]


def test_scenes_read_the_ray_workers_variable_at_build_time(monkeypatch):
    from mislab.scenes import build_scene
    from mislab.scenes.scene import default_ray_workers

    monkeypatch.setenv("MISLAB_RAY_WORKERS", "1")
    scene = build_scene({"type": "quad-over-floor", "width": 4, "height": 3})
    assert scene.tracer.workers == 1 and default_ray_workers() == 1
    scene.close()
    monkeypatch.setenv("MISLAB_RAY_WORKERS", "many")
    with pytest.raises(ConfigError, match="MISLAB_RAY_WORKERS='many'"):
        build_scene({"type": "quad-over-floor", "width": 4, "height": 3})


def test_block_samples_reaches_the_sampler(monkeypatch):
    seen = []
    monkeypatch.setattr(runner, "draw_samples", lambda *args, **kwargs: seen.append(kwargs) or (_ for _ in ()).throw(
        RuntimeError("stop")))
    from mislab.experiments.runner import Experiment

    experiment = Experiment.__new__(Experiment)
    experiment.config = parse_config(dict(copy.deepcopy(RENDER), block_samples=123))
    experiment.scene = None
    experiment.view = type("V", (), {"points": type("P", (), {"count": 4, "index": lambda self, s: self})()})()
    experiment._techniques = {"x": None}
    monkeypatch.setattr(Experiment, "techniques", lambda self, specs: [None, None])
    with pytest.raises(RuntimeError, match="stop"):
        experiment._render_group("k", [(experiment.config.methods[0], 2)], "test", False)
    assert seen == [{"block_samples": 123}]


# ----------------------------------------------------------------------------------------- design
DESIGN_SCENE = plane_design({"type": "dining-room", "width": 16, "height": 12})
DESIGN_SELECTION = selection_design({"type": "staircase-2", "width": 16, "height": 12})
DESIGN_ONED = {"design": "oned", "show_progress": False, "training": {"samples": 16, "steps": 1}}


def _changed(base: dict, change: dict) -> dict:
    """``base`` with ``change``: a value under ``training`` or ``learned.technique`` is merged into it,
    any other top-level value replaces the base's."""
    raw = copy.deepcopy(base)
    for key, value in change.items():
        if key in ("training",) and isinstance(value, dict):
            raw[key] = dict(raw[key], **value)
        elif key == "learned.technique":
            raw["learned"]["technique"] = dict(raw["learned"]["technique"], **value)
        else:
            raw[key] = value
    return raw


@pytest.mark.parametrize("base, change, message", [
    (DESIGN_ONED, {"learned": {"loc": [0.3, 0.7], "scale": [-0.2, 0.2]}}, r"key 'learned.scale': every width must exceed"),
    (DESIGN_ONED, {"learned": {"min_scale": 50}}, r"key 'learned.scale': every width must exceed learned.min_scale"),
    (DESIGN_ONED, {"learned": {"loc": [3.0, 0.7]}}, r"key 'learned.loc': every mean must lie strictly inside"),
    (DESIGN_ONED, {"fixed": [{"type": "uniform", "low": 2, "high": 3}]}, r"key 'fixed\[0\]': support \[2.0, 3.0\] leaves"),
    (DESIGN_ONED, {"fixed": [{"type": "laser"}]}, r"key 'fixed\[0\]': type: unknown 1-D technique 'laser'; choose one of \['uniform', 'truncated_normal'"),
    (DESIGN_SELECTION, {"learned.technique": {"selection": {"type": "learned", "grid": 0}}},
     r"key 'learned.technique.selection.grid': .*expected an integer"),
    (DESIGN_SELECTION, {"learned.technique": {"selection": {"type": "learned", "grid": [8, 8]}}},
     r"key 'learned.technique.selection.grid'"),
    (DESIGN_SELECTION, {"learned.technique": {"selection": {"type": "learned", "parameters": "no/such/learned.pt"}}},
     r"key 'learned.technique.selection.parameters': .*no such file 'no/such/learned.pt'"),
    (DESIGN_SCENE, {"show_progress": "no"}, r"key 'show_progress': Input should be a valid boolean"),
    (DESIGN_SCENE, {"training": {"held_out_pixels": 1}}, r"key 'training.held_out_pixels'"),
    (DESIGN_SCENE, {"training": {"fixed": []}}, r"key 'training.fixed'"),
    (DESIGN_SCENE, {"learned.technique": {"regions": [2, 2]}}, r"key 'learned.technique.regions'"),
    (DESIGN_SCENE, {"learned.technique": {"reference_light": 5}}, r"key 'learned.technique.reference_light': light "
                                                                  r"index 5 out of range"),
    (DESIGN_SCENE, {"evaluation": {"max_pixels": 1}}, r"key 'evaluation': .*[Ee]xtra"),
    (DESIGN_SCENE, {"ray_workers": 0}, r"key 'ray_workers'"),
    (DESIGN_SCENE, {"budget": {"samples_per_technique": 0}}, r"key 'budget.samples_per_technique'"),
    (DESIGN_SCENE, {"comparisons": [{"name": "c", "method": "nope", "baseline": "Direct Sp+Par"}]},
     r"key 'comparisons\[0\]\.method': 'nope' is not a method label"),
    (DESIGN_SCENE, {"scene": {"type": "dining-room", "camera": {"up": [0, 0, 0]}}}, r"config: key 'scene.camera.up'"),
    (DESIGN_SCENE, {"scene": {"type": "kitchen"}}, r"config: key 'scene.type': unknown scene 'kitchen'; choose one of \[.*'staircase-1'"),
])
def test_design_options_are_checked_before_any_work(monkeypatch, tmp_path, base, change, message):
    from mislab.design import training
    from mislab.design.run import run_config as run_design
    from mislab.scenes import scene as scene_module

    def forbidden(*args, **kwargs):
        raise AssertionError("a scene was built before the config error")

    monkeypatch.setattr(scene_module, "build_scene", forbidden)
    monkeypatch.setattr(runner, "build_scene", forbidden)
    monkeypatch.setattr(training, "fit", forbidden)
    with pytest.raises(ConfigError, match=message):
        run_design(_changed(base, change), tmp_path / "design")


@pytest.mark.parametrize("scene, message", [
    ({"type": "dining-room", "width": 16, "height": 12, "camera": {"look_at": [0.9, 5.75, 6.8]}},
     r"key 'scene.camera': no primary ray hits a shading surface"),
    ({"type": "dining-room", "width": 1, "height": 1}, r"key 'training.pixel_fraction': the 1 shading points"),
])
def test_design_needs_shading_points_for_both_pixel_sets(monkeypatch, tmp_path, scene, message):
    from mislab.design import training
    from mislab.design.run import run_config as run_design

    monkeypatch.setattr(training, "fit", lambda *a, **k: (_ for _ in ()).throw(AssertionError("training started")))
    with pytest.raises(ConfigError, match=message):
        run_design(dict(copy.deepcopy(DESIGN_SCENE), scene=scene), tmp_path / "design")


def test_design_of_a_zero_integrand_reports_no_ratio(tmp_path):
    """f = 0 everywhere (offset 0, heights 0): every variance is 0; the summary says n/a (main: ZeroDivisionError)."""
    from mislab.design.run import run_config as run_design

    raw = dict(copy.deepcopy(DESIGN_ONED), integrands={"heights": [[0, 0], [0, 0]], "offset": 0})
    metrics = run_design(raw, tmp_path / "design")
    assert metrics["results"]["trained"]["optimal"]["exact"]["optimal"] == 0
    assert "n/a (the learned set's variance is 0)" in (tmp_path / "design" / "summary.md").read_text()


# -------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("text, overrides, environment", [
    (yaml.safe_dump(render_config(camera={"up": [0, 0, 0]})), [], {}),
    (yaml.safe_dump(RENDER) + "seed: 2\n", [], {}),
    (yaml.safe_dump(RENDER), ["scene={width: 3"], {}),
    (yaml.safe_dump(RENDER), ["methods.3.label=x"], {}),
    (yaml.safe_dump(RENDER), [], {"MISLAB_RAY_WORKERS": "abc"}),
    (b"name: caf\xe9\n", [], {}),
    (yaml.safe_dump(DESIGN_ONED) + "learned: {scale: [-1, 1]}\n", [], {}),
])
def test_the_cli_prints_one_line_and_exits_2(tmp_path, monkeypatch, capsys, no_scene, text, overrides, environment):
    from mislab.cli import main

    for name, value in environment.items():
        monkeypatch.setenv(name, value)
    path = tmp_path / "config.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    command = "design" if "design:" in str(text) else "run"
    status = main([command, str(path), "--out", str(tmp_path / "out"), *sum((["--set", o] for o in overrides), [])])
    error = capsys.readouterr().err.strip()
    assert status == 2 and error.startswith("mislab: invalid config: ") and "\n" not in error, error


@pytest.mark.parametrize("command, config, message", [
    ("run", "configs/design/parallel.yaml", "a technique-design config; run it with `mislab design`"),
    ("design", "configs/default.yaml", "this is an experiment config, run it with `mislab run`"),
    ("run", "configs/scenes/dining-room.yaml", "this looks like a scene block"),
])
def test_the_wrong_command_for_a_config_says_which_one(tmp_path, capsys, command, config, message):
    from pathlib import Path

    from mislab.cli import main

    path = Path(__file__).resolve().parents[1] / config
    assert main([command, str(path), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
