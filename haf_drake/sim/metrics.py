"""Scores of a closed-loop run from its logs: tracking, contact slip, locomotion, solver timing."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from controllers.command import CommandSanitizer
from controllers.controller import WholeBodyController
from controllers.rotations import yaw_of

from .scenario import CommandScript
from .station import Station
from .wbc_system import WholeBodyControllerSystem

STANCE_FORCE_N = 50.0      # a sole carrying more than this is in stance


def qp_stats(wbc: WholeBodyControllerSystem, controller: WholeBodyController) -> dict:
    ticks = np.array([t[1:5] for t in wbc.tick_log]) if wbc.tick_log else np.zeros((0, 4))
    out = {"ticks": int(len(ticks)), "failures": int(controller.qp.failures),
           "relaxed_joint_limit_solves": int(controller.qp.relaxed_solves)}
    if len(ticks):
        out.update(median_us=float(np.median(ticks[:, 0])), p99_us=float(np.percentile(ticks[:, 0], 99)),
                   model_median_us=float(np.median(ticks[:, 1])), assembly_median_us=float(np.median(ticks[:, 2])),
                   solve_median_us=float(np.median(ticks[:, 3])))
    return out


def logged_trajectories(station: Station, context) -> dict:
    """Logged time, Pinocchio (q, v), commands, sole positions and pelvis height, on one clock,
    from the station's loggers in the root `context` of a run."""
    slog = station.state_log.FindLog(context)
    clog = station.command_log.FindLog(context)
    t = slog.sample_times()
    X = slog.data().T
    C = clog.data().T
    n = min(len(t), len(C))
    t, X, C = t[:n], X[:n], C[:n]
    robot, smap = station.handles.robot, station.handles.state_map
    Q, V, soles, yaws, pelvis = [], [], [], [], []
    for x in X:
        q, v = smap.drake_to_pin(x)
        pin.framesForwardKinematics(robot.model, robot.data, q)
        poses = [robot.frame_pose(f.sole_frame) for f in robot.spec.feet.values()]
        soles.append([X.translation.copy() for X in poses])
        yaws.append([yaw_of(X.rotation) for X in poses])
        pelvis.append(robot.frame_pose(robot.spec.base_body).translation[2])
        Q.append(q)
        V.append(v)
    return {"t": t, "q": np.array(Q), "v": np.array(V), "command": C, "soles": np.array(soles),
            "sole_yaw": np.array(yaws), "pelvis_z": np.array(pelvis), "contact": station.contact_log.arrays()}


def tracking_metrics(station: Station, traj: dict, script: CommandScript | None, settle_s: float) -> dict:
    """RMS tracking error per command group over settled samples, and the feet's slip."""
    robot, layout, controller = station.handles.robot, station.layout, station.controller
    t, Q = traj["t"], traj["q"]
    sanitize = CommandSanitizer(layout, warn=False)         # what the controller was asked to track
    C = np.stack([sanitize(c) for c in traj["command"]])
    settled = script.settled(t, settle_s) if script is not None else np.broadcast_to(t[:, None] >= settle_s, C.shape)
    groups = {"head": [], "waist": [], "arms": [], "grippers": []}
    for i, ch in enumerate(layout.spec.channels):
        if ch.joint is not None:
            key = "arms" if ch.group == "manip" else ch.group
            if key in groups:
                groups[key].append((i, robot.joints[robot.joint_index[ch.joint]].idx_q, None))
        elif ch.gripper is not None:
            g = layout.spec.grippers[ch.gripper]
            groups["grippers"].append((i, robot.joints[robot.joint_index[g.joint]].idx_q, g))
    out = {}
    for key, items in groups.items():
        errs = []
        for i, iq, g in items:
            target = C[:, i] if g is None else g.joint_target(C[:, i])
            e = (Q[:, iq] - target)[settled[:, i]]
            errs.append(e)
        allerr = np.concatenate(errs) if errs else np.zeros(0)
        out[key] = float(np.sqrt(np.mean(allerr**2))) if len(allerr) else None
    ih = layout.index("pelvis_height")
    z_ref = controller.pelvis_z_nominal + C[:, ih]
    e = (traj["pelvis_z"] - z_ref)[settled[:, ih]]
    out["pelvis_height"] = float(np.sqrt(np.mean(e**2))) if len(e) else None
    return out


