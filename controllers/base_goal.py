"""Goal space for the base: a policy's move group as where the walk ends, not how fast it goes.

A policy may learn its base motion as the offset of the stance it walks to (forward, left and
yaw, in the heading frame of the pelvis now) in place of the velocity commands vx, vy and
yaw_rate; the walk flag and pelvis height stay as they are. Velocity commands ask the model to
time the end of the approach to the tick, and a model that hedges (half the creeping speed at
the end) stops short; an offset is the same number for every tick of the approach and shrinks
to zero at the stance, which is what the head camera sees.

`goal_labels` relabels a demonstration (exact: each walk's goal is where the expert's walk flag
dropped, its heading where the robot stood after it). `BaseGoalTracker` goes back for the
controller: it latches the offset as a world goal and walks there with a proportional law like
the scripted expert's (turn to it, walk, square up and creep), ending the walk within
`STOP_TOLERANCE_M` of it. The command contract to the controller is unchanged.
"""

from __future__ import annotations

import numpy as np

from .rotations import rot2, wrap_angle, yaw_of_quat_wxyz

GOAL_NAMES = ("goal_x", "goal_y", "goal_yaw")      # in place of vx, vy, yaw_rate
VELOCITY_NAMES = ("vx", "vy", "yaw_rate")

FILTER_GAIN, FILTER_KEEP = 0.15, 0.85   # the stance position is a low-passed pelvis position ...
FILTER_LEAD_S = 0.28                    # ... whose lag is made up by its low-passed velocity (the expert's)
SETTLE_FRAMES = 32          # frames after a walk's end whose pelvis heading is the goal's (1.6 s)
STOP_TOLERANCE_M = 0.01     # the walk ends this near the goal ...
STOP_TOLERANCE_RAD = 0.03   # ... and this near its heading
WALK_GRACE_S = 2.0           # a walk the policy's flag no longer asks for ends this much later
MIN_STEP_SPEED = 0.04       # m/s: slower planar commands fall under the gait's walking threshold
TURN_FIRST_BEYOND_M = 0.3   # a farther goal is turned to before walking (within FACE_GOAL_WITHIN)
FACE_GOAL_WITHIN = 1.75     # rad


class PelvisFilter:
    """The stance position the expert judges walks by: the pelvis position low-passed at
    FILTER_GAIN per command tick, led by its low-passed world velocity times FILTER_LEAD_S (the
    pelvis sways with every step)."""

    def __init__(self):
        self.xy = self.vxy = None

    def update(self, xy: np.ndarray, yaw: float, v_heading: np.ndarray) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        v_W = np.array([c * v_heading[0] - s * v_heading[1], s * v_heading[0] + c * v_heading[1]])
        if self.xy is None:
            self.xy, self.vxy = np.asarray(xy, float).copy(), v_W
        self.xy = FILTER_KEEP * self.xy + FILTER_GAIN * np.asarray(xy, float)
        self.vxy = FILTER_KEEP * self.vxy + FILTER_GAIN * v_W
        return self.position

    @property
    def position(self) -> np.ndarray:
        return self.xy + FILTER_LEAD_S * self.vxy


def goal_names(names) -> list[str]:
    """Channel `names` with the velocity channels' names replaced by the goal offsets'."""
    return [GOAL_NAMES[VELOCITY_NAMES.index(n)] if n in VELOCITY_NAMES else n for n in names]


