"""The scripted expert drives every task with the whole-body controller in the loop.

Fast set: each task up to its first milestone (about 15 s simulated). Slow set: whole episodes.
"""

from __future__ import annotations

import numpy as np
import pytest

from haf_drake.agents.experts import ScriptedExpert
from haf_drake.experiments.rollouts import RolloutConfig, rollout_worker
from haf_drake.tasks.rollout import run_task_episode
from haf_drake.tasks.specs import task_names

# Simulated seconds by which seed 0 reaches its first milestone (observed + about 4 s).
FIRST_MILESTONE_BY = {"box_transfer": 17.0, "basket_transfer": 17.0, "toy_storage": 19.0, "table_tidy": 18.0,
                      "ball_tossing": 19.0, "laundry_loading": 19.0, "clothes_retrieval": 24.0}


def test_every_task_has_a_budget():
    assert sorted(FIRST_MILESTONE_BY) == task_names()


@pytest.mark.parametrize("task", task_names())
def test_expert_reaches_first_milestone(task):
    """Through the evaluation's worker, so its row carries the coordination metrics too."""
    s = rollout_worker(RolloutConfig(task, 0, duration=FIRST_MILESTONE_BY[task]))
    assert not s["fell"], s
    assert s["milestones"][0], s
    reaches = s["coordination"]["reaches"]
    if task != "clothes_retrieval":                                # whose first milestone is the squat
        assert reaches, s["coordination"]                          # the grasp that made the milestone
    for r in reaches:                                              # the expert reaches standing firmly
        assert r["com_margin_min_m"] > 0.0 and r["base_drift_m"] < 0.1, r
        if r["hand_miss_m"] is not None:                           # and closes on a grasp point (not a chain's)
            assert r["hand_miss_m"] < 0.03 and r["command_miss_m"] < 0.03, r


@pytest.mark.slow
@pytest.mark.parametrize("task", task_names())
def test_expert_completes_task(task):
    s = run_task_episode(task, 1, ScriptedExpert()).summary
    assert not s.fell and s.score == 100.0 and s.success, s


def test_dart_noise_labels_clean_commands():
    expert = ScriptedExpert(noise=0.05, seed=3)
    result = run_task_episode("toy_storage", 0, expert, duration=3.0, record=True)
    rec = result.recording
    assert rec["action"].shape[0] == rec["state"].shape[0] == 60
    # The labels are the expert's clean commands: the arm channels hold still while it walks.
    arm = result.station.layout.spec.group_slices()["manip"]
    assert abs(rec["action"][-1, arm[0]:arm[1]] - rec["action"][-2, arm[0]:arm[1]]).max() < 1e-6
    # What was executed carries the perturbation, on the posture channels too (Toy Storage's squat
    # and lean depend on them), but never on the grippers.
    layout = result.station.layout
    for name in ("pelvis_height", "pitch", "yaw", "pan", "vx", "left_4"):
        assert abs(expert.perturb[layout.index(name)]) > 1e-4, name
    grippers = [i for i, ch in enumerate(layout.spec.channels) if ch.gripper]
    assert abs(expert.perturb[grippers]).max() == 0.0


def test_stance_noise_moves_each_stance_by_its_recorded_offset_and_the_expert_still_grasps():
    s = rollout_worker(RolloutConfig("basket_transfer", 0, stance_noise=0.04,
                                     duration=FIRST_MILESTONE_BY["basket_transfer"]))
    assert not s["fell"] and s["milestones"][0], s                 # the reach made up for the offset
    events = [(what, d) for _, what, d in s["expert_events"]]
    offsets = [d for what, d in events if what == "stance_offset"]
    goals = [d["goal"] for what, d in events if what == "walk_to"]
    assert offsets and goals                                      # the first walk_to goes to the first stance
    assert all(abs(d["forward"]) <= 0.04 and abs(d["lateral"]) <= 0.04 for d in offsets)
    clean = rollout_worker(RolloutConfig("basket_transfer", 0, duration=4.0))
    clean_goal = next(d["goal"] for _, what, d in clean["expert_events"] if what == "walk_to")
    assert not any(what == "stance_offset" for _, what, _ in clean["expert_events"])
    # The first stance moved by the offset, turned from the heading frame to the world.
    yaw = goals[0][2]
    c, sn = np.cos(yaw), np.sin(yaw)
    fwd, lat = offsets[0]["forward"], offsets[0]["lateral"]
    expected = np.array(clean_goal[:2]) - [c * fwd - sn * lat, sn * fwd + c * lat]
    np.testing.assert_allclose(goals[0][:2], expected, atol=2e-3)  # goals are rounded to the mm
    assert np.hypot(fwd, lat) > 1e-3


def test_restep_stops_at_the_offset_stance_then_steps_to_the_right_one():
    s = rollout_worker(RolloutConfig("basket_transfer", 0, stance_noise=0.1, restep=True,
                                     duration=FIRST_MILESTONE_BY["basket_transfer"] + 4.0))
    assert not s["fell"] and s["milestones"][0], s
    events = [(what, d) for _, what, d in s["expert_events"]]
    whats = [what for what, _ in events]
    first = whats.index("restep")
    assert whats[first - 2:first + 2] == ["walk_to", "stance", "restep", "walk_to"], whats
    clean = rollout_worker(RolloutConfig("basket_transfer", 0, duration=4.0))
    clean_goal = next(d["goal"] for _, what, d in clean["expert_events"] if what == "walk_to")
    np.testing.assert_allclose(events[first + 1][1]["goal"], clean_goal, atol=2e-3)   # on to the unmoved stance
    assert np.hypot(*events[first - 1][1]["error"]) < 0.05      # the offset stance was reached first
    with pytest.raises(ValueError, match="stance_noise"):
        ScriptedExpert(restep=True)
