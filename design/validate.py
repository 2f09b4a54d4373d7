"""Strict dict -> dataclass conversion for YAML files (design files, printer profiles).

Unknown, missing and ill-typed keys are errors that name the file and the dotted key, so a user
sees one clear line instead of a traceback.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")
_BASE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when present: same result, 10x faster


class DuplicateKeyError(yaml.YAMLError):
    """A mapping names one key twice (YAML would silently keep the last one)."""


class StrictLoader(_BASE_LOADER):
    """Safe loader that refuses a key given twice in one mapping (a careless edit of a file)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # '<<: *base' then overrides: allowed
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:  # the base constructor reports an unhashable key as a YAMLError
                continue
            if key in seen:
                line = key_node.start_mark.line + 1 if key_node.start_mark else "?"
                raise DuplicateKeyError(f"key {key!r} is given twice (line {line})")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class SchemaError(ValueError):
    """A file does not follow its schema; the message names the file and the key."""


def _fail(where: str, key: str, msg: str) -> typing.NoReturn:
    raise SchemaError(f"{where}: {key}: {msg}" if key else f"{where}: {msg}")


def _convert(tp: Any, value: Any, where: str, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        real = [a for a in args if a is not type(None)]
        if len(real) == 1:  # Optional[X]: X's own error names the exact key inside a nested value
            return _convert(real[0], value, where, key)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where, key)
            except SchemaError as exc:
                errors.append(str(exc))
        _fail(where, key, f"expected {_name(tp)}, got {value!r}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            _fail(where, key, f"must be one of {', '.join(map(repr, allowed))}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where, key)
    if origin in (tuple, list):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            _fail(where, key, f"expected a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, where, f"{key}[{i}]") for i, v in enumerate(value))
        if origin is tuple and args:
            if len(value) != len(args):
                _fail(where, key, f"expected {len(args)} items, got {len(value)}")
            return tuple(_convert(a, v, where, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        return [_convert(inner, v, where, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        kt, vt = get_args(tp) or (Any, Any)
        if not isinstance(value, dict):
            _fail(where, key, f"expected a mapping, got {value!r}")
        return {
            _convert(kt, k, where, f"{key}.{k}"): _convert(vt, v, where, f"{key}.{k}")
            for k, v in value.items()
        }
    if tp is bool:
        if not isinstance(value, bool):
            _fail(where, key, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(where, key, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(where, key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            _fail(where, key, f"expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            _fail(where, key, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"schema: unsupported type {tp!r} at {key}")


def _name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def from_dict(cls: type[T], data: Any, where: str, key: str = "") -> T:
    """Build dataclass ``cls`` from ``data`` strictly; ``where`` names the file for messages."""
    if not isinstance(data, dict):
        _fail(where, key, f"expected a mapping, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        prefix = f"{key}." if key else ""
        _fail(where, f"{prefix}{unknown[0]}", f"unknown key (allowed: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        sub = f"{key}.{name}" if key else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                _fail(where, sub, "missing key")
            continue
        kwargs[name] = _convert(hints[name], data[name], where, sub)
    try:
        obj = cls(**kwargs)
    except SchemaError:
        raise
    except (ValueError, TypeError) as exc:
        _fail(where, key, str(exc))
    return obj


def to_dict(obj: Any) -> Any:
    """Dataclass -> plain dict/list tree for YAML/JSON (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj
