"""Open-loop metrics of a policy on held-out demonstration episodes, in robot units.

At the decision points of each held-out episode (every `execute` frames, as the closed loop
replans) the policy predicts a chunk from the recorded observation; its executed part is
compared with what the expert commanded next: base velocity RMS (m/s, vx and vy), yaw-rate RMS
(rad/s), arm joint RMS (rad) and the hand position error (m) of the predicted arm targets,
through the robot's forward kinematics with the waist as demonstrated, and the closing hand's
error at each episode's first grasp. `score_m` (hand error, plus one second of base velocity
error, plus the grasp error where there is a grasp; all in metres) is what training keeps its
best weights by and stops on.
With an ablation (`.ablations`) the probe measures what the model reads.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import torch

from controllers.model import RobotModel
from controllers.robot_spec import RobotSpec
from policies.runtime import sample_mean

from .ablations import ablate, check_ablation


def gripper_switches(actions: np.ndarray, spec: RobotSpec) -> list[tuple[int, int, bool]]:
    """(frame, hand index, closing) of every gripper command switch in a (T, D) joint-command
    array, in time order; a gripper channel is open above 0.5."""
    out = []
    for i, ch in enumerate(spec.channels):
        if ch.gripper in spec.hands:
            is_open = actions[:, i] > 0.5
            for t in np.flatnonzero(is_open[:-1] != is_open[1:]) + 1:
                out.append((int(t), list(spec.hands).index(ch.gripper), bool(is_open[t - 1])))
    return sorted(out)


def first_close(actions: np.ndarray, spec: RobotSpec) -> tuple[int, int] | None:
    """(frame, hand index) of the first gripper closing in a (T, D) joint-command array, or None."""
    closes = [(t, hand) for t, hand, closing in gripper_switches(actions, spec) if closing]
    return min(closes) if closes else None


def first_grasps(dataset, spec: RobotSpec, robot: RobotModel, episodes=None) -> np.ndarray:
    """The closing hand's commanded position in the pelvis frame (forward kinematics of the
    commanded joints) at each episode's first grasp, (grasps, 3); episodes without one are left out."""
    probe = OpenLoopProbe(dataset, [], spec, robot)
    out = []
    for ep in range(len(dataset.episodes)) if episodes is None else episodes:
        a = dataset.episode_arrays(ep)["action"]
        if (close := first_close(a, spec)) is not None:
            t, hand = close
            out.append(probe._hands(a[t:t + 1])[0, hand])
    return np.reshape(out, (-1, 3))


def grasp_spread(dataset, spec: RobotSpec, robot: RobotModel) -> dict:
    """How alike a dataset's grasps are, relative to the pelvis: their mean position and the mean
    distance from it (what a model that always reaches to the mean would miss by)."""
    p = first_grasps(dataset, spec, robot)
    if not len(p):
        return {"grasps": 0}
    return {"grasps": len(p), "grasp_mean_m": p.mean(0).round(3).tolist(),
            "grasp_spread_m": float(np.linalg.norm(p - p.mean(0), axis=1).mean())}


