"""Strict YAML: every key of a file is checked against a schema, at every depth, naming the file,
the path and the key (`hed:` for `head:`, `untill` for `until`) instead of ignoring it.

A schema is a dataclass (its fields are the keys it allows, their annotations the values), a
dict {key: schema} (the same, spelled out), or a type hint: float, int, str, bool, `X | None`,
`X | Y`, list[X], tuple[X, ...], tuple[X, Y], dict[str, X]. No pydrake here: the robot spec is
read by the controller. haf_drake's loaders run the same check before Drake's yaml_load_typed,
whose messages name a misspelled key but not where it stands.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

import yaml


class SpecError(ValueError):
    """A robot spec, scenario, task or object file is malformed; the message names the field."""


def read_yaml(path: str | Path, where: str | None = None) -> Any:
    """The parsed YAML of `path`; a syntax error is a SpecError naming `where` (default: the path)."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SpecError(f"{where or path}: not valid YAML ({err})") from err


def check_fields(data: Any, schema, where: str) -> None:
    """Refuse what `schema` does not allow in `data` (parsed YAML): a SpecError naming `where`,
    the path and the key. Presence and ranges are the loaders' to check."""
    problem = _problem(data, schema, "")
    if problem is not None:
        raise SpecError(f"{where}: {problem}")


def schema_fields(schema) -> dict[str, Any]:
    """key -> schema of a record schema (a dataclass or a dict)."""
    return dict(schema) if isinstance(schema, dict) else typing.get_type_hints(schema)


_SCALARS = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}


def _is_scalar(value, kind) -> bool:
    if isinstance(value, bool):
        return kind is bool
    if kind is float:
        return isinstance(value, (int, float))
    if kind is int:
        return isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    return isinstance(value, kind)


def _scalar(schema) -> bool:
    return isinstance(schema, type) and schema in _SCALARS


def _describe(schema) -> str:
    if _scalar(schema):
        return _SCALARS[schema]
    origin = typing.get_origin(schema)
    if origin in (list, tuple):
        return "a list"
    return "a mapping"


def _problem(value, schema, path: str) -> str | None:
    """What is wrong with `value` at `path` under `schema`, or None."""
    at = f"{path}: " if path else ""
    if isinstance(schema, dict) or dataclasses.is_dataclass(schema):
        fields = schema_fields(schema)
        if not isinstance(value, dict):
            return f"{at}expected a mapping, got {value!r}"
        unknown = [k for k in value if k not in fields]
        if unknown:
            return (f"{at}unknown field{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
                    f"valid fields: {', '.join(fields)}")
        for key, sub in value.items():
            problem = _problem(sub, fields[key], f"{path}.{key}" if path else str(key))
            if problem is not None:
                return problem
        return None
    origin, args = typing.get_origin(schema), typing.get_args(schema)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if value is None and len(options) < len(args):
            return None
        problems = [_problem(value, a, path) for a in options]
        if all(p is not None for p in problems):
            if len(problems) == 1:
                return problems[0]
            described = dict.fromkeys(_describe(a) for a in options if not (a is int and float in options))
            return f"{at}expected {' or '.join(described)}, got {value!r}"
        return None
    if _scalar(schema):
        return None if _is_scalar(value, schema) else f"{at}expected {_SCALARS[schema]}, got {value!r}"
    if origin in (list, tuple) and args:
        if not isinstance(value, list):
            return f"{at}expected a list, got {value!r}"
        if origin is tuple and args[-1] is not Ellipsis and len(value) != len(args):
            return f"{at}expected a list of {len(args)}, got {value!r}"
        kinds = [args[0]] * len(value) if origin is list or args[-1] is Ellipsis else args
        for k, (sub, kind) in enumerate(zip(value, kinds)):
            problem = _problem(sub, kind, f"{path}[{k}]")
            if problem is not None:
                return problem
        return None
    if origin is dict and args:
        if not isinstance(value, dict):
            return f"{at}expected a mapping, got {value!r}"
        for key, sub in value.items():
            if not isinstance(key, str):
                return f"{at}key {key!r} is not a string"
            problem = _problem(sub, args[1], f"{path}.{key}" if path else key)
            if problem is not None:
                return problem
        return None
    return f"{at}cannot be set from a file (no schema for {schema!r})"
