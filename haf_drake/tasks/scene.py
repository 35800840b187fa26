"""Task scenes: the library of primitive-geometry objects in `models/objects.yaml`.

Each object becomes an `ObjectModel` (data: parts, mass, surface, inside, grasp points, chain);
`sim.objects` builds it in the station's plant (furniture welded to the world, free bodies held
up by contact, cloth-like chains of capsules). Every key of the file is checked: a misspelled one
is refused by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

from controllers.robot_spec import SpecError
from controllers.strict_yaml import read_yaml

from ..sim.objects import ObjectModel
from ..sim.paths import MODELS_DIR
from ..sim.typed_yaml import given, load_typed

OBJECTS_FILE = MODELS_DIR / "objects.yaml"
SHAPE_SIZES = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "length"),
               "capsule": ("radius", "length")}


@dataclass
class PartEntry:
    """One entry of an object's `parts:` (None: not given); the shape says which sizes it takes."""

    shape: str | None = None
    size: list[float] | None = None
    radius: float | None = None
    length: float | None = None
    pose: list[float] | None = None          # [x, y, z] or [x, y, z, roll, pitch, yaw]
    color: list[float] | None = None
    collision: bool | None = None


@dataclass
class InsideEntry:
    """A container's `inside:` (its opening's size, floor and rim heights; a washer's `opening`)."""

    size: list[float] | None = None
    floor: float | None = None
    rim: float | None = None
    opening: float | None = None


@dataclass
class ChainEntry:
    """A cloth-like object's `chain:`."""

    links: int | None = None
    radius: float | None = None
    length: float | None = None
    mass: float | None = None
    damping: float | None = None
    color: list[float] | None = None


@dataclass
class ObjectEntry:
    """One object of models/objects.yaml, loaded with Drake's yaml_load_typed: any other key is refused.
    `grasp:` maps a gripper side (or `any`) to a grasp point in the object frame."""

    static: bool = False
    surface: float = 0.0
    mass: float = 0.0
    parts: list[PartEntry] = field(default_factory=list)
    inside: InsideEntry | None = None
    grasp: dict[str, list[float]] = field(default_factory=dict)
    chain: ChainEntry | None = None


GRASP_SIDES = ("left", "right", "any")


def _part(part: PartEntry, where: str) -> dict:
    if part.shape not in SHAPE_SIZES:
        raise SpecError(f"{where}.shape: {part.shape!r} is not one of {', '.join(SHAPE_SIZES)}")
    d = given(part)
    sizes = {"size", "radius", "length"}
    needed, extra = set(SHAPE_SIZES[part.shape]) - set(d), (sizes & set(d)) - set(SHAPE_SIZES[part.shape])
    if needed or extra or "pose" not in d:
        raise SpecError(f"{where}: a {part.shape} needs pose and {', '.join(SHAPE_SIZES[part.shape])}"
                        + (f" (has {', '.join(sorted(extra))})" if extra else ""))
    return d


def _needs(d: dict, keys: tuple[str, ...], where: str) -> dict:
    missing = [k for k in keys if k not in d]
    if missing:
        raise SpecError(f"{where}: missing field{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    return d


@lru_cache(maxsize=1)
def object_library() -> dict[str, ObjectModel]:
    where = OBJECTS_FILE.name
    data = read_yaml(OBJECTS_FILE, where)
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected a mapping of object names to objects")
    entries = load_typed(dict[str, ObjectEntry], data, where)
    library = {}
    for name, d in entries.items():
        where = f"{OBJECTS_FILE.name}: {name}"
        if not d.parts and d.chain is None:
            raise SpecError(f"{where}: needs `parts` or `chain`")
        if not d.static and d.chain is None and d.mass <= 0.0:
            raise SpecError(f"{where}.mass: a free object needs a positive mass")
        for side in d.grasp:
            if side not in GRASP_SIDES:
                raise SpecError(f"{where}.grasp: unknown side {side!r}; valid: {', '.join(GRASP_SIDES)}")
        parts = tuple(_part(p, f"{where}.parts[{k}]") for k, p in enumerate(d.parts))
        inside = None if d.inside is None else _needs(given(d.inside), ("size", "floor", "rim"), f"{where}.inside")
        chain = None if d.chain is None else _needs(given(d.chain), ("links", "radius", "length", "mass"),
                                                    f"{where}.chain")
        library[name] = ObjectModel(name, d.static, parts, d.mass, d.surface, inside, d.grasp, chain)
    return library


def get_object(name: str) -> ObjectModel:
    library = object_library()
    if name not in library:
        raise SpecError(f"unknown object {name!r}; valid: {', '.join(sorted(library))}")
    return library[name]
