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
EXPERT_KNOBS = ("stance_noise", "restep", "gaze_noise")   # the expert's settings an episode records when set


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


def _attempt_row(r: dict, takeover: str | None, samples: int) -> dict:
    """The attempts-log row of a rollout result (less `kept`)."""
    row = {k: r[k] for k in ("seed", "score", "milestones", "fell", "duration_s", "wall_time_s")}
    for key in EXPERT_KNOBS:
        if r.get(key):
            row[key] = r[key]
    if takeover is not None:
        row.update(takeover=takeover, samples=samples, **{k: r[k] for k in TAKEOVER_KEYS})
    return row


def _add_episode(writer, r: dict, ok: bool, takeover: str | None, samples: int) -> None:
    """Write a recorded rollout result as the next episode."""
    rec = r["recording"]
    writer.add_episode(rec["frames"], rec["state"], rec["action"], r["instruction"], seed=r["seed"],
                       score=r["score"], milestones=r["milestones"], success=ok, fell=r["fell"], ood=r["ood"],
                       extras={"observation.privileged.object_poses": rec["object_poses"], ORACLE_KEY: rec["oracle"]},
                       info={k: r[k] for k in ("milestone_times_s", "duration_s", "noise")}
                       | {k: r[k] for k in EXPERT_KNOBS if r.get(k)}
                       | ({} if takeover is None else
                          {"takeover": takeover, "samples": samples,
                           **{k: r[k] for k in TAKEOVER_KEYS if k != "taken_over"}}))


def collect(task: str, episodes: int, out: str | Path, *, robot: str = "talos", noise: float = 0.0,
            stance_noise: float = 0.0, restep: bool = False, gaze_noise: float = 0.0, keep_failed: bool = False,
            workers: int = 1,
            backend: str = "serial",
            ray_address: str | None = None, max_attempts_factor: float = 2.0, first_seed: int = 0,
            duration: float | None = None, progress: bool = True, qp_solver: str = "osqp",
            allow_eval_seeds: bool = False, takeover: str | None = None,
            switch_window: tuple[float, float] | None = None, samples: int = 1) -> dict:
    """Collect `episodes` demonstrations of `task` into `out` (resumable; one seed per episode).

    Seeds run from `first_seed` upwards, skipping the evaluation seeds (EVAL_SEEDS, 100-199)
    unless `allow_eval_seeds`; at most `max_attempts_factor` x `episodes` seeds are tried.
    `takeover` (a policy name): expert takeover (:mod:`haf_drake.agents.takeover`): that policy drives until a
    seeded switch time in `switch_window`, the expert finishes; only its segment is kept, and
    only when the whole task succeeds; `samples`: flow samples averaged into each of its chunks
    (as `eval --samples`); `stance_noise` (m): the expert's stance offsets, and `restep` its step
    on from there to the unmoved stance, `gaze_noise` (rad RMS) its executed head off its gaze (see
    :class:`~haf_drake.agents.experts.ScriptedExpert`)."""
    from ..agents.takeover import DEFAULT_WINDOW, switch_time, takeover_duration
    from ..tasks.specs import load_task

    limit = load_task(task).duration                   # unknown task: the valid ones are listed
    window = tuple(switch_window or DEFAULT_WINDOW)
    if takeover is None and samples != 1:
        raise ValueError("samples is a setting of the --takeover policy: collect without one runs the expert")
    if takeover is not None and (stance_noise or restep or gaze_noise):
        raise ValueError("stance noise, restep and gaze noise are settings of the expert's own demonstrations, "
                         "not of a takeover")
    if restep and not stance_noise:
        raise ValueError("restep corrects a stance moved by stance noise: give stance_noise > 0")
    if takeover is not None:
        make_policy(takeover, 0, samples=samples)      # an unknown policy or missing run: refused now
        switch_time(0, window)                         # a bad window: refused now
    t0 = time.perf_counter()
    out = Path(out)
    writer = _writer(out, task, robot)                 # refuses a folder of another task or robot
    kept = set(writer.finished_seeds())
    attempted = _attempted(out, kept)
    for key, value in (("takeover", takeover), ("samples", samples if takeover else None),
                       ("stance_noise", stance_noise or None), ("restep", restep or None),
                       ("gaze_noise", gaze_noise or None)):
        others = {r.get(key, 1 if key == "samples" and r.get("takeover") else None)
                  for r in attempted.values()} - {value}
        if others:
            raise ValueError(f"{out} holds episodes collected with {key}={others.pop()!r}, not {value!r}: "
                             "use another folder")
    skipped = () if allow_eval_seeds else EVAL_SEEDS
    budget = int(np.ceil(episodes * max_attempts_factor))
    seeds = list(itertools.islice((s for s in itertools.count(first_seed) if s not in skipped), budget))

    def on_result(_i, r):
        if is_error(r):
            print(f"rollout failed: {r['error']}")
            return
        ok = success(r) and (takeover is None or r["taken_over"])
        row = _attempt_row(r, takeover, samples)
        row["kept"] = (ok or keep_failed) and len(r["recording"]["action"]) > 0
        attempted[r["seed"]] = row
        write_jsonl(_attempts_path(out), attempted.values())   # first: the episode's meta row then commits it
        if row["kept"]:
            _add_episode(writer, r, ok, takeover, samples)
            kept.add(r["seed"])

    todo = iter(s for s in seeds if s not in attempted and s not in kept)
    def config(seed: int) -> RolloutConfig:
        switch = None if takeover is None else switch_time(seed, window)
        run_for = duration if duration is not None or switch is None else takeover_duration(limit, switch)
        return RolloutConfig(task, seed, noise=noise, stance_noise=stance_noise, restep=restep,
                             gaze_noise=gaze_noise, robot=robot,
                             record=True, duration=run_for, qp_solver=qp_solver, policy=takeover or "scripted",
                             samples=samples, takeover_at=switch)

    while len(kept) < episodes:
        batch = [config(seed) for seed in itertools.islice(todo, episodes - len(kept))]
        if not batch:
            break
        run_map(rollout_worker, batch, backend=backend, workers=workers, ray_address=ray_address,
                progress=progress, desc=f"collect {task}", on_result=on_result)
    rows = list(attempted.values())
    return {"task": task, "out": str(out), "kept": len(kept), "requested": episodes, "attempted": len(rows),
            "success_rate": float(np.mean([success(r) for r in rows])) if rows else None,
            "wall_time_s": time.perf_counter() - t0,                  # this call, all workers together
            "rollout_time_s": float(sum(r["wall_time_s"] for r in rows)) if rows else 0.0}  # every attempt, summed


