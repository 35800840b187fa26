"""Task scenes: primitive-geometry objects from `models/objects.yaml` added to the plant.

Furniture is welded to the world; every other object is a free body held up by contact, so it
can be grasped, slip, drop and roll. A cloth-like object is a chain of capsules joined by
damped universal joints. Every key of the file is checked: a misspelled one is refused by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, ProximityProperties, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, RigidBody, SpatialInertia, UnitInertia, UniversalJoint

from controllers.robot_spec import SpecError
from controllers.strict_yaml import read_yaml

from ..sim.paths import MODELS_DIR
from ..sim.typed_yaml import given, load_typed

OBJECTS_FILE = MODELS_DIR / "objects.yaml"
OBJECT_STIFFNESS = 5.0e4       # N/m, point contact
OBJECT_DISSIPATION = 0.05      # s
OBJECT_FRICTION = 1.0
FURNITURE_FRICTION = 0.6


@dataclass(frozen=True)
class ObjectModel:
    name: str
    static: bool
    parts: tuple[dict, ...]
    mass: float = 0.0
    surface: float = 0.0
    inside: dict | None = None
    grasp: dict = field(default_factory=dict)
    chain: dict | None = None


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


def pose_to_transform(pose) -> RigidTransform:
    pose = list(pose) + [0.0] * (6 - len(pose))
    return RigidTransform(RollPitchYaw(pose[3:6]), pose[:3])


def _shape(part: dict):
    kind = part["shape"]
    if kind == "box":
        return Box(*part["size"])
    if kind == "sphere":
        return Sphere(part["radius"])
    if kind == "cylinder":
        return Cylinder(part["radius"], part["length"])
    if kind == "capsule":
        return Capsule(part["radius"], part["length"])
    raise SpecError(f"unknown part shape {kind!r}; valid: box, sphere, cylinder, capsule")


def _proximity(friction: float) -> ProximityProperties:
    props = ProximityProperties()
    props.AddProperty("material", "coulomb_friction", CoulombFriction(friction, friction))
    props.AddProperty("material", "point_contact_stiffness", OBJECT_STIFFNESS)
    props.AddProperty("material", "hunt_crossley_dissipation", OBJECT_DISSIPATION)
    return props


def _register(plant: MultibodyPlant, body: RigidBody, X_BP: RigidTransform, part: dict, name: str,
              friction: float) -> None:
    shape = _shape(part)
    color = np.array(part.get("color", [0.7, 0.7, 0.7, 1.0]), float)
    plant.RegisterVisualGeometry(body, X_BP, shape, f"{name}_visual", color)
    if part.get("collision", True):
        plant.RegisterCollisionGeometry(body, X_BP, shape, f"{name}_collision", _proximity(friction))


def _unit_inertia(part: dict) -> UnitInertia:
    kind = part["shape"]
    if kind == "box":
        return UnitInertia.SolidBox(*part["size"])
    if kind == "sphere":
        return UnitInertia.SolidSphere(part["radius"])
    if kind in ("cylinder", "capsule"):
        length = part["length"] + (2 * part["radius"] if kind == "capsule" else 0)
        return UnitInertia.SolidCylinder(part["radius"], length, [0, 0, 1])
    raise SpecError(f"unknown part shape {kind!r}")


def _volume(part: dict) -> float:
    kind = part["shape"]
    if kind == "box":
        return float(np.prod(part["size"]))
    if kind == "sphere":
        return 4.0 / 3.0 * np.pi * part["radius"] ** 3
    return np.pi * part["radius"] ** 2 * (part["length"] + (4.0 / 3.0 * part["radius"] if kind == "capsule" else 0))


def _rigid_inertia(model: ObjectModel) -> SpatialInertia:
    """Parts share the mass by volume; the body frame is the object frame (bottom centre)."""
    parts = [p for p in model.parts if p.get("collision", True)]
    volumes = np.array([_volume(p) for p in parts])
    total = SpatialInertia.Zero()
    for part, vol in zip(parts, volumes):
        m = model.mass * vol / volumes.sum()
        X = pose_to_transform(part["pose"])
        G = _unit_inertia(part).ReExpress(X.rotation())
        total += SpatialInertia(m, [0, 0, 0], G).Shift(-X.translation())
    return total


@dataclass
class PlacedObject:
    """One object of a scene: its model, its body (or bodies, for a chain) and its start pose."""

    name: str
    model: ObjectModel
    X_WO: RigidTransform
    bodies: list = field(default_factory=list)


def add_object(plant: MultibodyPlant, name: str, model: ObjectModel, X_WO: RigidTransform) -> PlacedObject:
    """Add one object before Finalize; static objects are welded, others get a free body."""
    placed = PlacedObject(name, model, X_WO)
    if model.static:
        for k, part in enumerate(model.parts):
            _register(plant, plant.world_body(), X_WO @ pose_to_transform(part["pose"]), part, f"{name}_{k}",
                      FURNITURE_FRICTION)
        return placed
    instance = plant.AddModelInstance(name)
    if model.chain is not None:
        placed.bodies = _add_chain(plant, instance, name, model.chain)
        return placed
    body = plant.AddRigidBody(name, instance, _rigid_inertia(model))
    for k, part in enumerate(model.parts):
        _register(plant, body, pose_to_transform(part["pose"]), part, f"{name}_{k}", OBJECT_FRICTION)
    placed.bodies = [body]
    return placed


def _add_chain(plant: MultibodyPlant, instance, name: str, chain: dict) -> list:
    r, length, n = float(chain["radius"]), float(chain["length"]), int(chain["links"])
    pitch = length + 2 * r          # link spacing: capsules touch end to end
    part = {"shape": "capsule", "radius": r, "length": length, "color": chain.get("color", [0.5, 0.5, 0.9, 1])}
    X_along = RigidTransform(RollPitchYaw(0, np.pi / 2, 0), [0, 0, 0])  # capsule axis along the link's x
    inertia = SpatialInertia(float(chain["mass"]), [0, 0, 0],
                             UnitInertia.SolidCylinder(r, pitch, [1, 0, 0]))
    # Universal joints bend the chain about the link's y and z (no twist, and, unlike an RPY ball
    # joint, no singular configuration): the joint frame's x and y are the link's y and z.
    R_LJ = RotationMatrix(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    bodies = []
    for k in range(n):
        body = plant.AddRigidBody(f"{name}_{k}", instance, inertia)
        _register(plant, body, X_along, part, f"{name}_{k}", OBJECT_FRICTION)
        if bodies:
            # Joint frames at the touching ends: +pitch/2 on the parent, -pitch/2 on the child.
            F = plant.AddFrame(FixedOffsetFrame(f"{name}_{k}_F", bodies[-1].body_frame(),
                                                RigidTransform(R_LJ, [pitch / 2, 0, 0])))
            X_BM = RigidTransform(R_LJ, [-pitch / 2, 0, 0])
            M = plant.AddFrame(FixedOffsetFrame(f"{name}_{k}_M", body.body_frame(), X_BM))
            plant.AddJoint(UniversalJoint(f"{name}_joint_{k}", F, M, damping=float(chain.get("damping", 0.002))))
        bodies.append(body)
    return bodies


def chain_pitch(chain: dict) -> float:
    return float(chain["length"]) + 2 * float(chain["radius"])


def set_start_pose(plant: MultibodyPlant, context, placed: PlacedObject) -> None:
    """Put a free object at its start pose, at rest (a chain lies straight along its x)."""
    if not placed.bodies:
        return
    first = placed.bodies[0]
    if placed.model.chain is not None:
        chain = placed.model.chain
        n, pitch, r = len(placed.bodies), chain_pitch(chain), float(chain["radius"])
        X = placed.X_WO @ RigidTransform([-(n - 1) / 2 * pitch, 0, r])
    else:
        X = placed.X_WO
    plant.SetFreeBodyPose(context, first, X)
