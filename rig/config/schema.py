"""Declarative file schemas: frozen dataclasses whose fields carry their
documentation and allowed range, a loader that validates a parsed table
against them, and a writer that prints them as a commented TOML file.

One machinery for every file a user keeps: the rig file (TOML), the
controller artifact and the plant-parameters file (JSON). One declaration
serves three purposes: the defaults, the validation message (key, value,
what is allowed; unknown and renamed keys named) and the comment
``gimbal-rig init`` writes.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

import tomli_w

from rig.errors import ConfigError

T = TypeVar("T")


def setting(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    required: bool = False,
) -> Any:
    """A dataclass field with documentation and an allowed range.

    ``required`` settings have a default for the built-in rig but must be
    written in a rig file (the identified plant parameters: a file that
    forgets them must not silently describe the paper's gimbal).
    """
    meta = {"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "required": required}
    if isinstance(default, list):
        raise TypeError("use a tuple for sequence defaults")
    if isinstance(default, dict):  # a free-form table (``dict[str, Any]``): each instance its own copy
        return dataclasses.field(default_factory=lambda: dict(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(cls: type[T], doc: str) -> Any:
    """A nested section (a dataclass) with its documentation."""
    return dataclasses.field(default_factory=cls, metadata={"doc": doc})


def optional_section(doc: str) -> Any:
    """A nested section (typed ``Section | None``) that a file may leave out: then None."""
    return dataclasses.field(default=None, metadata={"doc": doc})


def _section_type(tp: Any) -> Any:
    """The section class of a field typed ``Section`` or ``Section | None`` (None: a plain key)."""
    if dataclasses.is_dataclass(tp):
        return tp
    args = _without_null(tp)
    if args is not None and len(args) == 1 and dataclasses.is_dataclass(args[0]):
        return args[0]
    return None


def _without_null(tp: Any) -> list[Any] | None:
    """The members of a union type other than None (None: ``tp`` is no union)."""
    if typing.get_origin(tp) not in (typing.Union, types.UnionType):
        return None
    return [a for a in typing.get_args(tp) if a is not type(None)]


def _allowed(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']:g}")
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']:g}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']:g}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']:g}")
    return " and ".join(parts)


def _type_name(tp: Any) -> str:
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if typing.get_origin(tp) is tuple:
        item = _type_name(typing.get_args(tp)[0])
        return "a list of " + (item.split(" ", 1)[1] + "s" if item.startswith(("a ", "an ")) else item)
    if typing.get_origin(tp) is dict:
        return "a table"
    if (args := _without_null(tp)) is not None:
        return f"{_type_name(args[0])} or null"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(tp, str(tp))


def shown(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: a message names a whole matrix by its start."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_number(key: str, value: Any, meta: Mapping[str, Any], where: str) -> None:
    allowed = _allowed(meta)
    try:
        ok = math.isfinite(value)
    except OverflowError:  # an integer beyond any float (JSON has no limit on digits)
        ok = False
    for bound, test in (
        ("gt", lambda b: value > b),
        ("ge", lambda b: value >= b),
        ("lt", lambda b: value < b),
        ("le", lambda b: value <= b),
    ):
        if meta.get(bound) is not None and not test(meta[bound]):
            ok = False
    if not ok:
        raise ConfigError(f"{where}: {key} = {shown(value)} is out of range: must be {allowed or 'finite'}")


def check_setting(cls: type, name: str, value: float, where: str) -> float:
    """``value`` if it is within the range of ``cls``'s setting ``name`` (an
    option that overrides it), else ConfigError naming ``where``, the value and
    the range."""
    meta = next(f.metadata for f in dataclasses.fields(cls) if f.name == name)
    _check_number(name, value, meta, where)
    return value


def _convert(key: str, value: Any, tp: Any, meta: Mapping[str, Any], where: str) -> Any:
    def wrong() -> ConfigError:
        return ConfigError(f"{where}: {key} = {shown(value)} has the wrong type: must be {_type_name(tp)}")

    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise wrong() from None
    origin = typing.get_origin(tp)
    if origin is tuple:
        (item_tp, *_rest) = typing.get_args(tp)
        if not isinstance(value, list):
            raise wrong()
        return tuple(_convert(f"{key}[{i}]", v, item_tp, meta, where) for i, v in enumerate(value))
    if (args := _without_null(tp)) is not None:
        if value is None and len(args) < len(typing.get_args(tp)):
            return None  # JSON's null where the schema allows it (TOML has none)
        return _convert(key, value, args[0], meta, where)
    if origin is dict:
        if not isinstance(value, dict):
            raise wrong()
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise wrong()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong()
        _check_number(key, value, meta, where)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong()
        try:
            number = float(value)
        except OverflowError:  # an integer beyond any float: out of range, as its check says
            _check_number(key, value, meta, where)
            raise
        _check_number(key, number, meta, where)
        return number
    if tp is str:
        if not isinstance(value, str):
            raise wrong()
        return value
    raise TypeError(f"unsupported setting type {tp!r}")


def _has_required(cls: Any) -> bool:
    """Whether the section ``cls`` (or one nested in it) has a required setting."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get("required"):
            return True
        if dataclasses.is_dataclass(hints[f.name]) and _has_required(hints[f.name]):
            return True
    return False


