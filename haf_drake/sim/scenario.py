"""Scenarios: YAML files under models/scenarios/ describing a scripted simulation study.

A scenario names the robot, the duration, a command script (per-channel steps, ramps and
sinusoids on top of the nominal command) and external pushes on a body. Talos's live in
models/scenarios/, another robot's in models/scenarios/<robot>/ under the same names.

    name: stand_push
    robot: talos
    duration: 10.0
    commands:
      - {channel: head.pan, kind: step, t: 1.0, value: 0.4}
      - {channel: move.pelvis_height, kind: ramp, t: 2.0, until: 4.0, value: -0.10}
      - {channel: waist.yaw, kind: sine, t: 5.0, until: 9.0, amplitude: 0.3, frequency: 0.2}
    pushes:
      - {t: 2.0, duration: 0.2, force: [50, 0, 0]}          # N, world frame, on the pelvis
    controller: {qp_solver: daqp, weights: {com_w: 500}}     # optional: ControllerConfig fields
    plant: {time_step: 0.001}                                # optional: PlantConfig fields

Every key is checked: a misspelled one (`untill`) is refused, naming the file, where and the key.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.command import CommandLayout
from controllers.controller import ControllerConfig
from controllers.qp_solvers import QP_SOLVERS
from controllers.robot_spec import COMMAND_GROUPS, SpecError
from controllers.strict_yaml import read_yaml

from .paths import SCENARIOS_DIR
from .plant import PlantConfig
from .robots import DEFAULT_ROBOT, ROBOTS, check_robot, controller_config
from .sources import Push
from .typed_yaml import load_typed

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
    segments: tuple[Segment, ...] = ()
    pushes: tuple[Push, ...] = ()
    random: RandomCommands | None = None
    plant: PlantConfig = field(default_factory=PlantConfig)               # `plant:` (time step, contact)
    controller: ControllerConfig | None = None   # `controller:` over the robot's settings; None: the robot's
    description: str = ""
    source: str = field(default="", compare=False)

    @property
    def time_step(self) -> float:
        return self.plant.time_step

    @property
    def controller_settings(self) -> ControllerConfig:
        """The controller settings it runs with: its own, or else its robot's (`controller_config`)."""
        return self.controller or controller_config(self.robot)

    @property
    def qp_solver(self) -> str:
        """Which QP solver runs the whole-body QP (`controller: {qp_solver: NAME}`)."""
        return self.controller_settings.qp_solver


@dataclass
class SegmentEntry:
    """One entry of a scenario file's `commands:` (None: not given)."""

    channel: str | None = None
    kind: str | None = None
    t: float | None = None
    value: float | None = None
    until: float | None = None
    amplitude: float = 0.0
    frequency: float = 0.0


@dataclass
class PushEntry:
    """One entry of a scenario file's `pushes:`."""

    t: float | None = None
    duration: float | None = None
    force: list[float] | None = None
    body: str | None = None


@dataclass
class RandomEntry:
    """A scenario file's `random:` block (RandomCommands once checked)."""

    start: float = 1.0
    hold: list[float] = field(default_factory=lambda: [2.0, 5.0])
    walk_probability: float = 0.7
    groups: list[str] = field(default_factory=lambda: list(COMMAND_GROUPS))
    range_scale: float = 1.0


