"""Sampling weights that draw the precise parts of the demonstrations more often in training.

`--grasp-focus` weights the decisions around each gripper switch (the reach, the close, the
release); `--stop-focus` those around each stop of the walk (the end of the approach, which
decides where the reach starts from); `--source-weight` every item of the named dataset
folders. Each gives one weight per dataset item, 1 elsewhere.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from controllers.robot_spec import RobotSpec

from .open_loop import gripper_switches


def _window_weights(dataset, focus: float, frames_of, before: int, after: int, episodes: Iterable[int]) -> np.ndarray:
    """`focus` for the items from `before` frames before to `after` frames after each frame
    `frames_of(actions)` names in `episodes`' action arrays, 1 elsewhere."""
    w = np.ones(len(dataset))
    for ep in episodes:
        a = dataset.episode_arrays(ep)["action"]
        near = np.zeros(len(a), bool)
        for t in frames_of(a):
            near[max(0, t - before):t + after + 1] = True
        first = dataset.item_index(ep, 0)
        w[first:first + len(a)][near] = focus
    return w


def grasp_focus_weights(dataset, spec: RobotSpec, focus: float, *, before: int = 60, after: int = 5,
                        hand_space=None) -> np.ndarray:
    """`focus` for the decisions from `before` frames before to `after` frames after a gripper
    switch. Their chunks hold the millimetre-precise part of a demonstration, about a sixth of
    the frames."""
    def switches(a):
        a = hand_space.joint_part(a) if hand_space is not None else a
        return [t for t, _, _ in gripper_switches(a, spec)]
    return _window_weights(dataset, focus, switches, before, after, range(len(dataset.episodes)))


def walk_stops(actions: np.ndarray, walk: int) -> list[int]:
    """Frames at which the walk command (column `walk` of a (T, D) command array) drops below 0.5."""
    walking = actions[:, walk] >= 0.5
    return [int(t) for t in np.flatnonzero(walking[:-1] & ~walking[1:]) + 1]


def stop_focus_weights(dataset, focus: float, *, before: int = 60, after: int = 5,
                       skip: Iterable[int] = ()) -> np.ndarray:
    """`focus` for the decisions from `before` frames before to `after` frames after each stop of
    the walk, except in the episodes `skip` (indices into `dataset.episodes`; those whose base
    motion is not trained)."""
    walk = list(dataset.action_names).index("walk")
    skip = set(int(e) for e in skip)
    episodes = [e for e in range(len(dataset.episodes)) if e not in skip]
    return _window_weights(dataset, focus, lambda a: walk_stops(a, walk), before, after, episodes)


def source_weights(dataset, weights: Iterable[tuple[str, float]]) -> np.ndarray:
    """W for the items of the episodes from each dataset folder named in `weights` ((folder
    name, W) pairs), 1 elsewhere. A name that is not one of the dataset's folders is refused,
    naming them."""
    sources = np.asarray(dataset.episode_sources)
    w_episode = np.ones(len(sources))
    for name, weight in weights:
        mine = sources == name
        if not mine.any():
            raise ValueError(f"--source-weight: no dataset folder named {name!r}; the folders are "
                             f"{', '.join(sorted(set(sources.tolist())))}")
        w_episode[mine] = float(weight)
    return w_episode[np.asarray(dataset.item_episodes)]
