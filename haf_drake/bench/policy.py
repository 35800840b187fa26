"""Policy benchmarks for ``haf-drake bench vla --json PATH`` and ``haf-drake bench steer``.

Imports :mod:`policies` and the robot spec only (no pydrake). The shapes are the robot's as the
closed loop sees them: for Talos an action chunk of H = 100 steps of D = 25 (move 5, head 2,
waist 2, manip 16) and the 38-entry ``observation.state``. Both functions return JSON-able
dicts whose figures are measured next to same-run baselines, the variants interleaved
round-robin (see :mod:`policies.bench`).
"""

from __future__ import annotations

from typing import Any

from policies.bench import steer_timings, vla_latency
from policies.layout import ActionLayout


def robot_shapes(robot: str = "talos") -> tuple[ActionLayout, int]:
    """The robot's command layout and the width of its ``observation.state``."""
    from ..sim.robots import controller_model, load_robot_spec
    from ..tasks.observation import proprio_names

    spec = load_robot_spec(robot)
    return ActionLayout(spec.group_slices()), len(proprio_names(controller_model(spec)))


def bench_vla(config: Any = "small", repeats: int = 10, seed: int = 0, num_steps: int = 10,
              threads: int | None = None, warmup: int = 1, train_batch: int = 8,
              robot: str = "talos") -> dict[str, Any]:
    """Latency per chunk of HAF-VLA (3 stages x ``num_steps``), single-stage ``num_steps``
    and ``3 * num_steps`` steps, same backbone and weights, with and without the prefix
    cache: median / p90 seconds, parameter counts, HAF / single ratio (issue 5's target
    <= 1.6), prefix-cache speed-ups, cached-vs-uncached agreement, and the training step
    time of both models at batch ``train_batch`` (0 skips it).

    Args:
        config: flow-VLA preset ("tiny" | "small" | "base" | "default"), dict or config.
        repeats: timed calls per variant (round-robin), after ``warmup`` untimed rounds.
        threads: torch intra-op threads for the measurement (None: leave as is).
    """
    layout, state_dim = robot_shapes(robot)
    out = vla_latency(layout, state_dim, config, num_steps=num_steps,
                      repeats=repeats, seed=seed, warmup=warmup, threads=threads,
                      train_batch=train_batch)
    return {"benchmark": "vla", "robot_shape": robot, "seed": seed, **out}


def bench_steer(seed: int = 0, config: Any = "small", repeats: int = 10, k: int = 8,
                batch_size: int = 256, threads: int | None = None, warmup: int = 1,
                robot: str = "talos") -> dict[str, Any]:
    """HAF-Steer hot paths with their baselines: SAC updates/s (batch ``batch_size``, the
    K x D spectral action, actor input = pooled prefix features + state) vs one twin-critic
    forward+backward; flow-inversion time per chunk (single-stage; HAF stage 3 with
    teacher-forced caches) vs one forward sample of the same model; actor time per
    decision (sample z, IDCT to noise) vs the VLA's chunk sampling."""
    layout, state_dim = robot_shapes(robot)
    out = steer_timings(layout, state_dim, config, k=k, batch_size=batch_size,
                        repeats=repeats, seed=seed, warmup=warmup, threads=threads)
    return {"benchmark": "steer", "robot_shape": robot, "seed": seed, **out}
