"""The whole-body command contract: layout, limits and sanitising of the flat command vector."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .robot_spec import RobotSpec

log = logging.getLogger(__name__)


@dataclass
class CommandLayout:
    """Names, groups and limits of the command channels, plus their mapping onto joints."""

    spec: RobotSpec
    names: list[str]
    low: np.ndarray
    high: np.ndarray
    nominal: np.ndarray

    @classmethod
    def from_spec(cls, spec: RobotSpec, joint_limits: dict[str, tuple[float, float]]) -> "CommandLayout":
        """`joint_limits` maps joint names to (min, max); joint channels default to those limits."""
        low, high, nominal = [], [], []
        for ch in spec.channels:
            if ch.joint is not None:
                if ch.joint not in joint_limits:
                    raise ValueError(f"command channel {ch.name!r} names joint {ch.joint!r}, not in the model")
                jlo, jhi = joint_limits[ch.joint]
                lo = jlo if ch.min is None else max(ch.min, jlo)
                hi = jhi if ch.max is None else min(ch.max, jhi)
                nom = spec.nominal_posture.get(ch.joint, 0.5 * (lo + hi))
            elif ch.gripper is not None:
                lo, hi = (0.0 if ch.min is None else ch.min), (1.0 if ch.max is None else ch.max)
                g = spec.grippers[ch.gripper]
                nom_joint = spec.nominal_posture.get(g.joint, g.closed)
                nom = (nom_joint - g.closed) / (g.open - g.closed)
            else:
                if ch.min is None or ch.max is None:
                    raise ValueError(f"command channel {ch.name!r} needs min and max")
                lo, hi, nom = ch.min, ch.max, 0.0
            low.append(lo)
            high.append(hi)
            nominal.append(float(np.clip(nom, lo, hi)))
        return cls(spec, [c.name for c in spec.channels], np.array(low), np.array(high), np.array(nominal))

    @classmethod
    def for_robot(cls, robot) -> "CommandLayout":
        """Layout for a controllers.model.RobotModel, joint channels limited by its URDF limits."""
        limits = {j.name: (robot.q_min[k], robot.q_max[k]) for k, j in enumerate(robot.joints)}
        return cls.from_spec(robot.spec, limits)

    @property
    def dim(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.spec.channel_index(name)

    def group(self, cmd: np.ndarray, name: str) -> np.ndarray:
        a, b = self.spec.group_slices()[name]
        return cmd[a:b]


class CommandSanitizer:
    """Rejects NaN/inf channels (holding the last valid value) and clamps out-of-range ones.

    Counts both kinds of event so a study can report them; warns once per channel and kind.
    """

    def __init__(self, layout: CommandLayout, warn: bool = True):
        self.layout, self.warn = layout, warn
        self.last_good = layout.nominal.copy()
        self.nonfinite_events = 0
        self.clamp_events = 0
        self._warned: set[tuple[str, str]] = set()

    def __call__(self, cmd: np.ndarray) -> np.ndarray:
        cmd = np.asarray(cmd, dtype=float)
        if cmd.shape != (self.layout.dim,):         # a (1, D) row or a (5, 5) block is refused, not flattened
            raise ValueError(f"command has shape {cmd.shape}, expected a flat vector of the layout's "
                             f"{self.layout.dim} channels")
        out = cmd.copy()
        bad = ~np.isfinite(out)
        if bad.any():
            self.nonfinite_events += 1
            out[bad] = self.last_good[bad]
            self._warn("non-finite", np.flatnonzero(bad))
        clamped = np.clip(out, self.layout.low, self.layout.high)
        moved = np.abs(clamped - out) > 1e-9
        if moved.any():
            self.clamp_events += 1
            self._warn("out of range", np.flatnonzero(moved))
        self.last_good = clamped
        return clamped

    def _warn(self, kind: str, idx: np.ndarray) -> None:
        if not self.warn:
            return
        for i in idx:
            key = (self.layout.names[i], kind)
            if key not in self._warned:
                self._warned.add(key)
                log.warning("command channel %s: %s value, %s", key[0], kind,
                            "held at last valid value" if kind == "non-finite" else "clamped to limits")
