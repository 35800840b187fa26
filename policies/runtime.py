"""LoadedPolicy: what the closed loop (a Drake LeafSystem, an eval script) calls.

Wraps a checkpoint's model and normalizer: raw observation in (uint8 image, raw proprio,
instruction), raw action chunk out (numpy (H, D) in robot units), with the wall time of every
call recorded in ``last_latency_s``. HAF-Steer hands its decoded noise through ``noise``
(single-stage models) or ``stage3_noise`` (HAF-VLA). With ``samples`` K > 1 a chunk is the mean
of K flow samples from independent noise (:func:`sample_mean`); with ``coherent`` M < K, the mean
of the M samples that best continue the previous chunk's unexecuted rows (:func:`coherent_mean`).
With ``guidance`` w > 1 each sample follows classifier-free guidance on the image
(:meth:`policies.flow_vla.FlowVLA.sample_actions`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from . import checkpoint as ckpt
from .backbone import as_batch_obs
from .layout import ActionLayout


def draw_samples(model, obs: dict, samples: int, generator: torch.Generator | None = None,
                 num_steps: int | None = None, guidance: float = 1.0, guide: str | None = None) -> torch.Tensor:
    """``samples`` normalized chunks (K, B, H, D) of a flow or HAF model, each from its own noise
    draw; a single-stage model encodes the observation's prefix once for all of them (and, with
    image guidance w != 1, its grey-image prefix once; `guide`: the action groups guided, e.g.
    "move" or "move+head", default all)."""
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    check_guidance(model.kind, guidance, guide, None if guide is None else model.layout)
    if model.kind == "act":
        if samples != 1:
            raise ValueError("an ACT model samples no noise: samples must be 1")
        return model.sample_actions(obs)[None]
    kw = {"generator": generator} | ({"num_steps": num_steps} if num_steps is not None else {})
    if model.kind == "flow":
        if samples > 1:
            kw["cache"] = model.encode_prefix(as_batch_obs(obs, model.device))
        if guidance != 1.0:
            kw.update(guidance=guidance, imageless=model.encode_imageless_prefix(obs),
                      guided=None if guide is None else model.layout.mask(guide))
    return torch.stack([model.sample_actions(obs, **kw) for _ in range(samples)])


def check_guidance(kind: str, guidance: float, guide: str | None = None, layout: ActionLayout | None = None) -> None:
    """Refuse image guidance below 1, on a model other than a single-stage flow VLA, or on
    action groups the layout does not have."""
    if not guidance >= 1.0:
        raise ValueError(f"guidance must be at least 1 (1: none), got {guidance}")
    if guidance != 1.0 and kind != "flow":
        raise ValueError(f"image guidance needs a single-stage flow model, not {kind!r}")
    if guide is not None:
        if guidance == 1.0:
            raise ValueError(f"guide {guide!r}: names the action groups guidance steers; give guidance > 1")
        unknown = [g for g in guide.split("+") if layout is not None and g not in layout.groups]
        if unknown:
            raise ValueError(f"guide: unknown action group {unknown[0]!r}; the model has {'+'.join(layout.groups)}")


def sample_mean(model, obs: dict, samples: int, generator: torch.Generator | None = None,
                num_steps: int | None = None) -> torch.Tensor:
    """The mean (B, H, D) of ``samples`` normalized chunks (:func:`draw_samples`). The mean
    estimates the conditional mean of the chunk: it removes the sampling scatter of a unimodal
    action (a reach) and takes the majority of a binary one (a gripper)."""
    return draw_samples(model, obs, samples, generator, num_steps).mean(0)


def coherent_mean(chunks: torch.Tensor, previous: torch.Tensor | None, keep: int) -> torch.Tensor:
    """The mean (B, H, D) of the ``keep`` chunks of ``chunks`` (K, B, H, D) whose first rows are
    closest (mean squared, normalized units) to ``previous`` (B, R, D): the rows of the last chunk
    not yet executed, planned for the same ticks. Backward coherence, as in bidirectional
    decoding (Liu et al., 2024): where the samples split between modes (go left or right of the
    table, close now or later), the chunk keeps the mode the robot is already in instead of
    averaging across them. Without a previous chunk, the mean of all."""
    if not 1 <= keep <= len(chunks):
        raise ValueError(f"keep must be in 1..{len(chunks)} samples, got {keep}")
    if previous is None or previous.shape[1] == 0 or keep == len(chunks):
        return chunks.mean(0)
    rows = min(previous.shape[1], chunks.shape[2])
    gap = ((chunks[:, :, :rows] - previous[None, :, :rows]) ** 2).mean(dim=(2, 3))       # (K, B)
    nearest = gap.argsort(dim=0)[:keep]                                                     # (keep, B)
    picked = torch.take_along_dim(chunks, nearest[:, :, None, None], dim=0)
    return picked.mean(0)


def check_samples(samples: int, coherent: int) -> None:
    """Refuse a sample count below 1, or a coherent subset that is not a proper part of it."""
    if samples < 1:
        raise ValueError(f"samples {samples}: need at least 1")
    if coherent and samples == 1:
        raise ValueError(f"coherent {coherent}: chooses among several samples; give samples > 1")
    if coherent and not 1 <= coherent < samples:
        raise ValueError(f"coherent {coherent}: keeps 1 to samples - 1 = {samples - 1} of the {samples} samples "
                         "(0: all)")


class LoadedPolicy:
    """Args:
        path: run folder or checkpoint folder.
        expect_layout, expect_robot, expect_state_dim, expect_names: refused when the checkpoint
            differs (`policies.checkpoint.check_compatible`).
        num_steps: Euler steps per sample (flow / HAF; per stage for HAF).
        seed: seed of the sampling noise generator.
        samples: flow samples averaged into each chunk (1: one sample, as trained).
        coherent: of those, average only the ones this many nearest the previous chunk's
            unexecuted rows (`coherent_mean`); 0: all of them.
        guidance: classifier-free guidance weight on the image (single-stage flow; 1: none).
        guide: the action groups guidance steers ("move", "move+head", ...; None: all).
    """

    def __init__(self, path: str | Path, expect_layout: ActionLayout | None = None,
                 expect_robot: str | None = None, expect_state_dim: int | None = None,
                 num_steps: int | None = None, seed: int = 0, expect_names=None, samples: int = 1,
                 coherent: int = 0, guidance: float = 1.0, guide: str | None = None):
        check_samples(samples, coherent)
        c = ckpt.load(path, expect_layout, expect_robot, expect_state_dim, expect_names=expect_names)
        check_guidance(c.meta["model_kind"], guidance, guide, c.layout)
        self.guidance, self.guide = guidance, guide
        if samples > 1 and c.meta["model_kind"] == "act":
            raise ValueError(f"{path}: samples {samples}: an ACT model samples no noise (give 1)")
        self.samples, self.coherent = samples, coherent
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
                      stage3_noise: torch.Tensor | None = None, previous: np.ndarray | None = None) -> np.ndarray:
        """One chunk (H, D) in raw units for a single observation. ``previous`` (R, D), raw units:
        the last chunk's rows not yet executed, which ``coherent`` sample selection continues."""
        t0 = time.perf_counter()
        obs = self.observation(image, state, instruction)
        kw = {"noise": noise, "generator": self.generator}
        if self.samples > 1:
            if noise is not None or stage3_noise is not None:
                raise ValueError("a given noise is one sample; it cannot be averaged over samples > 1")
            chunks = draw_samples(self.model, obs, self.samples, self.generator, self.num_steps, self.guidance,
                                  self.guide)
            before = None if previous is None or not self.coherent else self.normalizer.normalize(
                "actions", torch.as_tensor(np.asarray(previous, np.float32)))[None]
            out = coherent_mean(chunks, before, self.coherent or self.samples)
        elif self.kind == "act":
            out = self.model.sample_actions(obs)
        elif self.kind == "flow":
            guided = None if self.guide is None else self.layout.mask(self.guide)
            out = self.model.sample_actions(obs, num_steps=self.num_steps, guidance=self.guidance, guided=guided,
                                            **kw)
        else:
            out = self.model.sample_actions(obs, stage3_noise=stage3_noise,
                                            num_steps=self.num_steps, **kw)
        chunk = self.to_robot_units(out)
        self.last_latency_s = time.perf_counter() - t0
        return chunk
