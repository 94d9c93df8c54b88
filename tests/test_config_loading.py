"""The one YAML loader (mislab.config): YAML 1.2 core-schema scalars, duplicate keys, encodings, --set."""

from __future__ import annotations

import math

import pytest

from mislab.config import ConfigError, apply_override, load_config, load_yaml


@pytest.mark.parametrize("text, value", [
    ("010", 10), ("0o10", 8), ("0x1F", 31), ("+3", 3), ("-7", -7),          # 1.1: 010 -> 8
    ("1e-3", 0.001), ("1E3", 1000.0), (".5", 0.5), ("3.", 3.0), ("-.inf", -math.inf),   # 1.1: 1e-3 -> '1e-3'
    ("true", True), ("False", False), ("TRUE", True),
    ("yes", "yes"), ("no", "no"), ("on", "on"), ("Off", "Off"), ("y", "y"),  # 1.1: booleans
    ("null", None), ("~", None), ("", None),
    ("2001-12-14", "2001-12-14"), ("1:20", "1:20"), ("1_000", "1_000"), ("0b101", "0b101"),
    ("'010'", "010"),
])
def test_scalars_follow_the_yaml_1_2_core_schema(text, value):
    assert load_yaml(text) == value and type(load_yaml(text)) is type(value)


def test_nan_is_a_float():
    assert math.isnan(load_yaml(".nan"))


@pytest.mark.parametrize("text, line", [
    ("seed: 1\nname: x\nseed: 2\n", 3),
    ("scene:\n  type: a\n  width: 3\n  type: b\n", 4),
    ("m: [{a: 1, a: 2}]\n", 1),
])
def test_a_repeated_key_is_an_error_naming_key_and_line(text, line):
    with pytest.raises(ConfigError, match=rf"f\.yaml: line {line}, column \d+: duplicate key '(seed|type|a)'"):
        load_yaml(text, "f.yaml")


def test_a_merged_key_may_be_overridden():
    data = load_yaml("base: &b {a: 1, c: 2}\nd: {<<: *b, a: 5}\ne: {<<: *b}\n")
    assert data["d"] == {"a": 5, "c": 2} and data["e"] == {"a": 1, "c": 2}


def test_syntax_errors_are_one_line_with_position():
    with pytest.raises(ConfigError) as error:
        load_yaml("scene: {type: [\n", "f.yaml")
    assert "\n" not in str(error.value) and str(error.value).startswith("f.yaml: line 2, column 1: not valid YAML")


def test_config_file_checks(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)
    latin1 = tmp_path / "latin1.yaml"
    latin1.write_bytes(b"name: ok\ndescription: caf\xe9\n")
    with pytest.raises(ConfigError, match=r"line 2: not UTF-8 text \(byte 0xe9 at offset 25\)"):
        load_config(latin1)
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(listed)
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing\n")
    with pytest.raises(ConfigError, match="the file is empty"):
        load_config(empty)
    with_bom = tmp_path / "bom.yaml"
    with_bom.write_bytes("\ufeffseed: 010\n".encode())
    assert load_config(with_bom) == {"seed": 10}


def test_overrides_set_nested_keys_and_list_entries():
    raw = {"scene": {"type": "staircase-1"}, "methods": [{"label": "a"}, {"label": "b"}]}
    for override in ["scene.width=010", "methods.1.label=renamed", "budget.ladder=[2, 4]", "name=yes", "x.y.z=1e3"]:
        apply_override(raw, override)
    assert raw["scene"] == {"type": "staircase-1", "width": 10}
    assert raw["methods"][1] == {"label": "renamed"} and raw["budget"] == {"ladder": [2, 4]}
    assert raw["name"] == "yes" and raw["x"] == {"y": {"z": 1000.0}}
    # a list index in brackets is the same key (the form every error message uses)
    apply_override(raw, "methods[0].label=first")
    apply_override(raw, "methods[1].weighting={method: power, beta: 3}")
    apply_override(raw, "methods[1].weighting.beta=4")
    apply_override(raw, "budget.ladder[1]=8")
    assert raw["methods"] == [{"label": "first"}, {"label": "renamed", "weighting": {"method": "power", "beta": 4}}]
    assert raw["budget"] == {"ladder": [2, 8]}