class OpenLoopProbe:
    """Args:
        dataset: a `policies.demo_dataset.DemoDataset`.
        episodes: indices (into `dataset.episodes`) of held-out episodes.
        spec, robot: the robot spec and its Pinocchio model (for the hands' forward kinematics).
        execute: commands executed per chunk (decision points every `execute` frames).
        max_points: at most this many decision points (spread over the episodes).
        seed: seed of the sampling noise, the same at every call.
        samples: flow samples averaged into each chunk (`policies.runtime.sample_mean`).
        ablation: one of `ABLATIONS` ("none": the recorded observation).
        hand_space: the `controllers.hand_space.HandSpace` of a hand-space model (its chunks are
            brought to joint commands as the closed loop does, by inverse kinematics).

    For a goal-space base (`controllers.base_goal`) "base_velocity_rms" is the RMS error of the
    planned stance offset, m, in the same channels.
    """

    def __init__(self, dataset, episodes: list[int], spec: RobotSpec, robot: RobotModel, *, execute: int = 40,
                 max_points: int = 48, seed: int = 0, hand_space=None, samples: int = 1,
                 ablation: str = "none"):
        self.dataset, self.spec, self.robot, self.execute, self.seed = dataset, spec, robot, execute, seed
        self.samples = samples
        self.ablation = check_ablation(ablation)
        self.hand_space = hand_space
        points = [(ep, t) for ep in episodes for t in range(0, len(dataset.episode_arrays(ep)["action"]), execute)]
        keep = np.linspace(0, len(points) - 1, min(max_points, len(points))).round().astype(int) if points else []
        self.points = [points[i] for i in sorted(set(keep))]
        names = [ch.name for ch in spec.channels]
        self.i_vxy = [names.index("vx"), names.index("vy")]
        self.i_yaw = names.index("yaw_rate")
        self.i_arm = [i for i, ch in enumerate(spec.channels) if ch.group == "manip" and ch.joint]
        self.joint_q = {i: robot.joints[robot.joint_index[ch.joint]].idx_q
                        for i, ch in enumerate(spec.channels) if ch.joint}
        self.hand_frames = [robot.model.getFrameId(f) for f in spec.hands.values()]
        self.grasps = self._grasp_points(episodes)

    def _grasp_points(self, episodes: list[int]) -> list[tuple[int, int, int, int]]:
        """(episode, decision frame, offset, hand) of each held-out episode's first grasp: the
        decision half a chunk before the expert closes a gripper, scored at the closing frame."""
        out = []
        for ep in episodes:
            a = self.dataset.episode_arrays(ep)["action"]
            if self.hand_space is not None:
                a = self.hand_space.joint_part(a)
            if (close := first_close(a, self.spec)) is not None:
                t, hand = close
                t0 = max(0, t - self.execute // 2)
                out.append((ep, t0, t - t0, hand))
        return out

    def _hands(self, commands: np.ndarray) -> np.ndarray:
        """Hand positions in the base frame (T, hands, 3) for joint commands (T, D)."""
        model, data = self.robot.model, self.robot.model.createData()
        q = pin.neutral(model)
        q[7:] = self.robot.q_nominal[7:]
        out = np.zeros((len(commands), len(self.hand_frames), 3))
        for k, cmd in enumerate(commands):
            for i, iq in self.joint_q.items():
                q[iq] = cmd[i]
            pin.framesForwardKinematics(model, data, q)
            out[k] = [data.oMf[f].translation for f in self.hand_frames]
        return out

    @torch.no_grad()
    def __call__(self, model, normalizer) -> dict:
        if not self.points:
            return {}
        _, pred, true, mask = self._predict(model, normalizer, self.points)
        p, y = pred[mask], true[mask]                       # (valid steps, D)
        # The waist as demonstrated, so the hand error is the arms' alone.
        p_arm = y.copy()
        p_arm[:, self.i_arm] = p[:, self.i_arm]
        hand_err = np.linalg.norm(self._hands(p_arm) - self._hands(y), axis=-1)
        rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
        vel = rms(np.linalg.norm(p[:, self.i_vxy] - y[:, self.i_vxy], axis=-1))
        hand = float(hand_err.mean())
        out = {"base_velocity_rms": vel, "yaw_rate_rms": rms(p[:, self.i_yaw] - y[:, self.i_yaw]),
               "arm_joint_rms": rms(p[:, self.i_arm] - y[:, self.i_arm]), "hand_position_error_m": hand,
               "score_m": hand + vel * 1.0, "decision_points": len(self.points)}
        if self.grasps:
            # The grasp is where the closed loop fails (millimetres decide it), and the averaged
            # hand error barely sees it: it counts in the score as much as both together.
            out["grasp_hand_error_m"] = self._grasp_error(model, normalizer)
            out["score_m"] += out["grasp_hand_error_m"]
        return out

    def _grasp_error(self, model, normalizer) -> float:
        """Mean error of the closing hand at the grasp frames (see `_grasp_points`), m."""
        _, pred, true, _ = self._predict(model, normalizer, [(ep, t0) for ep, t0, _, _ in self.grasps])
        errs = []
        for (_, _, k, hand), pc, yc in zip(self.grasps, pred, true):
            p_arm = yc[k:k + 1].copy()
            p_arm[:, self.i_arm] = pc[k:k + 1, self.i_arm]
            errs.append(float(np.linalg.norm(self._hands(p_arm)[0, hand] - self._hands(yc[k:k + 1])[0, hand])))
        return float(np.mean(errs))

    @torch.no_grad()
    def _predict(self, model, normalizer, points: list[tuple[int, int]]):
        """Items at `points` (episode, frame); the model's chunks and the demonstrated ones (N,
        execute, D) as joint commands, and their masks."""
        was_training = model.training
        model.eval()
        items = [self.dataset[self.dataset.item_index(ep, t)] for ep, t in points]
        obs = {"image": np.stack([it["image"] for it in items]),
               "state": normalizer.normalize("state", np.stack([it["state"] for it in items])),
               "instruction": [it["instruction"] for it in items]}
        out = sample_mean(model, ablate(obs, self.ablation), self.samples, torch.Generator().manual_seed(self.seed))
        model.train(was_training)
        pred = normalizer.unnormalize("actions", out).cpu().numpy()[:, :self.execute]
        true = np.stack([it["actions"] for it in items])[:, :self.execute]
        mask = np.stack([it["action_mask"] for it in items])[:, :self.execute]
        if self.hand_space is not None:              # to joint commands, chunk by chunk as executed
            pred = np.stack([self.hand_space.to_joint(c) for c in pred])
            true = self.hand_space.joint_part(true)
        return items, pred, true, mask