def goal_labels(action: np.ndarray, xy: np.ndarray, yaw: np.ndarray, v_heading: np.ndarray,
                vel: list[int], walk: int) -> np.ndarray:
    """The actions (T, A) with the velocity channels `vel` (vx, vy, yaw_rate) replaced by each
    frame's goal offset (forward, left, yaw) from the filtered pelvis (`PelvisFilter` over the
    pelvis positions `xy` (T, 2), yaws (T,) and heading-frame velocities (T, 2)): during a walk
    (the flag at index `walk` on), the position where it drops and the heading SETTLE_FRAMES
    later (or before the next walk); outside walks, zero."""
    out = np.array(action, dtype=np.float32, copy=True)
    f = PelvisFilter()
    p = np.stack([f.update(xy[t], float(yaw[t]), v_heading[t]) for t in range(len(out))]) if len(out) else xy
    on = out[:, walk] >= 0.5
    out[:, vel] = 0.0
    t = 0
    while t < len(out):
        if not on[t]:
            t += 1
            continue
        end = t + int(np.argmax(~on[t:])) if (~on[t:]).any() else len(out)     # first frame after the walk
        drop = min(end, len(out) - 1)
        nxt = end + int(np.argmax(on[end:])) if on[end:].any() else len(out)
        settle = min(end + SETTLE_FRAMES, nxt, len(out)) - 1      # never before the drop
        for k in range(t, end):
            out[k, vel[0]], out[k, vel[1]] = rot2(float(yaw[k])).T @ (p[drop] - p[k])
            out[k, vel[2]] = wrap_angle(float(yaw[settle]) - float(yaw[k]))
        t = end
    return out


class BaseGoalTracker:
    """Turns goal-space move rows back into velocity commands, tick by tick.

    The first walking row, and each chunk's first while a walk goes on, latches the goal in the
    world; the tracker then walks there on the filtered pelvis and the heading it commands (the
    integral of its yaw rates, where the gait puts the feet), as the scripted expert does, and
    holds still once there until a new chunk asks for a stance beyond the tolerance or the
    policy's walk flag drops (`command`)."""

    def __init__(self, period: float):
        self.period = period
        self.reset()

    def reset(self) -> None:
        self.filter = PelvisFilter()
        self.yaw = 0.0                            # the measured pelvis yaw (`observe`)
        self.goal: np.ndarray | None = None       # world x, y, yaw
        self.heading = 0.0
        self.phase = "stand"                      # turn -> walk -> final -> reached | stand
        self.flag_down = 0                        # ticks the policy's walk flag has been down

    def observe(self, xy: np.ndarray, yaw: float, v_heading: np.ndarray) -> None:
        """Every tick, before `command`: the measured pelvis."""
        self.filter.update(xy, yaw, v_heading)
        self.yaw = float(yaw)

    def command(self, offset: np.ndarray, walk: float, new_chunk: bool) -> tuple[float, float, float, float]:
        """(vx, vy, yaw_rate, walk) for a row whose goal offset is `offset` (forward, left, yaw)
        and walk flag `walk`; `new_chunk`: the row opens a chunk (fresh perception).

        The policy's walk flag starts walks (and, in a new chunk, moves their goal); a walk ends
        at its goal, or once the flag has stayed down for WALK_GRACE_S: the demonstrations drop it
        when the expert arrives, which a policy that walks another way times wrongly."""
        if not np.all(np.isfinite(offset)):
            self.reset_walk()
            return 0.0, 0.0, 0.0, 0.0
        walking = self.phase in ("turn", "walk", "final")
        if walk < 0.5:
            self.flag_down += 1
            if not walking or self.flag_down * self.period > WALK_GRACE_S + 1e-9:
                self.reset_walk()
                return 0.0, 0.0, 0.0, 0.0
            return self._step()
        self.flag_down = 0
        if self.goal is None or (new_chunk and (walking or self._beyond(offset))):
            self._latch(np.asarray(offset, float))
        return self._step()

    def reset_walk(self) -> None:
        self.goal, self.phase, self.flag_down = None, "stand", 0

    def _beyond(self, offset: np.ndarray) -> bool:
        return bool(np.hypot(offset[0], offset[1]) >= STOP_TOLERANCE_M or abs(offset[2]) >= STOP_TOLERANCE_RAD)

    def _latch(self, offset: np.ndarray) -> None:
        p = self.filter.position
        self.goal = np.array([*(p + rot2(self.yaw) @ offset[:2]), self.yaw + offset[2]])
        new_walk = self.phase in ("stand", "reached")
        if new_walk:                               # from the pelvis heading, as the expert
            self.heading = self.yaw
        d = self.goal[:2] - p
        bearing = np.arctan2(d[1], d[0])
        far = np.linalg.norm(d) > TURN_FIRST_BEYOND_M and abs(wrap_angle(bearing - self.heading)) < FACE_GOAL_WITHIN
        if new_walk:
            self.phase = "turn" if far else "final"
        elif self.phase == "final" and far:       # a goal moved farther: walk at the expert's pace again
            self.phase = "walk"

    def _step(self) -> tuple[float, float, float, float]:
        d = self.goal[:2] - self.filter.position
        ex, ey = rot2(self.heading).T @ d
        bearing_error = wrap_angle(float(np.arctan2(d[1], d[0])) - self.heading)
        v = np.zeros(2)
        wz = 0.0
        if self.phase == "turn":
            if abs(bearing_error) > 0.02:
                wz = float(np.clip(1.5 * bearing_error, -0.3, 0.3))
            else:
                self.phase = "walk"
        if self.phase == "walk":
            if ex < 0.06:
                self.phase = "final"
            else:
                v = np.array([np.clip(0.8 * ex, 0.06, 0.3), np.clip(0.8 * ey, -0.05, 0.05)])
                wz = float(np.clip(0.5 * bearing_error, -0.1, 0.1))
        if self.phase == "final":
            e_yaw = wrap_angle(float(self.goal[2]) - self.heading)
            if np.linalg.norm(d) < STOP_TOLERANCE_M and abs(e_yaw) < STOP_TOLERANCE_RAD:
                self.phase = "reached"
            else:
                v = np.clip(0.8 * np.array([ex, ey]), [-0.1, -0.08], [0.1, 0.08])
                if np.linalg.norm(d) >= STOP_TOLERANCE_M and np.linalg.norm(v) < MIN_STEP_SPEED:
                    v *= MIN_STEP_SPEED / max(float(np.linalg.norm(v)), 1e-6)   # below it the gait stands
                wz = float(np.clip(1.5 * e_yaw, -0.3, 0.3))
        if self.phase == "reached":
            return 0.0, 0.0, 0.0, 0.0
        self.heading += wz * self.period
        return float(v[0]), float(v[1]), wz, 1.0


