import pytest
import torch

from policies.layout import ARM_FIRST, ActionLayout


def test_talos_sizes_and_dim(layout):
    assert layout.dim == 25
    assert layout.slice("manip") == slice(9, 25)
    assert layout.mask("move+head").sum() == 7


def test_stage_masks_nested_and_cumulative(layout):
    m = layout.stage_masks()
    assert m.shape == (3, 25)
    assert torch.equal(m[0], layout.mask(["move", "head"]))
    assert torch.equal(m[1], layout.mask("move+head+waist"))
    assert bool(m[2].all())
    assert bool((m[0] <= m[1]).all() and (m[1] <= m[2]).all())


def test_arm_first_order(layout):
    m = layout.stage_masks(ARM_FIRST)
    assert torch.equal(m[0], layout.mask("manip"))
    assert torch.equal(m[1], layout.mask("manip+waist"))
    assert bool(m[2].all())


def test_layout_without_head_group():
    g1 = ActionLayout.from_sizes([("move", 5), ("head", 0), ("waist", 3), ("manip", 14)])
    m = g1.stage_masks()
    assert m[0].sum() == 5 and m[1].sum() == 8 and m[2].sum() == 22


def test_round_trip_and_validation(layout):
    assert ActionLayout.from_dict(layout.to_dict()) == layout
    assert ActionLayout.from_dict({"move": [0, 2], "manip": [2, 4]}).dim == 4
    with pytest.raises(ValueError):
        ActionLayout({"move": (0, 5), "head": (6, 8)})  # gap
    with pytest.raises(ValueError):
        ActionLayout.from_sizes({"move": 2, "x": 1}).stage_masks(("move",))  # x never active
    with pytest.raises(KeyError):
        layout.mask("legs")
    assert layout.describe_difference(ActionLayout.from_sizes({"move": 25})) is not None
