"""Whole-body coordination metrics on synthetic trajectories whose answers are known."""

import numpy as np
import pytest

from haf_drake.agents.vla_policy import command_jerk
from haf_drake.experiments.coordination import (
    CoordinationMeter,
    cross_correlation_peak,
    high_frequency_share,
    last_rise_before,
    last_stop_before,
    smoothed,
    speed,
    support_margin,
)
from haf_drake.sim.robots import controller_model, load_robot_spec

DT = 0.05


def test_speed_smoothing_and_motion_boundaries():
    t = np.arange(0, 2, DT)
    np.testing.assert_allclose(speed(np.stack([3 * t, 4 * t], 1), DT), 5.0)
    np.testing.assert_allclose(smoothed(np.ones(10), 5), 1.0)          # edges use the samples there are
    moving = np.array([0, 1, 1, 0, 0, 1, 1, 1, 0, 0], bool)
    assert last_rise_before(moving, 9) == 5 and last_rise_before(moving, 3) == 1
    assert last_rise_before(np.zeros(5, bool), 4) is None
    assert last_stop_before(moving, 9) == 8 and last_stop_before(moving, 6) == 7
    assert last_stop_before(np.zeros(5, bool), 4) == 0


def test_support_margin_inside_and_outside():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert support_margin([0.5, 0.5], square) == pytest.approx(0.5)
    assert support_margin([0.9, 0.5], square) == pytest.approx(0.1)
    assert support_margin([1.2, 0.5], square) == pytest.approx(-0.2)


def test_spectrum_jerk_and_cross_correlation():
    t = np.arange(0, 20, DT)
    assert high_frequency_share(np.sin(2 * np.pi * 0.5 * t), 1 / DT) < 0.01
    assert high_frequency_share(np.sin(2 * np.pi * 5.0 * t), 1 / DT) > 0.99
    assert high_frequency_share(np.zeros(100), 1 / DT) is None
    assert command_jerk((t ** 3)[:, None], [0], DT)["jerk_rms"] == pytest.approx(6.0, rel=1e-6)   # d3/dt3 t^3 = 6
    a = np.exp(-((t - 8.0) / 0.5) ** 2)
    b = np.exp(-((t - 9.0) / 0.5) ** 2)                                # b is a, one second later
    rho, lag = cross_correlation_peak(a, b, DT)
    assert rho == pytest.approx(1.0, abs=0.01) and lag == pytest.approx(1.0)
    assert cross_correlation_peak(a, np.ones_like(a), DT) == (None, None)


@pytest.fixture(scope="module")
def robot():
    return controller_model(load_robot_spec("talos"))


