"""LoadedPolicy: what the closed loop (a Drake LeafSystem, an eval script) calls.

Wraps a checkpoint's model and normalizer: raw observation in (uint8 image, raw proprio,
instruction), raw action chunk out (numpy (H, D) in robot units), with the wall time of every
call recorded in ``last_latency_s``. HAF-Steer hands its decoded noise through ``noise``
(single-stage models) or ``stage3_noise`` (HAF-VLA).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from . import checkpoint as ckpt
from .layout import ActionLayout


class LoadedPolicy:
    """Args:
        path: run folder or checkpoint folder.
        expect_layout, expect_robot, expect_state_dim, expect_names: refused when the checkpoint
            differs (`policies.checkpoint.check_compatible`).
        num_steps: Euler steps per sample (flow / HAF; per stage for HAF).
        seed: seed of the sampling noise generator.
    """

    def __init__(self, path: str | Path, expect_layout: ActionLayout | None = None,
                 expect_robot: str | None = None, expect_state_dim: int | None = None,
                 num_steps: int | None = None, seed: int = 0, expect_names=None):
        c = ckpt.load(path, expect_layout, expect_robot, expect_state_dim, expect_names=expect_names)
        self.model, self.normalizer, self.meta, self.path = c.model, c.normalizer, c.meta, c.path
        self.layout = c.layout
        self.num_steps = num_steps
        self.generator = torch.Generator().manual_seed(seed)
        self.last_latency_s = float("nan")

    @property
    def kind(self) -> str:
        return self.meta["model_kind"]

    @property
    def horizon(self) -> int:
        return self.model.horizon

    def observation(self, image: np.ndarray, state: np.ndarray, instruction: str) -> dict:
        """One raw observation as the model's input: a batch of one, state normalized."""
        return {"image": np.asarray(image, dtype=np.uint8)[None],
                "state": self.normalizer.normalize("state", np.asarray(state, np.float32)[None]),
                "instruction": [instruction]}

    def to_robot_units(self, actions: torch.Tensor) -> np.ndarray:
        """The first chunk of a normalized (B, H, D) batch, in robot units (H, D)."""
        return self.normalizer.unnormalize("actions", actions[0]).cpu().numpy()

    @torch.no_grad()
    def predict_chunk(self, image: np.ndarray, state: np.ndarray, instruction: str,
                      noise: torch.Tensor | None = None,
                      stage3_noise: torch.Tensor | None = None) -> np.ndarray:
        """One chunk (H, D) in raw units for a single observation."""
        t0 = time.perf_counter()
        obs = self.observation(image, state, instruction)
        kw = {"noise": noise, "generator": self.generator}
        if self.kind == "act":
            out = self.model.sample_actions(obs)
        elif self.kind == "flow":
            out = self.model.sample_actions(obs, num_steps=self.num_steps, **kw)
        else:
            out = self.model.sample_actions(obs, stage3_noise=stage3_noise,
                                            num_steps=self.num_steps, **kw)
        chunk = self.to_robot_units(out)
        self.last_latency_s = time.perf_counter() - t0
        return chunk
