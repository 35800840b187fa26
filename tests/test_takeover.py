"""Expert takeover (DAgger data): the learner drives, the expert takes over and only its segment
is recorded."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from haf_drake.agents.experts import ScriptedExpert, holding_sides, resumable, resume_point
from haf_drake.agents.takeover import EXPERT_TIME, TakeoverPolicy, switch_time, takeover_duration
from haf_drake.experiments.collect import collect
from haf_drake.tasks.rollout import run_task_episode


def _tiny_run(tmp_path):
    """An untrained tiny flow VLA checkpoint (a learner that goes nowhere useful)."""
    from haf_drake.sim.robots import load_robot_spec
    from policies import checkpoint as ckpt
    from policies.factory import build_policy
    from policies.layout import ActionLayout
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    layout = ActionLayout(load_robot_spec("talos").group_slices())
    torch.manual_seed(0)
    model = build_policy("flow", layout, 38, "tiny", horizon=100)
    stats = compute_stats(SyntheticChunkDataset(layout, 38, horizon=100, size=8))
    run = tmp_path / "learner"
    ckpt.save_checkpoint(run / "checkpoints" / "step_00000001", model, stats, "talos", step=1)
    return run


def test_switch_times_are_seeded_and_inside_the_window():
    times = [switch_time(s, (4.0, 16.0)) for s in range(50)]
    assert all(4.0 <= t <= 16.0 for t in times) and len(set(times)) > 40
    assert switch_time(7, (4.0, 16.0)) == switch_time(7, (4.0, 16.0))
    with pytest.raises(ValueError, match="0 <= start <= end"):
        switch_time(0, (5.0, 2.0))


def test_a_late_takeover_gives_the_expert_time_for_its_whole_script():
    assert takeover_duration(70.0, 12.0) == 70.0                  # early: the task's own limit
    assert takeover_duration(70.0, 30.0) == 30.0 + EXPERT_TIME      # late: the expert may start over


def test_what_the_expert_can_resume():
    assert resumable("toy_storage", 0) and resumable("toy_storage", 1) and resumable("basket_transfer", 2)
    assert resumable("laundry_loading", 0) and not resumable("laundry_loading", 1)
    # an item lifted (milestone 1 latched) and dropped again is picked anew: the whole script
    assert resume_point("basket_transfer", 1, holding=True) == 1
    assert resume_point("basket_transfer", 1, holding=False) == 0
    assert resume_point("toy_storage", 2, holding=False) == 0 and resume_point("toy_storage", 0, False) == 0
    assert resume_point("laundry_loading", 1, holding=False) is None
    assert holding_sides("basket_transfer") == ("right",) and holding_sides("box_transfer") == ("left", "right")
    assert holding_sides("laundry_loading") == ()


def test_only_the_expert_segment_is_recorded(tmp_path):
    from haf_drake.agents.registry import make_policy

    learner = make_policy(f"flow:{_tiny_run(tmp_path)}", 0)
    policy = TakeoverPolicy(learner, 1.0)
    result = run_task_episode("toy_storage", 0, policy, record=True, duration=2.0)
    rec = result.recording
    assert len(rec["action"]) == len(rec["frames"]) == 20              # 1.0-2.0 s at 20 Hz
    assert rec["frames"].std() > 5
    assert policy.episode_stats()["taken_over"] and policy.milestones_at_switch == 0
    assert policy.events[0][1] == "takeover" and policy.events[0][0] == pytest.approx(1.0)
    # From the switch on, the label is the expert's clean command: it stops the gait.
    walk = policy.layout.index("walk")
    assert np.all(rec["action"][:, walk] == 0.0)


def test_collect_takeover_keeps_successes_only_and_refuses_mixing(tmp_path):
    run = _tiny_run(tmp_path)
    out = tmp_path / "dagger"
    summary = collect("toy_storage", 1, out, takeover=f"flow:{run}", switch_window=(0.5, 1.0), duration=2.0,
                      progress=False, max_attempts_factor=1.0)
    assert summary["kept"] == 0 and summary["attempted"] == 1         # 2 s is too short to finish
    row = json.loads((out / "meta" / "haf_attempts.jsonl").read_text().splitlines()[0])
    assert row["taken_over"] and 0.5 <= row["switch_t"] <= 1.0 and row["takeover"] == f"flow:{run}"
    assert row["resumed_from"] == 0                                   # nothing reached by 1 s: the whole script
    assert row["samples"] == 1
    with pytest.raises(ValueError, match="takeover="):
        collect("toy_storage", 1, out, duration=1.0, progress=False)  # a plain collection into it
    with pytest.raises(ValueError, match="samples=1, not 2"):       # the learner sampled otherwise
        collect("toy_storage", 2, out, takeover=f"flow:{run}", switch_window=(0.5, 1.0), duration=2.0,
                samples=2, progress=False)
    with pytest.raises(ValueError, match="--takeover"):
        collect("toy_storage", 1, tmp_path / "plain", samples=4, progress=False)
    with pytest.raises(FileNotFoundError, match="no run folder"):
        collect("toy_storage", 1, tmp_path / "x", takeover="flow:/nonexistent", progress=False)


@pytest.mark.slow
def test_the_expert_finishes_what_it_takes_over_holding_the_item():
    """The expert as its own learner, switched after the toy is held: the resumed expert keeps
    the toy and puts it in the box."""
    policy = TakeoverPolicy(ScriptedExpert(seed=0), 24.0)     # held at 16.6 s, at the box at 32.2 s
    s = run_task_episode("toy_storage", 0, policy).summary
    assert policy.milestones_at_switch >= 1 and s.score == 100.0 and not s.fell


@pytest.mark.slow
def test_the_resumed_expert_raises_an_item_held_low_before_it_walks():
    """A learner that carries the basket only 5 cm up (the expert with a short lift), switched
    during the carry: the expert raises it to its carry height first, then places it."""
    learner = ScriptedExpert(seed=0)
    learner.pick = lambda item, sides, **kw: ScriptedExpert.pick(learner, item, sides, lift=0.05)
    policy = TakeoverPolicy(learner, 17.0)                    # lifted at 14.8 s, backing off
    s = run_task_episode("basket_transfer", 0, policy).summary
    raised = [d for _, what, d in policy.events if what == "raise"]
    assert policy.milestones_at_switch == 1 and raised and raised[0]["by"] > 0.03
    assert s.score == 100.0 and not s.fell
