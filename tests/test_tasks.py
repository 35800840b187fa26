"""Household tasks: scenes build, scorers award milestones from hand-set states, experts act."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RigidTransform

from controllers.robot_spec import SpecError
from haf_drake.tasks.specs import SceneState, Scorer, item_set_down, load_task, sample_instance, task_names

TASKS = task_names()
FAR = np.array([10.0, 10.0, 0.0])


def test_seven_tasks():
    assert TASKS == sorted(["box_transfer", "basket_transfer", "toy_storage", "table_tidy", "ball_tossing",
                            "laundry_loading", "clothes_retrieval"])


def test_unknown_task_lists_valid():
    with pytest.raises(SpecError, match="valid: ball_tossing, basket_transfer"):
        load_task("laundry")


@pytest.mark.parametrize("task", TASKS)
def test_instances_are_seeded(task):
    spec = load_task(task)
    a, b, c = sample_instance(spec, 3), sample_instance(spec, 3), sample_instance(spec, 4)
    assert a.instruction == b.instruction and a.instruction in spec.instructions
    same = all(np.allclose(a.poses[k].GetAsMatrix4(), b.poses[k].GetAsMatrix4()) for k in a.poses)
    differ = any(not np.allclose(a.poses[k].GetAsMatrix4(), c.poses[k].GetAsMatrix4()) for k in a.poses)
    assert same and differ


def test_ood_variants_move_what_the_paper_moves():
    for task, item, shift in (("toy_storage", "storage", 0.30), ("basket_transfer", "table_b", 0.30)):
        spec = load_task(task)
        d = (sample_instance(spec, 0, ood=True).poses[item].translation()
             - sample_instance(spec, 0).poses[item].translation())
        assert np.isclose(np.linalg.norm(d), shift)
    assert "chair" in sample_instance(load_task("laundry_loading"), 0, ood=True).poses
    spec = load_task("clothes_retrieval")
    assert np.isclose(sample_instance(spec, 0).robot_start[0] - sample_instance(spec, 0, ood=True).robot_start[0], 0.20)


# ---------------------------------------------------------------- scorers from hand-set states

class States:
    """Builds SceneStates for one instance: objects where the test puts them."""

    def __init__(self, task: str, seed: int = 0):
        self.inst = sample_instance(load_task(task), seed)
        self.objects = {}
        for name, model in self.inst.models.items():
            if model.static:
                continue
            if model.chain is not None:
                n, pitch = model.chain["links"], model.chain["length"] + 2 * model.chain["radius"]
                self.objects[name] = [self.inst.poses[name]
                                      @ RigidTransform([(k - (n - 1) / 2) * pitch, 0, model.chain["radius"]])
                                      for k in range(n)]
            else:
                self.objects[name] = [self.inst.poses[name]]
        x, y, _ = self.inst.robot_start
        self.pelvis = RigidTransform([x, y, 1.02])
        self.hands = {"left": FAR, "right": FAR + 1}
        self.drop = 0.0
        self.t = 0.0

    def state(self) -> SceneState:
        self.t += 0.1
        return SceneState(self.t, {k: list(v) for k, v in self.objects.items()}, {k: 0.0 for k in self.objects},
                          dict(self.hands), self.pelvis, self.drop)

    def move(self, item: str, p_W, *, z: float | None = None) -> None:
        """Translate the item so its first body is at p_W (z keeps its start height if None)."""
        first = self.objects[item][0].translation()
        target = np.array(p_W, float)
        if z is not None:
            target[2] = z
        delta = target - first
        self.objects[item] = [RigidTransform(X.rotation(), X.translation() + delta) for X in self.objects[item]]

    def grasp(self, item: str, side: str) -> np.ndarray:
        model = self.inst.models[item]
        g = model.grasp.get(side, model.grasp.get("any", [0, 0, 0]))
        return self.objects[item][0] @ np.array(g, float)

    def hold(self, item: str, *sides) -> None:
        for s in sides:
            self.hands[s] = self.grasp(item, s)

    def let_go(self) -> None:
        self.hands = {"left": FAR, "right": FAR + 1}

    def surface(self, fixture: str, at=(0.0, 0.0), dz: float = 0.0) -> np.ndarray:
        return self.inst.surface_pose(fixture) @ np.array([at[0], at[1], dz])

    def into(self, container: str, dz: float) -> np.ndarray:
        inside = self.inst.models[container].inside
        return self.inst.poses[container] @ np.array([0.0, 0.0, inside["floor"] + dz])


def _run(states: States, steps) -> list[list[bool]]:
    scorer = Scorer(states.inst)
    scorer.update(states.state())
    history = [list(scorer.achieved)]
    for step in steps:
        step()
        scorer.update(states.state())
        history.append(list(scorer.achieved))
    return history


EXPECTED = [[False] * 3, [True, False, False], [True, True, False], [True, True, True]]


def _transfer_steps(s: States, item: str, sides):
    def lift():
        s.move(item, s.objects[item][0].translation() + [0, 0, 0.10])
        s.hold(item, *sides)

    def carry():
        s.move(item, s.surface("table_b", (-0.17, 0.0), 0.12))
        s.hold(item, *sides)

    def place():
        s.move(item, s.surface("table_b", (-0.17, 0.0)))
        s.let_go()

    return [lift, carry, place]


def test_box_transfer_milestones():
    s = States("box_transfer")
    assert _run(s, _transfer_steps(s, "box", ("left", "right"))) == EXPECTED


def test_box_transfer_needs_both_hands():
    s = States("box_transfer")
    s.move("box", s.objects["box"][0].translation() + [0, 0, 0.10])
    s.hold("box", "right")
    scorer = Scorer(s.inst)
    scorer.update(States("box_transfer").state())
    scorer.update(s.state())
    assert scorer.achieved == [False, False, False]


def test_basket_transfer_milestones():
    s = States("basket_transfer")
    assert _run(s, _transfer_steps(s, "basket", ("right",))) == EXPECTED


def test_an_item_set_down_in_the_grip_is_in_hand_but_not_held():
    """What an expert taking over reads: the basket lowered to 2 cm over the table, still gripped,
    is in hand though no longer held (lifted), and set down where it belongs (let go, the last
    milestone); let go, it is no longer in hand; 10 cm up, it is not set down."""
    s = States("basket_transfer")
    scorer = Scorer(s.inst)
    scorer.update(s.state())
    s.move("basket", s.surface("table_b", (-0.17, 0.0), 0.02))
    s.hold("basket", "right")
    assert scorer.in_hand(s.state(), ("right",)) and not scorer.holds_now(0, s.state())
    assert not scorer.in_hand(s.state(), ("left", "right"))
    assert item_set_down(s.inst, s.state())                           # within 3 cm of the table
    s.let_go()
    assert not scorer.in_hand(s.state(), ("right",)) and item_set_down(s.inst, s.state())
    s.move("basket", s.surface("table_b", (-0.17, 0.0), 0.10))
    assert not item_set_down(s.inst, s.state())


def test_toy_storage_milestones():
    s = States("toy_storage")

    def lift():
        s.move("toy", s.objects["toy"][0].translation() + [0, 0, 0.12])
        s.hold("toy", "right")

    def carry():
        s.move("toy", s.into("storage", 0.35))
        s.hold("toy", "right")

    def drop():
        s.move("toy", s.into("storage", 0.0))
        s.let_go()

    assert _run(s, [lift, carry, drop]) == EXPECTED


def test_table_tidy_milestones():
    s = States("table_tidy")

    def pick():
        s.move("cup", s.objects["cup"][0].translation() + [0, 0, 0.1])
        s.hold("cup", "left")

    def first():
        s.move("cup", s.into("tray", 0.0) + [0, 0.05, 0])
        s.let_go()

    def second():
        s.move("block", s.into("tray", 0.0) - [0, 0.05, 0])

    assert _run(s, [pick, first, second]) == EXPECTED


def test_ball_tossing_milestones():
    s = States("ball_tossing")

    def pick():
        s.move("ball", s.objects["ball"][0].translation() + [0, 0, 0.1])
        s.hold("ball", "right")

    def to_line():
        line = s.inst.poses["line"].translation()
        s.pelvis = RigidTransform([line[0], line[1] - 0.15, 1.02])
        s.move("ball", s.pelvis.translation() + [0.0, 0.4, -0.1])
        s.hold("ball", "right")

    def toss():
        s.move("ball", s.into("bin", 0.03))
        s.let_go()

    assert _run(s, [pick, to_line, toss]) == EXPECTED


def _washer_front(s: States) -> np.ndarray:
    X = s.inst.poses["washer"]
    return X @ np.array([s.inst.models["washer"].inside["opening"] - 0.45, 0.0, 1.0])


def test_laundry_loading_milestones():
    s = States("laundry_loading")

    def take():
        s.move("clothes", s.objects["clothes"][0].translation() + [0, 0, 0.2])
        s.hands["right"] = s.objects["clothes"][1].translation()

    def squat():
        s.pelvis = RigidTransform(_washer_front(s))
        s.drop = 0.12
        s.move("clothes", s.pelvis.translation() + [0, 0, -0.3])
        s.hands["right"] = s.objects["clothes"][1].translation()

    def load():
        n = len(s.objects["clothes"])
        center = s.into("washer", 0.03)
        s.objects["clothes"] = [RigidTransform(center + [0, 0.08 * (k - n / 2), 0]) for k in range(n)]
        s.let_go()

    assert _run(s, [take, squat, load]) == EXPECTED


def test_clothes_retrieval_milestones():
    s = States("clothes_retrieval")

    def squat():
        s.pelvis = RigidTransform(_washer_front(s))
        s.drop = 0.12

    def pull():
        s.move("clothes", _washer_front(s) + [0.2, 0, -0.4])
        s.hands["right"] = s.objects["clothes"][0].translation()

    def drop():
        n = len(s.objects["clothes"])
        center = s.into("basket", 0.03)
        s.objects["clothes"] = [RigidTransform(center + [0.08 * (k - n / 2), 0, 0]) for k in range(n)]
        s.let_go()

    assert _run(s, [squat, pull, drop]) == EXPECTED


@pytest.mark.parametrize("task", TASKS)
def test_start_state_scores_nothing(task):
    s = States(task)
    scorer = Scorer(s.inst)
    for _ in range(3):
        scorer.update(s.state())
    assert scorer.achieved == [False, False, False] and scorer.score == 0.0


def test_closest_grasp_tracks_the_nearest_hand_to_the_target():
    s = States("basket_transfer")
    scorer = Scorer(s.inst)
    scorer.update(s.state())
    far = scorer.summary()["closest_grasp_m"]
    assert far > 0.5                                                   # hands parked far away
    s.hands["right"] = s.grasp("basket", "right") + np.array([0.0, 0.03, 0.04])
    scorer.update(s.state())
    s.let_go()
    scorer.update(s.state())                                           # the minimum is kept
    assert scorer.summary()["closest_grasp_m"] == pytest.approx(0.05, abs=1e-9)


def test_every_instruction_fits_the_text_tokens_of_every_preset():
    """No instruction loses its destination to truncation (the learned tokenizer counts words;
    the frozen MiniLM counts word pieces with its two special tokens)."""
    import re
    from dataclasses import fields

    from policies import configs

    instructions = [text for name in task_names() for text in load_task(name).instructions]
    longest_words = max(len(re.findall(r"[a-z0-9]+", t.lower())) for t in instructions)
    classes = [getattr(configs, n) for n in dir(configs) if n.endswith("Config") and "max_text_tokens" in
               {f.name for f in fields(getattr(configs, n))}]
    limits = [getattr(c, preset)().max_text_tokens for c in classes for preset in ("tiny", "small", "base")
              if hasattr(c, preset)] + [c().max_text_tokens for c in classes]
    assert len(limits) >= 4 and min(limits) >= longest_words
    try:
        from policies.language import _FrozenMiniLM
    except ImportError:
        return
    tokenizer = _FrozenMiniLM.shared(min(limits)).tokenizer
    assert max(len(tokenizer([t])["input_ids"][0]) for t in instructions) <= min(limits)
