"""Properties every chunk policy (flow, HAF, ACT) exposes to training and the closed loop."""

from __future__ import annotations

import torch


class ChunkPolicyMixin:
    """Needs ``self.config.horizon`` and ``self.layout``; gives horizon, action_dim, device.

    ``state_features``: the dataset features concatenated, in order, into the model's state
    input, with their widths (the proprioception alone unless trained otherwise, e.g. with the
    oracle-perception features); saved in and restored from the checkpoint."""

    state_features: dict[str, int] | None = None

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def action_dim(self) -> int:
        return self.layout.dim

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device
