"""The seven household tasks: scene layout, instructions, randomization and milestone scoring.

A task file in `models/tasks/` places objects from `models/objects.yaml` (`on:` a fixture's
surface, `on_inside:` a container's floor) with per-seed ranges, names the target and the
out-of-distribution change; every key is checked (a misspelled `rest_on:` is refused by name, it
would put the item on the floor). Scoring follows the paper: three milestones per task, achieved in
order from the simulator state; the normalized score is achieved / 3 x 100.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from controllers.robot_spec import SpecError
from controllers.strict_yaml import read_yaml

from ..sim.objects import ObjectModel, SceneObject
from ..sim.paths import MODELS_DIR
from ..sim.typed_yaml import given, load_typed
from .scene import get_object

TASKS_DIR = MODELS_DIR / "tasks"
LIFT_HEIGHT = 0.04         # m above the start height that counts as lifted
HOLD_DISTANCE = 0.08       # m from a grasp point to the hand that counts as held by it
RELEASE_DISTANCE = 0.10    # m: a hand farther than this from the object has let go
REST_SPEED = 0.05          # m/s: an object slower than this is at rest


def task_names() -> list[str]:
    return sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


@dataclass(frozen=True)
class ItemSpec:
    name: str
    object: str
    pose: dict
    on: str | None = None
    on_inside: str | None = None


@dataclass(frozen=True)
class TaskSpec:
    name: str
    title: str
    duration: float
    instructions: tuple[str, ...]
    robot_start: dict
    items: tuple[ItemSpec, ...]
    target: dict
    ood: dict = field(default_factory=dict)
    ood_items: tuple[ItemSpec, ...] = ()

    def item(self, name: str) -> ItemSpec:
        for it in self.items + self.ood_items:
            if it.name == name:
                return it
        raise KeyError(name)


Range = list[float] | float | int       # a value, or [lo, hi] drawn per seed


@dataclass
class PlaceEntry:
    """Where a task file puts the robot (`robot_start:`) or an item (`pose:`), in its parent's frame."""

    x: Range | None = None
    y: Range | None = None
    yaw: Range | None = None


@dataclass
class ItemEntry:
    """One entry of a task file's `items:` or `ood_items:`."""

    name: str | None = None
    object: str | None = None
    pose: PlaceEntry = field(default_factory=PlaceEntry)
    rests_on: str | None = None       # on that item's surface
    inside_of: str | None = None      # on that container's floor


@dataclass
class TargetEntry:
    """A task file's `target:`: the keys its scorer and expert read (each task uses some)."""

    item: str | None = None
    items: list[str] | None = None
    into: str | None = None
    onto: str | None = None
    at: list[float] | None = None
    line: str | None = None
    squat: str | None = None


@dataclass
class TaskFile:
    """The layout of a task file, loaded with Drake's yaml_load_typed: any other key is refused.
    `ood:` maps an item name (or `robot_start`) to its [dx, dy] shift."""

    name: str | None = None
    title: str | None = None
    duration: float | None = None
    instructions: list[str] | None = None
    robot_start: PlaceEntry = field(default_factory=PlaceEntry)
    items: list[ItemEntry] | None = None
    target: TargetEntry | None = None
    ood: dict[str, list[float]] = field(default_factory=dict)
    ood_items: list[ItemEntry] = field(default_factory=list)


def _item(d: ItemEntry, where: str) -> ItemSpec:
    for key in ("name", "object"):
        if getattr(d, key) is None:
            raise SpecError(f"{where}: missing field `{key}`")
    get_object(d.object)  # unknown objects are named with the valid ones
    return ItemSpec(d.name, d.object, given(d.pose), d.rests_on, d.inside_of)


