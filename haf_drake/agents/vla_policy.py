"""A trained VLA checkpoint driving a task rollout: receding-horizon chunks, measured latency.

Every `execute` commands (40, as the paper) the policy renders the head camera, builds the
observation (image, `observation.state`, instruction), samples a chunk of H commands and
queues its first `execute`. With `latency="measured"` (or a number of seconds) a new chunk
takes effect only after that delay, as on a real robot: meanwhile the previous chunk keeps
playing, and the first commands of the new chunk, whose time has passed, are skipped.
The executed commands are kept, so a rollout reports their smoothness (:func:`command_jerk`).
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.sources import COMMAND_PERIOD
from ..tasks.observation import base_yaw
from ..tasks.oracle import ORACLE_KEY, ORACLE_NAMES, oracle_state
from ..tasks.rollout import Observation, TaskPolicy


def parse_latency(text: str | float) -> str | float:
    """`none`, `measured` or a number of seconds >= 0 (a string from the command line, or a number)."""
    if text in ("none", "measured"):
        return text
    try:
        seconds = float(text)
    except (TypeError, ValueError):
        seconds = float("nan")
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"latency {text!r}: expected none, measured or seconds >= 0")
    return seconds


def check_fits(where: str, model_kind: str, horizon: int, kind: str | None, execute: int) -> None:
    """Refuse a model of another kind than `kind` (flow, haf, act), or a horizon shorter than
    the `execute` commands played per chunk."""
    if kind and model_kind.split("-")[0] != kind:
        raise ValueError(f"{where} holds a {model_kind!r} model, not {kind!r}")
    if horizon < execute:
        raise ValueError(f"{where}: horizon {horizon} is shorter than the {execute} commands executed per chunk")


def check_checkpoint(run: str, kind: str | None, execute: int) -> None:
    """Refuse, before any rollout, a checkpoint that cannot load (its config.json and checksums
    are read, no model is built) or that does not fit (`check_fits`)."""
    from policies import checkpoint as ckpt

    meta = ckpt.read_meta(run)
    ckpt.verify_files(ckpt.resolve(run), meta)
    horizon = meta["model_config"].get("horizon")
    check_fits(run, meta["model_kind"], horizon if isinstance(horizon, int) else execute, kind, execute)


def command_jerk(commands: np.ndarray, joint_channels: list[int], dt: float = COMMAND_PERIOD) -> dict:
    """Smoothness of an executed command stream (T, D): the third finite difference of its
    joint-target channels (rad/s^3), as RMS over time and channels and as the peak."""
    a = np.asarray(commands, float)[:, joint_channels]
    if len(a) < 4:
        return {"jerk_rms": None, "jerk_max": None}
    j = np.diff(a, n=3, axis=0) / dt**3
    return {"jerk_rms": float(np.sqrt(np.mean(j**2))), "jerk_max": float(np.abs(j).max())}


class ChunkedVLAPolicy(TaskPolicy):
    uses_camera = True

    def __init__(self, run: str, *, kind: str | None = None, execute: int = 40, latency: str | float = "none",
                 seed: int = 0, num_steps: int | None = None, policy=None, samples: int = 1, coherent: int = 0,
                 blind: bool = False, guidance: float = 1.0, guide: str | None = None,
                 min_walk_speed: float = 0.0):
        from policies.runtime import check_samples

        if execute < 1:
            raise ValueError(f"execute must be at least 1 command, got {execute}")
        check_samples(samples, coherent)
        self.samples = samples                    # flow samples averaged into each chunk
        self.coherent = coherent                  # ... only those nearest the previous chunk (0: all)
        self.blind = blind                        # a grey image in place of the camera's
        self.guidance = guidance                  # classifier-free guidance weight on the image (1: none)
        self.guide = guide                        # ... on these action groups ("move", "move+head"; None: all)
        if not (math.isfinite(min_walk_speed) and min_walk_speed >= 0):
            raise ValueError(f"min_walk_speed {min_walk_speed}: expected m/s >= 0")
        self.min_walk_speed = min_walk_speed      # velocity-space walks lifted to this speed (0: off)
        if blind:
            from policies import checkpoint as ckpt

            meta = policy.meta if policy is not None else ckpt.read_meta(run)
            if ORACLE_KEY not in ckpt.state_features(meta):
                raise ValueError(f"blind: {run} is a vision model, with nothing to go on without its image "
                                 "(blind runs are for oracle-perception checkpoints)")
        self.run, self.kind, self.execute, self.latency = run, kind, execute, parse_latency(latency)
        self.seed, self.num_steps = seed, num_steps
        self.policy = policy                      # a LoadedPolicy; loaded from `run` on reset if None
        self.latencies_s: list[float] = []
        self.executed: list[np.ndarray] = []
        self.joint_channels: list[int] = []
        self.oracle_perception, self.inst = False, None    # set from the checkpoint on reset
        self.hands = None                                   # a HandSpace, for hand-space checkpoints
        self.base = None                                    # a BaseGoalTracker, for goal-space checkpoints

    def reset(self, inst, layout, robot) -> None:
        from policies import checkpoint as ckpt
        from policies.layout import ActionLayout
        from policies.runtime import LoadedPolicy

        from ..tasks.observation import proprio_names

        meta = self.policy.meta if self.policy else ckpt.read_meta(self.run)
        self.hands = None
        if ckpt.arm_space(meta) == "hand":
            from controllers.hand_space import HandSpace

            self.hands = HandSpace(robot)
        expect = ActionLayout(self.hands.group_slices() if self.hands else robot.spec.group_slices())
        oracle = list(ORACLE_NAMES) if ORACLE_KEY in ckpt.state_features(meta) else []
        actions = self.hands.names if self.hands else [c.name for c in robot.spec.channels]
        from controllers.base_goal import VELOCITY_NAMES, BaseGoalTracker, goal_names

        self.base = None
        self.move_index = [layout.index(n) for n in (*VELOCITY_NAMES, "walk")]
        if ckpt.base_space(meta) == "goal":
            if self.min_walk_speed:
                raise ValueError(f"min_walk_speed: {self.run} learned its base as goals, which its tracker walks "
                                 "to at the expert's speeds")
            self.base = BaseGoalTracker(COMMAND_PERIOD)
            actions = goal_names(actions)
        names = {"state": proprio_names(robot) + oracle, "actions": actions}
        if self.policy is None:
            self.policy = LoadedPolicy(self.run, expect_layout=expect,
                                       expect_robot=robot.spec.name, expect_state_dim=len(proprio_names(robot)),
                                       num_steps=self.num_steps, seed=self.seed, expect_names=names,
                                       samples=self.samples, coherent=self.coherent, guidance=self.guidance,
                                       guide=self.guide)
        check_fits(self.run, self.policy.kind, self.policy.horizon, self.kind, self.execute)
        features = list(ckpt.state_features(self.policy.meta))
        unknown = [k for k in features[1:] if k != ORACLE_KEY]
        if features[0] != ckpt.PROPRIO_KEY or unknown:
            raise ValueError(f"{self.run} reads state features {features}; the closed loop gives "
                             f"{ckpt.PROPRIO_KEY} and {ORACLE_KEY} only")
        self.oracle_perception = ORACLE_KEY in features
        self.inst = inst
        self.layout = layout
        self.chunk: np.ndarray | None = None      # the chunk being played, and where in it
        self.index = 0
        self.pending: tuple[int, np.ndarray, int] | None = None   # (switch tick, chunk, start index)
        self.hold = layout.nominal.copy()
        self.latencies_s, self.executed = [], []
        self.joint_channels = [i for i, ch in enumerate(layout.spec.channels) if ch.joint is not None]

    def wants_image(self, tick: int) -> bool:
        return tick % self.execute == 0

    def _delay_ticks(self, measured_s: float) -> int:
        if self.latency == "none":
            return 0
        seconds = measured_s if self.latency == "measured" else float(self.latency)
        return int(math.ceil(seconds / COMMAND_PERIOD - 1e-9))

    def act(self, obs: Observation) -> np.ndarray:
        if obs.tick % self.execute == 0 and obs.image is not None:
            chunk, latency_s = self.predict(obs)
            self.latencies_s.append(latency_s)
            delay = self._delay_ticks(latency_s)
            self.pending = (obs.tick + delay, chunk, delay)
        fresh = False
        if self.pending is not None and obs.tick >= self.pending[0]:
            switch, chunk, start = self.pending
            self.chunk, self.index, self.pending, fresh = chunk, start + obs.tick - switch, None, True
        if self.base is not None:
            self.base.observe(obs.q[:2], base_yaw(obs.q), obs.state[-3:-1])
        if self.chunk is not None and self.index < len(self.chunk):
            self.hold = self.command(self.chunk[self.index])   # past the chunk's end: hold its last
            self.index += 1
        out = self.hold.copy()
        if self.base is not None:                              # the goal offset, walked to
            goal = self.hold[self.move_index]
            out[self.move_index] = self.base.command(goal[:3], float(goal[3]), fresh)
        elif self.min_walk_speed:                              # a slow walk kept above the gait's threshold
            from controllers.base_goal import lift_to_walking_speed

            move = out[self.move_index]
            out[self.move_index[:3]] = lift_to_walking_speed(move[:3], float(move[3]), self.min_walk_speed)
        self.executed.append(out.copy())
        return out

    def command(self, row: np.ndarray) -> np.ndarray:
        """One row of a chunk as the whole-body command (hand-space rows: through the arms' IK)."""
        if self.hands is not None:
            return self.hands.to_joint(row)[0]
        return np.asarray(row, float)

    def predict(self, obs: Observation) -> tuple[np.ndarray, float]:
        """A chunk (H, D) in robot units for this observation, and the seconds it took."""
        rest = None if self.chunk is None or not self.coherent else self.chunk[self.index:]
        from policies.augment import grey_like

        image = grey_like(obs.image) if self.blind else obs.image
        chunk = self.policy.predict_chunk(image, self.model_state(obs), obs.instruction, previous=rest)
        return chunk, self.policy.last_latency_s

    def model_state(self, obs: Observation) -> np.ndarray:
        """The model's state input: the proprioception, then (oracle-perception variant only)
        the privileged target and goal positions."""
        if not self.oracle_perception:
            return obs.state
        return np.concatenate([obs.state, oracle_state(self.inst, obs.scene)])

    def episode_stats(self) -> dict:
        """What a rollout reports about this policy: latency and command smoothness."""
        lat = np.asarray(self.latencies_s)
        return {"chunks": len(lat), "latency_ms_mean": 1e3 * float(lat.mean()) if len(lat) else None,
                "oracle_perception": self.oracle_perception, "arm_space": "hand" if self.hands else "joint",
                "base_space": "goal" if self.base else "velocity", "min_walk_speed": self.min_walk_speed,
                **command_jerk(np.asarray(self.executed), self.joint_channels)}
