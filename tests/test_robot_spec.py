"""Robot spec schema (issue 20): the optional `frames:`, a gripper's `synergy:` and `pad:`, and an
empty head group; a misspelled key is still refused by name, and Talos's spec is as before."""

from __future__ import annotations

import copy

import pytest
import yaml

from controllers.robot_spec import Frame, Gripper, SpecError, parse_spec
from haf_drake.sim.paths import MODELS_DIR


@pytest.fixture
def talos():
    return yaml.safe_load((MODELS_DIR / "talos.yaml").read_text())


def _with(data, change):
    data = copy.deepcopy(data)
    change(data)
    return data


def test_talos_spec_is_as_before(talos):
    spec = parse_spec(talos, "talos.yaml")
    assert spec.group_slices() == {"move": (0, 5), "head": (5, 7), "waist": (7, 9), "manip": (9, 25)}
    assert spec.frames == {}
    for g in spec.grippers.values():
        assert g.synergy == {} and g.pad == (0.012, 0.018, 0.035)


def test_frames_synergy_and_pad_parse(talos):
    def change(d):
        d["frames"] = {"cam_link": {"parent": "head_2_link", "xyz": [0.1, 0, 0.2], "rpy": [0, 0.5, 0]},
                       "tip": {"parent": "cam_link"}}
        d["grippers"]["left"].update(synergy={"f1_joint": 1.2, "f2_joint": 0}, pad=[0.04, 0.01, 0.02])

    spec = parse_spec(_with(talos, change), "t.yaml")
    assert spec.frames == {"cam_link": Frame("head_2_link", (0.1, 0.0, 0.2), (0.0, 0.5, 0.0)),
                           "tip": Frame("cam_link")}
    left = spec.grippers["left"]
    assert left.synergy == {"f1_joint": 1.2, "f2_joint": 0.0} and left.pad == (0.04, 0.01, 0.02)
    assert spec.grippers["right"].pad == Gripper.pad


@pytest.mark.parametrize("change, message", [
    (lambda d: d.__setitem__("frames", {"x": {"parnt": "base_link"}}), r"frames.x: unknown field 'parnt'"),
    (lambda d: d.__setitem__("frames", {"x": {"xyz": [0, 0, 0]}}), r"frames.x: missing field 'parent'"),
    (lambda d: d.__setitem__("frames", {"x": {"parent": "a", "rpy": [0, 0]}}), r"frames.x.rpy: expected a list of 3"),
    (lambda d: d.__setitem__("frame", {}), r"unknown field 'frame'; valid fields: .*frames"),
    (lambda d: d["grippers"]["left"].__setitem__("synergi", {"a": 1.0}), r"grippers.left: unknown field 'synergi'"),
    (lambda d: d["grippers"]["left"].__setitem__("synergy", {"a": "x"}), r"grippers.left.synergy.a: expected a number"),
    (lambda d: d["grippers"]["left"].__setitem__("synergy", {"gripper_left_joint": 1.0}),
     r"grippers.left.synergy: 'gripper_left_joint' is the driver joint"),
    (lambda d: d["grippers"]["left"].__setitem__("pad", [0.01, 0.02]), r"grippers.left.pad: expected a list of 3"),
    (lambda d: d["grippers"]["left"].__setitem__("pad", [0.01, 0.0, 0.02]), r"grippers.left.pad: sizes must be > 0"),
    (lambda d: d["commands"].__setitem__("head", None), r"commands.head: expected a list, got None"),
])
def test_a_bad_new_field_is_refused_by_name(talos, change, message):
    with pytest.raises(SpecError, match=message):
        parse_spec(_with(talos, change), "t.yaml")


@pytest.mark.parametrize("change", [lambda d: d["commands"].__setitem__("head", []),
                                    lambda d: d["commands"].pop("head")], ids=["empty", "absent"])
def test_an_empty_head_group_gives_an_empty_slice(talos, change):
    spec = parse_spec(_with(talos, change), "t.yaml")
    assert spec.group_slices()["head"] == (5, 5) and spec.command_dim == 23
