"""One registry per concept: the generic part (weighting methods, techniques, scenes build on it).

Each concept owns one :class:`Registry` in the package that implements it -- weighting methods in
:mod:`mislab.estimators`, light selections, point samplers, direction and 1-D techniques in
:mod:`mislab.techniques`, scene types in :mod:`mislab.scenes`. An entry is declared beside its code
and carries

* ``name`` -- what configs call it (``type: trained``, ``method: power``);
* ``options`` -- a pydantic model (subclass of :class:`Options`): defaults, constraints and one line
  of help per option (``Field(description=...)``); an option the entry does not have is an error;
* ``summary`` -- one line of docs (``mislab list`` prints it);
* ``examples`` -- option sets the generated contract tests instantiate (default: the defaults);
* the callables the layers need (fields of the concept's :class:`Entry` subclass).

Schemas, ``mislab list``, contract tests and ``mislab.testing`` are generated from the registries.

Specs follow Mitsuba's nested-dict style: a mapping with the registry's key (``type``, or ``method``
for weightings) plus the entry's options, e.g. ``{type: trained, grid: 32}``, or the bare string
shorthand ``trained`` (all defaults). :meth:`Registry.field` is a pydantic field type that validates
such a spec into a :class:`Spec` (the entry and a validated options instance) AT VALIDATION TIME, so
entries registered later (plugins) are found, and the error locations name the full key path
(``methods[2].weighting.beta``) and list the registered choices. :meth:`Registry.parse` does the same
from Python.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Iterator, Mapping
from typing import Annotated, Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import InitErrorDetails, PydanticCustomError, core_schema

from mislab.config import ConfigError

__all__ = ["Options", "Entry", "Spec", "Registry", "registries", "ConfigError"]


class Options(BaseModel):
    """Base of every options model and config schema: unknown keys and NaN/inf numbers are errors
    naming the key. ``arbitrary_types_allowed`` lets Python callers pass tensors (e.g. a given alpha)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, arbitrary_types_allowed=True, validate_default=True)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Entry:
    """A registered entry of any concept; concepts subclass it to add their callables.

    name: the config name; options: its pydantic options model; summary: one line of docs;
    examples: option sets for the generated contract tests (each a mapping of options);
    origin: the module that registered it (filled in by :meth:`Registry.register`).
    """

    name: str
    options: type[Options]
    summary: str
    examples: tuple[Mapping[str, Any], ...] = ({},)
    origin: str = ""

    def option_rows(self) -> list[tuple[str, str, str, str]]:
        """``(option, type, default, help)`` for every option, in declaration order (for listings)."""
        rows = []
        for option, field in self.options.model_fields.items():
            default = "required" if field.is_required() else repr(field.get_default(call_default_factory=True))
            annotation = getattr(field.annotation, "__name__", None) or str(field.annotation).replace("typing.", "")
            constraints = [str(item) for item in field.metadata]
            kind = annotation + (f" ({', '.join(constraints)})" if constraints else "")
            rows.append((option, kind, default, field.description or ""))
        return rows


E = TypeVar("E", bound=Entry)


@dataclasses.dataclass(frozen=True)
class Spec(Generic[E]):
    """A validated spec: the registered entry and an instance of its options model."""

    entry: E
    options: Options
    key: str = "type"

    @property
    def name(self) -> str:
        return self.entry.name

    def dump(self) -> dict[str, Any]:
        """The spec as a plain mapping with every option (defaults filled in): ``{key: name, ...}``.
        Stable across runs, so it can key caches and seeds."""
        return {self.key: self.entry.name, **self.options.model_dump(mode="json")}

    def __reduce__(self):  # picklable by name (entries hold callables; processes re-import the registry)
        concept = next((concept for concept, registry in _REGISTRIES.items()
                        if self.entry.name in registry and registry.entry(self.entry.name) is self.entry), None)
        module = self.entry.origin or self.entry.__class__.__module__
        return (_spec_by_name, (module, self.key, self.entry.name, self.dump(), concept))


_REGISTRIES: dict[str, "Registry[Any]"] = {}