@lru_cache(maxsize=None)
def load_task(name: str) -> TaskSpec:
    """Read `models/tasks/<name>.yaml`; unknown names list the valid ones, unknown keys are refused."""
    path = TASKS_DIR / f"{name}.yaml"
    if not path.exists():
        raise SpecError(f"unknown task {name!r}; valid: {', '.join(task_names())}")
    where = path.name
    data = read_yaml(path, where)
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected a mapping of task fields")
    f = load_typed(TaskFile, data, where)
    for key in ("name", "duration", "instructions", "items", "target"):
        if getattr(f, key) is None:
            raise SpecError(f"{where}: missing field `{key}`")
    items = tuple(_item(d, f"{where}: items[{k}]") for k, d in enumerate(f.items))
    ood_items = tuple(_item(d, f"{where}: ood_items[{k}]") for k, d in enumerate(f.ood_items))
    names = {it.name for it in items}
    for it in items:
        for parent in (it.on, it.on_inside):
            if parent is not None and parent not in names:
                raise SpecError(f"{where}: item {it.name!r} is placed on unknown item {parent!r}")
    shiftable = names | {it.name for it in ood_items} | {"robot_start"}
    for key, shift in f.ood.items():
        if key not in shiftable:
            raise SpecError(f"{where}: ood: unknown item {key!r}; valid: {', '.join(sorted(shiftable))}")
        if len(shift) != 2:
            raise SpecError(f"{where}: ood.{key}: expected [dx, dy], got {shift!r}")
    return TaskSpec(
        name=f.name, title=f.title if f.title is not None else name, duration=f.duration,
        instructions=tuple(f.instructions), robot_start=given(f.robot_start), items=items,
        target=given(f.target), ood=f.ood, ood_items=ood_items)


def _draw(value, rng: np.random.Generator) -> float:
    if isinstance(value, (list, tuple)):
        lo, hi = value
        return float(rng.uniform(lo, hi))
    return float(value)


@dataclass
class TaskInstance:
    """One seeded draw of a task: where everything starts and what the robot is told."""

    spec: TaskSpec
    seed: int
    ood: bool
    instruction: str
    robot_start: tuple[float, float, float]                  # x, y, yaw
    poses: dict[str, RigidTransform]                          # item -> X_WO at the start
    models: dict[str, ObjectModel]

    def surface_pose(self, name: str) -> RigidTransform:
        """X_WS: the item's frame lifted to its top surface."""
        return self.poses[name] @ RigidTransform([0, 0, self.models[name].surface])

    def scene_objects(self) -> tuple[SceneObject, ...]:
        """The station's scene of this instance: every item at its start pose, in file order."""
        return tuple(SceneObject(name, self.models[name], X_WO) for name, X_WO in self.poses.items())


def sample_instance(spec: TaskSpec, seed: int, ood: bool = False) -> TaskInstance:
    """Draw the start of one episode; the same seed gives the same scene and instruction."""
    rng = np.random.default_rng(seed)
    instruction = str(spec.instructions[int(rng.integers(len(spec.instructions)))])
    rs = spec.robot_start
    start = [_draw(rs.get(k, 0.0), rng) for k in ("x", "y", "yaw")]
    if ood and "robot_start" in spec.ood:
        start[0] += spec.ood["robot_start"][0]
        start[1] += spec.ood["robot_start"][1]
    items = spec.items + (spec.ood_items if ood else ())
    poses: dict[str, RigidTransform] = {}
    models = {it.name: get_object(it.object) for it in items}
    for it in items:   # parents come first in the file
        x, y, yaw = (_draw(it.pose.get(k, 0.0), rng) for k in ("x", "y", "yaw"))
        X_PO = RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, 0.0])
        if it.on is not None:
            X_WO = poses[it.on] @ RigidTransform([0, 0, models[it.on].surface]) @ X_PO
        elif it.on_inside is not None:
            X_WO = poses[it.on_inside] @ RigidTransform([0, 0, models[it.on_inside].inside["floor"]]) @ X_PO
        else:
            X_WO = X_PO
        if ood and it.name in spec.ood:   # what stands on a moved item moves with it
            dx, dy = spec.ood[it.name]
            X_WO = RigidTransform([dx, dy, 0.0]) @ X_WO
        poses[it.name] = X_WO
    return TaskInstance(spec, seed, ood, instruction, tuple(start), poses, models)


# ---------------------------------------------------------------- scoring

@dataclass
class SceneState:
    """What the scorer reads from the simulator at one instant (all world frame)."""

    t: float
    objects: dict[str, list[RigidTransform]]       # free item -> pose of each of its bodies
    speeds: dict[str, float]                       # free item -> max body speed, m/s
    grasp_points: dict[str, np.ndarray]            # gripper side -> grasp point
    pelvis: RigidTransform
    pelvis_drop: float                             # m below the nominal standing height


def _inside(p_W: np.ndarray, inst: TaskInstance, container: str, *, above: float = 0.02) -> bool:
    model = inst.models[container]
    X_WC = inst.poses[container]
    p_C = X_WC.inverse() @ p_W
    sx, sy = model.inside["size"]
    return bool(abs(p_C[0]) <= sx / 2 and abs(p_C[1]) <= sy / 2
                and model.inside["floor"] - 0.02 <= p_C[2] <= model.inside["rim"] + above)


