"""Many rollouts: demonstration collection into a LeRobot v3 dataset, and policy evaluation.

Rollouts are described by small picklable `RolloutConfig`s; the simulator is built inside the
worker (`rollout_worker`), so the same code runs serially, in a process pool or on Ray.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .executor import is_error, run_map
from .oracle import ORACLE_KEY, ORACLE_NAMES
from .report import write_jsonl

FPS = 20
EVAL_SEEDS = range(100, 200)            # held out for evaluation: never collected into a dataset
POLICY_KINDS = ("scripted", "haf:RUN", "flow:RUN", "act:RUN")


@dataclass(frozen=True)
class RolloutConfig:
    task: str
    seed: int
    ood: bool = False
    policy: str = "scripted"
    noise: float = 0.0
    robot: str = "talos"
    record: bool = False
    duration: float | None = None
    record_html: str | None = None
    steer: str | None = None            # a `haf-drake steer` run steering the VLA's noise
    latency: str | float = "none"       # VLA chunks take effect after: none | measured | seconds
    qp_solver: str = "osqp"             # the whole-body QP's solver
    execute: int = 40                   # VLA commands executed per chunk (of H), as the paper
    takeover_at: float | None = None    # expert takeover: `policy` drives until then, the expert after
    samples: int = 1                    # VLA policies: flow samples averaged into each chunk


def check_steer(policy: str, steer: str | None) -> None:
    if steer is None:
        return
    if not policy.startswith(("haf:", "flow:")):
        raise ValueError(f"--steer steers a flow or HAF VLA (haf:RUN or flow:RUN), not {policy!r}")
    if not Path(steer).exists():
        raise FileNotFoundError(f"--steer {steer}: no steering run there")


def make_policy(name: str, seed: int, noise: float = 0.0, latency: str | float = "none",
                steer: str | None = None, execute: int = 40, samples: int = 1):
    """Policy by name: `scripted` (the privileged expert) or `KIND:RUN` (a trained checkpoint
    folder; the kind is checked against the checkpoint's model), optionally steered by the
    agent of a `haf-drake steer` run."""
    check_steer(name, steer)
    if name == "scripted":
        from .experts import ScriptedExpert

        return ScriptedExpert(noise=noise, seed=seed)
    kind, sep, run = name.partition(":")
    if sep and kind in ("haf", "flow", "act") and run:
        if not Path(run).exists():
            raise FileNotFoundError(f"policy {name!r}: no run folder or checkpoint at {run}")
        from .vla_policy import check_checkpoint

        check_checkpoint(run, kind, execute)
        if steer is not None:
            from .steer_loop import load_steered_policy

            if execute != 40:
                raise ValueError(f"--execute {execute}: a steered policy executes the 40 commands per chunk it "
                                 "was steered with")
            if samples != 1:
                raise ValueError(f"--samples {samples}: a steered policy plays the one sample its noise decodes to")
            return load_steered_policy(run, steer, kind=kind, seed=seed, latency=latency)
        from .vla_policy import ChunkedVLAPolicy

        if samples != 1 and kind == "act":
            raise ValueError(f"--samples {samples}: an ACT model samples no noise (give 1)")
        return ChunkedVLAPolicy(run, kind=kind, latency=latency, seed=seed, execute=execute, samples=samples)
    raise ValueError(f"unknown policy {name!r}; valid: {', '.join(POLICY_KINDS)}")


def rollout_worker(cfg: RolloutConfig) -> dict:
    """Run one episode from its config (inside a worker); the recording rides along if asked."""
    from .rollout import run_task_episode

    if cfg.takeover_at is None:
        policy = make_policy(cfg.policy, cfg.seed, cfg.noise, cfg.latency, cfg.steer, cfg.execute, cfg.samples)
    else:
        from .takeover import TakeoverPolicy

        learner = make_policy(cfg.policy, cfg.seed, 0.0, cfg.latency, cfg.steer, cfg.execute, cfg.samples)
        policy = TakeoverPolicy(learner, cfg.takeover_at, noise=cfg.noise, seed=cfg.seed)
    result = run_task_episode(cfg.task, cfg.seed, policy, ood=cfg.ood, robot=cfg.robot, record=cfg.record,
                              duration=cfg.duration, record_html=cfg.record_html, qp_solver=cfg.qp_solver)
    out = dict(result.summary, policy=cfg.policy, noise=cfg.noise, steer=cfg.steer, latency=cfg.latency,
               qp_solver=cfg.qp_solver, execute=cfg.execute, samples=cfg.samples,
               time_limit_s=cfg.duration)
    if hasattr(policy, "episode_stats"):
        out.update(policy.episode_stats())
    events = getattr(policy, "events", None)
    if events is not None:
        out["expert_events"] = [[t, what, details] for t, what, details in events]
    if cfg.record:
        out["recording"] = result.recording
    return out


def success(summary: dict) -> bool:
    return summary.get("score", 0.0) >= 100.0 - 1e-6 and not summary.get("fell", False)


# ---------------------------------------------------------------- collection

def _writer(out: Path, task: str, robot: str):
    from controllers.command import CommandLayout

    from .dataset import LeRobotWriter
    from .observation import proprio_names
    from .robots import controller_model, load_robot_spec
    from .rollout import object_pose_names
    from .tasks import load_task, sample_instance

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
    `takeover` (a policy name): expert takeover (:mod:`.takeover`): that policy drives until a
    seeded switch time in `switch_window`, the expert finishes; only its segment is kept, and
    only when the whole task succeeds."""
    from .takeover import DEFAULT_WINDOW, switch_time
    from .tasks import load_task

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
            row.update(takeover=takeover, **{k: r[k] for k in ("switch_t", "taken_over", "milestones_at_switch",
                                                               "takeover_refused")})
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
                                  {"takeover": takeover, **{k: r[k] for k in ("switch_t", "milestones_at_switch")}}))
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
            "success_rate": float(np.mean([r["score"] >= 100 for r in rows])) if rows else None,
            "wall_time_s": time.perf_counter() - t0,                  # this call, all workers together
            "rollout_time_s": float(sum(r["wall_time_s"] for r in rows)) if rows else 0.0}  # every attempt, summed