def registries() -> dict[str, "Registry[Any]"]:
    """Every registry created so far, by concept name (``weighting``, ``technique``, ...)."""
    return dict(_REGISTRIES)


def _spec_by_name(module: str, key: str, name: str, dumped: dict[str, Any], concept: str | None = None) -> Spec[Any]:
    """Unpickle a Spec: import the module that registered its entry, then parse it with the registry of
    ``concept`` (several registries may hold an entry of the same name, e.g. ``uniform``)."""
    import importlib

    importlib.import_module(module)
    if concept is not None and concept in _REGISTRIES:
        return _REGISTRIES[concept].parse(dumped)
    for registry in _REGISTRIES.values():
        if registry.key == key and name in registry and registry.entry(name).__class__.__module__ == module:
            return registry.parse(dumped)
    raise ValueError(f"no registry holds {key} {name!r} (was its plugin imported?)")


class Registry(Generic[E]):
    """Entries of one concept, by name (see the module docstring).

    concept: what an entry is, for messages and listings (``"weighting method"``); key: the spec key
    naming the entry (``"type"``, ``"method"``); entry_type: the Entry subclass entries must be.
    """

    def __init__(self, concept: str, *, key: str = "type", entry_type: type[E] = Entry) -> None:  # type: ignore[assignment]
        if concept in _REGISTRIES:
            raise ValueError(f"concept: a registry for {concept!r} exists already")
        self.concept = concept
        self.key = key
        self.entry_type = entry_type
        self._entries: dict[str, E] = {}
        _REGISTRIES[concept] = self

    # -- registration -------------------------------------------------------------------------
    def register(self, entry: E) -> E:
        """Add ``entry`` (returns it). Its name must be new, unless the same module registers it
        again (a re-imported module); its options model must forbid unknown keys."""
        if not isinstance(entry, self.entry_type):
            raise TypeError(f"entry: expected a {self.entry_type.__name__}, got {type(entry).__name__}")
        if not isinstance(entry.name, str) or not entry.name or entry.name != entry.name.strip():
            raise ValueError(f"entry.name: expected a non-empty name without surrounding spaces, got {entry.name!r}")
        if not (isinstance(entry.options, type) and issubclass(entry.options, BaseModel)):
            raise TypeError(f"entry.options: expected a pydantic model class, got {entry.options!r}")
        if entry.options.model_config.get("extra") != "forbid":
            raise ValueError(f"entry.options: {entry.options.__name__} must forbid unknown keys (subclass Options)")
        if self.key in entry.options.model_fields:
            raise ValueError(f"entry.options: {entry.options.__name__} may not have an option named {self.key!r}")
        origin = entry.origin or _caller_module()
        entry = dataclasses.replace(entry, origin=origin)
        known = self._entries.get(entry.name)
        if known is not None and known.origin != origin:
            raise ValueError(f"{self.concept} {entry.name!r} is registered already (by {known.origin})")
        self._entries[entry.name] = entry
        return entry

    # -- lookup -------------------------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[E]:
        return iter(list(self._entries.values()))

    def __len__(self) -> int:
        return len(self._entries)

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def entry(self, name: str, path: str = "") -> E:
        """The entry called ``name``; ConfigError naming ``path`` and the choices otherwise."""
        if name not in self._entries:
            where = f"key '{path}': " if path else ""
            raise ConfigError(f"{where}unknown {self.concept} {name!r}; choose one of {list(self._entries)}")
        return self._entries[name]

    # -- specs --------------------------------------------------------------------------------
    def validate(self, value: Any) -> Spec[E]:
        """Validate a spec (a name, a mapping with the key, or a Spec); raises pydantic's
        ValidationError with locations relative to the spec (used inside pydantic models)."""
        if isinstance(value, Spec):
            if value.entry.name in self._entries and value.key == self.key:
                return value
            value = value.dump()
        if isinstance(value, str):
            value = {self.key: value}
        if not isinstance(value, Mapping):
            raise _error((), "spec_type", f"expected a {self.concept} name or a mapping with a {self.key!r} key, "
                                          f"got {type(value).__name__}", value)
        name = value.get(self.key)
        if not isinstance(name, str):
            raise _error((self.key,), "missing_key", f"missing {self.concept} name; choose one of "
                                                     f"{list(self._entries)}", value)
        if name not in self._entries:
            raise _error((self.key,), "unknown_entry",
                         f"unknown {self.concept} {name!r}; choose one of {list(self._entries)}", value)
        entry = self._entries[name]
        try:
            options = entry.options.model_validate({k: v for k, v in value.items() if k != self.key})
        except ValidationError as error:
            raise _name_option_choices(error, entry.options, f"{self.concept} {name!r}") from None
        return Spec(entry, options, self.key)

    def parse(self, value: Any, path: str = "") -> Spec[E]:
        """:meth:`validate` for Python callers: ConfigError whose message names ``path.<key>``."""
        from mislab.config import validation_error

        try:
            return self.validate(value)
        except ValidationError as error:
            raise validation_error(error, source="config", prefix=path) from None

    def field(self) -> Any:
        """A pydantic field type validating a spec of this registry into a :class:`Spec`."""
        return Annotated[Spec, _RegistryField(self)]

    def json_schema(self) -> dict[str, Any]:
        """JSON schema of a spec: one alternative per entry (its options plus the key)."""
        alternatives = []
        for entry in self:
            schema = entry.options.model_json_schema()
            schema.setdefault("properties", {})[self.key] = {"const": entry.name}
            schema["required"] = [self.key, *schema.get("required", [])]
            schema["title"] = entry.name
            schema["description"] = entry.summary
            alternatives.append(schema)
        return {"title": self.concept, "oneOf": alternatives + [{"enum": list(self._entries)}]}


