"""The rollout protocol: TaskPolicy declares every optional feature a rollout reads; EpisodeSummary
is the one record of an episode."""

from __future__ import annotations

import re
from pathlib import Path

from haf_drake.agents.experts import ScriptedExpert
from haf_drake.agents.steered import SteeredVLAPolicy
from haf_drake.agents.takeover import TakeoverPolicy
from haf_drake.agents.vla_policy import ChunkedVLAPolicy
from haf_drake.tasks.rollout import TaskPolicy

ROOT = Path(__file__).resolve().parents[1]
OPTIONAL = ("record_from", "uses_camera", "last_label", "events", "episode_stats")


def test_defaults_declared_on_the_protocol():
    base = TaskPolicy()
    assert (base.record_from, base.uses_camera, base.last_label, base.events) == (0.0, False, None, None)
    assert base.episode_stats() == {}
    for kind in (ScriptedExpert, ChunkedVLAPolicy, SteeredVLAPolicy, TakeoverPolicy):
        assert issubclass(kind, TaskPolicy)
        assert all(hasattr(kind, name) for name in OPTIONAL), kind
    assert ChunkedVLAPolicy.uses_camera and TakeoverPolicy.uses_camera and not ScriptedExpert.uses_camera


def test_features_are_read_by_name_not_probed():
    """No module probes a policy for a feature (getattr / hasattr on a policy object)."""
    probe = re.compile(r"(getattr|hasattr)\((self\.)?(policy|learner|pol)\b")
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "haf_drake").rglob("*.py") if probe.search(p.read_text())]
    assert offenders == []


def test_episode_summary_is_the_row_and_the_success():
    from haf_drake.tasks.rollout import EpisodeSummary, success

    s = EpisodeSummary(task="toy_storage", seed=100, ood=False, instruction="tidy up", score=100.0,
                       milestones=[True] * 3, milestone_times_s=[1.0, 2.0, 3.0], closest_grasp_m=0.01, fell=False,
                       fall_time_s=None, duration_s=4.0, wall_time_s=5.0, rtf=0.8, qp_failures=0, policy_ms_mean=None)
    row = s.to_json()
    assert "record" not in row and row["score"] == 100.0 and success(row) and s.success
    s.fell = True
    assert not s.success and not success(s.to_json())