def lift_to_walking_speed(velocity: np.ndarray, walk: float, speed: float) -> np.ndarray:
    """A velocity-space move command (vx, vy, yaw_rate) with the walk flag on whose largest
    entry is under `speed` scaled up to it (direction kept); others unchanged. The expert never
    walks slower than 0.029 (m/s or rad/s) and the gait stands below its 0.02 threshold, so a
    learned walk that decelerates under it would end early."""
    v = np.asarray(velocity, float)
    largest = float(np.abs(v).max())
    if walk < 0.5 or not 0.0 < largest < speed:
        return v.copy()
    return v * (speed / largest)


POSES_KEY = "observation.privileged.object_poses"
STATE_KEY = "observation.state"


class GoalSpace:
    """The goal-space relabelling of a dataset's actions (`goal_labels`), read from the names of
    its action channels, state and recorded poses.

    Args:
        action_names: the recorded command channels (vx, vy, yaw_rate, walk among them).
        state_names: the proprioception's names (base_vx, base_vy among them).
        pose_names: the recorded poses' names (pelvis.x, pelvis.y, pelvis.qw ... pelvis.qz).
    """

    features = (POSES_KEY, STATE_KEY)

    def __init__(self, action_names, state_names, pose_names):
        def where(names, wanted, what):
            missing = [n for n in wanted if n not in names]
            if missing:
                raise ValueError(f"goal space needs {what} {missing}; the data has {list(names)}")
            return [list(names).index(n) for n in wanted]

        self.vel = where(action_names, VELOCITY_NAMES, "action channels")
        self.walk = where(action_names, ["walk"], "action channel")[0]
        self.i_v = where(state_names, ["base_vx", "base_vy"], "state entries")
        self.i_pose = where(pose_names, ["pelvis.x", "pelvis.y", "pelvis.qw", "pelvis.qx", "pelvis.qy", "pelvis.qz"],
                            "recorded poses")
        self.names = goal_names(action_names)

    def to_goal(self, action: np.ndarray, features: dict) -> np.ndarray:
        poses, state = features[POSES_KEY], features[STATE_KEY]
        x, y, qw, qx, qy, qz = (poses[:, i].astype(float) for i in self.i_pose)
        return goal_labels(action, np.column_stack([x, y]), yaw_of_quat_wxyz(qw, qx, qy, qz), state[:, self.i_v],
                           self.vel, self.walk)
