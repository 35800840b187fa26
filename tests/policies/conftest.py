"""Shared fixtures for the policy tests: one CPU thread, tiny models, seeded data."""

import pytest
import torch

from policies.layout import ActionLayout

torch.set_num_threads(1)


@pytest.fixture
def layout() -> ActionLayout:
    """A Talos-shaped command layout (the tests do not read the robot spec)."""
    return ActionLayout.from_sizes({"move": 5, "head": 2, "waist": 2, "manip": 16})
