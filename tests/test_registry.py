"""The generic registry core (mislab.registry): specs, nested validation, errors naming key paths."""

import pickle

import pytest
from pydantic import Field, ValidationError

from mislab.config import ConfigError
from mislab.registry import Entry, Options, Registry, Spec


class _GridOptions(Options):
    grid: int = Field(8, ge=1, description="cells per axis")


class _NoOptions(Options):
    pass


_SELECTIONS = Registry("test selection")
_SELECTIONS.register(Entry(name="grid", options=_GridOptions, summary="a grid"))
_SELECTIONS.register(Entry(name="plain", options=_NoOptions, summary="no options"))


class _Technique(Options):
    selection: _SELECTIONS.field() = "plain"
    extra: list[_SELECTIONS.field()] = []


def _errors(raw):
    with pytest.raises(ValidationError) as info:
        _Technique.model_validate(raw)
    return [(error["loc"], error["msg"]) for error in info.value.errors()]


def test_spec_forms_and_defaults():
    default = _Technique.model_validate({})
    assert isinstance(default.selection, Spec) and default.selection.name == "plain"
    nested = _Technique.model_validate({"selection": {"type": "grid", "grid": 4}, "extra": ["grid"]})
    assert nested.selection.options.grid == 4 and nested.extra[0].options.grid == 8
    assert nested.model_dump() == {"selection": {"type": "grid", "grid": 4}, "extra": [{"type": "grid", "grid": 8}]}
    assert _SELECTIONS.parse(nested.selection.dump()) == nested.selection


def test_errors_locate_the_nested_key_and_list_choices():
    assert _errors({"selection": {"type": "grid", "grid": 0}})[0][0] == ("selection", "grid")
    loc, message = _errors({"selection": {"type": "nope"}})[0]
    assert loc == ("selection", "type") and "['grid', 'plain']" in message
    assert _errors({"extra": ["plain", {"type": "grid", "gird": 1}]})[0][0] == ("extra", 1, "gird")
    assert _errors({"extra": [3]})[0][0] == ("extra", 0)
    with pytest.raises(ConfigError, match=r"key 'methods\[0\].selection.grid'"):
        _SELECTIONS.parse({"type": "grid", "grid": -1}, path="methods.0.selection")


def test_registration_rules_and_pickling():
    registry = Registry("test registration")
    with pytest.raises(ValueError, match="forbid"):
        class Loose(Options):
            model_config = {"extra": "allow"}
        registry.register(Entry(name="loose", options=Loose, summary=""))
    registry.register(Entry(name="x", options=_NoOptions, summary=""))
    registry.register(Entry(name="x", options=_NoOptions, summary=""))  # same module again: allowed
    with pytest.raises(ValueError, match="registered already"):
        registry.register(Entry(name="x", options=_NoOptions, summary="", origin="elsewhere"))
    with pytest.raises(ConfigError, match="unknown test registration 'y'"):
        registry.entry("y")
    spec = _SELECTIONS.parse({"type": "grid", "grid": 3})
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert _SELECTIONS.entry("grid").option_rows()[0][:3] == ("grid", "int (Ge(ge=1))", "8")
