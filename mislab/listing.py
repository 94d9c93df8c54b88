"""``mislab list [TOPIC] [--json]``: every registered entry with its options, straight from the registries.

Nothing here knows a concept: the listing walks :func:`mislab.registry.registries` after importing
mislab's own entry modules and the installed plugins (:func:`mislab.plugins.load_all_entries`), so
a new registry or entry shows up without a change here. Registries are grouped by the package that
declares them (``estimators``, ``techniques``, ``scenes``, or a plugin's package).

TOPIC selects registries: a word that occurs in a registry's concept (``methods`` matches
``weighting method``, ``scenes`` matches ``scene``) or names its package (``techniques`` matches every
registry of :mod:`mislab.techniques`); a trailing ``s`` is ignored. No TOPIC lists everything.

Per entry: name, one line of docs, the module that registered it, every option (type with its
constraints, default, one line of help; options of nested models as ``camera.up``, flagged
``nested`` in ``--json``), the entry's
other data fields (e.g. a scene's default reference settings; callables are named in ``--json``
only) and its examples. ``--json`` prints the same as one JSON document, with the JSON schema of
every entry's options (for editors and config schemas).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any

from pydantic import AfterValidator, BaseModel, BeforeValidator, PlainValidator, WrapValidator
from pydantic_core import to_jsonable_python

from mislab.plugins import load_all_entries, load_entry_point_plugins
from mislab.registry import Entry, Registry, Spec, registries

__all__ = ["group_of", "select", "describe", "format_text", "listing"]

_ENTRY_FIELDS = {field.name for field in dataclasses.fields(Entry)}


def group_of(registry: Registry[Any]) -> str:
    """The package that declares a registry: ``scenes`` for :mod:`mislab.scenes.registry`, a plugin's
    top-level package for its own registries (from the entry type's module, else the first entry's)."""
    module = registry.entry_type.__module__
    if registry.entry_type is Entry:
        module = next((entry.origin for entry in registry), "") or "mislab.other"
    parts = module.split(".")
    return parts[1] if parts[0] == "mislab" and len(parts) > 2 else parts[0]


def _singular(word: str) -> str:
    word = word.strip().lower()
    return word[:-1] if word.endswith("s") and len(word) > 1 else word


def select(topic: str | None = None, available: Iterable[Registry[Any]] | None = None) -> list[Registry[Any]]:
    """The registries a topic names (module docstring), all of them for None; ValueError listing the
    concepts and packages when nothing matches."""
    available = list(registries().values() if available is None else available)
    if topic is None:
        return _grouped(available)
    word = _singular(topic)
    chosen = [registry for registry in available
              if word in registry.concept.lower() or word == _singular(group_of(registry))
              or topic.strip().lower() == registry.concept.lower()]
    if not chosen:
        concepts = ", ".join(repr(registry.concept) for registry in available)
        packages = ", ".join(sorted({group_of(registry) for registry in available}))
        raise ValueError(f"topic: nothing registered matches {topic!r}; choose a package ({packages}) "
                         f"or a concept ({concepts})")
    return _grouped(chosen)


def _grouped(chosen: list[Registry[Any]]) -> list[Registry[Any]]:
    order: dict[str, int] = {}
    for registry in chosen:
        order.setdefault(group_of(registry), len(order))
    return sorted(chosen, key=lambda registry: order[group_of(registry)])   # stable: creation order within


# --------------------------------------------------------------------------------------- types
_BOUNDS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<=", "multiple_of": "multiple of",
           "min_length": "length >=", "max_length": "length <="}


_VALIDATORS = (AfterValidator, BeforeValidator, PlainValidator, WrapValidator)


def _constraint_text(item: Any) -> str | None:
    registry = getattr(item, "registry", None)
    if isinstance(registry, Registry):
        return None   # a registry field: its type says it
    if isinstance(item, _VALIDATORS):
        return None   # a custom check: the option's help line says what it accepts
    for attribute, symbol in _BOUNDS.items():
        value = getattr(item, attribute, None)
        if value is not None and not callable(value):
            return f"{symbol} {value}"
    metadata = getattr(item, "metadata", None)   # a FieldInfo inside Annotated
    if isinstance(metadata, list):
        parts = [text for part in metadata if (text := _constraint_text(part))]
        return ", ".join(parts) or None
    return str(item)


def type_text(annotation: Any, metadata: Iterable[Any] = ()) -> str:
    """Readable type of an option: ``int >= 1, <= 4096``, ``(float >= 0, float >= 0, float >= 0)``,
    ``tuple of float > 0``, ``a light selection``, ``one of 'float32', 'float64'``, ``... or null``."""
    metadata = list(metadata)
    for item in metadata:
        registry = getattr(item, "registry", None)
        if isinstance(registry, Registry):
            return f"a {registry.concept} ({registry.key}: {' | '.join(registry.names())})"
    constraints = [text for item in metadata if (text := _constraint_text(item))]
    origin, arguments = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        text = type_text(arguments[0], arguments[1:])
    elif origin is typing.Literal:
        text = "one of " + ", ".join(repr(value) for value in arguments)
    elif origin in (typing.Union, types.UnionType):
        options = [argument for argument in arguments if argument is not type(None)]
        text = " or ".join(type_text(option) for option in options) + (" or null" if len(options) < len(arguments)
                                                                         else "")
    elif origin is tuple:
        if len(arguments) == 2 and arguments[1] is Ellipsis:
            text = f"tuple of {type_text(arguments[0])}"
        elif len(set(map(type_text, arguments))) == 1:
            text = f"{len(arguments)} x {type_text(arguments[0])}"
        else:
            text = "(" + ", ".join(type_text(argument) for argument in arguments) + ")"
    elif origin in (list, set, frozenset):
        text = f"list of {type_text(arguments[0])}" if arguments else "list"
    elif origin is dict:
        text = "mapping"
    elif annotation is Spec:
        text = "spec"
    elif isinstance(annotation, type):
        text = annotation.__name__
    else:
        text = str(annotation).replace("typing.", "")
    return text + (" " + ", ".join(constraints) if constraints else "")


# ---------------------------------------------------------------------------------- describing
def _jsonable(value: Any) -> Any:
    if isinstance(value, Spec):
        return value.dump()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = value.as_dict() if hasattr(value, "as_dict") else dataclasses.asdict(value)
    try:
        return to_jsonable_python(value)
    except Exception:  # noqa: BLE001 -- e.g. a tensor default: shown by its repr
        return repr(value)


def _option_rows(model: type[BaseModel], prefix: str = "") -> list[dict[str, Any]]:
    rows = []
    for name, field in model.model_fields.items():
        required = field.is_required()
        default = None if required else field.get_default(call_default_factory=True)
        nested = field.annotation if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel) \
            else None
        rows.append({"option": prefix + name, "type": type_text(field.annotation, field.metadata),
                     "required": required, "default": None if required else _jsonable(default),
                     "description": field.description or "", "nested": nested is not None})
        if nested is not None:
            rows += _option_rows(nested, prefix + name + ".")
    return rows


def _attributes(entry: Entry) -> tuple[dict[str, Any], dict[str, str]]:
    """(data fields, callables by qualified name) of an entry beyond the common Entry fields."""
    data, code = {}, {}
    for field in dataclasses.fields(entry):
        if field.name in _ENTRY_FIELDS:
            continue
        value = getattr(entry, field.name)
        if value is None or (isinstance(value, (dict, list, tuple)) and not value):
            continue  # not set: nothing to say
        if callable(value) and not isinstance(value, type):
            code[field.name] = f"{getattr(value, '__module__', '?')}:{getattr(value, '__qualname__', repr(value))}"
        elif not isinstance(value, type):
            data[field.name] = _jsonable(value)
    return data, code


def _example_dump(registry: Registry[Any], example: Any) -> Any:
    try:
        return registry.validate(example).dump()
    except Exception as error:  # noqa: BLE001 -- a broken example is shown, the contract tests fail on it
        return {"invalid example": _jsonable(example), "error": str(error).splitlines()[0]}


def describe(registry: Registry[Any]) -> dict[str, Any]:
    """One registry as plain data (what ``--json`` prints for it)."""
    entries = []
    for entry in registry:
        data, code = _attributes(entry)
        try:
            schema = entry.options.model_json_schema()
        except Exception:  # noqa: BLE001 -- options with Python-only types have no JSON schema
            schema = None
        entries.append({
            "name": entry.name, "summary": entry.summary, "origin": entry.origin,
            "options": _option_rows(entry.options), "attributes": data, "callables": code,
            "examples": [{registry.key: entry.name, **_jsonable(dict(example))} for example in entry.examples],
            "examples_resolved": [_example_dump(registry, {registry.key: entry.name, **dict(example)})
                                  for example in entry.examples],
            "json_schema": schema,
        })
    return {"concept": registry.concept, "key": registry.key, "group": group_of(registry), "entries": entries}


def _flow(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key}: {_flow(item)}" for key, item in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_flow(item) for item in value) + "]"
    return json.dumps(value) if isinstance(value, str) and not value.replace("-", "").replace("_", "").isalnum() \
        else "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


def _row_key(row: dict[str, Any]) -> str:
    return json.dumps(row, sort_keys=True)


def _table(rows: list[dict[str, Any]], indent: str) -> list[str]:
    if not rows:
        return [f"{indent}(no options)"]
    defaults = ["required" if row["required"] else "(below)" if row["nested"] else _flow(row["default"])
                for row in rows]
    defaults = [text if len(text) <= 28 else text[:25] + "..." for text in defaults]
    widths = [max(len(row["option"]) for row in rows), min(36, max(len(row["type"]) for row in rows)),
              max(len(text) for text in defaults)]
    return [f"{indent}{row['option']:<{widths[0]}}  {row['type']:<{widths[1]}}  {default:<{widths[2]}}  "
            f"{row['description']}".rstrip() for row, default in zip(rows, defaults)]


def format_text(chosen: list[Registry[Any]]) -> str:
    """The text listing of the given registries (module docstring). Options that every entry of a
    registry has alike (same type, default and help) are printed once, above its entries."""
    lines: list[str] = []
    group = None
    for registry in chosen:
        if group_of(registry) != group:
            group = group_of(registry)
            lines += ["", f"== {group} " + "=" * max(3, 96 - len(group))]
        data = describe(registry)
        lines += ["", f"{registry.concept}  (spec key '{registry.key}'; {len(data['entries'])} registered)"]
        shared: set[str] = set()
        if len(data["entries"]) > 1:
            shared = set.intersection(*({_row_key(row) for row in entry["options"]} for entry in data["entries"]))
            common = [row for row in data["entries"][0]["options"] if _row_key(row) in shared]
            if common:
                lines += [f"  options of every {registry.concept}:", *_table(common, "      ")]
        for entry in data["entries"]:
            lines += ["", f"  {entry['name']} -- {entry['summary']}", f"      from {entry['origin']}"]
            own = [row for row in entry["options"] if _row_key(row) not in shared]
            lines += _table(own, "      ") if own or not shared else []
            for name, value in entry["attributes"].items():
                lines.append(f"      {name}: {_flow(value)}")
            lines.append("      examples: " + "; ".join(_flow(example) for example in entry["examples"]))
    return "\n".join(lines).strip("\n") + "\n"


def listing(topic: str | None = None, as_json: bool = False, load: Callable[[], Any] | None = None) -> str:
    """The ``mislab list`` output. load: called first to fill the registries (default: mislab's own
    entry modules and the installed plugins, :func:`mislab.plugins.load_all_entries`)."""
    (load or load_all_entries)()
    chosen = select(topic)
    if as_json:
        import mislab

        document = {"mislab_version": mislab.__version__,
                    "plugins": [plugin.as_dict() for plugin in load_entry_point_plugins()],
                    "registries": [describe(registry) for registry in chosen]}
        return json.dumps(document, indent=2) + "\n"
    return format_text(chosen)