def check_document(doc: Any, where: str, schema: str, version: int, older: Mapping[int, str] | None = None) -> dict[str, Any]:
    """The keys of a JSON document of ``schema`` version ``version``, before :func:`build`
    checks them (the schema first: another program's file is named as such, not
    as a list of unknown keys).

    Raises
    ------
    ConfigError
        Not a JSON object, another schema, or another version (``older``:
        what to do with a file of an earlier version).
    """
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: top level must be a table (a JSON object), got {type(doc).__name__}")
    found = doc.get("schema")
    if found != schema:
        raise ConfigError(f"{where}: schema = {shown(found)} is another file's: must be {schema!r}")
    got = doc.get("schema_version")
    if got != version or isinstance(got, bool):
        hint = f" ({older[got]})" if older and isinstance(got, int) and got in older else ""
        raise ConfigError(f"{where}: schema_version = {shown(got)} is not supported: must be {version}{hint}")
    return {k: v for k, v in doc.items() if k not in ("schema", "schema_version")}


def build(
    cls: type[T], table: Any, where: str, prefix: str = "", default: T | None = None, kind: str = "a rig file"
) -> T:
    """Build the frozen dataclass ``cls`` from a parsed table, validating it.

    Missing keys take their values from ``default`` (``cls()`` if None),
    key by key and section by section: a nested section's default is the
    enclosing default's value there, so a partial ``[axes.el]`` keeps the
    elevation axis' own defaults, never the azimuth's (the class's). Unknown
    keys, wrong types and values out of range raise ``ConfigError`` naming
    the key (``[section] key``), the value and what is allowed; a missing
    required key says that ``kind`` (the file) must state it.
    """
    label = f"[{prefix}]" if prefix else "top level"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: {label} must be a table, got {shown(table)}")
    hints = typing.get_type_hints(cls)
    fields = {
        f.name: f
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        if not f.metadata.get("internal")
    }
    unknown = sorted(set(table) - set(fields))
    renamed: Mapping[str, str] = getattr(cls, "RENAMED", {})
    for key in unknown:
        if key in renamed:
            raise ConfigError(f"{where}: {key!r} in {label} is no longer used: write {renamed[key]}")
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} in {label}; allowed: {', '.join(sorted(fields))}"
        )
    missing = [n for n, f in fields.items() if f.metadata.get("required") and n not in table]
    if missing:
        raise ConfigError(
            f"{where}: missing key {missing[0]!r} in {label} ({fields[missing[0]].metadata['doc']}); "
            f"{kind} must state it"
        )
    base = default if default is not None else cls()
    kwargs: dict[str, Any] = {}
    for name in fields:
        # an absent section that holds required keys is as missing as the keys
        tp = hints[name]
        if name not in table and dataclasses.is_dataclass(tp) and _has_required(tp):
            build(tp, {}, where, f"{prefix}.{name}" if prefix else name, getattr(base, name), kind)  # type: ignore[arg-type]  # raises
    for name, value in table.items():
        tp = _section_type(hints[name]) or hints[name]
        sub = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(tp):
            kwargs[name] = build(tp, value, where, sub, getattr(base, name), kind)  # type: ignore[arg-type]
        else:
            key = f"{label} {name}" if prefix else name
            kwargs[name] = _convert(key, value, tp, fields[name].metadata, where)
    obj = dataclasses.replace(base, **kwargs)  # type: ignore[type-var]
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ValueError as exc:
            raise ConfigError(f"{where}: [{prefix}] {exc}" if prefix else f"{where}: {exc}") from None
    return obj


def _toml_value(value: Any) -> str:
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    line = tomli_w.dumps({"x": value}).strip()
    return line[len("x = ") :]


def to_toml(obj: Any, prefix: str = "") -> str:
    """The dataclass ``obj`` as commented TOML (sections after plain keys)."""
    lines: list[str] = []
    nested = []
    for f in dataclasses.fields(obj):
        if f.metadata.get("internal"):
            continue
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            nested.append((f, value))
            continue
        allowed = _allowed(f.metadata)
        if isinstance(value, enum.Enum):
            allowed = _type_name(type(value))
        comment = f.metadata.get("doc", "")
        if allowed:
            comment += f" ({allowed})"
        if f.metadata.get("required"):
            comment += " [required]"
        lines.append(f"# {comment}" if comment else "")
        lines.append(f"{f.name} = {_toml_value(value)}")
    out = "\n".join(line for line in lines if line) + ("\n" if lines else "")
    for f, value in nested:
        name = f"{prefix}.{f.name}" if prefix else f.name
        out += f"\n# {f.metadata.get('doc', '')}\n[{name}]\n" + to_toml(value, name)
    return out
