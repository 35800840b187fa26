"""Primitive-geometry objects in the plant: furniture welded to the world, free bodies, chains.

An `ObjectModel` is data (its parts, mass, grasp points; `tasks.scene` loads them from
`models/objects.yaml`); `add_object` builds one in a plant before Finalize, and a `SceneObject`
is one object placed in a station's scene (`station.StationConfig.objects`). Furniture is welded
to the world; every other object is a free body held up by contact, so it can be grasped, slip,
drop and roll. A cloth-like object is a chain of capsules joined by damped universal joints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, ProximityProperties, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, RigidBody, SpatialInertia, UnitInertia, UniversalJoint

from controllers.robot_spec import SpecError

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


@dataclass(frozen=True)
class SceneObject:
    """One object of a station's scene: its name (the model instance's), its model and X_WO, its
    pose in the world at the start (furniture stays there)."""

    name: str
    model: ObjectModel
    X_WO: RigidTransform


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