def _over_surface(p_W: np.ndarray, inst: TaskInstance, fixture: str, margin: float = 0.0) -> bool:
    X_WS = inst.surface_pose(fixture)
    p = X_WS.inverse() @ p_W
    top = inst.models[fixture].parts[0]["size"]   # the first part is the top
    return bool(abs(p[0]) <= top[0] / 2 + margin and abs(p[1]) <= top[1] / 2 + margin)


def item_position(s: SceneState, item: str) -> np.ndarray:
    """The item's position (world): the mean of its bodies' origins."""
    return np.mean([X.translation() for X in s.objects[item]], axis=0)


def local_grasp_points(inst: TaskInstance, item: str) -> list[np.ndarray] | None:
    """Where a hand holds the item, in its (first body's) frame: its grasp points, else its
    origin; None for a chain (held at each body's origin)."""
    model = inst.models[item]
    if model.chain is not None:
        return None
    return [np.asarray(p, float) for p in model.grasp.values()] if model.grasp else [np.zeros(3)]


def grasp_points(inst: TaskInstance, s: SceneState, item: str) -> list[np.ndarray]:
    """Where a hand holds the item (world): `local_grasp_points`, or each body's origin (a chain)."""
    local = local_grasp_points(inst, item)
    if local is None:
        return [X.translation() for X in s.objects[item]]
    X = s.objects[item][0]
    return [X @ p for p in local]


def item_set_down(inst: TaskInstance, s: SceneState) -> bool:
    """Whether the target item is where the last milestone of a pick-and-place task wants it (on
    the destination table, in the box), let go or not; False for the other tasks."""
    target = inst.spec.target
    if inst.spec.name in ("basket_transfer", "box_transfer"):
        item, table = target["item"], target["onto"]
        surface_z = inst.surface_pose(table).translation()[2]
        lowest = min(X.translation()[2] for X in s.objects[item])
        return _over_surface(item_position(s, item), inst, table) and abs(lowest - surface_z) < 0.03
    if inst.spec.name == "toy_storage":
        return _inside(item_position(s, target["item"]), inst, target["into"])
    return False


