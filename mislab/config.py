"""YAML loading, ``--set key.path=value`` overrides and the shared config error type.

Every config text the lab reads (a config file, the value of a ``--set``) goes through
:func:`load_yaml`, the one YAML loader of the package:

* scalars resolve by the YAML 1.2 **core schema**, not PyYAML's YAML 1.1 rules: ``010`` is the
  integer 10 (not octal 8; write ``0o10`` for octal, ``0x1f`` for hex), ``1e-3`` is a float (1.1:
  a string), ``true``/``false`` (any case variant of the spec) are booleans while ``yes``, ``no``,
  ``on``, ``off``, ``y``, ``n`` are plain STRINGS (a key that expects a boolean rejects them),
  ``null``/``~``/empty is null, ``.inf``/``.nan`` are floats (the schemas then reject them), and
  dates or sexagesimal numbers (``1:20``) stay strings;
* a mapping that repeats a key is an error naming the key and both lines (PyYAML silently keeps the
  last value); a key that a merge (``<<: *anchor``) brings in may be overridden, that is what merges
  are for;
* every error is one line naming the file (or the ``--set``), the line and the column.

Overrides (``--set KEY.PATH=VALUE``, :func:`apply_override`): OmegaConf's dot-list grammar and merge
rules (``OmegaConf.update``). Dot-separated keys; a list index is written in brackets or as an
integer part (``methods[0].label=x`` and ``methods.0.label=x`` are the same key); a list entry is also
selected by its ``label`` (or ``name``) in quotes: ``methods.'Direct Train+Uni'.weighting.beta=3``,
``methods['Direct Train+Uni'].weighting.beta=3`` (shell: wrap the whole argument in double quotes).
Missing mapping levels are created; a mapping value is merged into the mapping already there, any
other value replaces. VALUE is read by :func:`load_yaml` (these YAML 1.2 rules, not OmegaConf's YAML
1.1 ones). Errors are one line naming the override and the key path.

Each experiment kind validates its own schema with pydantic; :func:`validation_error`
turns a pydantic error into a :class:`ConfigError` whose message names the key path. Key paths are
written one way everywhere (:func:`key_path`): mapping keys joined by dots, list indices in
brackets -- ``methods[2].weighting.beta``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode, ScalarNode, SequenceNode

__all__ = ["ConfigError", "load_config", "load_yaml", "apply_override", "override_keys", "validation_error", "key_path"]


class ConfigError(ValueError):
    """An invalid experiment config; the message names the offending key."""


# ------------------------------------------------------------------------------------- YAML 1.2 core
_NULL = "tag:yaml.org,2002:null"
_BOOL = "tag:yaml.org,2002:bool"
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
_MERGE = "tag:yaml.org,2002:merge"
_YAML11_TAGS = {_NULL, _BOOL, _INT, _FLOAT, "tag:yaml.org,2002:timestamp", "tag:yaml.org,2002:value"}

# YAML 1.2.2, Sec. 10.3.2 (core schema tag resolution)
_CORE_RESOLVERS = [
    (_NULL, r"^(?:~|null|Null|NULL|)$", ["~", "n", "N", ""]),
    (_BOOL, r"^(?:true|True|TRUE|false|False|FALSE)$", list("tTfF")),
    (_INT, r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$", list("-+0123456789")),
    (_FLOAT, r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
             r"|[-+]?(?:\.inf|\.Inf|\.INF)|\.nan|\.NaN|\.NAN)$", list("-+.0123456789")),
]


class _CoreSchemaLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 core-schema scalars and duplicate keys rejected."""

    def construct_document(self, node):
        _check_duplicate_keys(self, node)
        return super().construct_document(node)


_CoreSchemaLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in _YAML11_TAGS]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
for _tag, _pattern, _first in _CORE_RESOLVERS:
    _CoreSchemaLoader.add_implicit_resolver(_tag, re.compile(_pattern), _first)


def _construct_int(loader: yaml.SafeLoader, node: ScalarNode) -> int:
    text = loader.construct_scalar(node)
    try:
        if text.startswith("0o"):
            return int(text[2:], 8)
        if text.startswith("0x"):
            return int(text[2:], 16)
        return int(text, 10)  # leading zeros are decimal (YAML 1.2): 010 == 10
    except ValueError:
        raise ConstructorError(None, None, f"cannot read {text!r} as an integer", node.start_mark) from None


