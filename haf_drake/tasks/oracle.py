"""The oracle-perception state: the target item's grasp point and its destination, relative to
the pelvis in the robot's heading frame (x forward, y left, z up), from the simulator's poses.

Privileged: only the oracle-perception variant of a policy reads it (labelled as such wherever
it is reported), to tell whether perception or control limits a vision policy. Every dataset
records it as ``observation.privileged.oracle``, from this one function, at collection and at
evaluation alike.
"""

from __future__ import annotations

import numpy as np

from controllers.rotations import in_heading_frame

from .specs import SceneState, TaskInstance, _inside, grasp_points, item_position

ORACLE_KEY = "observation.privileged.oracle"
ORACLE_NAMES = ("item_x", "item_y", "item_z", "goal_x", "goal_y", "goal_z")


def target_item(inst: TaskInstance, s: SceneState) -> str:
    """The item to handle now: the task's item, or the first of its items not yet put away."""
    target = inst.spec.target
    if "item" in target:
        return target["item"]
    items = target["items"]
    into = target.get("into")
    for item in items:
        if into is None or not _inside(item_position(s, item), inst, into):
            return item
    return items[-1]


def goal_W(inst: TaskInstance) -> np.ndarray:
    """Where the item goes (world): the placing point on a surface, or a container's floor centre."""
    target = inst.spec.target
    if "onto" in target:
        at = target.get("at", (0.0, 0.0))
        return inst.surface_pose(target["onto"]) @ np.array([at[0], at[1], 0.0])
    into = target["into"]
    floor = (inst.models[into].inside or {}).get("floor", 0.0)
    return inst.poses[into] @ np.array([0.0, 0.0, floor])


def oracle_state(inst: TaskInstance, s: SceneState) -> np.ndarray:
    """(6,) float32: grasp point of the target item, then its goal, in the pelvis heading frame."""
    X_WP = s.pelvis
    item = np.mean(grasp_points(inst, s, target_item(inst, s)), axis=0)
    return in_heading_frame([item, goal_W(inst)], X_WP.rotation().matrix(), X_WP.translation()
                            ).reshape(6).astype(np.float32)
