"""Tiny synthetic chunk dataset for tests: the action chunk is a deterministic function of
the image colour, the state and the instruction, so every policy can overfit it.

Items follow the training dataset contract: {"image": uint8 (H,W,3), "state": float32 (S,),
"instruction": str, "actions": float32 (H,D), "action_mask": bool (H,)}. Some items end
early (padded steps repeat the last action and are marked False, as LeRobot pads).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from .layout import ActionLayout

COLOURS = np.array([[220, 40, 40], [40, 200, 60], [40, 60, 220], [230, 210, 40]], np.uint8)
INSTRUCTIONS = ("pick up the red cube", "walk to the table", "put the toy in the box")


class SyntheticChunkDataset(Dataset):
    """Args:
        layout: action layout (D).
        state_dim: S.
        horizon: H.
        size: number of items.
        image_size: square image side.
        pad_fraction: fraction of items whose chunk ends early.
        seed: everything is drawn from this seed at construction.
    """

    def __init__(self, layout: ActionLayout, state_dim: int = 6, horizon: int = 16,
                 size: int = 32, image_size: int = 32, pad_fraction: float = 0.25,
                 seed: int = 0):
        rng = np.random.default_rng(seed)
        d = layout.dim
        self.layout, self.horizon = layout, horizon
        amp = rng.uniform(0.3, 1.0, (len(COLOURS), d))
        freq = rng.uniform(0.5, 1.5, (len(INSTRUCTIONS), 1))
        phase = rng.uniform(0, 1, (1, d))
        offset = rng.normal(0, 0.5, (len(INSTRUCTIONS), d))
        w_state = rng.normal(0, 0.3, (state_dim, d))
        t = np.linspace(0, 1, horizon)[:, None]
        self.items = []
        for _ in range(size):
            c, j = rng.integers(len(COLOURS)), rng.integers(len(INSTRUCTIONS))
            state = rng.normal(0, 1, state_dim).astype(np.float32)
            img = np.clip(COLOURS[c][None, None].astype(np.int16)
                          + rng.integers(-10, 11, (image_size, image_size, 3)), 0, 255)
            actions = (amp[c] * np.sin(2 * np.pi * (freq[j] * t + phase))
                       + offset[j] + t * (state @ w_state)).astype(np.float32)
            mask = np.ones(horizon, bool)
            if rng.uniform() < pad_fraction:
                end = int(rng.integers(horizon // 2, horizon))
                mask[end:] = False
                actions[end:] = actions[end - 1]
            self.items.append({"image": img.astype(np.uint8), "state": state,
                               "instruction": INSTRUCTIONS[j], "actions": actions,
                               "action_mask": mask})

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        it = self.items[i]
        return {k: (torch.from_numpy(v.copy()) if isinstance(v, np.ndarray) else v)
                for k, v in it.items()}
