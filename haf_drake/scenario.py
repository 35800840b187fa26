"""Scenarios: YAML files under models/scenarios/ describing a scripted simulation study.

A scenario names the robot, the duration, a command script (per-channel steps, ramps and
sinusoids on top of the nominal command) and external pushes on a body.

    name: stand_push
    robot: talos
    duration: 10.0
    commands:
      - {channel: head.pan, kind: step, t: 1.0, value: 0.4}
      - {channel: move.pelvis_height, kind: ramp, t: 2.0, until: 4.0, value: -0.10}
      - {channel: waist.yaw, kind: sine, t: 5.0, until: 9.0, amplitude: 0.3, frequency: 0.2}
    pushes:
      - {t: 2.0, duration: 0.2, force: [50, 0, 0]}          # N, world frame, on the pelvis
    controller: {qp_solver: daqp}                            # optional; default osqp
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from controllers.command import CommandLayout
from controllers.qp_solvers import QP_SOLVERS
from controllers.robot_spec import SpecError

from .paths import SCENARIOS_DIR
from .robots import ROBOTS

SEGMENT_KINDS = ("step", "ramp", "sine")


@dataclass(frozen=True)
class Segment:
    channel: str            # "<group>.<name>"
    kind: str
    t: float
    value: float = 0.0      # step / ramp: the new value; sine: ignored
    until: float | None = None
    amplitude: float = 0.0
    frequency: float = 0.0

    def __post_init__(self):
        if self.t < 0:
            raise SpecError(f"t: {self.t:g} is before the start (needs t >= 0)")
        if self.kind in ("ramp", "sine") and self.until is None:
            raise SpecError(f"a {self.kind} needs 'until'")
        if self.kind in ("ramp", "sine") and self.until <= self.t:
            raise SpecError(f"until: {self.until:g} does not lie after the {self.kind}'s start t={self.t:g}")


@dataclass(frozen=True)
class Push:
    t: float
    duration: float
    force: tuple[float, float, float]
    body: str | None = None  # default: the robot's base body

    def __post_init__(self):
        if self.t < 0:
            raise SpecError(f"t: {self.t:g} is before the start (needs t >= 0)")
        if not self.duration > 0:
            raise SpecError(f"duration: {self.duration:g} s needs to be > 0")


@dataclass(frozen=True)
class RandomCommands:
    """Seeded random piecewise-constant commands of whole groups within the channels' limits."""

    start: float = 1.0
    hold: tuple[float, float] = (2.0, 5.0)     # seconds a random value is held
    walk_probability: float = 0.7
    groups: tuple[str, ...] = ("move", "head", "waist", "manip")
    range_scale: float = 1.0                   # fraction of each channel's range around nominal


@dataclass(frozen=True)
class Scenario:
    name: str
    robot: str = "talos"
    duration: float = 5.0
    settle_s: float = 1.0    # tracking is scored from this long after each step or ramp
    time_step: float = 0.002
    segments: tuple[Segment, ...] = ()
    pushes: tuple[Push, ...] = ()
    random: RandomCommands | None = None
    qp_solver: str = "osqp"  # `controller: {qp_solver: NAME}`: which QP solver runs the whole-body QP
    description: str = ""
    source: str = field(default="", compare=False)


