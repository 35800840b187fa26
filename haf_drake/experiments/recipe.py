"""What a run was made with, in one type: a :class:`Recipe` of named settings.

A resumed or reused run (an evaluation's finished rollouts, a steer run, a Figure 7 grid)
must share the recipe it is asked for; `Recipe.compare` names the first setting that differs.
Runs made before a setting was recorded had its default (`defaults`); settings that hold
folders compare as resolved paths (`paths`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, NamedTuple


class Difference(NamedTuple):
    """The first setting two recipes disagree on: what the other had, and what this one asks."""

    key: str
    made: Any
    asked: Any

    def __str__(self) -> str:
        return f"{self.key}={self.made!r}"


class Recipe:
    """Named settings (insertion order is the order they are compared in)."""

    def __init__(self, settings: Mapping[str, Any], *, defaults: Mapping[str, Any] | None = None,
                 paths: tuple[str, ...] = ()):
        self.settings = dict(settings)
        self.defaults = dict(defaults or {})
        self.paths = tuple(paths)

    def read(self, record: Mapping[str, Any]) -> Recipe:
        """The same settings as `record` (a run's meta or a result row) holds them; a setting it
        lacks has its default, or None."""
        return Recipe({k: record.get(k, self.defaults.get(k)) for k in self.settings},
                      defaults=self.defaults, paths=self.paths)

    def compare(self, other: Recipe) -> Difference | None:
        """The first setting of this recipe that `other` has otherwise (str: ``key=theirs``);
        None when `other` matches on every setting."""
        for key, value in self.settings.items():
            theirs = other.settings.get(key, other.defaults.get(key))
            if self._canonical(key, theirs) != self._canonical(key, value):
                return Difference(key, theirs, value)
        return None

    def matches(self, record: Mapping[str, Any]) -> bool:
        """Whether `record` was made with this recipe."""
        return self.compare(self.read(record)) is None

    def to_json(self) -> dict:
        return dict(self.settings)

    def _canonical(self, key: str, value: Any) -> Any:
        if key in self.paths and value is not None:
            return [Path(p).resolve() for p in value]
        return value

    def __repr__(self) -> str:
        return f"Recipe({self.settings!r})"