def _construct_float(loader: yaml.SafeLoader, node: ScalarNode) -> float:
    text = loader.construct_scalar(node)
    special = text.lower().lstrip("+-")
    try:
        if special in (".inf", ".nan"):
            return float(("-" if text.startswith("-") else "") + special[1:])
        return float(text)
    except ValueError:
        raise ConstructorError(None, None, f"cannot read {text!r} as a number", node.start_mark) from None


_CoreSchemaLoader.add_constructor(_INT, _construct_int)
_CoreSchemaLoader.add_constructor(_FLOAT, _construct_float)


def _check_duplicate_keys(loader: yaml.SafeLoader, root) -> None:
    """Raise ConstructorError at the second occurrence of a key in any mapping of the node graph
    (checked on the composed nodes, before merges are flattened; merged-in keys may be overridden)."""
    pending, visited = [root], set()
    while pending:
        node = pending.pop()
        if id(node) in visited:
            continue
        visited.add(id(node))
        if isinstance(node, SequenceNode):
            pending.extend(node.value)
        elif isinstance(node, MappingNode):
            first_line: dict[Any, int] = {}
            for key_node, value_node in node.value:
                pending.append(value_node)
                if key_node.tag == _MERGE or not isinstance(key_node, ScalarNode):
                    continue
                key = loader.construct_object(key_node)
                try:
                    seen = first_line.get(key)
                except TypeError:  # unhashable key: PyYAML reports it itself
                    continue
                if seen is not None:
                    raise ConstructorError(None, None, f"duplicate key {key!r} (first on line {seen}); a mapping must "
                                           "not repeat a key", key_node.start_mark)
                first_line[key] = key_node.start_mark.line + 1


def _one_line(error: yaml.YAMLError) -> str:
    if isinstance(error, yaml.MarkedYAMLError):
        mark = error.problem_mark or error.context_mark
        problem = ", ".join(part for part in (error.context, error.problem) if part) or "not valid YAML"
        if isinstance(error, (yaml.scanner.ScannerError, yaml.parser.ParserError, yaml.composer.ComposerError)):
            problem = f"not valid YAML: {problem}"
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        return where + " ".join(str(problem).split())
    return "not valid YAML: " + " ".join(str(error).split())


