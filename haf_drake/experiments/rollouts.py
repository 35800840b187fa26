"""One rollout from a small picklable description: `RolloutConfig` and `rollout_worker`.

The simulator is built inside the worker (`rollout_worker`), so the same code runs serially, in a
process pool or on Ray (:mod:`.executor`); :mod:`.collect` and :mod:`.evaluate` run many.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..agents.registry import make_policy


@dataclass(frozen=True)
class RolloutConfig:
    task: str
    seed: int
    ood: bool = False
    policy: str = "scripted"
    noise: float = 0.0
    stance_noise: float = 0.0           # the scripted expert's stance offsets (m)
    restep: bool = False                # ... then a step on to the unmoved stance
    gaze_noise: float = 0.0             # the scripted expert's executed head off its gaze (rad RMS)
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
    coherent: int = 0                   # ... only those nearest the previous chunk's rest (0: all)
    blind: bool = False                 # VLA policies: a grey image in place of the camera's
    guidance: float = 1.0               # flow VLAs: classifier-free guidance weight on the image (1: none)
    guide: str | None = None            # ... on these action groups (None: all)
    min_walk_speed: float = 0.0         # VLA policies: slow walk commands lifted to this speed (0: off)


def rollout_worker(cfg: RolloutConfig) -> dict:
    """Run one episode from its config (inside a worker); the recording rides along if asked."""
    from ..tasks.rollout import run_task_episode

    if cfg.takeover_at is None:
        policy = make_policy(cfg.policy, cfg.seed, cfg.noise, cfg.latency, cfg.steer, cfg.execute, cfg.samples,
                             cfg.coherent, cfg.stance_noise, cfg.blind, cfg.restep, cfg.guidance,
                             cfg.guide, cfg.min_walk_speed, cfg.gaze_noise)
    else:
        from ..agents.takeover import TakeoverPolicy

        learner = make_policy(cfg.policy, cfg.seed, 0.0, cfg.latency, cfg.steer, cfg.execute, cfg.samples,
                              cfg.coherent)
        policy = TakeoverPolicy(learner, cfg.takeover_at, noise=cfg.noise, seed=cfg.seed)
    result = run_task_episode(cfg.task, cfg.seed, policy, ood=cfg.ood, robot=cfg.robot, record=cfg.record,
                              duration=cfg.duration, record_html=cfg.record_html, qp_solver=cfg.qp_solver)
    out = dict(result.summary.to_json(), policy=cfg.policy, noise=cfg.noise, stance_noise=cfg.stance_noise,
               restep=cfg.restep, gaze_noise=cfg.gaze_noise,
               steer=cfg.steer, latency=cfg.latency,
               qp_solver=cfg.qp_solver, execute=cfg.execute, samples=cfg.samples, coherent=cfg.coherent,
               blind=cfg.blind, guidance=cfg.guidance, guide=cfg.guide, min_walk_speed=cfg.min_walk_speed,
               time_limit_s=cfg.duration)
    out.update(policy.episode_stats())
    if policy.events is not None:
        out["expert_events"] = [[t, what, details] for t, what, details in policy.events]
    if cfg.takeover_at is None and result.policy_system.states:
        out["coordination"] = episode_coordination(result)
    if cfg.record:
        out["recording"] = result.recording
    return out


def episode_coordination(result) -> dict:
    """Whole-body coordination metrics (:mod:`.coordination`) of a finished episode's trace."""
    from ..tasks.observation import proprio_names
    from ..tasks.rollout import object_pose_names
    from ..tasks.specs import local_grasp_points
    from .coordination import CoordinationMeter

    robot, system, inst = result.station.handles.robot, result.policy_system, result.instance
    grasps = {name: points for name, m in inst.models.items()
              if not m.static and (points := local_grasp_points(inst, name)) is not None}
    meter = CoordinationMeter(robot, proprio_names(robot), [c.name for c in robot.spec.channels],
                              object_pose_names(inst), grasps)
    return meter(np.stack(system.states), np.stack(system.actions), np.stack(system.object_poses))