class _RegistryField:
    """pydantic hook: validate with the registry at validation time (see :meth:`Registry.field`)."""

    def __init__(self, registry: Registry[Any]) -> None:
        self.registry = registry

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(
            self.registry.validate, serialization=core_schema.plain_serializer_function_ser_schema(
                lambda spec: spec.dump() if isinstance(spec, Spec) else spec, when_used="always"))

    def __get_pydantic_json_schema__(self, schema: Any, handler: Any) -> dict[str, Any]:
        return self.registry.json_schema()


def _error(loc: tuple[Any, ...], kind: str, message: str, value: Any) -> ValidationError:
    return ValidationError.from_exception_data(
        "spec", [InitErrorDetails(type=PydanticCustomError(kind, message.replace("{", "{{").replace("}", "}}")),
                                  loc=loc, input=value)])


def _name_option_choices(error: ValidationError, model: type[BaseModel], owner: str) -> ValidationError:
    """``error`` with every unknown-key message replaced by one listing the valid keys of the model
    that holds it (``unknown option of technique 'light'; choose one of ['selection', 'point']``)."""
    if not any(item["type"] == "extra_forbidden" for item in error.errors()):
        return error
    details = []
    for item in error.errors():
        location, message = tuple(item["loc"]), item["msg"]
        if item["type"] == "extra_forbidden":
            holder, label = model, owner
            for part in location[:-1]:   # walk nested option models (e.g. a scene's camera)
                field = holder.model_fields.get(part) if isinstance(part, str) else None
                annotation = field.annotation if field is not None else None
                if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
                    holder = None
                    break
                holder, label = annotation, f"{label}, key {part!r}"
            if holder is not None:
                message = f"unknown option of {label}; choose one of {list(holder.model_fields)}"
        details.append(InitErrorDetails(type=PydanticCustomError(item["type"], _escape(message)), loc=location,
                                        input=item.get("input")))
    return ValidationError.from_exception_data(error.title, details)


def _escape(message: str) -> str:
    return message.replace("{", "{{").replace("}", "}}")


def _caller_module() -> str:
    frame = inspect.currentframe()
    try:
        while frame is not None and frame.f_globals.get("__name__") == __name__:
            frame = frame.f_back
        return frame.f_globals.get("__name__", "?") if frame is not None else "?"
    finally:
        del frame
