"""Evaluation's task summary: one definition of success, coordination means (rollouts stubbed)."""

from haf_drake.experiments import evaluate as ev


def test_a_finished_task_with_a_fall_is_no_success_and_coordination_is_averaged(monkeypatch):
    rows = [{"score": 100.0, "fell": False, "milestones": [True] * 3, "coordination": {"arm_lead_s": -1.0}},
            {"score": 100.0, "fell": True, "milestones": [True] * 3, "coordination": {"arm_lead_s": -3.0}},
            {"score": 200 / 3, "fell": False, "milestones": [True, True, False]}]

    def fake_run_map(fn, configs, **kw):
        return [{"task": c.task, "seed": c.seed, **r} for c, r in zip(configs, rows)]

    monkeypatch.setattr(ev, "run_map", fake_run_map)
    table = ev.evaluate("scripted", ["toy_storage"], [0, 1, 2], progress=False)["tasks"]["toy_storage"]
    assert table["success"] == 1 and table["success_rate"] == 1 / 3 and table["falls"] == 1
    assert table["coordination"]["arm_lead_s"] == -2.0 and table["coordination"]["base_drift_m"] is None