def regenerate(src: str | Path, out: str | Path, *, workers: int = 1, backend: str = "serial",
               ray_address: str | None = None, progress: bool = True, qp_solver: str = "osqp") -> dict:
    """Roll the kept episodes of the collection `src` out again into `out` (resumable), each with
    its recorded seed, noise, takeover policy and switch time, in `src`'s episode order, and
    compare each with its recorded length and statistics (`src` needs only its meta folder).

    The attempts log of `src` is carried over, so collecting on into `out` tries the same seeds
    next. An episode that no longer ends as it did (a success failing) is left out and reported."""
    from policies.lerobot import episode_rows, read_json

    from ..tasks.specs import load_task

    src, out = Path(src), Path(out)
    if src.resolve() == out.resolve():
        raise ValueError(f"regenerate into another folder than {src}")
    info = read_json(src / "meta" / "info.json")
    task, robot = info["haf_task"], info["robot_type"]
    limit = load_task(task).duration
    episodes = episode_rows(src)
    logged = {int(r["seed"]): r for r in _attempted(src, {int(e["seed"]) for e in episodes}).values()}
    writer = _writer(out, task, robot)
    path = out / "meta" / "haf_regenerated.jsonl"
    previous = [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []
    done = writer.finished_seeds() | {int(c["seed"]) for c in previous}    # kept, or tried and lost
    t0 = time.perf_counter()
    todo, configs = [], []
    for e in episodes:
        seed, extra = int(e["seed"]), json.loads(e["info"] or "{}")
        if seed in done:
            continue
        takeover, samples = extra.get("takeover"), int(extra.get("samples", 1))
        cut = float(extra["duration_s"])            # a kept failure ran to its limit; a success ends itself
        configs.append(RolloutConfig(task, seed, noise=float(extra.get("noise") or 0.0),
                                     stance_noise=float(extra.get("stance_noise") or 0.0),
                                     restep=bool(extra.get("restep")),
                                     gaze_noise=float(extra.get("gaze_noise") or 0.0), robot=robot, record=True,
                                     duration=max(limit, cut + 10.0) if e["success"] else cut, qp_solver=qp_solver,
                                     policy=takeover or "scripted", samples=samples,
                                     takeover_at=None if takeover is None else float(extra["switch_t"])))
        todo.append((e, takeover, samples))
    checks, pending = [], {}

    def on_result(i, r):                              # written in src's order, whatever order they finish in
        pending[i] = r
        while len(checks) in pending:
            j = len(checks)
            res, (e, takeover, samples) = pending.pop(j), todo[j]
            check = {"episode": int(e["episode_index"]), "seed": int(e["seed"]), "length": int(e["length"])}
            if is_error(res):
                check |= {"kept": False, "error": res["error"]}
            else:
                ok = success(res) and (takeover is None or res["taken_over"])
                keep = ok or not e["success"]         # it ends as the original did (a kept failure too)
                rec = res["recording"]
                check |= {"new_length": len(rec["action"]), "kept": bool(keep),
                          **{f"{name}_mean_diff": float(np.abs(np.mean(np.asarray(rec[name], np.float64), axis=0)
                                                                - np.asarray(e[f"stats/{key}/mean"])).max())
                             for name, key in (("action", "action"), ("state", "observation.state"))}}
                logged[check["seed"]] = _attempt_row(res, takeover, samples) | {"kept": bool(keep)}
                write_jsonl(_attempts_path(out), [logged[s] for s in sorted(logged)])
                if keep:
                    _add_episode(writer, res, ok, takeover, samples)
            checks.append(check)
            write_jsonl(path, previous + checks)

    if configs:
        run_map(rollout_worker, configs, backend=backend, workers=workers, ray_address=ray_address,
                progress=progress, desc=f"regenerate {src.name}", on_result=on_result)
    rows = previous + checks
    same = [c for c in rows if c.get("kept") and c["new_length"] == c["length"]]
    return {"src": str(src), "out": str(out), "task": task, "episodes": len(episodes),
            "regenerated": writer.num_episodes, "lost": [c["seed"] for c in rows if not c.get("kept")],
            "same_length": len(same),
            "max_action_mean_diff": max((c["action_mean_diff"] for c in same), default=None),
            "max_state_mean_diff": max((c["state_mean_diff"] for c in same), default=None),
            "wall_time_s": time.perf_counter() - t0}
