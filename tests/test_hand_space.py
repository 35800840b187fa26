"""Hand space: arm commands with their gripper poses, relabelled by FK and reached by IK."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controllers.hand_space import HandSpace, rotation_from_6d
from haf_drake.sim.robots import ROBOTS

# Per robot, the left arm bent with the hand ahead (the right arm mirrors the second joint).
BENT = {"talos": [0.0, 0.3, 0.0, -1.4, 0.0, 0.0, 0.0], "g1": [-0.3, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0]}
# Per robot, how far to the left of the pelvis the nominal left grasp point hangs at least (m).
HANGING_Y = {"talos": 0.2, "g1": 0.1}


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def hands(request):
    from haf_drake.sim.robots import controller_model, load_robot_spec

    return HandSpace(controller_model(load_robot_spec(request.param)))


def _reaches(hands, n=30, seed=0):
    """Joint commands (n, D): the nominal body with each arm swept from near its hanging
    posture (whose shoulder sits inside the IK's limit margin) to the expert's bent one with the
    hand ahead, plus noise."""
    spec = hands.robot.spec
    rng = np.random.default_rng(seed)
    cmd = np.zeros((n, len(spec.channels)))
    for i, c in enumerate(spec.channels):
        if c.joint and c.joint in hands.robot.joint_index:
            cmd[:, i] = hands.robot.q_nominal[hands.robot.joints[hands.robot.joint_index[c.joint]].idx_q]
    s = np.linspace(0.2, 1, n)[:, None]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        bent = np.array(BENT[spec.name]) * [1, sign, 1, 1, 1, 1, 1]
        arm = hands.arm[side]
        cmd[:, arm] = (1 - s) * cmd[:, arm] + s * bent + rng.normal(0, 0.05, (n, 7))
    return cmd


def test_layout_keeps_every_channel_and_adds_the_poses(hands):
    spec = hands.robot.spec
    assert hands.dim == len(spec.channels) + 18
    assert [hands.names[j] for j in hands.joint_columns] == [c.name for c in spec.channels]
    assert hands.names[hands.pose_at["right"]:hands.pose_at["right"] + 3] == ["right_hand_x", "right_hand_y",
                                                                              "right_hand_z"]
    groups = hands.group_slices()
    assert list(groups) == list(spec.group_slices())
    manip = spec.group_slices()["manip"]
    assert groups["manip"] == (manip[0], manip[1] + 18) and groups["move"] == spec.group_slices()["move"]
    assert [spec.channels[i].name for i in hands.arm["left"]] == [f"left_{k}" for k in range(1, 8)]


def test_rotation_from_6d_recovers_rotations():
    R = pin.rpy.rpyToMatrix(0.3, -1.1, 2.0)
    assert np.allclose(rotation_from_6d(np.concatenate([R[:, 0], R[:, 1]])), R)
    noisy = rotation_from_6d(np.concatenate([2 * R[:, 0], R[:, 1] + 0.1 * R[:, 0]]))
    assert np.allclose(noisy.T @ noisy, np.eye(3)) and np.allclose(noisy, R, atol=1e-9)


def test_relabel_then_inverse_kinematics_reaches_the_poses(hands):
    cmd = _reaches(hands)
    h = hands.to_hand(cmd)
    assert np.allclose(hands.joint_part(h), cmd, atol=1e-6)
    # The grasp point of the nominal left arm hangs beside the pelvis, below and to the left.
    p = h[0, hands.pose_at["left"]:hands.pose_at["left"] + 3]
    assert p[1] > HANGING_Y[hands.robot.spec.name] and p[2] < 0.0
    assert np.allclose(hands.to_joint(h), cmd, atol=1e-4)                 # exact joints (float32): nothing to do
    # Joints off by 0.1 rad each (centimetres at the hand): the IK brings the grasp point back.
    off = h.copy()
    for side in hands.sides:
        columns = [hands.joint_columns[i] for i in hands.arm[side]]
        off[:, columns] += np.random.default_rng(1).normal(0, 0.1, (len(h), 7))
    before = hands.to_hand(hands.joint_part(off))
    after = hands.to_hand(hands.to_joint(off))
    for side in hands.sides:
        a = hands.pose_at[side]
        err = lambda x: np.linalg.norm(x[:, a:a + 3] - h[:, a:a + 3], axis=1)   # noqa: E731
        assert err(before).mean() > 0.02
        assert err(after).max() < 0.004


def test_unreachable_pose_keeps_the_predicted_joints(hands):
    cmd = _reaches(hands, n=2)
    h = hands.to_hand(cmd)
    a = hands.pose_at["left"]
    h[:, a:a + 3] += [3.0, 0.0, 0.0]                                      # three metres ahead
    out = hands.to_joint(h)
    assert np.allclose(out[:, hands.arm["left"]], cmd[:, hands.arm["left"]])
    with pytest.raises(ValueError, match="command channels"):
        hands.to_hand(cmd[:, :10])


def test_dataset_relabels_actions(tmp_path):
    """A DemoDataset with the hand-space map gives 43-channel chunks whose joint part is the
    recorded command."""
    from haf_drake.experiments.collect import collect
    from haf_drake.sim.robots import controller_model, load_robot_spec
    from policies.demo_dataset import DemoDataset

    out = tmp_path / "ds"
    collect("toy_storage", 1, out, keep_failed=True, duration=0.5, progress=False)
    hs = HandSpace(controller_model(load_robot_spec("talos")))
    plain = DemoDataset(out, horizon=10)
    mapped = DemoDataset(out, horizon=10, action_map=hs.to_hand, action_names=hs.names)
    assert mapped.action_dim == 43 and mapped.action_names == hs.names
    assert mapped.recorded_action_names == plain.action_names
    assert np.allclose(hs.joint_part(mapped[3]["actions"]), plain[3]["actions"], atol=1e-6)
    assert mapped.compute_normalizer().stats["actions"].mean.shape == (43,)
    with pytest.raises(ValueError, match="go together"):
        DemoDataset(out, action_map=hs.to_hand)
