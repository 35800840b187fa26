"""A VLA checkpoint in the task loop: receding-horizon chunks and the latency model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from haf_drake.agents.registry import make_policy
from haf_drake.agents.vla_policy import ChunkedVLAPolicy


class FakeLoaded:
    """Chunks whose rows are (call number, step index), with a set latency."""

    kind, horizon = "haf", 100

    def __init__(self, latency_s: float):
        self.calls, self.last_latency_s, self.latency_s = 0, float("nan"), latency_s
        self.previous = []                       # what each call was given as the previous chunk's rest

    def predict_chunk(self, image, state, instruction, previous=None):
        self.calls += 1
        self.previous.append(previous)
        self.last_latency_s = self.latency_s
        return np.stack([np.full(2, 1000 * self.calls + k, float) for k in range(self.horizon)])


def _run(latency, measured_s, ticks=100, **kw):
    """The commands played over `ticks`, and the fake checkpoint that made them."""
    from types import SimpleNamespace

    policy = ChunkedVLAPolicy("unused", latency=latency, **kw)
    policy.policy = FakeLoaded(measured_s)
    policy.layout = SimpleNamespace(nominal=np.zeros(2))
    policy.chunk, policy.index, policy.pending, policy.hold = None, 0, None, np.zeros(2)
    out = []
    for tick in range(ticks):
        obs = SimpleNamespace(tick=tick, image=np.zeros((4, 4, 3), np.uint8) if policy.wants_image(tick) else None,
                              state=np.zeros(3), instruction="x")
        out.append(policy.act(obs)[0])
    return np.array(out), policy.policy


def _played(latency, measured_s, ticks=100):
    return _run(latency, measured_s, ticks)[0]


def test_receding_horizon_without_latency():
    played = _played("none", 0.3)
    assert list(played[:3]) == [1000, 1001, 1002]
    assert played[39] == 1039 and played[40] == 2000 and played[80] == 3000   # first 40 of each chunk


def test_latency_keeps_the_old_chunk_then_skips_the_stale_start():
    played = _played("measured", 0.12)          # 0.12 s = 3 ticks
    assert list(played[:4]) == [0, 0, 0, 1003]  # nothing to play before the first chunk lands
    assert list(played[40:44]) == [1040, 1041, 1042, 2003]
    assert list(_played(0.05, 99.0)[40:42]) == [1040, 2001]   # a configured latency overrides the measurement


def test_coherent_sampling_hands_the_unexecuted_rows_on():
    _, loaded = _run("none", 0.3, ticks=81, samples=8, coherent=4)
    first, second, third = loaded.previous
    assert first is None                                       # nothing planned before the first chunk
    assert second[:, 0].tolist() == list(range(1040, 1100))    # chunk 1's rows 40-99, for ticks 40-99
    assert third[0, 0] == 2040
    _, plain = _run("none", 0.3, ticks=41, samples=8)
    assert plain.previous == [None, None]                      # without coherent: nothing handed on
    with pytest.raises(ValueError, match="coherent 8"):
        ChunkedVLAPolicy("unused", samples=8, coherent=8)


def test_bad_policy_names():
    with pytest.raises(ValueError, match="valid: scripted, haf:RUN"):
        make_policy("pi0", 0)
    with pytest.raises(FileNotFoundError, match="no run folder"):
        make_policy("haf:/nonexistent/run", 0)
    with pytest.raises(ValueError, match="latency"):
        ChunkedVLAPolicy("x", latency="sometimes")


def test_tiny_checkpoint_drives_the_task_loop(tmp_path):
    """An untrained tiny flow VLA in the closed loop: the camera is rendered, chunks are sampled
    on schedule and every command reaching the controller is finite."""
    from haf_drake.sim.robots import load_robot_spec
    from haf_drake.tasks.rollout import run_task_episode
    from policies import checkpoint as ckpt
    from policies.factory import build_policy
    from policies.layout import ActionLayout
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    spec = load_robot_spec("talos")
    layout = ActionLayout(spec.group_slices())
    torch.manual_seed(0)
    model = build_policy("flow", layout, 38, "tiny", horizon=100)
    stats = compute_stats(SyntheticChunkDataset(layout, 38, horizon=100, size=8))
    ckpt.save_checkpoint(tmp_path / "run" / "checkpoints" / "step_00000001", model, stats, "talos", step=1)
    policy = make_policy(f"flow:{tmp_path / 'run'}", 0)
    result = run_task_episode("toy_storage", 0, policy, duration=2.2, record=True)
    assert len(policy.latencies_s) == 2                      # ticks 0 and 40
    assert np.all(np.isfinite(result.recording["action"]))
    assert result.recording["frames"].std() > 5
    with pytest.raises(ValueError, match="holds a 'flow' model, not 'haf'"):
        run_task_episode("toy_storage", 0, make_policy(f"haf:{tmp_path / 'run'}", 0), duration=0.1)


def test_oracle_checkpoint_reads_the_privileged_target(tmp_path):
    """An oracle-perception checkpoint gets the proprioception plus the target's and goal's
    positions in the heading frame; the rollout says it was an oracle."""
    from haf_drake.sim.robots import load_robot_spec
    from haf_drake.tasks.oracle import ORACLE_KEY
    from haf_drake.tasks.rollout import run_task_episode
    from policies import checkpoint as ckpt
    from policies.factory import build_policy
    from policies.layout import ActionLayout
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    layout = ActionLayout(load_robot_spec("talos").group_slices())
    model = build_policy("flow", layout, 44, "tiny", horizon=100)
    model.state_features = {"observation.state": 38, ORACLE_KEY: 6}
    stats = compute_stats(SyntheticChunkDataset(layout, 44, horizon=100, size=8))
    ckpt.save_checkpoint(tmp_path / "run" / "checkpoints" / "step_00000001", model, stats, "talos", step=1)
    policy = make_policy(f"flow:{tmp_path / 'run'}", 0)
    seen = []
    predict = policy.predict

    def spy(obs):
        seen.append(policy.model_state(obs))
        return predict(obs)

    policy.predict = spy
    run_task_episode("toy_storage", 0, policy, duration=0.2)
    assert len(seen) == 1 and seen[0].shape == (44,)
    assert 0.6 < seen[0][38] < 0.9 and seen[0][42] < -1.0      # toy ahead, storage box on the right
    assert policy.episode_stats()["oracle_perception"] is True
    # Blind: the oracle numbers as before, a grey image in place of the rendered one.
    blind = make_policy(f"flow:{tmp_path / 'run'}", 0, blind=True)
    images = []
    blind.reset = _wrap_reset(blind, images)
    run_task_episode("toy_storage", 0, blind, duration=0.2)
    assert len(images) == 1 and images[0].shape[-1] == 3 and np.all(images[0] == 128)
    vision = build_policy("flow", layout, 38, "tiny", horizon=100)
    ckpt.save_checkpoint(tmp_path / "vision" / "checkpoints" / "step_00000001", vision,
                         compute_stats(SyntheticChunkDataset(layout, 38, horizon=100, size=8)), "talos", step=1)
    with pytest.raises(ValueError, match="vision model"):
        make_policy(f"flow:{tmp_path / 'vision'}", 0, blind=True)
    with pytest.raises(ValueError, match="blind is a setting of a flow or HAF VLA"):
        make_policy("scripted", 0, blind=True)


def _wrap_reset(policy, images):
    """Once the checkpoint is loaded on reset, record every image its model is given."""
    reset = policy.reset

    def wrapped(*a, **kw):
        reset(*a, **kw)
        predict_chunk = policy.policy.predict_chunk

        def spy(image, *rest, **kw2):
            images.append(np.array(image))
            return predict_chunk(image, *rest, **kw2)

        policy.policy.predict_chunk = spy
    return wrapped


def test_command_jerk_of_known_streams():
    from haf_drake.agents.vla_policy import command_jerk

    t = np.arange(40) * 0.05
    cubic = np.stack([t**3, np.full_like(t, 2.0), 5 * t], 1)    # jerk 6 on channel 0, 0 elsewhere
    j = command_jerk(cubic, [0], dt=0.05)
    assert j["jerk_rms"] == pytest.approx(6.0, rel=1e-6) and j["jerk_max"] == pytest.approx(6.0, rel=1e-6)
    assert command_jerk(cubic, [1, 2], dt=0.05)["jerk_rms"] == pytest.approx(0.0, abs=1e-6)
    assert command_jerk(cubic[:3], [0])["jerk_rms"] is None                # too short to tell


def test_hand_space_chunk_reaches_its_poses_through_ik():
    """A hand-space chunk whose joints are off by 0.1 rad but whose gripper poses are right:
    the commands reaching the controller are joints that put the grippers at those poses."""
    from controllers.hand_space import HandSpace
    from haf_drake.sim.robots import controller_model, load_robot_spec
    from haf_drake.tasks.rollout import run_task_episode

    spec = load_robot_spec("talos")
    hands = HandSpace(controller_model(spec))
    robot = hands.robot
    target = np.array([robot.q_nominal[robot.joints[robot.joint_index[c.joint]].idx_q]
                       if c.joint in robot.joint_index else 0.0 for c in spec.channels])
    for side, sign in (("left", 1.0), ("right", -1.0)):
        target[hands.arm[side]] = [0.1, 0.3 * sign, 0.0, -1.4, 0.0, 0.1, 0.0]   # hand ahead, elbow bent
    row = hands.to_hand(target[None])[0]
    arms = [hands.joint_columns[i] for s in hands.sides for i in hands.arm[s]]
    row[arms] += 0.1

    class HandChunks(FakeLoaded):
        kind, meta = "flow", {"arm_space": "hand", "state_dim": 38, "model_kind": "flow"}

        def predict_chunk(self, image, state, instruction, previous=None):
            self.last_latency_s = 0.0
            return np.tile(row, (self.horizon, 1))

    policy = ChunkedVLAPolicy("unused", policy=HandChunks(0.0))
    run_task_episode("toy_storage", 0, policy, duration=0.2)
    executed = np.array(policy.executed)
    assert executed.shape == (4, len(spec.channels)) and policy.episode_stats()["arm_space"] == "hand"
    reached = hands.to_hand(executed[-1:])[0]
    for side in hands.sides:
        a = hands.pose_at[side]
        assert np.linalg.norm(reached[a:a + 3] - row[a:a + 3]) < 0.003
    arm_channels = [i for s in hands.sides for i in hands.arm[s]]
    assert np.abs(executed[-1, arm_channels] - hands.joint_part(row)[arm_channels]).max() > 0.05   # IK moved them


def test_checkpoint_trained_on_other_channel_names_is_refused(tmp_path):
    """A checkpoint records the channel names it was trained on; a reordered state is refused
    by name before any rollout, the matching order loads."""
    from haf_drake.sim.robots import controller_model, load_robot_spec
    from haf_drake.tasks.observation import proprio_names
    from haf_drake.tasks.rollout import run_task_episode
    from policies import checkpoint as ckpt
    from policies.factory import build_policy
    from policies.layout import ActionLayout
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    spec = load_robot_spec("talos")
    names = proprio_names(controller_model(spec))
    layout = ActionLayout(spec.group_slices())
    stats = compute_stats(SyntheticChunkDataset(layout, 38, horizon=100, size=8))
    for run, state in (("swapped", names[:12] + [names[13], names[12]] + names[14:]), ("same", names)):
        model = build_policy("flow", layout, 38, "tiny", horizon=100)
        model.channel_names = {"state": state, "actions": [c.name for c in spec.channels]}
        ckpt.save_checkpoint(tmp_path / run / "checkpoints" / "step_00000001", model, stats, "talos", step=1)
    with pytest.raises(ckpt.CheckpointMismatch, match="state channel 12 differs: trained on 'torso_2_joint'"):
        run_task_episode("toy_storage", 0, make_policy(f"flow:{tmp_path / 'swapped'}", 0), duration=0.1)
    assert ckpt.read_meta(tmp_path / "same")["channel_names"]["state"] == names
    run_task_episode("toy_storage", 0, make_policy(f"flow:{tmp_path / 'same'}", 0), duration=0.1)


class SlowingWalk(FakeLoaded):
    """Move rows (vx, vy, yaw_rate, walk): a walk decelerating to 5 mm/s, then the flag down."""

    kind, horizon = "flow", 60

    def predict_chunk(self, image, state, instruction, previous=None):
        self.last_latency_s = 0.0
        vx = np.linspace(0.1, 0.005, self.horizon)
        walk = (np.arange(self.horizon) < 50).astype(float)
        return np.stack([vx, -0.25 * vx, np.zeros(self.horizon), walk], axis=1)


def test_a_slow_learned_walk_is_lifted_above_the_gaits_threshold_until_its_flag_drops():
    from types import SimpleNamespace

    policy = ChunkedVLAPolicy("unused", execute=60, min_walk_speed=0.04)
    policy.policy, policy.move_index, policy.base = SlowingWalk(0.0), [0, 1, 2, 3], None
    policy.layout = SimpleNamespace(nominal=np.zeros(4))
    policy.chunk, policy.index, policy.pending, policy.hold, policy.joint_channels = None, 0, None, np.zeros(4), [0]
    played = np.array([policy.act(SimpleNamespace(tick=k, image=np.zeros((4, 4, 3), np.uint8), state=np.zeros(3),
                                                  instruction="x")) for k in range(60)])
    planned = SlowingWalk(0.0).predict_chunk(None, None, None)
    walking = planned[:, 3] == 1
    assert np.all(played[walking, 0] >= 0.04 - 1e-12) and planned[49, 0] < 0.025  # the slow end, lifted
    np.testing.assert_allclose(played[:, 1] / played[:, 0], -0.25)                # ... in its own direction
    fast = planned[:, 0] > 0.04
    np.testing.assert_array_equal(played[fast], planned[fast])                      # faster walks untouched
    np.testing.assert_array_equal(played[~walking], planned[~walking])              # and a dropped flag
    assert policy.episode_stats()["min_walk_speed"] == 0.04
    with pytest.raises(ValueError, match="min_walk_speed -1"):
        ChunkedVLAPolicy("unused", min_walk_speed=-1.0)
    with pytest.raises(ValueError, match="setting of a VLA"):
        make_policy("scripted", 0, min_walk_speed=0.04)
