"""Image augmentation for training: random shift, brightness and contrast (uint8 in, uint8 out),
and image dropout (a grey image in place of some samples' views).

The shift pads each image by replicating its border and crops it back at a random offset (as
DrQ and LeRobot's ACT/diffusion recipes do); brightness adds and contrast scales around the
image mean. Every sample draws its own parameters from the given generator, so a resumed run
that replays the same generator sees the same augmented batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class AugmentConfig:
    shift_px: int = 4            # largest shift, in pixels, each way
    brightness: float = 0.15     # added, as a fraction of full scale, uniform in [-b, b]
    contrast: float = 0.15       # scale around the mean, uniform in [1 - c, 1 + c]


def augment_images(images: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator) -> torch.Tensor:
    """Augmented copy of a batch of uint8 images (B, H, W, 3)."""
    if images.dtype != torch.uint8 or images.dim() != 4:
        raise TypeError(f"expected uint8 images (B, H, W, 3), got {images.dtype} {tuple(images.shape)}")
    B, H, W, _ = images.shape
    x = images.permute(0, 3, 1, 2).float()
    if cfg.shift_px > 0:
        p = cfg.shift_px
        padded = F.pad(x, (p, p, p, p), mode="replicate")
        dx = torch.randint(0, 2 * p + 1, (B,), generator=generator)
        dy = torch.randint(0, 2 * p + 1, (B,), generator=generator)
        rows = (dy[:, None] + torch.arange(H)[None])                     # (B, H)
        cols = (dx[:, None] + torch.arange(W)[None])                     # (B, W)
        b = torch.arange(B)[:, None, None]
        x = padded.permute(0, 2, 3, 1)[b, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)
    if cfg.contrast > 0:
        c = 1.0 + (2 * torch.rand(B, 1, 1, 1, generator=generator) - 1) * cfg.contrast
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        x = (x - mean) * c + mean
    if cfg.brightness > 0:
        x = x + (2 * torch.rand(B, 1, 1, 1, generator=generator) - 1) * cfg.brightness * 255.0
    return x.clamp(0, 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous()


GREY = 128          # the uint8 level of a dropped image: what a model trained with image dropout sees as "no image"


def grey_like(images):
    """A uniform grey batch of the shape and type of `images` (torch or numpy)."""
    return torch.full_like(images, GREY) if torch.is_tensor(images) else np.full_like(images, GREY)


def drop_images(images: torch.Tensor, rate: float, generator: torch.Generator) -> torch.Tensor:
    """A copy of a uint8 batch (B, H, W, 3) with each image, with probability `rate`, uniform grey
    (`GREY`). Trained so, an oracle-perception model must take the target from its oracle numbers."""
    keep = torch.rand(images.shape[0], generator=generator) >= rate
    return torch.where(keep[:, None, None, None], images, grey_like(images))
