"""ActionLayout: the flat whole-body command vector as named groups, and HAF stage masks.

The command contract (policy -> controller) is a flat vector of named groups in a fixed
order given by the robot spec, e.g. for Talos ``move | head | waist | manip`` with sizes
5, 2, 2, 16 (D = 25). A group may be empty (a robot without a neck has ``head = (s, s)``).

HAF-VLA's nested cumulative stage sets (paper eq. 1) are built from the groups:

* default hierarchy ``("move+head", "waist", "manip")``:
  stage 1 = move U head, stage 2 = stage 1 U waist, stage 3 = stage 2 U manip.
* arm-first ablation ``ARM_FIRST = ("manip", "waist", "move+head")``: the reversed
  coarse-to-fine order: stage 1 = manip, stage 2 = manip U waist, stage 3 = everything.

Stage 3 must cover every dimension, so the chunk returned by the last stage is complete.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import torch

DEFAULT_HIERARCHY: tuple[str, ...] = ("move+head", "waist", "manip")
ARM_FIRST: tuple[str, ...] = ("manip", "waist", "move+head")


@dataclass(frozen=True)
class ActionLayout:
    """Named contiguous slices ``name -> (start, stop)`` of a flat action vector.

    Args:
        groups: mapping in command order; slices must tile ``[0, D)`` without gaps or
            overlap (empty slices allowed).
    """

    groups: Mapping[str, tuple[int, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        clean: dict[str, tuple[int, int]] = {}
        cursor = 0
        for name, sl in self.groups.items():
            start, stop = int(sl[0]), int(sl[1])
            if start != cursor or stop < start:
                raise ValueError(
                    f"ActionLayout group {name!r} = [{start}, {stop}) does not continue at "
                    f"{cursor}: groups must tile [0, D) in order")
            if "+" in name:
                raise ValueError(f"group name {name!r} may not contain '+'")
            clean[name] = (start, stop)
            cursor = stop
        if cursor == 0:
            raise ValueError("ActionLayout has no dimensions")
        object.__setattr__(self, "groups", dict(clean))

    # construction / serialisation -------------------------------------------------
    @classmethod
    def from_sizes(cls, sizes: Mapping[str, int] | Sequence[tuple[str, int]]) -> "ActionLayout":
        """Build from group sizes in order, e.g. ``{"move": 5, "head": 2, ...}``."""
        items = sizes.items() if isinstance(sizes, Mapping) else sizes
        groups, cursor = {}, 0
        for name, n in items:
            groups[name] = (cursor, cursor + int(n))
            cursor += int(n)
        return cls(groups)

    @classmethod
    def from_dict(cls, d: Mapping) -> "ActionLayout":
        """Inverse of :meth:`to_dict`; also accepts ``{"groups": {name: [start, stop]}}``
        or a plain ``{name: [start, stop]}`` mapping (what a robot spec loader passes)."""
        groups = d["groups"] if "groups" in d else d
        return cls({k: (int(v[0]), int(v[1])) for k, v in groups.items()})

    def to_dict(self) -> dict:
        return {"groups": {k: [a, b] for k, (a, b) in self.groups.items()}}

    # queries ----------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return max(b for _, b in self.groups.values())

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.groups)

    def slice(self, name: str) -> slice:
        a, b = self.groups[self._check(name)]
        return slice(a, b)

    def _check(self, name: str) -> str:
        if name not in self.groups:
            raise KeyError(f"unknown action group {name!r}; layout has {list(self.groups)}")
        return name

    def mask(self, names: str | Iterable[str]) -> torch.Tensor:
        """Bool tensor (D,) true on the union of the named groups ("move+head" allowed)."""
        if isinstance(names, str):
            names = names.split("+")
        m = torch.zeros(self.dim, dtype=torch.bool)
        for n in names:
            for part in n.split("+"):
                m[self.slice(part)] = True
        return m

    def stage_masks(self, order: Sequence[str] = DEFAULT_HIERARCHY) -> torch.Tensor:
        """Nested cumulative masks (S, D): stage s is the union of ``order[:s+1]``.

        Raises if the last stage does not cover every dimension.
        """
        masks, acc = [], torch.zeros(self.dim, dtype=torch.bool)
        for entry in order:
            acc = acc | self.mask(entry)
            masks.append(acc.clone())
        if not bool(masks[-1].all()):
            missing = [n for n in self.groups if not bool(masks[-1][self.slice(n)].all())]
            raise ValueError(f"stage order {tuple(order)} leaves groups {missing} inactive")
        return torch.stack(masks)

    def describe_difference(self, other: "ActionLayout") -> str | None:
        """Human readable difference to another layout, or None when equal."""
        if self.groups == other.groups:
            return None
        return f"action layout differs: {self.to_dict()['groups']} vs {other.to_dict()['groups']}"
