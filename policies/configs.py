"""Frozen model configs with ``tiny`` (tests), ``small`` (CPU training) and, for the flow
VLAs, ``base`` (pi0.5's prefix / expert proportions, see :meth:`FlowVLAConfig.base`) presets.

The action layout and state dimension are not part of these configs: they come from the
robot spec and are passed to the model constructor (and recorded in the checkpoint).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")


class _ConfigIO:
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls: type[T], d: dict[str, Any]) -> T:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown config fields {sorted(unknown)}")
        return cls(**d)

    def replace(self: T, **kw) -> T:
        return dataclasses.replace(self, **kw)  # type: ignore[type-var]


@dataclass(frozen=True)
class FlowVLAConfig(_ConfigIO):
    """Single-stage flow VLA and HAF-VLA (same backbone and expert).

    Flow convention (the paper's): tau = 0 is noise, tau = 1 is data.
    ``time_distribution``: "uniform" (paper eq. 3, default, used for every stage and for the
    single-stage baseline so the comparison is fair) or "beta" (pi0-style Beta(a, b) on the
    noise-side time 1 - tau, i.e. skewed toward noise).
    """

    horizon: int = 100
    image_size: int = 64
    image_downsamples: int = 3        # tokens = (image_size / 2**downsamples) ** 2
    image_channels: int = 32
    width: int = 128                  # prefix transformer width
    depth: int = 4                    # layers of prefix and of action expert (layer-wise KV)
    heads: int = 4
    expert_width: int = 96
    mlp_ratio: float = 2.0            # prefix (and vision tower) MLP ratio
    expert_mlp_ratio: float | None = None  # action expert MLP ratio (None: mlp_ratio)
    vision_layers: int = 0            # ViT-style blocks over the image tokens (SigLIP's role)
    image_keypoints: int = 0          # soft-argmax keypoint tokens after the image grid's (0: none)
    language: str = "learned"         # learned | minilm | auto (resolve before building)
    vocab_size: int = 1024
    max_text_tokens: int = 24   # covers every task instruction (19 MiniLM word pieces at most)
    state_bins: int = 256
    state_range: float = 3.0          # normalized state clipped to +-range before binning
    state_continuous: bool = False    # each state token also carries its value along a learned direction
    time_distribution: str = "uniform"
    beta_a: float = 1.5
    beta_b: float = 1.0
    num_steps: int = 10               # Euler steps per sample (per stage for HAF)
    aux_dims: int = 0                 # training-only perception head: numbers predicted from the pooled prefix
    aux_weight: float = 0.0           # its loss weight (the squared error in units of the numbers' spread)

    @classmethod
    def tiny(cls, **kw) -> "FlowVLAConfig":
        base = dict(horizon=16, image_size=32, image_downsamples=3, image_channels=16,
                    width=32, depth=2, heads=2, expert_width=32, vocab_size=256,
                    max_text_tokens=24)
        return cls(**{**base, **kw})

    @classmethod
    def small(cls, **kw) -> "FlowVLAConfig":
        base = dict(horizon=100, image_size=96, image_downsamples=4, image_channels=48,
                    width=192, depth=4, heads=6, expert_width=128, vocab_size=2048,
                    max_text_tokens=24)
        return cls(**{**base, **kw})

    @classmethod
    def base(cls, **kw) -> "FlowVLAConfig":
        """pi0.5's proportions at CPU size (about 14.5 M parameters): a heavy vision-language
        prefix (784 image tokens from a 224 px head image, as pi0.5's three 256-token views;
        a 6-layer ViT-style vision tower in SigLIP's place, 1.5x the 4-layer prefix as
        SigLIP's 27 layers to Gemma's 18; MLP ratio 8 as Gemma's 16384 / 2048) and a narrow
        action expert (width 1/4 of the prefix, MLP ratio 4 as pi0's 300M expert). The prefix
        is computed once per chunk; it costs tens of expert denoising steps (pi0.5's, by
        FLOPs, over a hundred), which is what keeps HAF's 3 x 10 steps near 1.6x a 10-step
        sample (``haf-drake bench vla``). ``small``'s prefix costs under 2 steps (3.3x)."""
        base = dict(horizon=100, image_size=224, image_downsamples=3, image_channels=48,
                    width=256, depth=4, heads=4, expert_width=64, mlp_ratio=8.0,
                    expert_mlp_ratio=4.0, vision_layers=6, vocab_size=2048,
                    max_text_tokens=24)
        return cls(**{**base, **kw})


@dataclass(frozen=True)
class ACTConfig(_ConfigIO):
    """ACT baseline: CVAE transformer with action chunking (L1 + kl_weight * KL)."""

    horizon: int = 100
    image_size: int = 64
    image_downsamples: int = 3
    image_channels: int = 32
    width: int = 128
    heads: int = 4
    encoder_layers: int = 2           # CVAE posterior encoder
    fusion_layers: int = 2            # observation encoder of the decoder
    decoder_layers: int = 2
    mlp_ratio: float = 2.0
    latent_dim: int = 16
    kl_weight: float = 10.0
    language: str = "learned"
    vocab_size: int = 1024
    max_text_tokens: int = 24   # covers every task instruction (19 MiniLM word pieces at most)

    @classmethod
    def tiny(cls, **kw) -> "ACTConfig":
        base = dict(horizon=16, image_size=32, image_channels=16, width=32, heads=2,
                    encoder_layers=1, fusion_layers=1, decoder_layers=1, latent_dim=8,
                    vocab_size=256, max_text_tokens=24)
        return cls(**{**base, **kw})

    @classmethod
    def small(cls, **kw) -> "ACTConfig":
        base = dict(horizon=100, image_size=96, image_downsamples=4, image_channels=48,
                    width=192, heads=6, encoder_layers=3, fusion_layers=3, decoder_layers=3,
                    latent_dim=32, vocab_size=2048, max_text_tokens=24)
        return cls(**{**base, **kw})
