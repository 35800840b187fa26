"""Goal space for the base: relabelled demonstrations, and the tracker that walks to the goal."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base_goal import (
    SETTLE_FRAMES,
    STOP_TOLERANCE_M,
    STOP_TOLERANCE_RAD,
    WALK_GRACE_S,
    BaseGoalTracker,
    GoalSpace,
    PelvisFilter,
    goal_labels,
)
from controllers.rotations import wrap_angle

DT = 0.05


def _walk_episode(T=120, on=(10, 60), v=0.2, yaw_rate=0.01):
    """A straight walk along a turning heading: actions (vx, vy, yaw_rate, walk) and the pelvis."""
    action = np.zeros((T, 4), np.float32)
    xy, yaw, v_H = np.zeros((T, 2)), np.zeros(T), np.zeros((T, 2))
    for t in range(1, T):
        walking = on[0] <= t - 1 < on[1]
        yaw[t] = yaw[t - 1] + (yaw_rate * DT if walking else 0.0)
        v_H[t] = [v if walking else 0.0, 0.0]
        xy[t] = xy[t - 1] + DT * v_H[t, 0] * np.array([np.cos(yaw[t]), np.sin(yaw[t])])
    action[on[0]:on[1]] = [v, 0.0, yaw_rate, 1.0]
    return action, xy, yaw, v_H


def test_goal_labels_are_the_filtered_stance_the_walk_ends_at_in_the_pelvis_heading_frame():
    action, xy, yaw, v_H = _walk_episode()
    out = goal_labels(action, xy, yaw, v_H, [0, 1, 2], 3)
    f = PelvisFilter()
    p = np.stack([f.update(xy[t], yaw[t], v_H[t]) for t in range(len(xy))])
    for k in (10, 30, 59):
        d = p[60] - p[k]
        c, s = np.cos(yaw[k]), np.sin(yaw[k])
        np.testing.assert_allclose(out[k, :2], [c * d[0] + s * d[1], -s * d[0] + c * d[1]], atol=1e-6)
        assert out[k, 2] == pytest.approx(wrap_angle(yaw[60 + SETTLE_FRAMES - 1] - yaw[k]), abs=1e-6)
    assert out[10, 0] > 0.4 and out[59, 0] < out[30, 0] < out[10, 0]           # shrinks to the stance
    assert np.all(out[:10, :3] == 0) and np.all(out[60:, :3] == 0)              # zero outside the walk
    np.testing.assert_array_equal(out[:, 3], action[:, 3])                      # the walk flag kept
    assert np.all(action[10:60, 0] == 0.2)                                      # the input untouched


def test_goal_space_reads_its_channels_by_name_and_refuses_data_without_them():
    names = ["vx", "vy", "yaw_rate", "pelvis_height", "walk", "pan"]
    space = GoalSpace(names, ["q1", "base_vx", "base_vy", "base_yaw_rate"],
                      ["pelvis.x", "pelvis.y", "pelvis.z", "pelvis.qw", "pelvis.qx", "pelvis.qy", "pelvis.qz"])
    assert space.names == ["goal_x", "goal_y", "goal_yaw", "pelvis_height", "walk", "pan"]
    with pytest.raises(ValueError, match="recorded poses"):
        GoalSpace(names, ["base_vx", "base_vy"], ["toy.x"])
    action, xy, yaw, v_H = _walk_episode()
    half = yaw / 2
    poses = np.column_stack([xy, np.zeros(len(xy)), np.cos(half), 0 * half, 0 * half, np.sin(half)])
    state = np.column_stack([np.zeros(len(xy)), v_H, np.zeros(len(xy))])
    full = np.column_stack([action[:, :3], np.zeros(len(xy)), action[:, 3], np.ones(len(xy))])
    out = space.to_goal(full, {"observation.privileged.object_poses": poses, "observation.state": state})
    np.testing.assert_allclose(out[:, :3], goal_labels(action, xy, yaw, v_H, [0, 1, 2], 3)[:, :3], atol=1e-6)


def test_a_normalizer_takes_other_statistics_for_some_channels_only():
    from policies.normalize import FeatureStats, Normalizer

    mine = Normalizer({"actions": FeatureStats.from_samples(np.random.default_rng(0).normal(size=(50, 5)))})
    theirs = Normalizer({"actions": FeatureStats.from_samples(np.random.default_rng(1).normal(3, 2, size=(50, 5)))})
    mixed = mine.with_channels("actions", theirs, [0, 2]).stats["actions"]
    for f in ("mean", "std", "q01", "q99"):
        np.testing.assert_array_equal(getattr(mixed, f)[[0, 2]], getattr(theirs.stats["actions"], f)[[0, 2]])
        np.testing.assert_array_equal(getattr(mixed, f)[[1, 3, 4]], getattr(mine.stats["actions"], f)[[1, 3, 4]])
    short = Normalizer({"actions": FeatureStats.from_samples(np.zeros((4, 3)))})
    with pytest.raises(ValueError, match="3 dimensions"):
        mine.with_channels("actions", short, [0])


def test_the_state_entries_a_model_must_not_see_normalize_to_zero():
    from policies.normalize import FeatureStats, Normalizer

    norm = Normalizer({"state": FeatureStats.from_samples(np.random.default_rng(0).normal(2, 1, size=(50, 4)))})
    hidden = norm.without("state", [1, 3])
    x = np.array([[5.0, 0.3, -2.0, 0.7], [1.0, 9.0, 4.0, -8.0]])
    out = hidden.normalize("state", x)
    assert np.abs(out[:, [1, 3]]).max() < 1e-7 and hidden.unseen("state") == [1, 3] and norm.unseen("state") == []
    np.testing.assert_allclose(out[:, [0, 2]], norm.normalize("state", x)[:, [0, 2]])
    restored = Normalizer.from_dict(hidden.to_dict())                 # it rides in the checkpoint
    assert restored.unseen("state") == [1, 3]


def _drive(tracker, goal, ticks=600, walk=1.0):
    """A point robot that moves as commanded, each 2 s chunk offering the world `goal` (x, y, yaw) as
    seen from where it stands; its pose at the end, the last command and the ticks run."""
    xy, yaw, cmd = np.zeros(2), 0.0, None
    tracker.reset()
    for k in range(ticks):
        c, s = np.cos(yaw), np.sin(yaw)
        v_H = np.zeros(2) if cmd is None else np.array(cmd[:2])
        tracker.observe(xy, yaw, v_H)
        d = goal[:2] - tracker.filter.position
        offset = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(goal[2] - yaw)])
        cmd = tracker.command(offset, walk, new_chunk=k % 40 == 0)
        xy = xy + DT * np.array([c * cmd[0] - s * cmd[1], s * cmd[0] + c * cmd[1]])
        yaw = yaw + DT * cmd[2]
        if k > 0 and cmd[3] == 0.0:
            break
    return xy, yaw, cmd, k


def test_the_tracker_walks_to_the_latched_goal_and_stops_there():
    tracker = BaseGoalTracker(DT)
    goal = np.array([0.8, 0.3, 0.4])
    xy, yaw, cmd, ticks = _drive(tracker, goal, ticks=1)
    assert tracker.phase == "turn" and cmd[3] == 1.0 and cmd[2] > 0          # a far goal: turned to first
    xy, yaw, cmd, ticks = _drive(tracker, goal)
    assert cmd[3] == 0.0 and ticks < 599 and tracker.phase == "reached"
    assert np.linalg.norm(xy - goal[:2]) < STOP_TOLERANCE_M + 0.005
    assert abs(wrap_angle(yaw - goal[2])) < STOP_TOLERANCE_RAD + 0.005
    # Near goals are crept to at the gait's least walking speed, never below it.
    tracker.reset()
    tracker.observe(np.zeros(2), 0.0, np.zeros(2))
    vx, vy, wz, walk = tracker.command(np.array([0.03, 0.0, 0.0]), 1.0, True)
    assert walk == 1.0 and vx == pytest.approx(0.04) and tracker.phase == "final"


def test_the_tracker_stands_for_a_dropped_walk_flag_a_goal_within_tolerance_and_a_nan():
    tracker = BaseGoalTracker(DT)
    for offset, walk in (([0.5, 0.0, 0.0], 0.3), ([0.004, 0.0, 0.01], 1.0), ([np.nan, 0.0, 0.0], 1.0)):
        tracker.reset()
        tracker.observe(np.zeros(2), 0.0, np.zeros(2))
        assert tracker.command(np.array(offset), walk, True) == (0.0, 0.0, 0.0, 0.0)
    # A walk under way goes on to its goal when the policy's flag drops, for WALK_GRACE_S at most.
    tracker.reset()
    tracker.observe(np.zeros(2), 0.0, np.zeros(2))
    assert tracker.command(np.array([0.2, 0.0, 0.0]), 1.0, True)[3] == 1.0
    grace = round(WALK_GRACE_S / DT)
    flags = [tracker.command(np.array([0.2, 0.0, 0.0]), 0.0, k % 40 == 0)[3] for k in range(grace + 1)]
    assert flags[:grace] == [1.0] * grace and flags[grace] == 0.0 and tracker.phase == "stand"


def test_a_goal_space_chunk_walks_talos_to_its_stance():
    """Closed loop in Drake: one chunk asking for a stance 0.25 m ahead and 0.05 m left; the
    tracker's velocity commands walk the humanoid there and end the walk."""
    from haf_drake.agents.vla_policy import ChunkedVLAPolicy
    from haf_drake.tasks.rollout import run_task_episode

    class GoalChunk:
        kind, horizon = "flow", 200
        meta = {"base_space": "goal", "state_dim": 38, "model_kind": "flow"}
        last_latency_s = 0.0

        def predict_chunk(self, image, state, instruction, previous=None):
            row = policy.layout.nominal.copy()
            row[move] = [0.25, 0.05, 0.0, 1.0]
            return np.tile(row, (self.horizon, 1))

    policy = ChunkedVLAPolicy("unused", policy=GoalChunk(), execute=200)
    seen = []
    act = policy.act
    policy.act = lambda obs: seen.append(obs.q[:2].copy()) or act(obs)
    move = []
    reset = policy.reset

    def reset_and_index(inst, layout, robot):
        reset(inst, layout, robot)
        move.extend(layout.index(n) for n in ("vx", "vy", "yaw_rate", "walk"))

    policy.reset = reset_and_index
    result = run_task_episode("toy_storage", 0, policy, duration=9.0)
    executed = np.array(policy.executed)
    walk, vx = executed[:, move[3]], executed[:, move[0]]
    assert walk[:5].max() == 1.0 and walk[-1] == 0.0 and not result.summary.fell
    assert 0.04 <= vx.max() <= 0.3 + 1e-9
    assert policy.episode_stats()["base_space"] == "goal"
    start, end, goal = seen[0], seen[-1], policy.base.goal
    assert 0.2 < goal[0] - start[0] < 0.3 and 0.0 < goal[1] - start[1] < 0.1
    # Stood within 5 cm of the goal, feet together (1.2 cm behind, 3.3 cm beside: the walk ends on
    # the filtered pelvis, as the expert's, and the stop steps bring it to the middle of the feet).
    assert np.linalg.norm(end - goal[:2]) < 0.05


def test_a_walk_command_under_the_walking_speed_is_scaled_up_in_its_direction_only_while_walking():
    from controllers.base_goal import lift_to_walking_speed

    np.testing.assert_allclose(lift_to_walking_speed(np.array([0.01, -0.005, 0.002]), 1.0, 0.04), [0.04, -0.02, 0.008])
    np.testing.assert_array_equal(lift_to_walking_speed(np.array([0.01, 0.0, 0.0]), 0.0, 0.04), [0.01, 0.0, 0.0])
    np.testing.assert_array_equal(lift_to_walking_speed(np.array([0.0, 0.0, 0.05]), 1.0, 0.04), [0.0, 0.0, 0.05])
    np.testing.assert_array_equal(lift_to_walking_speed(np.zeros(3), 1.0, 0.04), np.zeros(3))   # no direction
    assert np.isnan(lift_to_walking_speed(np.array([np.nan, 0.0, 0.0]), 1.0, 0.04)).any()      # the QP's guard
