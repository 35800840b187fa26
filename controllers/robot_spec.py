"""Robot spec: the per-robot facts the controller, simulator and policies share (models/<robot>.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .strict_yaml import SpecError, check_fields, read_yaml, schema_fields

COMMAND_GROUPS = ("move", "head", "waist", "manip")


@dataclass(frozen=True)
class CommandChannel:
    """One scalar of the whole-body command. `joint` for joint targets, `gripper` for openings."""

    name: str
    group: str
    min: float | None = None
    max: float | None = None
    joint: str | None = None
    gripper: str | None = None


@dataclass(frozen=True)
class Foot:
    body: str
    sole_frame: str


@dataclass(frozen=True)
class Frame:
    """A frame the URDF lacks: a massless link welded to `parent` at `xyz`, `rpy` (URDF origin)."""

    parent: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Gripper:
    """One hand's grip: the driver `joint` the grip channel commands, and what it moves."""

    joint: str
    open: float
    closed: float
    fingers: tuple[str, ...] = ()                    # links that get a contact pad
    frame: str = ""                                  # the gripper's base frame
    grasp_point: tuple[float, float, float] = (0.0, 0.0, 0.0)  # between the closed fingers, in `frame`
    effort: float | None = None                      # N m, replaces the URDF's effort limit of `joint`
    synergy: dict[str, float] = field(default_factory=dict)  # follower joint -> multiple of `joint`'s angle
    pad: tuple[float, float, float] = (0.012, 0.018, 0.035)  # finger pad box size (m), at each finger's CoM

    def joint_target(self, opening: float) -> float:
        """Joint angle for an opening in [0, 1] (0 closed, 1 open)."""
        return self.closed + opening * (self.open - self.closed)


@dataclass(frozen=True)
class Camera:
    frame: str
    width: int = 128
    height: int = 96
    fov_y_deg: float = 58.0


@dataclass(frozen=True)
class RobotSpec:
    name: str
    urdf: str
    base_body: str
    torso_body: str
    head_body: str
    camera: Camera
    feet: dict[str, Foot]
    foot_half_size: tuple[float, float]
    foot_contact_radius: float
    hands: dict[str, str]
    grippers: dict[str, Gripper]
    friction: float
    max_normal_force: float
    min_normal_force: float
    nominal_posture: dict[str, float]
    torque_limit_scale: float
    channels: tuple[CommandChannel, ...] = field(default=())
    frames: dict[str, Frame] = field(default_factory=dict)   # added to the URDF before anything else

    @property
    def command_dim(self) -> int:
        return len(self.channels)

    def group_slices(self) -> dict[str, tuple[int, int]]:
        """[start, stop) of each command group in the flat command vector."""
        out, start = {}, 0
        for group in COMMAND_GROUPS:
            n = sum(1 for c in self.channels if c.group == group)
            out[group] = (start, start + n)
            start += n
        return out

    def channel_index(self, name: str) -> int:
        for i, c in enumerate(self.channels):
            if c.name == name:
                return i
        raise KeyError(f"no command channel {name!r}; channels: {[c.name for c in self.channels]}")

    def foot_corners(self) -> list[tuple[float, float, float]]:
        """Contact points in the sole frame: the four corners of the sole rectangle."""
        hx, hy = self.foot_half_size
        return [(sx * hx, sy * hy, 0.0) for sx in (1, -1) for sy in (1, -1)]


def _require(d: dict, key: str, where: str) -> Any:
    if not isinstance(d, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(d).__name__}")
    if key not in d:
        raise SpecError(f"{where}: missing field '{key}'")
    return d[key]


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: expected a number, got {value!r}")
    return float(value)


def _triple(value: Any, where: str) -> tuple[float, float, float]:
    return tuple(_number(v, where) for v in value)  # (its length was checked by check_fields)


def _gripper(g: dict, where: str) -> Gripper:
    driver = str(_require(g, "joint", where))
    synergy = {str(k): _number(v, f"{where}.synergy.{k}") for k, v in g.get("synergy", {}).items()}
    if driver in synergy:
        raise SpecError(f"{where}.synergy: {driver!r} is the driver joint, it cannot follow itself")
    pad = _triple(g.get("pad", Gripper.pad), where + ".pad")
    if min(pad) <= 0.0:
        raise SpecError(f"{where}.pad: sizes must be > 0, got {list(pad)}")
    return Gripper(joint=driver,
                   open=_number(_require(g, "open", where), where + ".open"),
                   closed=_number(_require(g, "closed", where), where + ".closed"),
                   fingers=tuple(g.get("fingers", ())),
                   frame=str(g.get("frame", "")),
                   effort=_number(g["effort"], where + ".effort") if "effort" in g else None,
                   grasp_point=_triple(g.get("grasp_point", (0.0, 0.0, 0.0)), where + ".grasp_point"),
                   synergy=synergy, pad=pad)