class Scorer:
    """Three ordered milestones for one task instance, latched as they are reached."""

    def __init__(self, inst: TaskInstance):
        self.inst = inst
        self.target = inst.spec.target
        self.achieved = [False, False, False]
        self.times: list[float | None] = [None, None, None]
        self.z0: dict[str, float] | None = None
        self.first_item: str | None = None
        self._checks = getattr(self, f"_{inst.spec.name}")
        self.reach_item: str | None = self.target.get("item") or (self.target.get("items") or [None])[0]
        self.closest_grasp_m = float("inf")     # closest any hand came to the target item

    @property
    def score(self) -> float:
        return 100.0 * sum(self.achieved) / 3.0

    @property
    def done(self) -> bool:
        return all(self.achieved)

    def update(self, s: SceneState) -> None:
        if self.z0 is None:
            self.z0 = {k: float(np.mean([X.translation()[2] for X in v])) for k, v in s.objects.items()}
        if self.reach_item in s.objects:
            pts = self._grasp_points(s, self.reach_item)
            d = min(np.linalg.norm(p - g) for p in pts for g in s.grasp_points.values())
            self.closest_grasp_m = min(self.closest_grasp_m, float(d))
        k = sum(self.achieved)
        while k < 3 and self._checks(k, s):
            self.achieved[k], self.times[k] = True, s.t
            k += 1

    def holds_now(self, k: int, s: SceneState) -> bool:
        """Whether milestone `k`'s condition holds in `s` (latched or not); for the pick-and-place
        tasks, milestone 0's is that the item is held."""
        return bool(self._checks(k, s))

    def in_hand(self, s: SceneState, sides) -> bool:
        """Whether every hand of `sides` is at the target item's grasp points now, lifted or not
        (an item set down on a surface but not let go is still in hand)."""
        return all(self._hand_near(s, self.reach_item, side) for side in sides)

    # -- predicates
    def _p(self, s: SceneState, item: str) -> np.ndarray:
        return item_position(s, item)

    def _lifted(self, s: SceneState, item: str, dz: float = LIFT_HEIGHT) -> bool:
        return float(self._p(s, item)[2]) > self.z0[item] + dz

    def _grasp_points(self, s: SceneState, item: str) -> list[np.ndarray]:
        return grasp_points(self.inst, s, item)

    def _hand_near(self, s: SceneState, item: str, side: str | None = None, d: float = HOLD_DISTANCE) -> bool:
        pts = self._grasp_points(s, item)
        sides = [side] if side else list(s.grasp_points)
        return any(min(np.linalg.norm(p - s.grasp_points[h]) for p in pts) < d for h in sides)

    def _released(self, s: SceneState, item: str) -> bool:
        return not self._hand_near(s, item, d=RELEASE_DISTANCE) and s.speeds[item] < REST_SPEED

    def _held(self, s: SceneState, item: str, sides=(None,)) -> bool:
        return self._lifted(s, item) and all(self._hand_near(s, item, side) for side in sides)

    def _transfer(self, k: int, s: SceneState, sides) -> bool:
        item, table = self.target["item"], self.target["onto"]
        p = self._p(s, item)
        if k == 0:
            return self._held(s, item, sides)
        if k == 1:
            return self._held(s, item, sides) and _over_surface(p, self.inst, table, margin=0.1)
        return item_set_down(self.inst, s) and self._released(s, item)

    def _box_transfer(self, k: int, s: SceneState) -> bool:
        return self._transfer(k, s, ("left", "right"))

    def _basket_transfer(self, k: int, s: SceneState) -> bool:
        return self._transfer(k, s, ("right",))

    def _toy_storage(self, k: int, s: SceneState) -> bool:
        item, box = self.target["item"], self.target["into"]
        p = self._p(s, item)
        if k == 0:
            return self._held(s, item)
        if k == 1:
            X_WC = self.inst.poses[box]
            return self._held(s, item) and np.linalg.norm((X_WC.inverse() @ p)[:2]) < 0.35
        return item_set_down(self.inst, s) and self._released(s, item)

    def _table_tidy(self, k: int, s: SceneState) -> bool:
        items, tray = self.target["items"], self.target["into"]
        inside = [it for it in items if _inside(self._p(s, it), self.inst, tray) and self._released(s, it)]
        if k == 0:
            return any(self._held(s, it) for it in items) or bool(inside)
        return len(inside) >= k

    def _ball_tossing(self, k: int, s: SceneState) -> bool:
        item, bin_, line = self.target["item"], self.target["into"], self.target["line"]
        if k == 0:
            return self._held(s, item)
        if k == 1:
            X_WL = self.inst.poses[line]
            d = abs((X_WL.inverse() @ s.pelvis.translation())[0])   # distance across the line
            return self._held(s, item) and d < 0.45
        return _inside(self._p(s, item), self.inst, bin_)

    def _laundry_loading(self, k: int, s: SceneState) -> bool:
        item, washer = self.target["item"], self.target["into"]
        if k == 0:
            return self._lifted(s, item, 0.08) and self._hand_near(s, item)
        if k == 1:
            return self._hand_near(s, item) and self._squatted_at(s, washer)
        return self._links_inside(s, item, washer) and not self._hand_near(s, item, d=0.05)

    def _clothes_retrieval(self, k: int, s: SceneState) -> bool:
        item, basket, washer = self.target["item"], self.target["into"], self.target["squat"]
        if k == 0:
            return self._squatted_at(s, washer)
        if k == 1:
            return self._hand_near(s, item) and not any(
                _inside(X.translation(), self.inst, washer, above=0.0) for X in s.objects[item])
        return self._links_inside(s, item, basket) and self._released(s, item)

    def _links_inside(self, s: SceneState, item: str, container: str) -> bool:
        links = s.objects[item]
        return sum(_inside(X.translation(), self.inst, container) for X in links) >= (len(links) + 1) // 2

    def _squatted_at(self, s: SceneState, fixture: str) -> bool:
        X_WF = self.inst.poses[fixture]
        front = X_WF @ np.array([self.inst.models[fixture].inside.get("opening", 0.0), 0.0, 0.0])
        return s.pelvis_drop > 0.07 and np.linalg.norm((s.pelvis.translation() - front)[:2]) < 0.75

    def summary(self) -> dict:
        return {"score": self.score, "milestones": list(self.achieved),
                "milestone_times_s": list(self.times),
                "closest_grasp_m": self.closest_grasp_m if np.isfinite(self.closest_grasp_m) else None}
