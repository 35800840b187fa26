"""Footstep planning from velocity commands: where the next foot lands, within step limits.

A footstep is a sole pose on flat ground (x, y, yaw). The planner moves the feet's implied
midpoint by the commanded heading-frame velocity over one step period and places the swing
foot half a step width to its side, then clamps the step relative to the stance foot: length,
width (feet never cross), turn (toes turn in only a little, so feet never collide).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .rotations import rot2, wrap_angle

log = logging.getLogger(__name__)




@dataclass(frozen=True)
class Footstep:
    side: str            # "left" | "right"
    x: float
    y: float
    yaw: float

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def to_local(self, other: "Footstep") -> tuple[float, float, float]:
        """`other`'s pose in this footstep's frame: (dx, dy, dyaw)."""
        d = rot2(self.yaw).T @ (other.xy - self.xy)
        return float(d[0]), float(d[1]), wrap_angle(other.yaw - self.yaw)

    def offset(self, side: str, dx: float, dy: float, dyaw: float) -> "Footstep":
        """A footstep for `side` at (dx, dy, dyaw) in this footstep's frame."""
        p = self.xy + rot2(self.yaw) @ np.array([dx, dy])
        return Footstep(side, float(p[0]), float(p[1]), wrap_angle(self.yaw + dyaw))


@dataclass
class StepLimits:
    """Relative placement of the swing foot in the stance foot's frame (left swing; mirrored for right).
    Not frozen, like GaitTiming: a robot's controller file sets it field by field (yaml_load_typed)."""

    width: float = 0.17            # nominal distance between the sole centres (m)
    min_width: float = 0.15
    max_width: float = 0.34
    max_forward: float = 0.28
    max_backward: float = 0.12
    max_turn_out: float = 0.35     # rad, swing toe turning away from the stance foot
    max_turn_in: float = 0.15      # rad, swing toe turning toward the stance foot


@dataclass
class GaitTiming:
    single_support: float = 0.6    # s
    double_support: float = 0.15   # s
    start_double_support: float = 0.6  # s, the first shift of weight onto the stance foot
    stop_double_support: float = 0.8   # s, back to the middle after the last step
    lift_height: float = 0.05      # m

    @property
    def step_period(self) -> float:
        return self.single_support + self.double_support


def other_side(side: str) -> str:
    return "right" if side == "left" else "left"


class FootstepPlanner:
    """Next footsteps from (vx, vy, yaw_rate) in the heading frame; clamps and counts clamps."""

    def __init__(self, limits: StepLimits | None = None, timing: GaitTiming | None = None):
        self.limits = limits or StepLimits()
        self.timing = timing or GaitTiming()
        self.clamped_steps = 0

    def next_step(self, stance: Footstep, velocity: np.ndarray, heading: float) -> tuple[Footstep, float]:
        """Swing-foot landing one step period of `velocity` after `heading` (the commanded
        heading now); returns (footstep, heading at landing)."""
        vx, vy, wz = (float(v) for v in velocity)
        T = self.timing.step_period
        swing = other_side(stance.side)
        sign = 1.0 if swing == "left" else -1.0
        heading_new = heading + wz * T
        # Sideways, the leading foot takes the whole lateral step and the trailing one closes
        # in to the nominal width (the feet never cross); forwards, the midpoint moves v T.
        lateral = 2.0 * vy * T if sign * vy > 0 else 0.0
        midpoint = stance.xy + rot2(stance.yaw) @ np.array([0.0, sign * 0.5 * self.limits.width])
        midpoint_new = midpoint + rot2(heading_new) @ np.array([vx * T, lateral])
        target_xy = midpoint_new + rot2(heading_new) @ np.array([0.0, sign * 0.5 * self.limits.width])
        raw = Footstep(swing, float(target_xy[0]), float(target_xy[1]), wrap_angle(heading_new))
        # A clamped (toe-in) step leaves its turn to the next (toe-out) one: the heading is the
        # integrated command, not the feet.
        return self.clamp(stance, *stance.to_local(raw)), heading_new

    def clamp(self, stance: Footstep, dx: float, dy: float, dyaw: float) -> Footstep:
        lim = self.limits
        swing = other_side(stance.side)
        sign = 1.0 if swing == "left" else -1.0
        cdx = float(np.clip(dx, -lim.max_backward, lim.max_forward))
        cdy = sign * float(np.clip(sign * dy, lim.min_width, lim.max_width))
        turn_out = sign * dyaw        # left swing turning left (+yaw) turns its toe out
        cdyaw = sign * float(np.clip(turn_out, -lim.max_turn_in, lim.max_turn_out))
        if (abs(cdx - dx) > 1e-9 or abs(cdy - dy) > 1e-9 or abs(cdyaw - dyaw) > 1e-9):
            self.clamped_steps += 1
            log.debug("footstep clamped: (%.3f, %.3f, %.3f) -> (%.3f, %.3f, %.3f)", dx, dy, dyaw, cdx, cdy, cdyaw)
        return stance.offset(swing, cdx, cdy, cdyaw)

    def stop_step(self, stance: Footstep, heading: float) -> Footstep:
        """Swing foot beside the feet's midpoint at the final heading (a second stop step aligns
        the other foot if the first could not make both parallel)."""
        swing = other_side(stance.side)
        sign = 1.0 if swing == "left" else -1.0
        midpoint = stance.xy + rot2(stance.yaw) @ np.array([0.0, sign * 0.5 * self.limits.width])
        target = midpoint + rot2(heading) @ np.array([0.0, sign * 0.5 * self.limits.width])
        raw = Footstep(swing, float(target[0]), float(target[1]), wrap_angle(heading))
        return self.clamp(stance, *stance.to_local(raw))

    def side_by_side(self, a: Footstep, b: Footstep, tol_xy: float = 0.01, tol_yaw: float = 0.02) -> bool:
        dx, dy, dyaw = a.to_local(b)
        return abs(dx) < tol_xy and abs(abs(dy) - self.limits.width) < tol_xy and abs(dyaw) < tol_yaw
