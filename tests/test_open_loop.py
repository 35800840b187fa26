"""Open-loop probe on held-out episodes: zero for a perfect policy, known errors for a known
offset, and training keeps the best probed weights and stops on patience."""

import numpy as np
import pytest
import torch

from controllers.command import CommandLayout
from haf_drake.experiments.focus import grasp_focus_weights, source_weights, stop_focus_weights, walk_stops
from haf_drake.experiments.open_loop import OpenLoopProbe, gripper_switches
from haf_drake.sim.robots import controller_model, load_robot_spec
from haf_drake.tasks.observation import proprio_names
from policies import checkpoint as ckpt
from policies.demo_dataset import DemoDataset
from policies.factory import build_policy
from policies.layout import ActionLayout
from policies.lerobot import LeRobotWriter
from policies.train import StepBatchSampler, TrainConfig, held_out_episodes, split_dataset, train


@pytest.fixture(scope="module")
def talos():
    spec = load_robot_spec("talos")
    return spec, controller_model(spec)


@pytest.fixture(scope="module")
def demos(tmp_path_factory, talos):
    """Three short Talos-shaped episodes: nominal commands with smooth arm and base motion."""
    spec, robot = talos
    layout = CommandLayout.for_robot(robot)
    root = tmp_path_factory.mktemp("talos_demos")
    w = LeRobotWriter(root, fps=20, robot="talos", task="toy_storage", state_names=proprio_names(robot),
                      action_names=list(layout.names), image_shape=(spec.camera.height, spec.camera.width, 3))
    rng = np.random.default_rng(0)
    for ep in range(3):
        T = 90
        action = np.tile(layout.nominal, (T, 1))
        s = np.linspace(0, 1, T)[:, None]
        action[:, layout.index("vx")] = 0.2 * np.sin(3 * s[:, 0] + ep)
        arm = [i for i, ch in enumerate(spec.channels) if ch.group == "manip" and ch.joint]
        action[:, arm] += 0.3 * np.sin(2 * s + np.arange(len(arm)) + ep)
        if ep == 0:
            action[60:, layout.index("left_gripper")] = 0.0                  # a grasp at frame 60
        if ep == 1:
            action[:50, layout.index("walk")] = 1.0                          # a stop of the walk at 50
        state = rng.normal(size=(T, len(proprio_names(robot))))      # unique rows identify the item
        frames = np.full((T, spec.camera.height, spec.camera.width, 3), 40 * ep, np.uint8)
        w.add_episode(frames, state, action, f"put the toy away {ep}", seed=ep, score=100.0,
                      milestones=[True] * 3, success=True)
    return DemoDataset(root, horizon=100)


class ChunkOracle(torch.nn.Module):
    """Returns the demonstrated chunk of the observed state (plus an offset), normalized."""

    kind = "flow"

    def __init__(self, ds, normalizer, offset):
        super().__init__()
        self.rows = {ds[i]["state"].tobytes(): ds[i]["actions"] for i in range(len(ds))}
        self.normalizer, self.offset = normalizer, offset

    def sample_actions(self, obs, generator=None):
        raw = self.normalizer.unnormalize("state", torch.as_tensor(obs["state"])).numpy().astype(np.float32)
        chunks = [self.rows[min(self.rows, key=lambda k: np.abs(np.frombuffer(k, np.float32) - r).max())]
                  for r in raw]
        return self.normalizer.normalize("actions", torch.as_tensor(np.stack(chunks) + self.offset))