# ---------------------------------------------------------------- evaluation

def evaluate(policy: str, tasks: list[str], seeds: list[int], *, ood: bool = False, robot: str = "talos",
             workers: int = 1, backend: str = "serial", ray_address: str | None = None, progress: bool = True,
             on_result=None, steer: str | None = None, latency: str | float = "none",
             finished: list[dict] | None = None, duration: float | None = None, qp_solver: str = "osqp",
             execute: int = 40, samples: int = 1) -> dict:
    """Score `policy` on each task and seed (the paper's normalized milestone score).
    `finished`: rollouts of an interrupted run of the same evaluation; their seeds are not rerun.
    `duration`: episode time limit (s); default: each task's."""
    # a bad name, or a steer run for another VLA, fails here
    make_policy(policy, 0, steer=steer, execute=execute, samples=samples)
    configs = [RolloutConfig(t, s, ood=ood, policy=policy, robot=robot, steer=steer, latency=latency,
                             duration=duration, qp_solver=qp_solver, execute=execute, samples=samples)
               for t in tasks for s in seeds]
    done = {(r["task"], r["seed"]): r for r in finished or [] if "error" not in r and r.get("policy") == policy
            and r.get("ood") == ood and r.get("steer") == steer and r.get("latency", "none") == latency
            and r.get("time_limit_s") == duration and r.get("qp_solver", "osqp") == qp_solver
            and r.get("execute", 40) == execute and r.get("samples", 1) == samples}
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
        wins = int(sum(r["score"] >= 100 for r in rs))
        table[t] = {"score": float(np.mean([r["score"] for r in rs])),
                    "success": wins, "rollouts": len(rs), "success_rate": wins / len(rs) if rs else None,
                    "success_ci95": success_interval(wins, len(rs)),
                    "falls": int(sum(bool(r.get("fell")) for r in rs)),
                    "errors": int(sum("error" in r for r in rs)),
                    "milestone_rates": [float(np.mean([bool(r.get("milestones", [0, 0, 0])[k]) for r in rs]))
                                        for k in range(3)],
                    "duration_s": mean_of(r.get("duration_s") for r in rs),
                    "closest_grasp_m": mean_of(r.get("closest_grasp_m") for r in rs),
                    "jerk_rms": mean_of(r.get("jerk_rms") for r in rs)}
    average = float(np.mean([v["score"] for v in table.values()])) if table else 0.0
    return {"policy": policy, "steer": steer, "latency": latency, "ood": ood, "seeds": seeds, "execute": execute,
            "samples": samples,
            "qp_solver": qp_solver, "tasks": table,
            "average_score": average, "rollouts": rollouts}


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


def success_interval(successes: int, n: int) -> list[float] | None:
    """95% Wilson interval of a binomial success rate (scipy), or None without rollouts."""
    if n == 0:
        return None
    from scipy.stats import binomtest

    ci = binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


def mean_of(values) -> float | None:
    v = [float(x) for x in values if x is not None]
    return float(np.mean(v)) if v else None