def test_a_reach_that_starts_one_second_before_the_base_stops(robot):
    """The base walks at 0.3 m/s until 5 s; the right arm's first joint moves from 4 s to 7 s;
    the right gripper closes at 7.5 s. So the arm leads the stop by 1 s, the pelvis drifts 0.3 m
    during the reach, the waist stays, and the nominal stance keeps the CoM well inside."""
    spec = robot.spec
    T = int(10 / DT)
    t = np.arange(T) * DT
    state_names = [j.name for j in robot.joints] + ["pelvis_z", "pelvis_roll", "pelvis_pitch",
                                                      "base_vx", "base_vy", "base_yaw_rate"]
    action_names = [c.name for c in spec.channels]
    pose_names = [f"pelvis.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    q0 = robot.q_nominal
    state = np.zeros((T, len(state_names)))
    state[:, :robot.na] = q0[7:]
    vx = np.where(t < 5.0, 0.3, 0.0)
    state[:, state_names.index("base_vx")] = vx
    poses = np.zeros((T, 7))
    poses[:, 0] = q0[0] + np.cumsum(vx) * DT
    poses[:, 2], poses[:, 3] = q0[2], 1.0
    action = np.tile(np.asarray([0.0] * len(action_names)), (T, 1))
    i_arm = action_names.index("right_1")
    action[:, i_arm] = np.clip((t - 4.0) / 3.0, 0, 1) * 0.6                  # 0.2 rad/s from 4 s to 7 s
    for side in ("left", "right"):
        action[:, action_names.index(f"{side}_gripper")] = 1.0
    action[t >= 7.5, action_names.index("right_gripper")] = 0.0

    m = CoordinationMeter(robot, state_names, action_names, pose_names)
    out = m(state, action, poses)
    (reach,) = out["reaches"]
    assert reach["t_close_s"] == pytest.approx(7.5) and reach["hand"] == list(spec.hands).index("right")
    assert reach["arm_lead_s"] == pytest.approx(1.0, abs=0.15)
    assert reach["base_drift_m"] == pytest.approx(0.3, abs=0.03)
    assert reach["waist_pitch_change_rad"] == 0.0
    assert 0.03 < reach["com_margin_min_m"] < 0.2
    assert out["arm_lead_s"] == reach["arm_lead_s"]
    assert out["jerk_rms"]["head"] == 0.0 and out["jerk_rms"]["manip"] > 0.0
    # The arms' motion (4-7 s) follows the base's (0-5 s): the peak is at a positive lag.
    assert out["base_arm_xcorr"] > 0 and out["base_arm_xcorr_lag_s"] > 1.0


def test_a_recording_of_another_robot_is_refused(robot):
    with pytest.raises(ValueError, match="channels"):
        CoordinationMeter(robot, [j.name for j in robot.joints] + ["base_vx", "base_vy"], ["vx", "vy"],
                          [f"pelvis.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")])


