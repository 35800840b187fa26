"""Scenario, task and object files loaded into schema dataclasses by Drake's yaml_load_typed.

yaml_load_typed refuses a key its schema does not name, but its message says neither the file
nor where the key stands, and a number it cannot read names no field; `check_fields` (the robot
spec's pydrake-free check) runs first and names the file, the path and the key. It reads each
field's `Field.type`, a string in a module with `from __future__ import annotations`: the schema's
dataclasses get their annotations resolved first.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

import yaml
from pydrake.common.yaml import yaml_load_typed

from controllers.strict_yaml import SpecError, check_fields

T = TypeVar("T")


def load_typed(schema: type[T], data: Any, where: str) -> T:
    """`data` (parsed YAML: a mapping) as an instance of `schema` (a dataclass, or dict[str, a
    dataclass]); a key or value the schema does not allow is a SpecError naming `where`, the path
    and the key."""
    check_fields(data, schema, where)
    if typing.get_origin(schema) is dict:   # yaml_load_typed takes a dataclass at the root
        root = dataclasses.make_dataclass("Root", [("root", schema, dataclasses.field(default_factory=dict))])
        return _drake_load(root, {"root": data}, where).root
    return _drake_load(schema, data, where)


def _drake_load(schema, data: dict, where: str):
    _resolve_annotations(schema)
    try:
        return yaml_load_typed(schema=schema, data=yaml.safe_dump(data))
    except dataclasses.FrozenInstanceError as err:   # Drake sets fields one by one
        raise SpecError(f"{where}: {err} (a frozen dataclass cannot be set from a file)") from None
    except (RuntimeError, ValueError, TypeError, NotImplementedError) as err:
        raise SpecError(f"{where}: {err}") from None


def _resolve_annotations(schema, seen: set | None = None) -> None:
    """Replace string `Field.type`s by the types they name, in `schema` and every dataclass it holds."""
    seen = set() if seen is None else seen
    if dataclasses.is_dataclass(schema) and schema not in seen:
        seen.add(schema)
        hints = typing.get_type_hints(schema)
        for f in dataclasses.fields(schema):
            f.type = hints[f.name]
            _resolve_annotations(f.type, seen)
    for arg in typing.get_args(schema):
        _resolve_annotations(arg, seen)


def given(entry) -> dict:
    """A schema dataclass's fields that the file set (not None), as the mapping the file wrote."""
    return {f.name: v for f in dataclasses.fields(entry) if (v := getattr(entry, f.name)) is not None}
