"""LoadedPolicy: what the closed loop (a Drake LeafSystem, an eval script) calls.

Wraps a checkpoint's model and normalizer: raw observation in (uint8 image, raw proprio,
instruction), raw action chunk out (numpy (H, D) in robot units), with the wall time of every
call recorded in ``last_latency_s``. HAF-Steer hands its decoded noise through ``noise``
(single-stage models) or ``stage3_noise`` (HAF-VLA). With ``samples`` K > 1 a chunk is the mean
of K flow samples from independent noise (:func:`sample_mean`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from . import checkpoint as ckpt
from .backbone import as_batch_obs
from .layout import ActionLayout


def sample_mean(model, obs: dict, samples: int, generator: torch.Generator | None = None,
                num_steps: int | None = None) -> torch.Tensor:
    """The mean of ``samples`` normalized chunks (B, H, D) of a flow or HAF model, each from its
    own noise draw; a single-stage model encodes the observation's prefix once for all of them.
    The mean estimates the conditional mean of the chunk: it removes the sampling scatter of a
    unimodal action (a reach) and takes the majority of a binary one (a gripper)."""
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    if model.kind == "act":
        if samples != 1:
            raise ValueError("an ACT model samples no noise: samples must be 1")
        return model.sample_actions(obs)
    kw = {"generator": generator} | ({"num_steps": num_steps} if num_steps is not None else {})
    if model.kind == "flow" and samples > 1:
        kw["cache"] = model.encode_prefix(as_batch_obs(obs, model.device))
    outs = [model.sample_actions(obs, **kw) for _ in range(samples)]
    return outs[0] if samples == 1 else torch.stack(outs).mean(0)


class LoadedPolicy:
    """Args:
        path: run folder or checkpoint folder.
        expect_layout, expect_robot, expect_state_dim, expect_names: refused when the checkpoint
            differs (`policies.checkpoint.check_compatible`).
        num_steps: Euler steps per sample (flow / HAF; per stage for HAF).
        seed: seed of the sampling noise generator.
        samples: flow samples averaged into each chunk (1: one sample, as trained).
    """

    def __init__(self, path: str | Path, expect_layout: ActionLayout | None = None,
                 expect_robot: str | None = None, expect_state_dim: int | None = None,
                 num_steps: int | None = None, seed: int = 0, expect_names=None, samples: int = 1):
        c = ckpt.load(path, expect_layout, expect_robot, expect_state_dim, expect_names=expect_names)
        if samples < 1 or (samples > 1 and c.meta["model_kind"] == "act"):
            raise ValueError(f"{path}: samples {samples}: need >= 1, and 1 for an ACT model (it samples no noise)")
        self.samples = samples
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
        if self.samples > 1:
            if noise is not None or stage3_noise is not None:
                raise ValueError("a given noise is one sample; it cannot be averaged over samples > 1")
            out = sample_mean(self.model, obs, self.samples, self.generator, self.num_steps)
        elif self.kind == "act":
            out = self.model.sample_actions(obs)
        elif self.kind == "flow":
            out = self.model.sample_actions(obs, num_steps=self.num_steps, **kw)
        else:
            out = self.model.sample_actions(obs, stage3_noise=stage3_noise,
                                            num_steps=self.num_steps, **kw)
        chunk = self.to_robot_units(out)
        self.last_latency_s = time.perf_counter() - t0
        return chunk
