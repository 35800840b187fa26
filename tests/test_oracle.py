"""The oracle-perception state on hand-built scenes whose answer is known."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from haf_drake.tasks.oracle import goal_W, oracle_state, target_item
from haf_drake.tasks.specs import SceneState, load_task, sample_instance


def _scene(inst, pelvis: RigidTransform, objects: dict[str, RigidTransform]) -> SceneState:
    return SceneState(0.0, {k: [X] for k, X in objects.items()}, {k: 0.0 for k in objects}, {}, pelvis, 0.0)


def test_heading_frame_of_a_turned_robot():
    inst = sample_instance(load_task("toy_storage"), 3)
    toy = RigidTransform([1.0, 1.0, 0.5])
    pelvis = RigidTransform(RollPitchYaw(0.0, 0.0, np.pi / 2), [0.0, 0.0, 1.0])   # facing +y
    o = oracle_state(inst, _scene(inst, pelvis, {"toy": toy}))
    grasp = np.array(inst.models["toy"].grasp["any"], float)
    # +y of the world is forward, +x of the world is to the right (negative y in the heading frame).
    np.testing.assert_allclose(o[:3], [1.0 + grasp[1], -(1.0 + grasp[0]), 0.5 + grasp[2] - 1.0], atol=1e-6)
    goal = inst.poses["storage"] @ np.array([0.0, 0.0, inst.models["storage"].inside["floor"]])
    np.testing.assert_allclose(o[3:], [goal[1], -goal[0], goal[2] - 1.0], atol=1e-6)


def test_goal_on_a_surface_is_the_placing_point():
    inst = sample_instance(load_task("basket_transfer"), 5)
    at = inst.spec.target["at"]
    want = inst.surface_pose("table_b") @ np.array([at[0], at[1], 0.0])
    np.testing.assert_allclose(goal_W(inst), want)
    assert abs(goal_W(inst)[2] - inst.surface_pose("table_b").translation()[2]) < 1e-9


def test_several_items_the_first_not_yet_put_away():
    inst = sample_instance(load_task("table_tidy"), 0)
    items = inst.spec.target["items"]
    tray = inst.spec.target["into"]
    far = RigidTransform([5.0, 5.0, 0.0])
    inside = inst.poses[tray] @ RigidTransform([0.0, 0.0, inst.models[tray].inside["floor"] + 0.01])
    scene = _scene(inst, RigidTransform(), {it: far for it in items})
    assert target_item(inst, scene) == items[0]
    scene = _scene(inst, RigidTransform(), {items[0]: inside, **{it: far for it in items[1:]}})
    assert target_item(inst, scene) == items[1]