def test_probe_is_zero_for_the_demonstrated_chunk_and_measures_a_known_offset(demos, talos):
    spec, robot = talos
    normalizer = demos.compute_normalizer()
    probe = OpenLoopProbe(demos, [0, 2], spec, robot)
    perfect = probe(ChunkOracle(demos, normalizer, 0.0), normalizer)
    assert perfect["decision_points"] == 6                              # frames 0, 40, 80 of two episodes
    assert probe.grasps == [(0, 40, 20, 0)]                             # decided 20 frames before, left hand
    for key in ("base_velocity_rms", "yaw_rate_rms", "arm_joint_rms", "hand_position_error_m",
                "grasp_hand_error_m"):
        assert perfect[key] == pytest.approx(0.0, abs=1e-4), key
    offset = np.zeros(len(spec.channels), np.float32)
    shoulder = [i for i, ch in enumerate(spec.channels) if ch.group == "manip" and ch.joint][0]
    offset[shoulder] = 0.1                                               # one arm joint, 0.1 rad
    offset[[ch.name for ch in spec.channels].index("vx")] = 0.05
    off = probe(ChunkOracle(demos, normalizer, offset), normalizer)
    n_arm = len([ch for ch in spec.channels if ch.group == "manip" and ch.joint])
    assert off["arm_joint_rms"] == pytest.approx(0.1 / np.sqrt(n_arm), rel=1e-3)
    assert off["base_velocity_rms"] == pytest.approx(0.05, rel=1e-3)
    # 0.1 rad at the shoulder moves one hand by about 0.1 x arm length (0.5-0.6 m); the other stays.
    assert 0.01 < off["hand_position_error_m"] < 0.05
    assert 0.02 < off["grasp_hand_error_m"] < 0.1                       # the moved (left) hand, at the grasp
    assert off["score_m"] == pytest.approx(off["hand_position_error_m"] + 0.05 + off["grasp_hand_error_m"], rel=1e-3)


def test_training_keeps_the_best_probed_weights_and_stops_on_patience(demos, talos, tmp_path):
    spec, robot = talos
    train_ds, val_ds = split_dataset(demos, 0.1, 0, val_episodes=1)
    assert len(held_out_episodes(val_ds)) == 1
    assert not set(held_out_episodes(val_ds)) & set(demos.item_episodes[train_ds.indices].tolist())
    model = build_policy("flow", ActionLayout(spec.group_slices()), demos.state_dim, "tiny", horizon=100,
                         language="learned")
    probe = OpenLoopProbe(demos, held_out_episodes(val_ds), spec, robot, max_points=4)
    cfg = TrainConfig(steps=400, batch_size=4, lr=1e-3, warmup_steps=5, val_every=5, checkpoint_every=1000,
                      progress=False, tensorboard=False, robot="talos")
    summary = train(model, train_ds, cfg, tmp_path, normalizer=demos.compute_normalizer(train_ds.indices),
                    val_dataset=val_ds, probe=probe, patience=1)
    assert summary["stopped_early"] and summary["step"] < 400
    probed = [h for h in summary["history"] if "probe_score" in h]
    assert summary["best_step"] == min(probed, key=lambda h: h["probe_score"])["step"]
    assert ckpt.resolve(tmp_path) == tmp_path / "best"
    assert ckpt.read_meta(tmp_path)["step"] == summary["best_step"]


def test_grasp_focus_weights_the_decisions_around_each_gripper_switch(demos, talos):
    spec, _ = talos
    a = demos.episode_arrays(0)["action"]
    assert gripper_switches(a, spec) == [(60, 0, True)]                  # the left hand closes at 60
    w = grasp_focus_weights(demos, spec, 4.0, before=30, after=5)
    first = demos.item_index(0, 0)
    assert np.all(w[first + 30:first + 66] == 4.0)                       # frames 30-65 of episode 0
    assert w[first + 29] == 1.0 and w[first + 66] == 1.0
    assert np.all(w[demos.item_index(1, 0):] == 1.0)                     # no switch in episodes 1 and 2


def test_stop_focus_weights_the_decisions_before_each_stop_of_the_walk(demos):
    walk = demos.action_names.index("walk")
    assert [walk_stops(demos.episode_arrays(ep)["action"], walk) for ep in range(3)] == [[], [50], []]
    w = stop_focus_weights(demos, 3.0, before=20, after=5)
    first = demos.item_index(1, 0)
    assert np.all(w[first + 30:first + 56] == 3.0)                       # frames 30-55 of episode 1
    assert w[first + 29] == 1.0 and w[first + 56] == 1.0
    assert np.sum(w == 3.0) == 26                                        # nowhere else
    assert np.all(stop_focus_weights(demos, 3.0, before=20, skip=[1]) == 1.0)   # base motion not trained there


def test_source_weights_draw_the_named_folders_items_more_often_and_refuse_an_unknown_folder():
    from types import SimpleNamespace

    ds = SimpleNamespace(episode_sources=["clean", "stance12", "clean"], item_episodes=np.repeat([0, 1, 2], [4, 3, 2]))
    w = source_weights(ds, [("stance12", 3.0)])
    assert w.tolist() == [1, 1, 1, 1, 3, 3, 3, 1, 1]
    assert source_weights(ds, [("stance12", 3.0), ("clean", 0.5)]).tolist() == [0.5] * 4 + [3] * 3 + [0.5] * 2
    with pytest.raises(ValueError, match="no dataset folder named 'stance_12'.*clean, stance12"):
        source_weights(ds, [("stance_12", 3.0)])