def foot_slip(traj: dict) -> float:
    """Largest horizontal drift of a sole while it is in stance (measured contact force), from
    where it was when that stance began."""
    soles, fz = traj["soles"], traj["contact"]["force"][:, :, 2]
    n = min(len(soles), len(fz))
    worst = 0.0
    for k in range(soles.shape[1]):
        start = None
        for i in range(n):
            if fz[i, k] > STANCE_FORCE_N:
                if start is None:
                    start = i + 2        # let the landing settle for two log samples
                elif i >= start:
                    worst = max(worst, float(np.linalg.norm(soles[i, k, :2] - soles[start, k, :2])))
            else:
                start = None
    return worst


def _window_rate(t: np.ndarray, x: np.ndarray, window: float) -> np.ndarray:
    """Centred finite difference over `window` seconds (the mean rate over a gait cycle)."""
    half = window / 2
    lo = np.searchsorted(t, t - half)
    hi = np.minimum(np.searchsorted(t, t + half), len(t) - 1)
    dt = np.maximum(t[hi] - t[lo], 1e-9)
    return (x[hi] - x[lo]) / dt[:, None] if x.ndim > 1 else (x[hi] - x[lo]) / dt


def locomotion_metrics(station: Station, traj: dict, script: CommandScript | None, settle_s: float) -> dict:
    """Distance, gait-cycle-averaged velocity and yaw-rate tracking, steps, MPC timing."""
    layout, planner = station.layout, station.controller.planner
    t, Q, C = traj["t"], traj["q"], traj["command"]
    yaw = np.unwrap([np.arctan2(2 * (q[6] * q[5] + q[3] * q[4]), 1 - 2 * (q[4] ** 2 + q[5] ** 2)) for q in Q])
    period = planner.cfg.timing.step_period
    v_world = _window_rate(t, Q[:, :2], 2 * period)             # one full gait cycle (two steps)
    c, s = np.cos(yaw), np.sin(yaw)
    v_head = np.stack([c * v_world[:, 0] + s * v_world[:, 1], -s * v_world[:, 0] + c * v_world[:, 1]], axis=1)
    w_meas = _window_rate(t, yaw, 2 * period)
    ix, iy, iw, iwalk = (layout.index(n) for n in ("vx", "vy", "yaw_rate", "walk"))
    settled = script.settled(t, settle_s) if script is not None else np.ones(C.shape, bool)
    inside = (t > t[0] + period) & (t < t[-1] - period)
    walking = (C[:, iwalk] >= 0.5) & settled[:, ix] & settled[:, iy] & settled[:, iw] & inside
    out = {"distance_m": float(np.linalg.norm(Q[-1, :2] - Q[0, :2])), "steps": int(planner.steps_taken),
           "adjusted_steps": int(planner.adjusted_steps),
           "final_yaw_deg": float(np.degrees(yaw[-1] - yaw[0])), "clamped_steps": int(planner.footsteps.clamped_steps)}
    if walking.any():
        ev = v_head[walking] - C[walking][:, [ix, iy]]
        out["velocity_tracking_rms"] = float(np.sqrt(np.mean(np.sum(ev**2, axis=1))))
        out["yaw_tracking_rms"] = float(np.sqrt(np.mean((w_meas[walking] - C[walking, iw]) ** 2)))
    else:
        out["velocity_tracking_rms"] = out["yaw_tracking_rms"] = None
    ms = np.array(planner.mpc.solve_ms)
    out["mpc"] = {"solves": int(len(ms)), "failures": int(planner.mpc.failures),
                  "median_ms": float(np.median(ms)) if len(ms) else None,
                  "p99_ms": float(np.percentile(ms, 99)) if len(ms) else None}
    # Standing still after the last stop: how far the pelvis and the feet moved since then.
    if planner.mode == "stand":
        still = t >= planner.stand_since + 0.5
        if still.any():
            first = int(np.argmax(still))
            out["stood_still_s"] = float(t[-1] - planner.stand_since)
            out["final_stand_drift_m"] = float(np.max(np.linalg.norm(Q[still, :2] - Q[first, :2], axis=1)))
            soles = traj["soles"]
            moved = np.linalg.norm(soles[still][:, :, :2] - soles[first][:, :2], axis=-1)
            out["final_feet_moved_m"] = float(np.max(moved))
    return out