@dataclass
class ScenarioFile:
    """The layout of a scenario file, loaded with Drake's yaml_load_typed: any other key is refused.
    `plant:` and `controller:` set PlantConfig and ControllerConfig fields (`controller.weights`:
    QpWeights), like manipulation's Scenario embeds its plant config."""

    name: str | None = None
    robot: str = "talos"
    duration: float = 5.0
    settle_s: float = 1.0
    commands: list[SegmentEntry] | None = None
    pushes: list[PushEntry] | None = None
    random: RandomEntry | None = None
    plant: PlantConfig = field(default_factory=PlantConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    description: str = ""


def _finite(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise SpecError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _num(entry, key: str, where: str, *, low: float | None = None, above: bool = False,
         high: float | None = None) -> float:
    """entry.key (None: missing) as a finite float, >= low (> low with `above`) and <= high where given."""
    value = getattr(entry, key)
    if value is None:
        raise SpecError(f"{where}: missing field '{key}'")
    value = _finite(value, f"{where}.{key}")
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


def _segment(entry: SegmentEntry, where: str) -> Segment:
    if entry.kind not in SEGMENT_KINDS:
        raise SpecError(f"{where}.kind: {entry.kind!r} is not one of {SEGMENT_KINDS}")
    if entry.channel is None or "." not in entry.channel:
        raise SpecError(f"{where}.channel: expected '<group>.<name>', got {entry.channel!r}")
    value = 0.0 if entry.kind == "sine" and entry.value is None else _num(entry, "value", where)
    fields = dict(channel=entry.channel, kind=entry.kind, t=_num(entry, "t", where), value=value,
                  until=None if entry.until is None else _num(entry, "until", where),
                  amplitude=_num(entry, "amplitude", where), frequency=_num(entry, "frequency", where))
    with _at(where):
        return Segment(**fields)


def _push(entry: PushEntry, where: str) -> Push:
    if entry.force is None or len(entry.force) != 3:
        raise SpecError(f"{where}.force: expected [fx, fy, fz] in newtons, got {entry.force!r}")
    fields = dict(t=_num(entry, "t", where), duration=_num(entry, "duration", where),
                  force=tuple(_finite(f, f"{where}.force") for f in entry.force), body=entry.body)
    with _at(where):
        return Push(**fields)


def _random(r: RandomEntry, where: str) -> RandomCommands:
    if not (len(r.hold) == 2 and 0 < _finite(r.hold[0], f"{where}.hold") <= _finite(r.hold[1], f"{where}.hold")):
        raise SpecError(f"{where}.hold: expected [min_s, max_s] with 0 < min <= max, got {r.hold!r}")
    if not set(r.groups) <= set(COMMAND_GROUPS):
        raise SpecError(f"{where}.groups: expected a list of move/head/waist/manip, got {r.groups!r}")
    return RandomCommands(start=_num(r, "start", where, low=0.0), hold=(r.hold[0], r.hold[1]),
                          walk_probability=_num(r, "walk_probability", where, low=0.0, high=1.0),
                          groups=tuple(r.groups), range_scale=_num(r, "range_scale", where, low=0.0))


def parse_scenario(data: dict, source: str) -> Scenario:
    """A Scenario from a scenario file's parsed YAML; a SpecError names the bad field (an unknown
    key at any depth too) and `source`."""
    if not isinstance(data, dict):
        raise SpecError(f"{source}: a scenario file must hold a mapping")
    f = load_typed(ScenarioFile, data, source)
    if f.name is None:
        raise SpecError(f"{source}: missing field 'name'")
    segments = tuple(_segment(e, f"{source}: commands[{k}]") for k, e in enumerate(f.commands or []))
    pushes = tuple(_push(e, f"{source}: pushes[{k}]") for k, e in enumerate(f.pushes or []))
    random = None if f.random is None else _random(f.random, f"{source}: random")
    _num(f.plant, "time_step", f"{source}: plant", low=0.0, above=True)
    if f.robot not in ROBOTS:
        raise SpecError(f"{source}: robot: unknown robot {f.robot!r}; valid robots: {', '.join(sorted(ROBOTS))}")
    # The file's `controller:` section over its robot's settings (models/controllers/<robot>.yaml).
    controller = controller_config(f.robot, data.get("controller") or {}, f"{source}: controller")
    if controller.qp_solver not in QP_SOLVERS:
        raise SpecError(f"{source}: controller.qp_solver: {controller.qp_solver!r} is not one of "
                        f"{', '.join(QP_SOLVERS)}")
    return Scenario(
        random=random, name=f.name, robot=f.robot,
        duration=_num(f, "duration", source, low=0.0, above=True),
        settle_s=_num(f, "settle_s", source, low=0.0),
        segments=segments, pushes=pushes, plant=f.plant, controller=controller, description=f.description,
        source=source,
    )


def scenarios_dir(robot: str | None = None) -> Path:
    """Where a robot's scenarios live: models/scenarios/ for the default robot (Talos),
    models/scenarios/<robot>/ for another (its own commands, pushes scaled to its mass)."""
    if robot is None or robot == DEFAULT_ROBOT:
        return SCENARIOS_DIR
    return SCENARIOS_DIR / check_robot(robot)


def available_scenarios(robot: str | None = None) -> list[str]:
    """The scenario names written for `robot` (default: the default robot)."""
    return sorted(p.stem for p in scenarios_dir(robot).glob("*.yaml"))


def load_scenario(name_or_path: str, robot: str | None = None) -> Scenario:
    """Load by name (the robot's scenarios folder, see `scenarios_dir`) or by path; unknown names
    list the valid ones for that robot."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = scenarios_dir(robot) / f"{name_or_path}.yaml"
        if not path.exists():
            who = f" for robot {robot}" if robot and robot != DEFAULT_ROBOT else ""
            raise ValueError(f"unknown scenario {name_or_path!r}{who}; valid scenarios: "
                             f"{', '.join(available_scenarios(robot))}")
    return parse_scenario(read_yaml(path), str(path))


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
