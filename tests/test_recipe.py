"""experiments.recipe: what a run was made with, and the first difference."""

from __future__ import annotations

import os

from haf_drake.experiments.evaluate import eval_recipe
from haf_drake.experiments.recipe import Recipe


def test_compare_names_the_first_difference_in_order():
    asked = Recipe({"policy": "flow:a", "samples": 8, "execute": 40})
    assert asked.compare(asked.read({"policy": "flow:a", "samples": 8, "execute": 40, "extra": 1})) is None
    diff = asked.compare(asked.read({"policy": "flow:a", "samples": 1, "execute": 20}))
    assert (diff.key, diff.made, diff.asked, str(diff)) == ("samples", 1, 8, "samples=1")


def test_settings_a_record_lacks_take_their_default_or_none():
    asked = Recipe({"execute": 40, "steer": None, "policy": "p"}, defaults={"execute": 40})
    assert asked.matches({"policy": "p"})                         # made before execute and steer were kept
    assert not asked.matches({"policy": "p", "execute": 20})
    assert str(Recipe({"policy": "p"}).compare(Recipe({}))) == "policy=None"


def test_folders_compare_as_resolved_paths(tmp_path):
    asked = Recipe({"demonstrations": [str(tmp_path / "d")]}, paths=("demonstrations",))
    assert asked.matches({"demonstrations": [os.path.relpath(tmp_path / "d")]})
    assert not asked.matches({"demonstrations": [str(tmp_path / "e")]})
    assert asked.to_json() == {"demonstrations": [str(tmp_path / "d")]}


def test_eval_rows_from_before_a_setting_was_recorded_resume():
    recipe = eval_recipe("flow:x", ood=False, steer=None, latency="none", duration=None, qp_solver="osqp",
                         execute=40, samples=1, coherent=0)
    old_row = {"policy": "flow:x", "ood": False, "steer": None, "time_limit_s": None}
    assert recipe.matches(old_row)
    assert str(recipe.compare(recipe.read({**old_row, "samples": 8}))) == "samples=8"
    assert str(recipe.compare(recipe.read({**old_row, "coherent": 4}))) == "coherent=4"