def test_a_reach_miss_splits_into_the_command_and_its_tracking(robot):
    """The right arm is commanded 0.3 rad off the measured joints and an item's grasp point lies
    2 cm above where the command puts the gripper: the command misses by 2 cm, the tracking error
    is the commanded-to-measured distance, and the hand's miss is the measured gripper's."""
    import pinocchio as pin
    spec = robot.spec
    T = int(4 / DT)
    state_names = [j.name for j in robot.joints] + ["base_vx", "base_vy"]
    action_names = [c.name for c in spec.channels]
    q0 = robot.q_nominal
    state = np.zeros((T, len(state_names)))
    state[:, :robot.na] = q0[7:]
    action = np.zeros((T, len(action_names)))
    for i, c in enumerate(spec.channels):
        if c.joint and c.joint in robot.joint_index:
            action[:, i] = q0[robot.joints[robot.joint_index[c.joint]].idx_q]
    i_arm = action_names.index("right_1")
    action[:, i_arm] += np.clip(np.arange(T) * DT - 1.0, 0, 1) * 0.3           # moves from 1 s to 2 s
    for side in ("left", "right"):
        action[:, action_names.index(f"{side}_gripper")] = 1.0
    action[int(3 / DT):, action_names.index("right_gripper")] = 0.0
    pelvis = list(q0[:3]) + [q0[6], q0[3], q0[4], q0[5]]                       # x y z qw qx qy qz
    gripper = spec.grippers["right"]

    def gripper_point(q):
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, q)
        return data.oMf[robot.model.getFrameId(gripper.frame)].act(np.asarray(gripper.grasp_point, float))

    q_cmd = q0.copy()
    q_cmd[robot.joints[robot.joint_index[spec.channels[i_arm].joint]].idx_q] += 0.3
    commanded, measured = gripper_point(q_cmd), gripper_point(q0)
    target = commanded + [0.0, 0.0, 0.02]
    item = [0.5, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0]                                 # its frame, world-aligned
    pose_names = [f"{n}.{c}" for n in ("pelvis", "toy") for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    poses = np.tile(np.array(pelvis + item), (T, 1))
    meter = CoordinationMeter(robot, state_names, action_names, pose_names,
                              {"toy": [target - np.array(item[:3])], "absent": [np.zeros(3)]})
    (reach,) = meter(state, action, poses)["reaches"]
    assert reach["command_miss_m"] == pytest.approx(0.02, abs=1e-9)
    assert reach["tracking_m"] == pytest.approx(np.linalg.norm(commanded - measured), abs=1e-9)
    assert reach["tracking_m"] > 0.05
    assert reach["hand_miss_m"] == pytest.approx(np.linalg.norm(target - measured), abs=1e-9)
    # the pelvis faces +x: its heading frame is the world's, shifted to the pelvis
    assert np.subtract(reach["item_H_m"], reach["command_H_m"]) == pytest.approx([0.0, 0.0, 0.02], abs=1e-9)
    assert reach["item_H_m"] == pytest.approx(target - q0[:3], abs=1e-9)
    pan = state_names.index(spec.channels[spec.channel_index("pan")].joint)
    assert reach["head_pan_rad"] == state[int(3 / DT), pan]                    # the head pan at the close
    (blind,) = CoordinationMeter(robot, state_names, action_names, pose_names)(state, action, poses)["reaches"]
    assert blind["hand_miss_m"] is None and blind["tracking_m"] == pytest.approx(reach["tracking_m"])


def test_reach_compensation_is_the_slope_of_the_command_on_the_item():
    """A reach that goes where the item is follows it with slope 1, one that goes to the same
    place whatever the item's with 0, one that makes up for a third of it with 1/3; fewer than
    three reaches say nothing."""
    from haf_drake.experiments.coordination import reach_compensation

    rng = np.random.default_rng(0)
    items = np.column_stack([0.43 + rng.uniform(-0.1, 0.1, 8), -0.15 + rng.uniform(-0.1, 0.1, 8), np.full(8, -0.36)])

    def reaches(command):
        return [{"item_H_m": list(i), "command_H_m": list(c)} for i, c in zip(items, command)]

    follows = reach_compensation(reaches(items))
    assert follows["forward"] == pytest.approx(1.0) and follows["left"] == pytest.approx(1.0)
    assert follows["reaches"] == 8 and follows["item_sd_m"][0] == pytest.approx(items[:, 0].std())
    fixed = reach_compensation(reaches(np.tile([0.45, -0.15, -0.36], (8, 1))) + [None, {"item_H_m": None}])
    assert fixed["forward"] == pytest.approx(0.0, abs=1e-12) and fixed["reaches"] == 8
    third = reach_compensation(reaches(items / 3 + 0.1))
    assert third["forward"] == pytest.approx(1 / 3) and third["left"] == pytest.approx(1 / 3)
    assert reach_compensation(reaches(items)[:2]) is None


def test_reach_gaze_tells_a_reach_to_the_item_from_a_reach_to_where_the_head_looks():
    """With the head pan carrying the item's offset as the expert's gaze does (1.2 rad/m) plus its
    own error, a reach to the item fits (1, 0) on (item, pan) and one to the pan's reading of it
    (0, 1/1.2); fewer than four reaches with a pan say nothing."""
    from haf_drake.experiments.coordination import reach_gaze

    rng = np.random.default_rng(1)
    left = rng.uniform(-0.25, 0.0, 10)
    pan = 1.2 * left + rng.normal(0.0, 0.08, 10)

    def reaches(command_left):
        return [{"item_H_m": [0.5, y, -0.4], "command_H_m": [0.45, c, -0.4], "head_pan_rad": p}
                for y, c, p in zip(left, command_left, pan)]

    to_item = reach_gaze(reaches(left - 0.02))
    assert to_item["command_left_on"]["item_left"] == pytest.approx(1.0)
    assert to_item["command_left_on"]["head_pan"] == pytest.approx(0.0, abs=1e-9)
    assert to_item["head_pan_on_item_left"] == pytest.approx(np.polyfit(left, pan, 1)[0]) and to_item["reaches"] == 10
    to_pan = reach_gaze(reaches(pan / 1.2) + [None, {"item_H_m": None}])
    assert to_pan["command_left_on"]["head_pan"] == pytest.approx(1 / 1.2)
    assert to_pan["command_left_on"]["item_left"] == pytest.approx(0.0, abs=1e-9) and to_pan["reaches"] == 10
    assert reach_gaze(reaches(left)[:3]) is None
