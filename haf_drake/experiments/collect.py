"""Demonstration collection into a LeRobot v3 dataset (:mod:`policies.lerobot`), resumable.

Each seed is one `RolloutConfig` run by `rollout_worker` through :mod:`.executor`.
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np

from ..agents.registry import make_policy
from ..sim.sources import COMMAND_PERIOD
from ..tasks.oracle import ORACLE_KEY, ORACLE_NAMES
from ..tasks.rollout import success
from .executor import is_error, run_map
from .report import write_jsonl
from .rollouts import RolloutConfig, rollout_worker

FPS = round(1 / COMMAND_PERIOD)     # frames a second: one per command
EVAL_SEEDS = range(100, 200)            # held out for evaluation: never collected into a dataset
TAKEOVER_KEYS = ("switch_t", "taken_over", "milestones_at_switch", "resumed_from", "takeover_refused")


def _writer(out: Path, task: str, robot: str):
    from controllers.command import CommandLayout
    from policies.lerobot import LeRobotWriter

    from ..sim.robots import controller_model, load_robot_spec
    from ..tasks.observation import proprio_names
    from ..tasks.rollout import object_pose_names
    from ..tasks.specs import load_task, sample_instance

    spec = load_robot_spec(robot)
    model = controller_model(spec)
    layout = CommandLayout.for_robot(model)
    inst = sample_instance(load_task(task), 0)
    return LeRobotWriter(out, fps=FPS, robot=robot, task=task, state_names=proprio_names(model),
                         action_names=list(layout.names), image_shape=(spec.camera.height, spec.camera.width, 3),
                         extra_features={"observation.privileged.object_poses": object_pose_names(inst),
                                         ORACLE_KEY: list(ORACLE_NAMES)})


def _attempts_path(out: Path) -> Path:
    return out / "meta" / "haf_attempts.jsonl"


def _attempted(out: Path, kept: set[int]) -> dict[int, dict]:
    """The logged attempts by seed, less those logged as kept whose episode never got written
    (killed between the two writes: that seed runs again)."""
    path = _attempts_path(out)
    if not path.exists():
        return {}
    done = {}
    for line in path.read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            if not row.get("kept") or int(row["seed"]) in kept:
                done[int(row["seed"])] = row
    return done


def collect(task: str, episodes: int, out: str | Path, *, robot: str = "talos", noise: float = 0.0,
            keep_failed: bool = False, workers: int = 1, backend: str = "serial", ray_address: str | None = None,
            max_attempts_factor: float = 2.0, first_seed: int = 0, duration: float | None = None,
            progress: bool = True, qp_solver: str = "osqp", allow_eval_seeds: bool = False,
            takeover: str | None = None, switch_window: tuple[float, float] | None = None) -> dict:
    """Collect `episodes` demonstrations of `task` into `out` (resumable; one seed per episode).

    Seeds run from `first_seed` upwards, skipping the evaluation seeds (EVAL_SEEDS, 100-199)
    unless `allow_eval_seeds`; at most `max_attempts_factor` x `episodes` seeds are tried.
    `takeover` (a policy name): expert takeover (:mod:`haf_drake.agents.takeover`): that policy drives until a
    seeded switch time in `switch_window`, the expert finishes; only its segment is kept, and
    only when the whole task succeeds."""
    from ..agents.takeover import DEFAULT_WINDOW, switch_time
    from ..tasks.specs import load_task

    load_task(task)                                    # unknown task: the valid ones are listed
    window = tuple(switch_window or DEFAULT_WINDOW)
    if takeover is not None:
        make_policy(takeover, 0)                       # an unknown policy or missing run: refused now
        switch_time(0, window)                         # a bad window: refused now
    t0 = time.perf_counter()
    out = Path(out)
    writer = _writer(out, task, robot)                 # refuses a folder of another task or robot
    kept = set(writer.finished_seeds())
    attempted = _attempted(out, kept)
    others = {r.get("takeover") for r in attempted.values()} - {takeover}
    if others:
        raise ValueError(f"{out} holds episodes collected with takeover={others.pop()!r}, not {takeover!r}: "
                         "use another folder")
    skipped = () if allow_eval_seeds else EVAL_SEEDS
    budget = int(np.ceil(episodes * max_attempts_factor))
    seeds = list(itertools.islice((s for s in itertools.count(first_seed) if s not in skipped), budget))

    def on_result(_i, r):
        if is_error(r):
            print(f"rollout failed: {r['error']}")
            return
        rec = r.pop("recording")
        ok = success(r) and (takeover is None or r["taken_over"])
        row = {k: r[k] for k in ("seed", "score", "milestones", "fell", "duration_s", "wall_time_s")}
        if takeover is not None:
            row.update(takeover=takeover, **{k: r[k] for k in TAKEOVER_KEYS})
        row["kept"] = (ok or keep_failed) and len(rec["action"]) > 0
        attempted[r["seed"]] = row
        write_jsonl(_attempts_path(out), attempted.values())   # first: the episode's meta row then commits it
        if row["kept"]:
            writer.add_episode(rec["frames"], rec["state"], rec["action"], r["instruction"], seed=r["seed"],
                               score=r["score"], milestones=r["milestones"], success=ok, fell=r["fell"],
                               ood=r["ood"], extras={"observation.privileged.object_poses": rec["object_poses"],
                                                                   ORACLE_KEY: rec["oracle"]},
                               info={k: r[k] for k in ("milestone_times_s", "duration_s", "noise")}
                               | ({} if takeover is None else
                                  {"takeover": takeover, **{k: r[k] for k in TAKEOVER_KEYS if k != "taken_over"}}))
            kept.add(r["seed"])

    todo = iter(s for s in seeds if s not in attempted and s not in kept)
    while len(kept) < episodes:
        batch = [RolloutConfig(task, seed, noise=noise, robot=robot, record=True, duration=duration,
                               qp_solver=qp_solver, policy=takeover or "scripted",
                               takeover_at=None if takeover is None else switch_time(seed, window))
                 for seed in itertools.islice(todo, episodes - len(kept))]
        if not batch:
            break
        run_map(rollout_worker, batch, backend=backend, workers=workers, ray_address=ray_address,
                progress=progress, desc=f"collect {task}", on_result=on_result)
    rows = list(attempted.values())
    return {"task": task, "out": str(out), "kept": len(kept), "requested": episodes, "attempted": len(rows),
            "success_rate": float(np.mean([success(r) for r in rows])) if rows else None,
            "wall_time_s": time.perf_counter() - t0,                  # this call, all workers together
            "rollout_time_s": float(sum(r["wall_time_s"] for r in rows)) if rows else 0.0}  # every attempt, summed
