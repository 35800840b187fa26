"""Properties every chunk policy (flow, HAF, ACT) exposes to training and the closed loop."""

from __future__ import annotations

import torch


class ChunkPolicyMixin:
    """Needs ``self.config.horizon`` and ``self.layout``; gives horizon, action_dim, device.

    ``state_features``: the dataset features concatenated, in order, into the model's state
    input, with their widths (the proprioception alone unless trained otherwise, e.g. with the
    oracle-perception features); saved in and restored from the checkpoint."""

    state_features: dict[str, int] | None = None
    # "joint": the arm channels are joint targets; "hand": each arm's joint targets are followed by
    # its gripper pose (controllers.hand_space), which the closed loop turns into joints
    arm_space: str = "joint"
    # "velocity": the move group commands vx, vy, yaw_rate; "goal": the stance it walks to in their
    # place (controllers.base_goal), which the closed loop tracks
    base_space: str = "velocity"
    # the dataset channel names the model was trained on, {"state": [...], "actions": [...]}
    channel_names: dict[str, list[str]] | None = None

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def action_dim(self) -> int:
        return self.layout.dim

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device
