"""Whole-body coordination of a rollout, measured from its 20 Hz recording alone.

"Coherent whole-body action" (the paper's claim for HAF-VLA) is made measurable here. From a
recording (joint positions, base velocity, the pelvis pose, the commands; what `collect`
stores and `eval --record` keeps) and for every reach (a gripper closing):

* `arm_lead_s`: how long before the base stopped the reaching arm started its final motion
  (positive: the arm already moves while the base still walks, as a person reaches while
  arriving; negative: the arm waits for the stop);
* `base_drift_m`: how far the pelvis travelled (horizontally) during the reach;
* `waist_pitch_change_rad`, `waist_yaw_change_rad`: the waist's share of the reach;
* `com_margin_min_m`: the least distance of the centre of mass's ground projection inside the
  support polygon (the hull of the soles on the ground) during the reach; negative: outside;
* where the items' grasp points are known: `hand_miss_m`, how far the closing gripper's grasp
  point was from the nearest item grasp point when it closed, split into `command_miss_m` (where
  the command put it: the commanded waist and arm joints on the measured pelvis) and
  `tracking_m` (commanded against measured): a policy that asks for the wrong place, against a
  controller that does not get the hand where it was asked.

Over the whole episode, per command group (move, head, waist, manip): command jerk RMS and the
share of its power above `HIGH_FREQUENCY_HZ`; and the peak normalised cross-correlation between
the base's speed and the arms' command speed, with its lag (positive: the arms follow the base).

The signal functions are pure numpy / scipy (tested on synthetic trajectories whose answers are
known); `coordination_metrics` reads a recording with the robot's spec and Pinocchio model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pinocchio as pin
from scipy.signal import welch
from scipy.spatial import ConvexHull

from controllers.model import RobotModel
from controllers.rotations import R_from_quat_xyzw, in_heading_frame

from ..agents.vla_policy import command_jerk
from ..sim.sources import COMMAND_PERIOD
from .open_loop import gripper_switches

BASE_STOPPED = 0.05          # m/s: below this (smoothed) planar speed the base stands
ARM_MOVING = 0.1             # rad/s: above this (smoothed) joint-command speed an arm moves
SMOOTHING_S = 0.25           # moving-average window of both speeds
SOLE_ON_GROUND = 0.01        # m: a sole this close to the floor supports the robot
HIGH_FREQUENCY_HZ = 2.0      # the commanded motions of a task live below it
MAX_LAG_S = 3.0              # cross-correlation searched within +- this lag
REACH_MEANS = ("arm_lead_s", "base_drift_m", "waist_pitch_change_rad", "com_margin_min_m",   # over an episode's reaches
               "hand_miss_m", "command_miss_m", "tracking_m")
# The per-episode figures an evaluation's task summary averages.
HEADLINE = REACH_MEANS + ("base_arm_xcorr",)


# -- signals (pure) ------------------------------------------------------------------------

def smoothed(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of a (T,) signal; edges use the samples there are."""
    x = np.asarray(x, float)
    if window <= 1 or len(x) == 0:
        return x.copy()
    kernel = np.ones(window)
    return np.convolve(x, kernel, "same") / np.convolve(np.ones_like(x), kernel, "same")


def speed(x: np.ndarray, dt: float) -> np.ndarray:
    """Norm of the time derivative of a (T, D) trajectory, (T,), by central differences."""
    x = np.asarray(x, float).reshape(len(x), -1)
    if len(x) < 2:
        return np.zeros(len(x))
    return np.linalg.norm(np.gradient(x, dt, axis=0), axis=1)


def last_rise_before(moving: np.ndarray, k: int) -> int | None:
    """Start of the last run of True in moving[:k + 1] (None if none): the onset of the motion
    that was going on last before sample k."""
    idx = np.flatnonzero(moving[:k + 1])
    if len(idx) == 0:
        return None
    end = idx[-1]
    start = end
    while start > 0 and moving[start - 1]:
        start -= 1
    return int(start)


def last_stop_before(moving: np.ndarray, k: int) -> int:
    """First sample of the stillness that holds at sample k (k itself if moving there; 0 if
    never moving before)."""
    idx = np.flatnonzero(moving[:k + 1])
    return int(idx[-1] + 1) if len(idx) else 0


