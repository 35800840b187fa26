"""Policy evaluation: every task x seed rolled out (:mod:`.executor`), scored, resumable."""

from __future__ import annotations

import json
import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..agents.registry import make_policy
from ..tasks.rollout import success
from .coordination import HEADLINE as COORDINATION_HEADLINE
from .coordination import reach_compensation, reach_gaze
from .executor import is_error, run_map
from .recipe import Recipe
from .report import mean_of, success_interval, write_jsonl
from .rollouts import RolloutConfig, rollout_worker

log = logging.getLogger(__name__)
# what rows from before a setting was recorded were made with
ROW_DEFAULTS = {"latency": "none", "qp_solver": "osqp", "execute": 40, "samples": 1, "coherent": 0, "blind": False,
                "guidance": 1.0, "guide": None, "min_walk_speed": 0.0}


def eval_recipe(policy: str, *, ood: bool, steer: str | None, latency: str | float, duration: float | None,
                qp_solver: str, execute: int, samples: int, coherent: int, blind: bool = False,
                guidance: float = 1.0, guide: str | None = None, min_walk_speed: float = 0.0) -> Recipe:
    """The settings an evaluation's rollouts share, under the names its rows record them."""
    return Recipe({"policy": policy, "ood": ood, "steer": steer, "latency": latency, "time_limit_s": duration,
                   "qp_solver": qp_solver, "execute": execute, "samples": samples, "coherent": coherent,
                   "blind": blind, "guidance": guidance, "guide": guide, "min_walk_speed": min_walk_speed},
                  defaults=ROW_DEFAULTS)