def test_weighted_batches_follow_the_weights_and_replay_on_resume():
    w = np.ones(100)
    w[:10] = 9.0                                   # the first 10 items hold half of the weight
    draws = [i for batch in StepBatchSampler(100, 8, 0, 0, 400, w) for i in batch]
    assert 0.4 < np.mean(np.asarray(draws) < 10) < 0.6
    assert all(len(set(b)) == len(b) for b in StepBatchSampler(100, 8, 0, 0, 50, w))   # no repeats in a batch
    resumed = list(StepBatchSampler(100, 8, 0, 200, 210, w))
    assert resumed == list(StepBatchSampler(100, 8, 0, 0, 210, w))[200:]
    with pytest.raises(ValueError, match="positive"):
        StepBatchSampler(100, 8, 0, 0, 1, np.zeros(100))


class Spy(ChunkOracle):
    """A state-keyed chunk oracle that records what it was shown."""

    def sample_actions(self, obs, generator=None):
        self.seen = {k: np.array(obs[k]) for k in ("image", "state")}
        return super().sample_actions(obs, generator)


def test_ablations_reach_the_model_and_leave_the_rest_of_the_observation(demos, talos):
    spec, robot = talos
    normalizer = demos.compute_normalizer()
    seen = {}
    for how in ("none", "image-swap", "image-grey"):
        spy = Spy(demos, normalizer, 0.0)
        out = OpenLoopProbe(demos, [0, 1, 2], spec, robot, ablation=how)(spy, normalizer)
        seen[how] = spy.seen                          # the last call: the grasp decision of episode 0
        # The spy reads only the state, so its chunks and errors are unchanged.
        assert out["hand_position_error_m"] == pytest.approx(0.0, abs=1e-4), how
    full = OpenLoopProbe(demos, [0, 1, 2], spec, robot)
    assert len(full.points) == 9                                         # frames 0, 40, 80 of three episodes
    spy = Spy(demos, normalizer, 0.0)
    OpenLoopProbe(demos, [0, 1, 2], spec, robot, ablation="image-swap")._predict(spy, normalizer, full.points)
    levels = spy.seen["image"].reshape(9, -1).mean(axis=1)
    np.testing.assert_allclose(levels, np.roll([0] * 3 + [40] * 3 + [80] * 3, 4), atol=2)  # H.264 loses a level
    assert np.all(seen["image-grey"]["image"] == 128)
    np.testing.assert_array_equal(seen["image-grey"]["state"], seen["none"]["state"])


def test_ablate_swaps_only_the_oracle_numbers_and_names_the_valid_ablations():
    from haf_drake.experiments.ablations import ORACLE_DIMS, ablate
    from haf_drake.tasks.oracle import ORACLE_NAMES

    assert ORACLE_DIMS == len(ORACLE_NAMES)
    state = np.arange(4 * 10, dtype=np.float32).reshape(4, 10)
    image = np.zeros((4, 2, 2, 3), np.uint8)
    out = ablate({"state": state, "image": image, "instruction": ["a"] * 4}, "oracle-swap")
    np.testing.assert_array_equal(out["state"][:, :4], state[:, :4])
    np.testing.assert_array_equal(out["state"][:, 4:], state[[2, 3, 0, 1], 4:])
    assert out["image"] is image and out["instruction"] == ["a"] * 4
    with pytest.raises(ValueError, match="image-swap"):
        ablate({"state": state, "image": image}, "image-blur")


def test_grasp_spread_finds_each_episodes_first_grasp(demos, talos):
    from haf_drake.experiments.open_loop import first_grasps, grasp_spread

    spec, robot = talos
    p = first_grasps(demos, spec, robot)
    assert p.shape == (1, 3)                                             # only episode 0 closes a gripper
    a = demos.episode_arrays(0)["action"]
    np.testing.assert_allclose(p[0], OpenLoopProbe(demos, [], spec, robot)._hands(a[60:61])[0, 0])
    assert grasp_spread(demos, spec, robot)["grasp_spread_m"] == 0.0
    assert first_grasps(demos, spec, robot, episodes=[1, 2]).shape == (0, 3)