def support_margin(p_xy: np.ndarray, corners_xy: np.ndarray) -> float:
    """Signed distance of p inside the convex hull of the corners (m; negative outside)."""
    pts = np.asarray(corners_xy, float)
    hull = ConvexHull(pts)
    n, c = hull.equations[:, :2], hull.equations[:, 2]    # n . z + c <= 0 inside, |n| = 1
    return float(np.min(-(n @ np.asarray(p_xy, float) + c)))


def high_frequency_share(x: np.ndarray, fs: float, f_cut: float = HIGH_FREQUENCY_HZ) -> float | None:
    """Share of the power of a (T, D) signal (channels detrended, Welch) above f_cut; None for a
    signal too short or without power."""
    x = np.asarray(x, float).reshape(len(x), -1)
    if len(x) < 16:
        return None
    f, p = welch(x, fs=fs, axis=0, nperseg=min(256, len(x)), detrend="linear")
    total = float(p.sum())
    if total <= 1e-20:
        return None
    return float(p[f > f_cut].sum() / total)


def cross_correlation_peak(a: np.ndarray, b: np.ndarray, dt: float,
                           max_lag_s: float = MAX_LAG_S) -> tuple[float | None, float | None]:
    """Peak normalised cross-correlation of two (T,) signals and its lag in seconds (positive:
    b follows a); (None, None) where either is constant."""
    a, b = np.asarray(a, float) - np.mean(a), np.asarray(b, float) - np.mean(b)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return None, None
    full = np.correlate(b, a, "full") / (na * nb)         # index len(a) - 1 is zero lag
    lags = np.arange(-len(a) + 1, len(b))
    keep = np.abs(lags) <= int(round(max_lag_s / dt))
    i = int(np.argmax(full[keep]))
    return float(full[keep][i]), float(lags[keep][i] * dt)


def reach_compensation(first_reaches: Sequence[dict | None]) -> dict | None:
    """How far the commanded hand follows where the stance left the item, over the first closing
    reach of each episode: the least-squares slope of `command_H_m` on `item_H_m`, forward and
    left (1: the reach makes up for every stance error, as the expert's; 0: it goes to the same
    place whatever the item's), with the spread of the item positions it was fitted on. None
    with fewer than 3 reaches."""
    pairs = [(r["item_H_m"], r["command_H_m"]) for r in first_reaches if r and r.get("item_H_m") is not None]
    if len(pairs) < 3:
        return None
    item, command = (np.asarray(a, float)[:, :2] for a in zip(*pairs))
    d_item, d_command = item - item.mean(axis=0), command - command.mean(axis=0)
    var = (d_item ** 2).sum(axis=0)
    slope = [float((d_item[:, k] @ d_command[:, k]) / var[k]) if var[k] > 1e-12 else None for k in range(2)]
    return {"forward": slope[0], "left": slope[1], "item_sd_m": [float(v) for v in item.std(axis=0)],
            "reaches": len(pairs)}


def reach_gaze(first_reaches: Sequence[dict | None]) -> dict | None:
    """Whether the first closing reach of each episode goes where the item is or where the head
    looks: the slope of the head pan at the close on the item's left offset (the expert's gaze:
    1.2 rad/m on Toy Storage, r = 1.00), and the joint least-squares fit of the commanded hand's
    left offset on the item's left offset and the head pan (`command_left_on`: m/m and m/rad; a
    reach that reads the pan has the second, one that sees the item the first). None with fewer
    than 4 reaches recording a pan."""
    rows = [(r["item_H_m"][1], r["head_pan_rad"], r["command_H_m"][1]) for r in first_reaches
            if r and r.get("item_H_m") is not None and r.get("head_pan_rad") is not None]
    if len(rows) < 4:
        return None
    item, pan, command = np.asarray(rows, float).T
    d_item = item - item.mean()
    pan_slope = float(d_item @ (pan - pan.mean()) / (d_item @ d_item)) if d_item @ d_item > 1e-12 else None
    coef, *_ = np.linalg.lstsq(np.column_stack([item, pan, np.ones_like(item)]), command, rcond=None)
    return {"head_pan_on_item_left": pan_slope,
            "command_left_on": {"item_left": float(coef[0]), "head_pan": float(coef[1])},
            "reaches": len(rows)}


def pose_columns(pose_names: list[str], body: str) -> list[int]:
    """The recording's columns of `body`'s pose: x, y, z, qw, qx, qy, qz."""
    return [pose_names.index(f"{body}.{c}") for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]


# -- a recording ---------------------------------------------------------------------------