def evaluate(policy: str, tasks: list[str], seeds: list[int], *, ood: bool = False, robot: str = "talos",
             workers: int = 1, backend: str = "serial", ray_address: str | None = None, progress: bool = True,
             on_result=None, steer: str | None = None, latency: str | float = "none",
             finished: list[dict] | None = None, duration: float | None = None, qp_solver: str = "osqp",
             execute: int = 40, samples: int = 1, coherent: int = 0, blind: bool = False,
             guidance: float = 1.0, guide: str | None = None, min_walk_speed: float = 0.0) -> dict:
    """Score `policy` on each task and seed (the paper's normalized milestone score).
    `finished`: rollouts of an interrupted run of the same evaluation; their seeds are not rerun.
    `duration`: episode time limit (s); default: each task's. `blind`: a VLA sees a grey image
    instead of its camera's (an oracle-perception checkpoint then acts on its oracle numbers).
    `guidance` w > 1: a flow VLA's samples follow classifier-free guidance on its image (on the action
    groups `guide`, default all). `min_walk_speed` > 0: a VLA's slow walk commands are lifted to it."""
    # a bad name, or a steer run for another VLA, fails here
    make_policy(policy, 0, steer=steer, execute=execute, samples=samples, coherent=coherent, blind=blind,
                guidance=guidance, guide=guide, min_walk_speed=min_walk_speed)
    configs = [RolloutConfig(t, s, ood=ood, policy=policy, robot=robot, steer=steer, latency=latency,
                             duration=duration, qp_solver=qp_solver, execute=execute, samples=samples,
                             coherent=coherent, blind=blind, guidance=guidance, guide=guide,
                             min_walk_speed=min_walk_speed)
               for t in tasks for s in seeds]
    recipe = eval_recipe(policy, ood=ood, steer=steer, latency=latency, duration=duration, qp_solver=qp_solver,
                         execute=execute, samples=samples, coherent=coherent, blind=blind, guidance=guidance,
                         guide=guide, min_walk_speed=min_walk_speed)
    kept = [r for r in finished or [] if "error" not in r]
    same = [recipe.matches(r) for r in kept]
    done = {(r["task"], r["seed"]): r for r, ok in zip(kept, same) if ok}
    other = [r for r, ok in zip(kept, same) if not ok]
    if other:
        log.warning("%d finished rollouts were made with %s, not this evaluation's setting: they are rerun",
                    len(other), recipe.compare(recipe.read(other[0])))
    todo = [c for c in configs if (c.task, c.seed) not in done]
    results = dict(zip(todo, run_map(rollout_worker, todo, backend=backend, workers=workers, ray_address=ray_address,
                                     progress=progress, desc=f"eval {policy}", on_result=on_result)))
    rollouts = []
    for cfg in configs:
        r = done.get((cfg.task, cfg.seed)) or results[cfg]
        if is_error(r):
            rollouts.append({**asdict(cfg), "error": r["error"], "score": 0.0, "fell": False,
                             **({"ray_node": r["ray_node"]} if "ray_node" in r else {})})
        else:
            r.pop("expert_events", None)
            rollouts.append(r)
    table = {}
    for t in tasks:
        rs = [r for r in rollouts if r["task"] == t]
        wins = int(sum(success(r) for r in rs))     # the one definition: all milestones, no fall
        table[t] = {"score": float(np.mean([r["score"] for r in rs])),
                    "success": wins, "rollouts": len(rs), "success_rate": wins / len(rs) if rs else None,
                    "success_ci95": success_interval(wins, len(rs)),
                    "falls": int(sum(bool(r.get("fell")) for r in rs)),
                    "errors": int(sum("error" in r for r in rs)),
                    "milestone_rates": [float(np.mean([bool(r.get("milestones", [0, 0, 0])[k]) for r in rs]))
                                        for k in range(3)],
                    "duration_s": mean_of(r.get("duration_s") for r in rs),
                    "closest_grasp_m": mean_of(r.get("closest_grasp_m") for r in rs),
                    "jerk_rms": mean_of(r.get("jerk_rms") for r in rs),
                    "coordination": {k: mean_of((r.get("coordination") or {}).get(k) for r in rs)
                                     for k in COORDINATION_HEADLINE},
                    "reach_compensation": reach_compensation([first_reach(r) for r in rs]),
                    "reach_gaze": reach_gaze([first_reach(r) for r in rs])}
    average = float(np.mean([v["score"] for v in table.values()])) if table else 0.0
    return {"policy": policy, "steer": steer, "latency": latency, "ood": ood, "seeds": seeds, "execute": execute,
            "samples": samples, "coherent": coherent, "blind": blind, "guidance": guidance,
            "guide": guide, "min_walk_speed": min_walk_speed, "qp_solver": qp_solver, "tasks": table,
            "average_score": average, "rollouts": rollouts}


def first_reach(rollout: dict) -> dict | None:
    """The first closing reach of a rollout's coordination figures, if any."""
    reaches = (rollout.get("coordination") or {}).get("reaches") or []
    return reaches[0] if reaches else None


def evaluate_to(json_path: str | Path | None, policy: str, tasks: list[str], seeds: list[int], *,
                on_resume=None, **kw) -> dict:
    """`evaluate`, keeping each finished rollout in ``JSON.partial.jsonl`` (rewritten atomically)
    so that an interrupted evaluation resumes where it stopped; writes the result to `json_path`
    (and drops the partial)."""
    from .report import write_json

    partial = Path(json_path).with_suffix(".partial.jsonl") if json_path else None
    finished = []
    if partial is not None and partial.exists():
        finished = [json.loads(line) for line in partial.read_text().splitlines() if line.strip()]
        if on_resume is not None:
            on_resume(len(finished), partial)
    kept = list(finished)

    def keep(_i, r):
        if partial is not None:
            kept.append({k: v for k, v in r.items() if k not in ("recording", "expert_events", "traceback")})
            write_jsonl(partial, kept)

    result = evaluate(policy, tasks, seeds, on_result=keep, finished=finished, **kw)
    write_json(json_path, result, kind="eval")
    if partial is not None and partial.exists():
        partial.unlink()
    return result
