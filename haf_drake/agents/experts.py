"""Scripted teleoperation experts: privileged state in, the 20 Hz whole-body command out.

Each task's script is a generator of ticks built from the primitives a teleoperator uses: walk to
a stance, look at the target, squat and bend, move a hand along a line (arm joints from IK),
open or close a gripper, toss. Optional DART-style noise perturbs the executed command while the
dataset keeps the expert's clean command, so demonstrations show the corrections.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from pydrake.math import RigidTransform

from controllers.arm_ik import ArmIK, front_grasp_rotation
from controllers.base_goal import FACE_GOAL_WITHIN, MIN_STEP_SPEED, PelvisFilter
from controllers.command import CommandLayout
from controllers.rotations import wrap_angle, yaw_of

from ..sim.sources import COMMAND_PERIOD
from ..tasks.observation import base_yaw
from ..tasks.rollout import Observation, TaskPolicy
from ..tasks.specs import TaskInstance, item_set_down

REACH_FORWARD = 0.42        # m from the pelvis to a grasp point, along the heading
HAND_LATERAL = 0.17         # m to the side for a one-hand grasp
APPROACH = 0.08             # m of straight approach along the fingers before a grasp
BLOCKED_LAG = 0.06          # m a hand may trail its path before the expert stops pushing
LIFT = 0.10                 # m
PAN_WALKING = 0.8           # rad: the head turned further aside than this while walking upsets the gait
HEAD_TAU = 0.25             # s: the head's low-pass towards its gaze (a teleoperator's head moves smoothly)
HEAD_RATE = 1.2             # rad/s: and its rate limit
HEAD_MARGIN = 0.03          # rad kept from the head's joint limits
MAX_LEAN = 0.25             # rad of waist pitch added on an approach for what the head alone cannot see,
CARRY_LEAN = 0.15           # and while carrying (a 0.25 lean tipped a carried basket off its place);
                            # none for a cloth held at one point (pick_point): leaning while carrying
                            # it lost the cloth on 5 of the first 11 Laundry Loading seeds
LEAN_SLACK = 0.3            # rad below the image centre a target may sit before the waist leans
GAZE_NOISE_HOLD = (1.0, 2.0)   # s: the gaze noise draws a new head offset after a time uniform in this
GAZE_NOISE_CLIP = 2.5       # its bound, in multiples of its RMS (the target stays in the image)
SIDES = ("left", "right")


def _head_step(current, goal, rate: float = HEAD_RATE):
    """One command's move of a head angle (or array of them) towards `goal`: the HEAD_TAU
    low-pass, at most `rate` rad/s (a teleoperator's head moves smoothly)."""
    most = rate * COMMAND_PERIOD                     # rad a command may turn the head
    return current + np.clip(COMMAND_PERIOD / HEAD_TAU * (goal - current), -most, most)


def _fingers_dir(yaw: float, down: float = np.pi / 4) -> np.ndarray:
    """Finger pointing direction: along the heading, tilted down by `down`."""
    return np.array([np.cos(yaw) * np.cos(down), np.sin(yaw) * np.cos(down), -np.sin(down)])


class ScriptedExpert(TaskPolicy):
    """One expert for all tasks; `noise` (rad or m/s scale) turns on DART perturbations.

    `resume` (expert takeover): take the task over mid-episode with that many milestones already
    reached, from the state the robot is in (see :func:`resume_script`).

    `stance_noise` (m): every stance is moved by a seeded offset, uniform in +-stance_noise
    along and across the heading, and the reach makes up for it: demonstrations in which the
    grasp, relative to the pelvis, varies with where the item is seen (without it the expert
    stops within 3 cm of one stance, and the grasp pose is nearly the same in every episode).
    With `restep` the reach does not make up for it: the expert stops at the offset stance, then
    steps to the right one, as a policy that stopped off should (demonstrations of the correction).

    `gaze_noise` (rad RMS): the executed head pan (and tilt, at 2/3 of it) is offset from where the
    expert looks by a slowly wandering draw, while the dataset keeps the clean head command; without
    it the head pan says where the item is (pan = 1.2 x its lateral offset, r = 1.00 at every
    grasp), so a learner reaches where its own head points, and the item always sits in the image
    centre. With it the item is seen off centre and the labels turn the head back onto it."""

    def __init__(self, noise: float = 0.0, seed: int = 0, resume: int | None = None, stance_noise: float = 0.0,
                 restep: bool = False, gaze_noise: float = 0.0):
        if restep and not stance_noise:
            raise ValueError("restep corrects a stance moved by stance_noise: give stance_noise > 0")
        if not gaze_noise >= 0.0:
            raise ValueError(f"gaze_noise is an RMS in rad, >= 0: got {gaze_noise!r}")
        self.gaze_noise = float(gaze_noise)
        self.noise = float(noise)
        self.seed = seed
        self.resume = resume
        self.stance_noise = float(stance_noise)
        self.restep = bool(restep)

    # -- TaskPolicy
    def reset(self, inst: TaskInstance, layout: CommandLayout, robot) -> None:
        self.inst, self.layout, self.robot = inst, layout, robot
        spec = robot.spec
        arms = {s: [c.joint for c in spec.channels if c.joint and c.joint.startswith(f"arm_{s}_")] for s in SIDES}
        self.ik = ArmIK(robot, arms)
        self.arm_idx = {s: np.array([layout.index(c.name) for c in spec.channels
                                     if c.joint and c.joint.startswith(f"arm_{s}_")]) for s in SIDES}
        self.grip_idx = {s: layout.index(c.name) for c in spec.channels if c.gripper for s in [c.gripper]}
        self.cmd = layout.nominal.copy()
        self.obs: Observation | None = None
        self.rng = np.random.default_rng(self.seed + 7919)
        self.stance_rng = np.random.default_rng(self.seed + 104_729)     # its own: DART's draws unchanged
        self.gaze_rng = np.random.default_rng(self.seed + 130_363)       # and the gaze noise's
        self.gaze_offset = np.zeros(2)            # executed head (pan, tilt) minus the clean command
        self.gaze_goal = np.zeros(2)              # where that offset is going
        self.gaze_next_t = 0.0                    # when the next offset is drawn
        self.perturb = np.zeros(layout.dim)
        self.last_label = self.cmd.copy()
        self.events: list[tuple[float, str, dict]] = []   # (t, what, details): the script's timeline
        self.stance_filter = PelvisFilter()
        self.heading = 0.0                   # the heading the expert has commanded (see walk_to)
        self.hold_down = np.pi / 4           # finger tilt of the last grasp, kept while holding
        self.ik_error = {s: 0.0 for s in SIDES}
        self.gaze: np.ndarray | str | None = None    # what the head camera is kept on (see look_at)
        self._fk = robot.model.createData()
        self._cam_frame = robot.model.getFrameId(spec.camera.frame)
        pitch_joint = robot.model.getJointId(spec.channels[spec.channel_index("pitch")].joint)
        self._waist_joint = robot.model.parents[pitch_joint]          # the frame below the waist pitch
        self.waist_pitch = float(self.cmd[layout.index("pitch")])     # as the script set it
        self.lean = 0.0                      # gaze lean added to it while walking to a stance (walk_to)
        self.leaning = False
        self.holding = False                 # between a pick and its release (a smaller lean)
        self.carry_lean = CARRY_LEAN         # the lean allowed while holding (set by the pick)
        # IK restarts: the nominal arm and a forward-reaching one (elbow bent, hand ahead).
        mirror = {"left": 1.0, "right": -1.0}
        self.ready = {s: (layout.nominal[self.arm_idx[s]],
                          np.array([0.0, 0.3 * mirror[s], 0.0, -1.4, 0.0, 0.0, 0.0])) for s in SIDES}
        if self.resume is None:
            self.script = self._run(SCRIPTS[inst.spec.name])
        else:
            self.script = resume_script(self, inst, self.resume)

    def _run(self, script):
        """Raise the hands above table height first (hanging hands sit just under a table top)."""
        yield from self.arms_ready()
        yield from script(self, self.inst)

    def take_over(self, cmd: np.ndarray) -> None:
        """Continue from the command the robot was last given (the learner's), not the nominal."""
        self.cmd = np.clip(np.asarray(cmd, float).copy(), self.layout.low, self.layout.high)
        self.last_label = self.cmd.copy()
        self.waist_pitch = float(self.cmd[self.layout.index("pitch")])

    def act(self, obs: Observation) -> np.ndarray:
        self.obs = obs
        # The pelvis sways with every step: stances are judged on a filtered position.
        self.stance_filter.update(obs.q[:2], base_yaw(obs.q), obs.state[-3:-1])
        try:
            next(self.script)
        except StopIteration:
            self.cmd[self.layout.index("walk")] = 0.0
            self.cmd[[self.layout.index(n) for n in ("vx", "vy", "yaw_rate")]] = 0.0
        self._aim_head()
        self.last_label = self.cmd.copy()           # the dataset's action: the clean command
        executed = self.cmd.copy() if self.noise <= 0.0 else self._perturbed(self.cmd)
        return executed if self.gaze_noise <= 0.0 else self._gaze_perturbed(executed)

    def _gaze_perturbed(self, cmd: np.ndarray) -> np.ndarray:
        """The executed head offset from the gaze, as a glance aside: every GAZE_NOISE_HOLD s a new
        offset is drawn (normal, RMS `gaze_noise` on the pan and 2/3 of it on the tilt, bounded at
        GAZE_NOISE_CLIP RMS) and the head moves to it as it moves to a gaze (HEAD_TAU low-pass, half
        of HEAD_RATE); the pan also within PAN_WALKING while walking."""
        rms = self.gaze_noise * np.array([1.0, 2 / 3])
        if self.obs.t >= self.gaze_next_t:
            bound = GAZE_NOISE_CLIP * rms
            self.gaze_goal = np.clip(self.gaze_rng.normal(0.0, 1.0, 2) * rms, -bound, bound)
            self.gaze_next_t = self.obs.t + float(self.gaze_rng.uniform(*GAZE_NOISE_HOLD))
        self.gaze_offset = _head_step(self.gaze_offset, self.gaze_goal, 0.5 * HEAD_RATE)
        head = [self.layout.index("pan"), self.layout.index("tilt")]
        out = cmd.copy()
        out[head] = np.clip(cmd[head] + self.gaze_offset, self.layout.low[head] + HEAD_MARGIN,
                            self.layout.high[head] - HEAD_MARGIN)
        if self.cmd[self.layout.index("walk")] >= 0.5:
            out[head[0]] = float(np.clip(out[head[0]], -PAN_WALKING, PAN_WALKING))
        return out

    def _perturbed(self, cmd: np.ndarray) -> np.ndarray:
        """DART: a slowly varying perturbation of the arms, head, waist (yaw and pitch), pelvis
        height and base velocities; the grippers are left alone (a perturbed grip drops the load)."""
        scale = np.zeros(self.layout.dim)
        for name in ("vx", "vy", "yaw_rate"):
            scale[self.layout.index(name)] = 0.5 * self.noise
        for s in SIDES:
            scale[self.arm_idx[s]] = self.noise
        scale[[self.layout.index(n) for n in ("pan", "tilt", "yaw", "pitch")]] = self.noise
        scale[self.layout.index("pelvis_height")] = 0.25 * self.noise     # m: 7 mm RMS at noise 0.04
        self.perturb = 0.9 * self.perturb + 0.1 * self.rng.normal(0.0, 1.0, self.layout.dim) * scale * 3.0
        return np.clip(cmd + self.perturb, self.layout.low, self.layout.high)

    # -- what the expert knows (privileged)
    @property
    def yaw(self) -> float:
        return base_yaw(self.obs.q)

    @property
    def xy(self) -> np.ndarray:
        return self.stance_filter.position

    def note(self, what: str, **details) -> None:
        self.events.append((round(self.obs.t, 2), what, details))

    def obj(self, name: str) -> RigidTransform:
        return self.obs.scene.objects[name][0]

    def grasp_world(self, name: str, side: str) -> np.ndarray:
        """World position of the item's grasp point for `side` (or its `any` point)."""
        grasp = self.inst.models[name].grasp
        p_O = np.array(grasp.get(side, grasp.get("any", [0, 0, 0])), float)
        return self.obj(name) @ p_O

    def set(self, **channels: float) -> None:
        for name, value in channels.items():
            self.cmd[self.layout.index(name)] = value
        if "pitch" in channels:
            self.waist_pitch = float(channels["pitch"])      # the gaze's lean goes on top (_aim_head)

    # -- primitives (generators: one yield per 50 ms tick)
    def wait(self, seconds: float):
        for _ in range(max(1, int(round(seconds / COMMAND_PERIOD)))):
            yield

    def walk_to(self, x: float, y: float, yaw: float, *, tol: float = 0.03, tol_yaw: float = 0.03,
                timeout: float = 40.0):
        """Walk to a stance as a teleoperator does: turn towards it, walk, turn to the final
        heading while closing the last centimetres, stop.

        Heading errors are taken against the heading the expert has commanded (the integral of
        its yaw-rate commands, which is where the gait puts the feet), not the lagging pelvis.
        """
        t_end = self.obs.t + timeout
        goal = np.array([x, y])
        self.note("walk_to", goal=[round(float(x), 3), round(float(y), 3), round(float(yaw), 3)])
        self.heading = self.yaw
        self.leaning = True

        def drive(vx: float, vy: float, yaw_rate: float) -> None:   # the head keeps to the gaze target
            self.set(walk=1.0, vx=vx, vy=vy, yaw_rate=yaw_rate)
            self.heading += yaw_rate * COMMAND_PERIOD

        def errors():
            d = goal - self.xy
            c, s = np.cos(self.heading), np.sin(self.heading)
            return d, c * d[0] + s * d[1], -s * d[0] + c * d[1]

        d, _, _ = errors()
        bearing = float(np.arctan2(d[1], d[0]))
        if np.linalg.norm(d) > 0.3 and abs(wrap_angle(bearing - self.heading)) < FACE_GOAL_WITHIN:
            while self.obs.t < t_end and abs(wrap_angle(bearing - self.heading)) > 0.02:   # turn towards it
                drive(0.0, 0.0, float(np.clip(1.5 * wrap_angle(bearing - self.heading), -0.3, 0.3)))
                yield
            while self.obs.t < t_end:                                               # walk there
                d, ex, ey = errors()
                if ex < 0.06:
                    break
                bearing = float(np.arctan2(d[1], d[0]))
                drive(float(np.clip(0.8 * ex, 0.06, 0.3)), float(np.clip(0.8 * ey, -0.05, 0.05)),
                      float(np.clip(0.5 * wrap_angle(bearing - self.heading), -0.1, 0.1)))
                yield
        while self.obs.t < t_end:                                                   # final heading
            d, ex, ey = errors()
            e_yaw = wrap_angle(yaw - self.heading)
            if np.linalg.norm(d) < tol and abs(e_yaw) < tol_yaw:
                break
            v = np.clip(0.8 * np.array([ex, ey]), [-0.1, -0.08], [0.1, 0.08])
            if np.linalg.norm(d) >= tol and np.linalg.norm(v) < MIN_STEP_SPEED:
                v *= MIN_STEP_SPEED / max(float(np.linalg.norm(v)), 1e-6)   # below it the gait stands
            drive(float(v[0]), float(v[1]), float(np.clip(1.5 * e_yaw, -0.3, 0.3)))
            yield
        self.set(walk=0.0, vx=0.0, vy=0.0, yaw_rate=0.0)
        yield from self.wait(1.6)                              # the stop steps and settling
        self.leaning = False
        self.note("stance", error=[round(float(v), 3) for v in (goal - self.obs.q[:2])],
                  yaw_error=round(wrap_angle(yaw - self.yaw), 3))

    def look_at(self, target: np.ndarray | str) -> None:
        """From now on keep the head camera on `target`: a world point, or an object's name (its
        frame origin, followed as it moves). The head turns there smoothly, every tick."""
        self.gaze = target if isinstance(target, str) else np.array(target, float)

    def _aim_head(self) -> None:
        """Move the head (and, for a target too low for the head alone, the waist pitch) a
        low-passed, rate-limited step towards the gaze, every tick.

        The waist pitches (torso_2, about y), the head tilts (head_1, about the same y) and then
        pans (head_2, about the tilted z). For the unit direction u from the camera to the
        target in the frame below the waist pitch (torso_1), the camera axis
        (cos t cos p, sin p, -sin t cos p), t the total pitch, meets u at t = atan2(-u_z, u_x),
        p = atan2(u_y, u_x cos t - u_z sin t); the second also holds when t falls short. The
        head tilts up to its limit; on an approach, what would leave the target more than
        LEAN_SLACK below the image centre becomes a lean (up to MAX_LEAN, CARRY_LEAN when carrying)
        on the script's waist pitch, taken back before the hands move (see move_hands).
        """
        if self.gaze is None:
            return
        p_W = self.obj(self.gaze).translation() if isinstance(self.gaze, str) else self.gaze
        model = self.robot.model
        pin.forwardKinematics(model, self._fk, self.obs.q)
        X_cam = pin.updateFramePlacement(model, self._fk, self._cam_frame)
        X_waist = self._fk.oMi[self._waist_joint]
        u = X_waist.rotation.T @ (p_W - X_cam.translation)
        i_pan, i_tilt, i_pitch = (self.layout.index(n) for n in ("pan", "tilt", "pitch"))
        lo, hi = self.layout.low + HEAD_MARGIN, self.layout.high - HEAD_MARGIN
        pitch = float(np.arctan2(-u[2], u[0])) - self.waist_pitch       # what the head and the lean must add
        max_lean = float(np.clip(hi[i_pitch] - self.waist_pitch, 0.0, self.carry_lean if self.holding else MAX_LEAN))
        lean = float(np.clip(pitch - hi[i_tilt] - LEAN_SLACK, 0.0, max_lean)) if self.leaning else 0.0
        tilt = float(np.clip(pitch - lean, lo[i_tilt], hi[i_tilt]))
        t = self.waist_pitch + lean + tilt
        pan = float(np.arctan2(u[1], u[0] * np.cos(t) - u[2] * np.sin(t)))
        if self.cmd[self.layout.index("walk")] >= 0.5:
            pan = float(np.clip(pan, -PAN_WALKING, PAN_WALKING))
        pan = float(np.clip(pan, lo[i_pan], hi[i_pan]))
        self.cmd[i_pan] = _head_step(self.cmd[i_pan], pan)
        self.cmd[i_tilt] = _head_step(self.cmd[i_tilt], tilt)
        self.lean = float(np.clip(_head_step(self.lean, lean), 0.0, max_lean))
        self.cmd[i_pitch] = self.waist_pitch + self.lean

    def posture(self, *, squat: float | None = None, pitch: float | None = None, waist_yaw: float | None = None,
                settle: float = 1.5):
        if squat is not None:
            self.set(pelvis_height=squat)
        if pitch is not None:
            self.set(pitch=pitch)
        if waist_yaw is not None:
            self.set(yaw=waist_yaw)
        yield from self.wait(settle)

    def grip(self, side: str, opening: float, settle: float = 0.8):
        self.cmd[self.grip_idx[side]] = opening
        yield from self.wait(settle)

    def _hand(self, side: str) -> np.ndarray:
        return self.obs.scene.grasp_points[side]

    def move_hands(self, goals: dict, *, speed: float = 0.15, settle: float = 0.6, down: float | None = None):
        """Move each grasp point along a straight line to its goal (fingers along the heading,
        tilted `down`, by default as in the last grasp), solving the arm IK every tick from the
        previous solution."""
        down = self.hold_down if down is None else down
        while self.lean > 0.01:                # stand up straight first (the arm IK is for a still torso)
            yield
        starts = {s: self._hand(s).copy() for s in goals}
        length = max(float(np.linalg.norm(np.asarray(g) - starts[s])) for s, g in goals.items())
        steps = max(2, int(np.ceil(length / speed / COMMAND_PERIOD)))
        yaw = self.yaw
        a, stalled = 0.0, 0
        for _ in range(4 * steps + int(settle / COMMAND_PERIOD)):
            # A hand that lags its path by more than BLOCKED_LAG is caught on something: hold
            # the path there (pushing on would shove the robot) and give up after a while.
            lag = max(float(np.linalg.norm(self._hand(s) - ((1 - a) * starts[s] + a * np.asarray(g))))
                      for s, g in goals.items())
            if lag > BLOCKED_LAG and a > 0.0:
                stalled += 1
                if stalled > 20:
                    break
            else:
                a = min(1.0, a + 1.0 / steps)
                if a >= 1.0:
                    stalled -= 1                       # settling at the goal
                    if stalled < -int(settle / COMMAND_PERIOD):
                        break
            for side, goal in goals.items():
                self._ik_to(side, (1 - a) * starts[side] + a * np.asarray(goal), yaw, down)
            yield
        self.note("hands", error={s: round(float(np.linalg.norm(self._hand(s) - np.asarray(g))), 3)
                                  for s, g in goals.items()},
                  ik_error={s: round(self.ik_error[s], 3) for s in goals}, path=round(a, 2))

    def _ik_to(self, side: str, p_W: np.ndarray, yaw: float, down: float) -> None:
        """Arm joints for the grasp point at p_W, fingers along the heading tilted `down`, closing
        sideways (the right gripper's frame is the left one turned half a turn about its axis)."""
        R_W = front_grasp_rotation(yaw, down)
        if side == "right":
            R_W = R_W @ np.diag([-1.0, -1.0, 1.0])
        q = self.obs.q.copy()
        idx = self.arm_idx[side]
        q[self.ik.q_index(side)] = self.cmd[idx]              # continue from the commanded arm
        res = self.ik.solve(q, side, p_W, R_W, orientation_weight=0.3, iterations=25)
        if res.position_error > 0.02:       # stuck near a limit: try again from the ready postures
            res2 = self.ik.solve(q, side, p_W, R_W, orientation_weight=0.3, iterations=60, seeds=self.ready[side])
            res = res2 if res2.position_error < res.position_error else res
        self.ik_error[side] = res.position_error
        if res.position_error < 0.05:       # otherwise hold the arm rather than thrash
            self.cmd[idx] = np.clip(res.q_arm, self.layout.low[idx], self.layout.high[idx])

    def arms_home(self, sides=SIDES, settle: float = 1.0):
        """Back to the ready posture: elbows bent, hands ahead at chest height."""
        yield from self.arms_ready(sides, settle)

    def arms_ready(self, sides=SIDES, settle: float = 1.0):
        for s in sides:
            self.cmd[self.arm_idx[s]] = self.ready[s][1]
        yield from self.wait(settle)

    # -- composite skills
    def stance_for(self, p_W: np.ndarray, yaw: float, lateral: float = 0.0,
                   offset: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float, float]:
        """Pelvis pose that puts p_W at the reach distance ahead and `lateral` to the left, moved
        by `offset` (forward, left)."""
        c, s = np.cos(yaw), np.sin(yaw)
        forward, lateral = REACH_FORWARD + offset[0], lateral + offset[1]
        off = np.array([c * forward - s * lateral, s * forward + c * lateral])
        x, y = np.asarray(p_W)[:2] - off
        return float(x), float(y), float(yaw)

    def walk_to_stance(self, p_W: np.ndarray, yaw: float, lateral: float = 0.0):
        """Walk to the stance for p_W (:meth:`stance_for`), moved by up to `stance_noise`; with
        `restep`, then on to the unmoved one."""
        offset = (0.0, 0.0)
        if self.stance_noise > 0:
            offset = tuple(float(v) for v in self.stance_rng.uniform(-self.stance_noise, self.stance_noise, 2))
            self.note("stance_offset", forward=round(offset[0], 3), lateral=round(offset[1], 3))
        yield from self.walk_to(*self.stance_for(p_W, yaw, lateral, offset))
        if self.restep:
            self.note("restep")
            yield from self.walk_to(*self.stance_for(p_W, yaw, lateral))

    def finger_pitch(self, side: str) -> float:
        """How far the fingers of `side` tilt down now (forward kinematics of the measured arm),
        within the range the grasps use."""
        pointing = -self.ik.grasp_pose(self.obs.q, side).rotation[:, 2]     # the fingers point along -z
        return float(np.clip(np.arcsin(np.clip(-pointing[2], -1.0, 1.0)), 0.3, 1.2))

    def grasp_pitch(self, p_W: np.ndarray) -> float:
        """How far the fingers tilt down for a grasp at p_W: 45 deg at table height, flatter for
        high grasps (a handle at chest height), steeper for low ones."""
        z_rel = float(p_W[2] - self.obs.q[2])
        return float(np.clip(np.pi / 4 - 1.0 * (z_rel + 0.25), 0.5, 0.85))

    def pick(self, item: str, sides, *, lift: float = LIFT, down: float | None = None):
        """Open, approach along the fingers, close, lift."""
        for s in sides:
            self.cmd[self.grip_idx[s]] = 1.0
        targets = {s: self.grasp_world(item, s) for s in sides}
        if down is None:
            down = self.grasp_pitch(np.mean(list(targets.values()), axis=0))
        self.hold_down = down
        d = _fingers_dir(self.yaw, down)
        yield from self.move_hands({s: p - APPROACH * d for s, p in targets.items()}, speed=0.25, down=down)
        targets = {s: self.grasp_world(item, s) for s in sides}
        yield from self.move_hands(targets, speed=0.08, settle=0.4, down=down)
        for s in sides:
            self.cmd[self.grip_idx[s]] = 0.0
        self.holding, self.carry_lean = True, CARRY_LEAN
        yield from self.wait(1.0)
        yield from self.move_hands({s: self._hand(s) + [0, 0, lift] for s in sides}, speed=0.08, down=down)

    def pick_point(self, p_W: np.ndarray, side: str, *, lift: float = LIFT, down: float = np.pi / 4):
        """Pick whatever is at p_W (e.g. a link of a cloth) with one hand."""
        self.cmd[self.grip_idx[side]] = 1.0
        self.hold_down = down
        d = _fingers_dir(self.yaw, down)
        yield from self.move_hands({side: p_W - APPROACH * d + [0, 0, 0.03]}, speed=0.25, down=down)
        yield from self.move_hands({side: p_W}, speed=0.08, settle=0.4, down=down)
        self.cmd[self.grip_idx[side]] = 0.0
        self.holding, self.carry_lean = True, 0.0
        yield from self.wait(1.0)
        yield from self.move_hands({side: self._hand(side) + [0, 0, lift]}, speed=0.08, down=down)

    def release(self, sides, *, retreat: float = 0.10):
        for s in sides:
            self.cmd[self.grip_idx[s]] = 1.0
        self.holding = False
        yield from self.wait(0.8)
        d = _fingers_dir(self.yaw, self.hold_down)
        yield from self.move_hands({s: self._hand(s) - retreat * d + [0, 0, 0.05] for s in sides}, speed=0.15)


# ---------------------------------------------------------------- task scripts

def carry_z(inst: TaskInstance, onto: str) -> float:
    """The height of a carried item's frame for a place on `onto`: LIFT above that surface, as
    the expert's own pick lifts an item LIFT off the surface its frame rests on."""
    return float(inst.surface_pose(onto).translation()[2] + LIFT)


def _approach_yaw(inst: TaskInstance, fixture: str) -> float:
    """Face a fixture along its x axis (its front is at -x)."""
    return yaw_of(inst.poses[fixture].rotation().matrix())


def _lateral(sides) -> float:
    return 0.0 if len(sides) == 2 else (HAND_LATERAL if sides[0] == "left" else -HAND_LATERAL)


def _transfer(ex: ScriptedExpert, inst: TaskInstance, sides):
    yield from _transfer_pick(ex, inst, sides)
    yield from _transfer_place(ex, inst, sides)


def _transfer_pick(ex: ScriptedExpert, inst: TaskInstance, sides):
    item = inst.spec.target["item"]
    yaw0 = _approach_yaw(inst, "table_a")
    p_item = ex.obj(item).translation()
    ex.look_at(item)
    yield from ex.walk_to_stance(p_item, yaw0, _lateral(sides))
    yield from ex.pick(item, sides)


def _transfer_place(ex: ScriptedExpert, inst: TaskInstance, sides):
    """Back off from the table, walk to the destination, put the item down."""
    item, table = inst.spec.target["item"], inst.spec.target["onto"]
    lateral = _lateral(sides)
    X_WS = inst.surface_pose(table)
    at = inst.spec.target.get("at", [0.0, 0.0])
    p_place = X_WS @ np.array([at[0], at[1], 0.0])
    yaw1 = _approach_yaw(inst, table)
    if ex.resume is not None:       # a learner may hold it low: walking would drag it across a table edge
        raise_by = carry_z(inst, table) - ex.obj(item).translation()[2]
        if raise_by > 0.01:
            ex.note("raise", by=round(float(raise_by), 3))
            yield from ex.move_hands({s: ex._hand(s) + [0, 0, raise_by] for s in sides}, speed=0.08)
    back = ex.xy - 0.25 * np.array([np.cos(ex.yaw), np.sin(ex.yaw)])
    yield from ex.walk_to(back[0], back[1], ex.yaw, tol=0.06)
    ex.look_at(p_place)
    yield from ex.walk_to_stance(p_place, yaw1, lateral)
    # Put it down: each grip moves by what the item has to move to rest on the place. The grip
    # is the item's grasp point, or, taken over from a learner (whose grasp is not the
    # expert's), the hand as measured, so the item itself ends above the place.
    shift = p_place - ex.obj(item).translation() + [0, 0, 0.015]
    goals = {s: (ex.grasp_world(item, s) if ex.resume is None else ex._hand(s)) + shift for s in sides}
    yield from ex.move_hands(goals, speed=0.08)
    yield from ex.release(sides)
    yield from ex.arms_home(sides)


def box_transfer(ex: ScriptedExpert, inst: TaskInstance):
    yield from _transfer(ex, inst, ("left", "right"))


def basket_transfer(ex: ScriptedExpert, inst: TaskInstance):
    yield from _transfer(ex, inst, ("right",))


def toy_storage(ex: ScriptedExpert, inst: TaskInstance):
    yield from _toy_pick(ex, inst)
    yield from _toy_place(ex, inst)


def _toy_pick(ex: ScriptedExpert, inst: TaskInstance):
    item = inst.spec.target["item"]
    yaw0 = _approach_yaw(inst, "low_table")
    p = ex.obj(item).translation()
    ex.look_at(item)
    yield from ex.walk_to_stance(p, yaw0, -HAND_LATERAL)
    yield from ex.posture(squat=-0.12, pitch=0.35, settle=2.5)
    yield from ex.pick(item, ("right",), lift=0.12)


def _toy_place(ex: ScriptedExpert, inst: TaskInstance):
    box = inst.spec.target["into"]
    yield from ex.posture(squat=0.0, pitch=0.1, settle=2.0)
    back = ex.xy - 0.25 * np.array([np.cos(ex.yaw), np.sin(ex.yaw)])
    yield from ex.walk_to(back[0], back[1], ex.yaw, tol=0.06)
    X_WB = inst.poses[box]
    rim = inst.models[box].inside["rim"]
    p_drop = X_WB @ np.array([0.0, 0.0, rim + 0.12])
    ex.look_at(p_drop)
    yield from ex.walk_to_stance(p_drop, _approach_yaw(inst, box), -HAND_LATERAL + 0.0)
    yield from ex.move_hands({"right": p_drop}, speed=0.1)
    yield from ex.release(("right",))
    yield from ex.arms_home(("right",))


def table_tidy(ex: ScriptedExpert, inst: TaskInstance):
    tray = inst.spec.target["into"]
    yaw0 = _approach_yaw(inst, "table")
    X_WT = inst.poses[tray]
    rim = inst.models[tray].inside["rim"]
    ex.look_at("cup")
    yield from ex.walk_to_stance(X_WT.translation(), yaw0)
    for item, side in (("cup", "left"), ("block", "right")):
        ex.look_at(item)
        yield from ex.pick(item, (side,), lift=0.10)
        lateral = 0.05 if side == "left" else -0.05
        p_drop = X_WT @ np.array([0.0, lateral, rim + 0.09])
        ex.look_at(p_drop)
        yield from ex.move_hands({side: p_drop}, speed=0.1)
        yield from ex.release((side,))
        yield from ex.arms_home((side,), settle=1.2)


def ball_tossing(ex: ScriptedExpert, inst: TaskInstance):
    item, bin_, line = inst.spec.target["item"], inst.spec.target["into"], inst.spec.target["line"]
    yaw0 = _approach_yaw(inst, "table")
    p = ex.obj(item).translation()
    ex.look_at(item)
    yield from ex.walk_to_stance(p, yaw0, -HAND_LATERAL)
    yield from ex.pick(item, ("right",), lift=0.12)
    back = ex.xy - 0.25 * np.array([np.cos(ex.yaw), np.sin(ex.yaw)])
    yield from ex.walk_to(back[0], back[1], ex.yaw, tol=0.06)
    # Stand just behind the line, facing the bin, the ball in front of the right shoulder.
    X_WL, X_WB = inst.poses[line], inst.poses[bin_]
    to_bin = X_WB.translation()[:2] - X_WL.translation()[:2]
    yaw = float(np.arctan2(to_bin[1], to_bin[0]))
    n = np.array([np.cos(yaw), np.sin(yaw)])
    lat = np.array([-np.sin(yaw), np.cos(yaw)])
    on_line = X_WL.translation()[:2] + lat * float(lat @ (X_WB.translation()[:2] - X_WL.translation()[:2]))
    stance = on_line - 0.15 * n + HAND_LATERAL * lat
    ex.look_at(X_WB.translation())
    yield from ex.walk_to(stance[0], stance[1], yaw)
    # Toss: an underhand lob, the hand swept 15 cm forward and up in 0.4 s, let go at the end.
    hand = ex._hand("right").copy()
    sweep = 0.15 * np.r_[n, 0.0] + [0.0, 0.0, 0.05]
    yaw_now = ex.yaw
    for k in range(1, 9):
        ex._ik_to("right", hand + sweep * k / 8, yaw_now, ex.hold_down)
        if k == 7:
            ex.cmd[ex.grip_idx["right"]] = 1.0
            ex.holding = False
        yield
    ex.note("toss", hand=[round(float(v), 3) for v in ex._hand("right")])
    yield from ex.wait(2.0)
    yield from ex.arms_home(("right",))


def _drum_point(inst: TaskInstance, washer: str, depth: float, height: float) -> np.ndarray:
    """A point in the washer's drum: `depth` behind the opening, `height` above the drum floor."""
    inside = inst.models[washer].inside
    return inst.poses[washer] @ np.array([inside["opening"] + depth, 0.0, inside["floor"] + height])


def _washer_stance(ex: ScriptedExpert, inst: TaskInstance, washer: str, p_W: np.ndarray, *, height: float):
    """Face the washer with `p_W` in reach of the right hand, bring that hand in front of the
    opening at `height` (from over the lid: the ready hands reach beyond the washer's front),
    then squat and bend with the hand held there."""
    ex.look_at(p_W)
    yield from ex.walk_to_stance(p_W, _approach_yaw(inst, washer), -HAND_LATERAL)
    front = _in_front(ex, p_W, 0.30)
    front[2] = height
    above = front.copy()
    above[2] = max(float(ex._hand("right")[2]), inst.models[washer].surface + 0.10)
    yield from ex.move_hands({"right": above}, speed=0.1)
    yield from ex.move_hands({"right": front}, speed=0.1)
    ex.set(pelvis_height=-0.12, pitch=0.35)
    yield from ex.move_hands({"right": front}, speed=0.1, settle=2.5)


def _in_front(ex: ScriptedExpert, p_W: np.ndarray, distance: float) -> np.ndarray:
    """The point `distance` back from p_W along the robot's heading (same height)."""
    return np.asarray(p_W) - distance * np.array([np.cos(ex.yaw), np.sin(ex.yaw), 0.0])


def laundry_loading(ex: ScriptedExpert, inst: TaskInstance):
    item, washer = inst.spec.target["item"], inst.spec.target["into"]
    yaw0 = _approach_yaw(inst, "table")
    links = ex.obs.scene.objects[item]
    grab = len(links) // 2 - 1                      # a middle link: the rest hangs either side
    p = links[grab].translation()
    ex.look_at(p)
    yield from ex.walk_to_stance(p, yaw0, -HAND_LATERAL)
    p = ex.obs.scene.objects[item][grab].translation()
    yield from ex.pick_point(p, "right", lift=0.20)
    back = ex.xy - 0.30 * np.array([np.cos(ex.yaw), np.sin(ex.yaw)])
    yield from ex.walk_to(back[0], back[1], ex.yaw, tol=0.06)
    p_in = _drum_point(inst, washer, 0.20, 0.15)
    yield from _washer_stance(ex, inst, washer, p_in, height=0.72)
    yield from ex.move_hands({"right": p_in}, speed=0.08)                                 # in
    yield from ex.release(("right",), retreat=0.15)
    yield from ex.posture(squat=0.0, pitch=0.0, settle=1.5)
    yield from ex.arms_home(("right",))


def clothes_retrieval(ex: ScriptedExpert, inst: TaskInstance):
    item, basket, washer = inst.spec.target["item"], inst.spec.target["into"], inst.spec.target["squat"]
    links = ex.obs.scene.objects[item]
    X_WW = inst.poses[washer]
    # Stand for the link nearest the opening (an end of the cloth), but take its inner neighbour:
    # held there, the cloth hangs on both sides of the hand; held by the end link, the other
    # three pulled it out of the fingers along its axis.
    depth = [(X_WW.inverse() @ X.translation())[0] for X in links]
    near = int(np.argmin(depth))
    grab = min(range(1, len(links) - 1), key=lambda k: abs(k - near))
    yield from _washer_stance(ex, inst, washer, links[near].translation(), height=0.72)
    p = ex.obs.scene.objects[item][grab].translation() + [0, 0, 0.01]
    yield from ex.pick_point(p, "right", lift=0.05, down=ex.grasp_pitch(p))
    out = ex._hand("right") - 0.35 * np.r_[np.cos(ex.yaw), np.sin(ex.yaw), 0.0] + [0, 0, 0.05]
    yield from ex.move_hands({"right": out}, speed=0.08)
    yield from ex.posture(squat=0.0, pitch=0.1, settle=2.0)
    back = ex.xy - 0.30 * np.array([np.cos(ex.yaw), np.sin(ex.yaw)])
    yield from ex.walk_to(back[0], back[1], ex.yaw, tol=0.06)
    X_WB = inst.poses[basket]
    p_drop = X_WB @ np.array([0.0, 0.0, inst.models[basket].inside["rim"] + 0.20])
    ex.look_at(p_drop)
    yield from ex.walk_to_stance(p_drop, _approach_yaw(inst, "basket_stand"), -HAND_LATERAL)
    yield from ex.move_hands({"right": p_drop}, speed=0.1)
    yield from ex.release(("right",))
    yield from ex.arms_home(("right",))


SCRIPTS = {f.__name__: f for f in (box_transfer, basket_transfer, toy_storage, table_tidy, ball_tossing,
                                   laundry_loading, clothes_retrieval)}

# Expert takeover: what is left of each task once the learner has reached some milestones, as
# (the hands that hold the item, the script of the rest). Milestone 0 of every task listed is
# "the item is held"; milestone 1 (held at the destination) leaves the same rest.
_PLACE_PHASES = {"basket_transfer": (("right",), lambda ex, inst: _transfer_place(ex, inst, ("right",))),
                 "box_transfer": (("left", "right"), lambda ex, inst: _transfer_place(ex, inst, ("left", "right"))),
                 "toy_storage": (("right",), _toy_place)}


def holding_sides(task: str) -> tuple[str, ...]:
    """The hands that hold `task`'s item through its carry and place (none for other tasks)."""
    return _PLACE_PHASES[task][0] if task in _PLACE_PHASES else ()


def resumable(task: str, milestones: int) -> bool:
    """Whether the expert can take `task` over with `milestones` already reached."""
    return milestones == 0 or (task in _PLACE_PHASES and milestones in (1, 2))


def resume_point(task: str, milestones: int, holding: bool) -> int | None:
    """The milestones the expert's script resumes after, taking `task` over with `milestones`
    reached (latched) and the item `holding` now or not; None where it cannot take over. An item
    the learner lifted and then dropped is picked again: the whole script runs (0), and the
    scorer, whose first milestone stays latched, counts the carry and the place as they come."""
    if task in _PLACE_PHASES and milestones in (1, 2) and not holding:
        return 0
    return milestones if resumable(task, milestones) else None


def resume_script(ex: ScriptedExpert, inst: TaskInstance, milestones: int):
    """The expert's script from the state a learner left: with nothing reached, stop, stand up,
    open the hands and do the whole task; with the item held, keep holding it (at the learner's
    finger tilt) and do the rest; with it put down where it belongs but not let go, let go."""
    task = inst.spec.name
    if not resumable(task, milestones):
        raise ValueError(f"the expert cannot take {task} over after {milestones} milestones")
    ex.set(walk=0.0, vx=0.0, vy=0.0, yaw_rate=0.0)
    ex.note("takeover", milestones=milestones)
    nominal = {n: float(ex.layout.nominal[ex.layout.index(n)]) for n in ("pelvis_height", "pitch", "yaw")}
    if milestones == 0:
        for s in SIDES:
            ex.cmd[ex.grip_idx[s]] = 1.0
        yield from ex.posture(squat=nominal["pelvis_height"], pitch=nominal["pitch"], waist_yaw=nominal["yaw"],
                              settle=1.0)
        yield from ex._run(SCRIPTS[task])
        return
    sides, place = _PLACE_PHASES[task]
    ex.holding, ex.carry_lean = True, CARRY_LEAN
    ex.hold_down = float(np.mean([ex.finger_pitch(s) for s in sides]))     # the learner's grasp, kept
    if item_set_down(inst, ex.obs.scene):      # put down where it belongs but not let go: let go
        yield from ex.release(sides)
        yield from ex.arms_home(sides)
        return
    yield from ex.posture(waist_yaw=nominal["yaw"], settle=0.5)
    yield from place(ex, inst)
