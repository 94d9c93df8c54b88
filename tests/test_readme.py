"""The README stays true to the code: its method table names every built-in weighting method with its
options, its technique list names every built-in technique entry, and every file it points at exists."""

from __future__ import annotations

import re
from pathlib import Path

import mislab.estimators  # noqa: F401  (registers the weighting methods)
import mislab.scenes.procedural  # noqa: F401  (registers the scene types)
import mislab.techniques  # noqa: F401
from mislab.registry import registries

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def builtin_entries(concept: str):
    registry = registries()[concept]
    return [registry.entry(name) for name in registry.names() if registry.entry(name).origin.startswith("mislab.")]


def test_method_table_names_every_builtin_weighting_and_its_options():
    table = {}
    for line in README.splitlines():
        match = re.match(r"^\| `([a-z0-9-]+)` \| (.*?) \|", line)
        if match:
            table[match.group(1)] = match.group(2)
    names = {entry.name for entry in builtin_entries("weighting method")}
    missing = sorted(names - set(table))
    assert not missing, f"README method table lacks {missing}"
    solver_options = {"solver", "rcond", "regularization"}
    for entry in builtin_entries("weighting method"):
        for option in entry.options.model_fields:
            if option in solver_options and "solver options" in table[entry.name]:
                continue
            assert f"`{option}`" in table[entry.name], f"README: method {entry.name!r} does not list option {option!r}"


def test_readme_names_every_builtin_technique_selection_and_point_sampler():
    for concept in ("technique", "light selection", "point sampler", "1-D technique", "scene"):
        if concept not in registries():
            continue
        for entry in builtin_entries(concept):
            assert f"`{entry.name}`" in README, f"README does not name the {concept} {entry.name!r}"


def test_every_path_the_readme_names_exists():
    paths = set(re.findall(r"(?<![\w/.])((?:configs|scripts|docs|tests|mislab)/[\w./-]+\.(?:ya?ml|py|md))", README))
    assert paths, "no paths found: the pattern is wrong"
    missing = sorted(path for path in paths if not (ROOT / path).exists() and "my_room" not in path)
    assert not missing, f"README names files that do not exist: {missing}"