def load_yaml(text: str, source: str = "config") -> Any:
    """Parse one YAML document by the rules in the module docstring; ConfigError (one line, naming
    ``source``, line and column) on a syntax error or a duplicate key."""
    try:
        return yaml.load(text, Loader=_CoreSchemaLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as error:
        raise ConfigError(f"{source}: {_one_line(error)}") from None


def load_config(path: Path | str, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Read a YAML mapping from ``path`` (UTF-8) and apply ``key.path=value`` overrides."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config file {str(path)!r} is a directory, not a YAML file")
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ConfigError(f"config file {str(path)!r}: cannot be read ({error.strerror})") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[:error.start].count(b"\n") + 1
        raise ConfigError(f"{path}: line {line}: not UTF-8 text (byte 0x{data[error.start]:02x} at offset "
                          f"{error.start}); save the file as UTF-8") from None
    raw = load_yaml(text, str(path))
    if raw is None:
        raise ConfigError(f"{path}: the file is empty (expected a mapping of config keys)")
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the top level must be a mapping, got {type(raw).__name__}")
    for override in overrides:
        apply_override(raw, override)
    _resolve_files(raw, path)
    return raw


def _resolve_files(raw: dict[str, Any], path: Path) -> None:
    """Relative paths in a scene block are relative to the config file: every string value of a key
    named ``file`` inside ``raw['scene']`` (experiments, designs) or inside the file itself when it is a
    scene block (a top-level ``type``, configs/scenes) is made absolute against the config file's
    directory (``~`` expanded). Scene types that read files (``type: mesh``, ``type: mitsuba``) call
    their path options ``file``."""
    directory = path.resolve().parent

    def visit(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "file" and isinstance(value, str) and value.strip():
                    file = Path(value).expanduser()
                    node[key] = str(file if file.is_absolute() else directory / file)
                else:
                    visit(value)
        elif isinstance(node, list):
            for item in node:
                visit(item)

    if isinstance(raw.get("scene"), dict):
        visit(raw["scene"])
    elif isinstance(raw.get("type"), str):
        visit(raw)


_PART = re.compile(r"""\s*(?:'(?P<single>[^']*)'|"(?P<double>[^"]*)"|(?P<plain>[^.\[\]'"]*))\s*""")


def override_keys(text: str, source: str = "--set") -> list[tuple[str, bool]]:
    """The parts of an override's key path, each ``(part, quoted)``: mapping keys and list indices
    separated by dots or written in brackets (``methods[0].weighting.beta`` == ``methods.0.weighting.beta``);
    a part in quotes (``methods.'Direct Train+Uni'.weighting`` or ``methods['Direct Train+Uni']``)
    selects a list entry by its ``label`` (or ``name``) and may hold dots, spaces and brackets.
    ConfigError (one line) on an empty part or an unbalanced bracket or quote."""
    parts: list[tuple[str, bool]] = []
    position, length, expect_part = 0, len(text), True
    while position <= length:
        in_bracket = position < length and text[position] == "["
        if in_bracket:
            position += 1
        match = _PART.match(text, position)
        part = match.group("plain")
        quoted = part is None
        if quoted:
            part = match.group("single") if match.group("single") is not None else match.group("double")
        position = match.end()
        if in_bracket:
            if position >= length or text[position] != "]":
                break
            position += 1
        if not quoted and not part.strip():
            break
        parts.append((part if quoted else part.strip(), quoted))
        if position == length:
            return parts
        if text[position] == ".":
            position += 1
        elif text[position] != "[":
            break
    raise ConfigError(f"{source}: empty key in {text.strip()!r} (expected e.g. scene.width=64, methods[0].label=x "
                      "or methods.'Direct Train+Uni'.weighting.beta=3)")


def _entry_labels(items: list[Any]) -> list[str]:
    return [str(item.get("label", item.get("name"))) for item in items
            if isinstance(item, dict) and (item.get("label") or item.get("name"))]


def _resolve_override_path(raw: dict[str, Any], parts: list[tuple[str, bool]], source: str) -> list[str | int]:
    """Check the key path against ``raw`` and resolve it: list indices to ints (range-checked), a
    quoted part against a list to the index of the one entry with that ``label`` (or ``name``).
    Mapping levels that do not exist yet are fine (they are created); a scalar in the way is not."""
    keys: list[str | int] = []
    node: Any = raw
    for part, quoted in parts:
        where = key_path(*keys) or "the config"
        if isinstance(node, list):
            if quoted:
                found = [index for index, item in enumerate(node)
                         if isinstance(item, dict) and part in (item.get("label"), item.get("name"))]
                if len(found) != 1:
                    labels = ", ".join(repr(label) for label in _entry_labels(node)) or "none"
                    raise ConfigError(f"{source}: {where!r}: {'no' if not found else 'more than one'} entry has the "
                                      f"label {part!r} (labels: {labels})")
                index = found[0]
            elif re.fullmatch(r"[0-9]+", part):
                index = int(part)
                if index >= len(node):
                    raise ConfigError(f"{source}: {key_path(*keys, index)!r}: index {index} out of range (the list "
                                      f"has {len(node)} entries)")
            else:
                raise ConfigError(f"{source}: {where!r} is a list; {part!r} is not an index (write an index, "
                                  f"methods.0, or a label in quotes, methods.'my label')")
            keys.append(index)
            node = node[index]
            continue
        if node is not None and not isinstance(node, dict):
            raise ConfigError(f"{source}: {where!r} holds {node!r}, not a mapping")
        if any(character in part for character in ".[]'\""):
            raise ConfigError(f"{source}: key {part!r} under {where!r}: a mapping key with dots, brackets or "
                              "quotes cannot be overridden")
        keys.append(part)
        node = node.get(part) if isinstance(node, dict) else None
    return keys


def apply_override(raw: dict[str, Any], override: str) -> None:
    """Apply one ``KEY.PATH=VALUE`` override to ``raw`` in place (the module docstring): the key path
    is checked and resolved here (labels, index ranges; errors name the path), VALUE is read by
    :func:`load_yaml` (YAML 1.2 core schema, duplicate keys refused), and the value is set with
    OmegaConf's ``update`` -- its dot-list path grammar and merge rules: missing mapping levels are
    created, a mapping VALUE is MERGED into a mapping already there (``methods.0.weighting={beta: 3}``
    keeps ``method``; write ``KEY=null`` first to replace it whole), any other value replaces."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    source = f"--set {override!r}"
    if "=" not in override:
        raise ConfigError(f"{source}: expected KEY.PATH=VALUE")
    path_text, value_text = split_key_value(override)
    keys = _resolve_override_path(raw, override_keys(path_text, source), source)
    value = load_yaml(value_text, source)
    omega_path = "".join(f"[{key}]" if isinstance(key, int) else (f".{key}" if position else key)
                         for position, key in enumerate(keys))
    try:
        container = OmegaConf.create(raw)
        OmegaConf.update(container, omega_path, value, merge=True)
        updated = OmegaConf.to_container(container, resolve=False)
    except OmegaConfBaseException as error:
        reason = " ".join(str(error).split("\n")[0].split())
        raise ConfigError(f"{source}: {key_path(*keys)!r}: {reason}") from None
    raw.clear()
    raw.update(updated)


def split_key_value(text: str, source: str = "--set", expected: str = "KEY.PATH=VALUE") -> tuple[str, str]:
    """``KEY=VALUE`` split at the first ``=`` outside quotes (a quoted label may hold ``=``); a
    :class:`ConfigError` naming ``source`` and the text when there is none or a quote is unbalanced."""
    quote = None
    for position, character in enumerate(text):
        if quote:
            quote = None if character == quote else quote
        elif character in "'\"":
            quote = character
        elif character == "=":
            return text[:position], text[position + 1:]
    if quote:
        raise ConfigError(f"{source} {text!r}: unbalanced {quote} in the key path")
    raise ConfigError(f"{source} {text!r}: expected {expected}")


_DOTTED_INDEX = re.compile(r"(?:^|\.)([0-9]+)(?=\.|\[|$)")


def key_path(*parts: Any) -> str:
    """One key path from parts: mapping keys joined by dots, list indices (ints, or parts that are
    integers) in brackets; parts may be paths themselves (dotted indices are rewritten):
    ``key_path("methods", 2, "weighting.beta") == key_path("methods.2.weighting", "beta")
    == "methods[2].weighting.beta"``. Empty parts are skipped."""
    text = ""
    for part in parts:
        part = str(part).strip()
        if not part:
            continue
        if re.fullmatch(r"[0-9]+", part):
            text += f"[{part}]"
            continue
        part = _DOTTED_INDEX.sub(lambda match: f"[{match.group(1)}]", part)
        if part.startswith("["):
            text += part
        else:
            text += f".{part}" if text else part
    return text


_UNION_LABEL = re.compile(r"(?:int|float|str|bool|none|list|dict|tuple|set|constrained-\w+|function-\w+)(?:\[.*\])?")
_FIELD_MESSAGE = re.compile(r"([A-Za-z0-9_][A-Za-z0-9_-]*(?:\[[0-9]+\])*(?:\.[A-Za-z0-9_-]+(?:\[[0-9]+\])*)*): (.+)",
                            re.DOTALL)


def validation_error(error: Any, source: str = "config", prefix: str = "") -> ConfigError:
    """Turn a ``pydantic.ValidationError`` into a ConfigError naming each failing key path, list indices
    in brackets (``methods[2].weighting.beta``; ``prefix`` -- the path of the validated value inside a
    larger config -- is put in front).

    A validator of the schemas reports a problem of a sub-key by starting its ValueError message
    with that key (``"counts: must be positive"`` raised by the validator of ``methods[0]`` becomes
    ``key 'methods[0].counts': must be positive``)."""
    lines: dict[str, list[str]] = {}
    for item in error.errors():
        # drop pydantic's union-member labels ("iterations.list[int]", "grid.constrained-int")
        location = [str(part) for part in item.get("loc", ()) if not _UNION_LABEL.fullmatch(str(part))]
        message = str(item.get("msg", ""))
        if message.startswith("Value error, "):
            message = message[len("Value error, "):]
            field = _FIELD_MESSAGE.fullmatch(message)
            if field:
                location.append(field.group(1))
                message = field.group(2)
        where = key_path(prefix, *location) or "(top level)"
        if message not in lines.setdefault(where, []):
            lines[where].append(message)
    return ConfigError("; ".join(f"{source}: key '{where}': {', or '.join(messages)}"
                                 for where, messages in lines.items()))