def _finite(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise SpecError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _num(entry: dict, key: str, where: str, default=None, *, low: float | None = None,
         above: bool = False, high: float | None = None) -> float:
    """entry[key] as a finite float, >= low (> low with `above`) and <= high where given."""
    if key not in entry:
        if default is None:
            raise SpecError(f"{where}: missing field '{key}'")
        return default
    value = _finite(entry[key], f"{where}.{key}")
    if low is not None and (value <= low if above else value < low):
        raise SpecError(f"{where}.{key}: {value:g} needs to be {'>' if above else '>='} {low:g}")
    if high is not None and value > high:
        raise SpecError(f"{where}.{key}: {value:g} needs to be <= {high:g}")
    return value


@contextmanager
def _at(where: str):
    """Name `where` in the SpecError of a segment or push that refuses its fields."""
    try:
        yield
    except SpecError as err:
        raise SpecError(f"{where}: {err}") from None


def parse_scenario(data: dict, source: str) -> Scenario:
    if not isinstance(data, dict):
        raise SpecError(f"{source}: a scenario file must hold a mapping")
    known = {"name", "robot", "duration", "settle_s", "time_step", "commands", "pushes", "random", "controller",
             "description"}
    unknown = set(data) - known
    if unknown:
        raise SpecError(f"{source}: unknown field(s) {sorted(unknown)}; valid fields: {sorted(known)}")
    if "name" not in data:
        raise SpecError(f"{source}: missing field 'name'")
    segments = []
    commands = data.get("commands", []) or []
    if not isinstance(commands, list):
        raise SpecError(f"{source}: commands must be a list")
    for k, entry in enumerate(commands):
        where = f"{source}: commands[{k}]"
        if not isinstance(entry, dict):
            raise SpecError(f"{where}: expected a mapping")
        kind = entry.get("kind")
        if kind not in SEGMENT_KINDS:
            raise SpecError(f"{where}.kind: {kind!r} is not one of {SEGMENT_KINDS}")
        channel = entry.get("channel")
        if not isinstance(channel, str) or "." not in channel:
            raise SpecError(f"{where}.channel: expected '<group>.<name>', got {channel!r}")
        until = None if "until" not in entry else _num(entry, "until", where)
        fields = dict(channel=channel, kind=kind, t=_num(entry, "t", where), until=until,
                      value=_num(entry, "value", where, 0.0 if kind == "sine" else None),
                      amplitude=_num(entry, "amplitude", where, 0.0),
                      frequency=_num(entry, "frequency", where, 0.0))
        with _at(where):
            segments.append(Segment(**fields))
    pushes = []
    for k, entry in enumerate(data.get("pushes", []) or []):
        where = f"{source}: pushes[{k}]"
        if not isinstance(entry, dict):
            raise SpecError(f"{where}: expected a mapping")
        force = entry.get("force")
        if not (isinstance(force, list) and len(force) == 3):
            raise SpecError(f"{where}.force: expected [fx, fy, fz] in newtons, got {force!r}")
        fields = dict(t=_num(entry, "t", where), duration=_num(entry, "duration", where),
                      force=tuple(_finite(f, f"{where}.force") for f in force), body=entry.get("body"))
        with _at(where):
            pushes.append(Push(**fields))
    random = None
    if data.get("random") is not None:
        r = data["random"]
        where = f"{source}: random"
        if not isinstance(r, dict):
            raise SpecError(f"{where}: expected a mapping")
        unknown = set(r) - {"start", "hold", "walk_probability", "groups", "range_scale"}
        if unknown:
            raise SpecError(f"{where}: unknown field(s) {sorted(unknown)}")
        hold = r.get("hold", [2.0, 5.0])
        if not (isinstance(hold, list) and len(hold) == 2
                and 0 < _finite(hold[0], f"{where}.hold") <= _finite(hold[1], f"{where}.hold")):
            raise SpecError(f"{where}.hold: expected [min_s, max_s] with 0 < min <= max, got {hold!r}")
        groups = r.get("groups", ["move", "head", "waist", "manip"])
        if not isinstance(groups, list) or not set(groups) <= {"move", "head", "waist", "manip"}:
            raise SpecError(f"{where}.groups: expected a list of move/head/waist/manip, got {groups!r}")
        random = RandomCommands(start=_num(r, "start", where, 1.0, low=0.0), hold=(float(hold[0]), float(hold[1])),
                                walk_probability=_num(r, "walk_probability", where, 0.7, low=0.0, high=1.0),
                                groups=tuple(groups), range_scale=_num(r, "range_scale", where, 1.0, low=0.0))
    qp_solver = "osqp"
    if data.get("controller") is not None:
        c = data["controller"]
        where = f"{source}: controller"
        if not isinstance(c, dict):
            raise SpecError(f"{where}: expected a mapping")
        unknown = set(c) - {"qp_solver"}
        if unknown:
            raise SpecError(f"{where}: unknown field(s) {sorted(unknown)}")
        qp_solver = str(c.get("qp_solver", "osqp"))
        if qp_solver not in QP_SOLVERS:
            raise SpecError(f"{where}.qp_solver: {qp_solver!r} is not one of {', '.join(QP_SOLVERS)}")
    robot = data.get("robot", "talos")
    if not isinstance(robot, str) or robot not in ROBOTS:
        raise SpecError(f"{source}: robot: unknown robot {robot!r}; valid robots: {', '.join(sorted(ROBOTS))}")
    return Scenario(
        random=random, qp_solver=qp_solver, name=str(data["name"]), robot=robot,
        duration=_num(data, "duration", source, 5.0, low=0.0, above=True),
        settle_s=_num(data, "settle_s", source, 1.0, low=0.0),
        time_step=_num(data, "time_step", source, 0.002, low=0.0, above=True),
        segments=tuple(segments), pushes=tuple(pushes), description=str(data.get("description", "")),
        source=source,
    )


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str) -> Scenario:
    """Load by name (models/scenarios/NAME.yaml) or by path; unknown names list the valid ones."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = SCENARIOS_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise ValueError(f"unknown scenario {name_or_path!r}; valid scenarios: {', '.join(available_scenarios())}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SpecError(f"{path}: not valid YAML ({err})") from err
    return parse_scenario(data, str(path))


def random_segments(spec: RandomCommands, layout: CommandLayout, duration: float, seed: int) -> list[Segment]:
    """Step segments: each group holds uniform random values (within limits) for random times."""
    segments = []
    slices = layout.spec.group_slices()
    for group in spec.groups:
        # One stream per group, so a group's sequence depends on the seed alone (not on the
        # duration or on which other groups are randomised).
        rng = np.random.default_rng([seed, ("move", "head", "waist", "manip").index(group)])
        a, b = slices[group]
        t = spec.start
        while t < duration:
            values = {}
            for i in range(a, b):
                lo, hi, nom = layout.low[i], layout.high[i], layout.nominal[i]
                lo, hi = nom + spec.range_scale * (lo - nom), nom + spec.range_scale * (hi - nom)
                values[i] = rng.uniform(lo, hi)
            if group == "move":
                walk = rng.uniform() < spec.walk_probability
                values[layout.index("walk")] = 1.0 if walk else 0.0
                if not walk:
                    for name in ("vx", "vy", "yaw_rate"):
                        values[layout.index(name)] = 0.0
            for i, value in values.items():
                ch = layout.spec.channels[i]
                segments.append(Segment(channel=f"{ch.group}.{ch.name}", kind="step", t=float(t), value=float(value)))
            t += rng.uniform(*spec.hold)
    return segments


class CommandScript:
    """The scripted command as a function of time: nominal values with the segments applied
    (a scenario's `random` block adds seeded random steps)."""

    def __init__(self, scenario: Scenario, layout: CommandLayout, seed: int = 0):
        self.layout = layout
        index = {f"{c.group}.{c.name}": i for i, c in enumerate(layout.spec.channels)}
        self.segments = []
        extra = random_segments(scenario.random, layout, scenario.duration, seed) if scenario.random else []
        for seg in sorted([*scenario.segments, *extra], key=lambda s: s.t):
            if seg.channel not in index:
                raise SpecError(f"{scenario.source}: unknown command channel {seg.channel!r}; "
                                f"valid channels: {', '.join(index)}")
            self.segments.append((index[seg.channel], seg))

    def __call__(self, t: float) -> np.ndarray:
        cmd = self.layout.nominal.copy()
        for i, seg in self.segments:
            if t < seg.t:
                continue
            if seg.kind == "step":
                cmd[i] = seg.value
            elif seg.kind == "ramp":
                s = min(1.0, (t - seg.t) / max(seg.until - seg.t, 1e-9))
                cmd[i] = cmd[i] + s * (seg.value - cmd[i]) if s < 1.0 else seg.value
            elif seg.kind == "sine" and t < seg.until:
                cmd[i] = cmd[i] + seg.amplitude * np.sin(2 * np.pi * seg.frequency * (t - seg.t))
        return cmd

    def settled(self, t: np.ndarray, settle_s: float) -> np.ndarray:
        """Per channel, whether each time is at least settle_s after the last step or ramp end."""
        ok = np.ones((len(t), self.layout.dim), bool)
        for i, seg in self.segments:
            if seg.kind == "step":
                ok[:, i] &= ~((t >= seg.t) & (t < seg.t + settle_s))
            elif seg.kind == "ramp":
                ok[:, i] &= ~((t >= seg.t) & (t < seg.until + settle_s))
            elif seg.kind == "sine":
                ok[:, i] &= ~((t >= seg.until) & (t < seg.until + settle_s))
        ok[t < settle_s] = False
        return ok