def test_overrides_select_list_entries_by_label_and_merge_mappings():
    """OmegaConf's update: a list entry by its label in quotes, a mapping value merged, lists replaced."""
    raw = {"methods": [{"label": "Direct Train+Uni", "weighting": {"method": "direct", "solver": "pinv"}},
                       {"label": "power", "weighting": {"method": "power"}}],
           "comparisons": [{"name": "a vs b", "method": "x"}], "budget": {"ladder": [2, 4]}}
    apply_override(raw, "methods.'Direct Train+Uni'.weighting.method=progressive")
    apply_override(raw, 'methods["power"].weighting={beta: 3}')
    apply_override(raw, "comparisons['a vs b'].method=y")
    apply_override(raw, "budget.ladder=[8]")
    assert raw["methods"][0]["weighting"] == {"method": "progressive", "solver": "pinv"}
    assert raw["methods"][1]["weighting"] == {"method": "power", "beta": 3}
    assert raw["comparisons"][0] == {"name": "a vs b", "method": "y"} and raw["budget"] == {"ladder": [8]}
    apply_override(raw, "methods.0.weighting=null")            # replace a mapping whole: null first
    apply_override(raw, "methods.0.weighting={method: balance}")
    assert raw["methods"][0]["weighting"] == {"method": "balance"}


@pytest.mark.parametrize("override, message", [
    ("scene={width: 3", r"--set 'scene=\{width: 3': line 1, column \d+: not valid YAML"),
    ("seed=@x", r"--set 'seed=@x': line 1, column 1: not valid YAML"),
    ("scene={type: a, type: b}", r"duplicate key 'type'"),
    ("=3", r"--set '=3': empty key"),
    ("scene..width=3", r"empty key in 'scene..width'"),
    ("seed", r"expected KEY.PATH=VALUE"),
    ("methods.5.label=x", r"'methods\[5\]': index 5 out of range \(the list has 2 entries\)"),
    ("methods.first.label=x", r"'methods' is a list; 'first' is not an index"),
    ("methods[first].label=x", r"'methods' is a list; 'first' is not an index"),
    ("methods[5].label=x", r"'methods\[5\]': index 5 out of range \(the list has 2 entries\)"),
    ("methods]0[.label=x", r"empty key in 'methods\]0\[\.label'"),
    ("seed.x=1", r"'seed' holds 3, not a mapping"),
    ("methods.'c'.label=x", r"'methods': no entry has the label 'c' \(labels: 'a', 'b'\)"),
    ("methods.'a.label=x", r"unbalanced ' in the key path"),
    ("seed.'a'=1", r"'seed' holds 3, not a mapping"),
])
def test_malformed_overrides_are_one_line_errors(override, message):
    raw = {"seed": 3, "methods": [{"label": "a"}, {"label": "b"}]}
    with pytest.raises(ConfigError, match=message) as error:
        apply_override(raw, override)
    assert "\n" not in str(error.value)


def test_union_alternatives_are_reported_at_the_key_itself():
    from mislab.lab1d.config import parse_config

    raw = {"problem": {"domain": [0, 1], "integrand": {"terms": [{"type": "gaussian", "loc": 0.5, "scale": 0.1}]},
                       "techniques": [{"type": "uniform"}], "counts": [1]},
           "methods": [{"method": "balance"}], "iterations": "many"}
    with pytest.raises(ConfigError, match=r"^config: key 'iterations': Input should be a valid list, or Input should"):
        parse_config(raw)


def test_an_override_through_a_yaml_alias_changes_only_the_entry_it_names(tmp_path):
    """Methods that share a technique through a YAML anchor are independent after loading: an override of
    one method's technique must not reach the other methods (before OmegaConf it reached all of them)."""
    path = tmp_path / "anchors.yaml"
    path.write_text(
        "x-techniques:\n"
        "  trained: &trained {type: light, selection: {type: trained, grid: 8}, point: spherical}\n"
        "methods:\n"
        "  - {label: a, techniques: [*trained], weighting: {method: direct}}\n"
        "  - {label: b, techniques: [*trained], weighting: {method: power}}\n")
    raw = load_config(path, ["methods[0].techniques[0].selection.grid=16"])
    assert raw["methods"][0]["techniques"][0]["selection"]["grid"] == 16
    assert raw["methods"][1]["techniques"][0]["selection"]["grid"] == 8
    assert raw["x-techniques"]["trained"]["selection"]["grid"] == 8