def _frames(frames: dict, source: str) -> dict[str, Frame]:
    out = {}
    for name, f in frames.items():
        where = f"{source}: frames.{name}"
        out[str(name)] = Frame(parent=str(_require(f, "parent", where)),
                               xyz=_triple(f.get("xyz", (0.0, 0.0, 0.0)), where + ".xyz"),
                               rpy=_triple(f.get("rpy", (0.0, 0.0, 0.0)), where + ".rpy"))
    return out


def file_schema() -> dict:
    """The keys a robot spec file may hold, at every level: RobotSpec's fields, with `commands:`
    (per group, a list of channels) in place of `channels`."""
    top = {k: v for k, v in schema_fields(RobotSpec).items() if k != "channels"}
    channel = {k: v for k, v in schema_fields(CommandChannel).items() if k != "group"}
    return {**top, "commands": {group: list[channel] for group in COMMAND_GROUPS}}


def parse_spec(data: dict, source: str = "<spec>") -> RobotSpec:
    """Build a RobotSpec from parsed YAML; raises SpecError naming the bad field (an unknown key too)."""
    if not isinstance(data, dict):
        raise SpecError(f"{source}: the file must hold a mapping")
    check_fields(data, file_schema(), source)
    cam = _require(data, "camera", source)
    feet = _require(data, "feet", source)
    grippers = _require(data, "grippers", source)
    commands = _require(data, "commands", source)
    channels = []
    for group in COMMAND_GROUPS:
        entries = commands.get(group, []) if isinstance(commands, dict) else None
        if entries is None or not isinstance(entries, list):
            raise SpecError(f"{source}: commands.{group} must be a list")
        for k, entry in enumerate(entries):
            where = f"{source}: commands.{group}[{k}]"
            name = _require(entry, "name", where)
            lo, hi = entry.get("min"), entry.get("max")
            channels.append(CommandChannel(
                name=str(name), group=group,
                min=None if lo is None else _number(lo, where + ".min"),
                max=None if hi is None else _number(hi, where + ".max"),
                joint=entry.get("joint"), gripper=entry.get("gripper"),
            ))
    posture = _require(data, "nominal_posture", source)
    if not isinstance(posture, dict):
        raise SpecError(f"{source}: nominal_posture must map joint names to angles")
    half = _require(data, "foot_half_size", source)
    if not (isinstance(half, list) and len(half) == 2):
        raise SpecError(f"{source}: foot_half_size must be [hx, hy]")
    try:
        return RobotSpec(
            name=str(_require(data, "name", source)),
            urdf=str(_require(data, "urdf", source)),
            base_body=str(_require(data, "base_body", source)),
            torso_body=str(_require(data, "torso_body", source)),
            head_body=str(_require(data, "head_body", source)),
            camera=Camera(frame=str(_require(cam, "frame", source + ": camera")),
                          width=int(cam.get("width", 128)), height=int(cam.get("height", 96)),
                          fov_y_deg=float(cam.get("fov_y_deg", 58.0))),
            feet={side: Foot(body=str(_require(f, "body", f"{source}: feet.{side}")),
                             sole_frame=str(_require(f, "sole_frame", f"{source}: feet.{side}")))
                  for side, f in feet.items()},
            foot_half_size=(_number(half[0], source + ": foot_half_size[0]"),
                            _number(half[1], source + ": foot_half_size[1]")),
            foot_contact_radius=_number(data.get("foot_contact_radius", 0.005), source + ": foot_contact_radius"),
            hands={k: str(v) for k, v in _require(data, "hands", source).items()},
            grippers={side: _gripper(g, f"{source}: grippers.{side}") for side, g in grippers.items()},
            friction=_number(data.get("friction", 0.4), source + ": friction"),
            max_normal_force=_number(data.get("max_normal_force", 1500.0), source + ": max_normal_force"),
            min_normal_force=_number(data.get("min_normal_force", 5.0), source + ": min_normal_force"),
            nominal_posture={str(k): _number(v, f"{source}: nominal_posture.{k}") for k, v in posture.items()},
            torque_limit_scale=_number(data.get("torque_limit_scale", 1.0), source + ": torque_limit_scale"),
            channels=tuple(channels),
            frames=_frames(data.get("frames", {}), source),
        )
    except AttributeError as err:  # a field that should be a mapping was not
        raise SpecError(f"{source}: malformed entry ({err})") from err


def load_spec_file(path: str | Path) -> RobotSpec:
    return parse_spec(read_yaml(path), source=str(path))