class CoordinationMeter:
    """Args:
        robot: the controller's Pinocchio model (its spec names channels, feet and grippers).
        state_names, action_names, pose_names: the recording's column names (the dataset's
            feature names).
        grasp_points: item -> its grasp points in its (first body's) frame, for the items whose
            poses the recording holds; without them a reach has no miss figures.
    """

    def __init__(self, robot: RobotModel, state_names: list[str], action_names: list[str], pose_names: list[str],
                 grasp_points: Mapping[str, Sequence[np.ndarray]] | None = None):
        self.robot, spec = robot, robot.spec
        self.data = robot.model.createData()
        self.dt = COMMAND_PERIOD
        self.joint_cols = [(state_names.index(j.name), j.idx_q) for j in robot.joints if j.name in state_names]
        self.i_base_v = [state_names.index(n) for n in ("base_vx", "base_vy")]
        self.i_pelvis = pose_columns(pose_names, "pelvis")
        if [c.name for c in spec.channels] != list(action_names):
            raise ValueError(f"the recording's actions {list(action_names)} are not robot {spec.name!r}'s channels")
        self.groups = {g: list(range(a, b)) for g, (a, b) in spec.group_slices().items()}
        grippers = {i for i, c in enumerate(spec.channels) if c.gripper}
        self.joint_groups = {g: [i for i in idx if i not in grippers and spec.channels[i].joint]
                             for g, idx in self.groups.items()}
        self.joint_groups["move"] = [spec.channel_index(n) for n in ("vx", "vy", "yaw_rate")]
        self.commanded_q = [(i, robot.joints[robot.joint_index[spec.channels[i].joint]].idx_q)
                            for i in self.joint_groups["waist"] + self.joint_groups["manip"]]
        self.gripper = [(robot.model.getFrameId(g.frame), np.asarray(g.grasp_point, float))   # by hand index
                        for g in (spec.grippers[side] for side in spec.hands)]
        self.items = [(pose_columns(pose_names, item), np.asarray(points, float).reshape(-1, 3))
                      for item, points in (grasp_points or {}).items() if f"{item}.x" in pose_names]
        self.arm_of = {}                                  # hand index -> that arm's joint channels
        for k, side in enumerate(spec.hands):                # the hand index of `gripper_switches`
            chain = self.robot.model.frames[self.robot.model.getFrameId(spec.grippers[side].frame)].parentJoint
            support = set(self.robot.model.supports[chain])
            self.arm_of[k] = [i for i in self.joint_groups["manip"]
                              if self.robot.model.getJointId(spec.channels[i].joint) in support]
        self.i_yaw, self.i_pitch = spec.channel_index("yaw"), spec.channel_index("pitch")
        pan_joint = spec.channels[spec.channel_index("pan")].joint
        self.i_head_pan = state_names.index(pan_joint) if pan_joint in state_names else None
        self.soles = [robot.frame[f.sole_frame] for f in spec.feet.values()]
        hx, hy = spec.foot_half_size
        self.sole_corners = np.array([[hx, hy, 0.0], [hx, -hy, 0.0], [-hx, -hy, 0.0], [-hx, hy, 0.0]])

    def configuration(self, state: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Pinocchio q from one recorded state row and pose row."""
        q = self.robot.q_nominal.copy()
        x, y, z, qw, qx, qy, qz = pose[self.i_pelvis]
        q[:7] = [x, y, z, qx, qy, qz, qw]
        for col, iq in self.joint_cols:
            q[iq] = state[col]
        return q

    def com_and_support(self, state: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CoM ground projection (2,) and the ground-touching sole corners (k, 2) at one frame."""
        q = self.configuration(state, pose)
        model, data = self.robot.model, self.data
        com = pin.centerOfMass(model, data, q)
        pin.updateFramePlacements(model, data)
        corners = []
        for f in self.soles:
            X = data.oMf[f]
            pts = X.translation + self.sole_corners @ X.rotation.T
            if X.translation[2] < SOLE_ON_GROUND:
                corners.append(pts[:, :2])
        return com[:2].copy(), (np.vstack(corners) if corners else np.zeros((0, 2)))

    def gripper_point(self, q: np.ndarray, hand: int) -> np.ndarray:
        """World position of gripper `hand`'s grasp point in configuration q."""
        frame, point = self.gripper[hand]
        pin.framesForwardKinematics(self.robot.model, self.data, q)
        return self.data.oMf[frame].act(point)

    def item_grasp_points(self, pose: np.ndarray) -> np.ndarray:
        """(k, 3) world grasp points of every known item at one pose row."""
        out = [np.zeros((0, 3))]
        for cols, points in self.items:
            x, y, z, qw, qx, qy, qz = pose[cols]
            R = pin.Quaternion(qw, qx, qy, qz).normalized().toRotationMatrix()
            out.append(np.array([x, y, z]) + points @ R.T)
        return np.vstack(out)

    def reach_misses(self, state: np.ndarray, action: np.ndarray, pose: np.ndarray, hand: int) -> dict:
        """hand_miss_m, command_miss_m and tracking_m of gripper `hand` closing at one frame, and
        (forward, left, up) in the pelvis heading frame from the pelvis of the item grasp point
        nearest the command (`item_H_m`, where the stance left the item) and of the commanded
        grasp point (`command_H_m`); no miss figures without item grasp points."""
        targets = self.item_grasp_points(pose)
        q = self.configuration(state, pose)
        measured = self.gripper_point(q, hand)
        for i, iq in self.commanded_q:
            q[iq] = action[i]
        commanded = self.gripper_point(q, hand)
        tracking = float(np.linalg.norm(commanded - measured))
        if not len(targets):
            return {"hand_miss_m": None, "command_miss_m": None, "tracking_m": tracking,
                    "item_H_m": None, "command_H_m": None}
        to_command = np.linalg.norm(targets - commanded, axis=1)
        nearest = int(np.argmin(to_command))
        item_H, command_H = in_heading_frame([targets[nearest], commanded], R_from_quat_xyzw(*q[3:7]), q[:3])
        return {"hand_miss_m": float(np.min(np.linalg.norm(targets - measured, axis=1))),
                "command_miss_m": float(to_command[nearest]),
                "tracking_m": tracking,
                "item_H_m": item_H.tolist(), "command_H_m": command_H.tolist()}

    def __call__(self, state: np.ndarray, action: np.ndarray, poses: np.ndarray) -> dict:
        """Metrics of one recording: (T, S) states, (T, A) commands, (T, P) privileged poses."""
        state, action, poses = (np.asarray(a, float) for a in (state, action, poses))
        dt, win = self.dt, max(1, int(round(SMOOTHING_S / COMMAND_PERIOD)))
        base_speed = smoothed(np.linalg.norm(state[:, self.i_base_v], axis=1), win)
        base_moving = base_speed > BASE_STOPPED
        reaches = []
        for t_close, hand, closing in gripper_switches(action, self.robot.spec):
            if not closing:
                continue
            arm_speed = smoothed(speed(action[:, self.arm_of[hand]], dt), win)
            onset = last_rise_before(arm_speed > ARM_MOVING, t_close)
            if onset is None:
                continue
            stop = last_stop_before(base_moving, t_close)
            window = range(onset, t_close + 1)
            margins = []
            for k in window:
                com, corners = self.com_and_support(state[k], poses[k])
                margins.append(support_margin(com, corners) if len(corners) >= 3 else -np.inf)
            p = poses[:, self.i_pelvis[:2]]
            reaches.append({
                "t_close_s": t_close * dt, "hand": hand,
                "arm_lead_s": (stop - onset) * dt,
                "base_drift_m": float(np.linalg.norm(p[t_close] - p[onset])),
                "waist_pitch_change_rad": float(np.ptp(action[window.start:window.stop, self.i_pitch])),
                "waist_yaw_change_rad": float(np.ptp(action[window.start:window.stop, self.i_yaw])),
                "com_margin_min_m": float(np.min(margins)),
                "head_pan_rad": None if self.i_head_pan is None else float(state[t_close, self.i_head_pan]),
                **self.reach_misses(state[t_close], action[t_close], poses[t_close], hand),
            })
        arm_speed_all = smoothed(speed(action[:, self.joint_groups["manip"]], dt), win)
        rho, lag = cross_correlation_peak(base_speed, arm_speed_all, dt)
        groups = {g: idx for g, idx in self.joint_groups.items() if idx}
        out = {"reaches": reaches,
               "base_arm_xcorr": rho, "base_arm_xcorr_lag_s": lag,
               "jerk_rms": {g: command_jerk(action, idx, dt)["jerk_rms"] for g, idx in groups.items()},
               "high_frequency_share": {g: high_frequency_share(action[:, idx], 1.0 / dt) for g, idx in groups.items()}}
        for key in REACH_MEANS:
            vals = [r[key] for r in reaches if r[key] is not None and np.isfinite(r[key])]
            out[key] = float(np.mean(vals)) if vals else None
        return out
