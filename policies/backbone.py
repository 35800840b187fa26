"""Vision-language-state prefix of the flow VLA and its immutable per-layer KV cache.

The prefix (image tokens, instruction tokens, 256-bin state tokens, as pi0.5) runs through
a bidirectional transformer ONCE per inference; each layer's keys and values are kept in a
:class:`KVCache`. The action expert attends to them layer by layer at every denoising step
and never writes to them: a cache is a frozen dataclass of tuples, and combining caches
(prefix + HAF cross-stage caches) builds a new object.

Any backbone that returns a :class:`KVCache` with ``depth`` layers of ``heads`` x
``head_dim`` keys/values satisfies :class:`Backbone` (e.g. a real pi0.5 prefix).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .configs import FlowVLAConfig
from .language import TextEncoder

Obs = Mapping[str, Any]  # {"image": uint8 (B,H,W,3), "state": (B,S), "instruction": [str]}


@dataclass(frozen=True)
class KVCache:
    """Per-layer keys/values (B, heads, L, head_dim), a key mask (B, L) (True = attend) and
    optional pooled features (B, width) of the prefix (for steering observations)."""

    keys: tuple[torch.Tensor, ...]
    values: tuple[torch.Tensor, ...]
    key_mask: torch.Tensor
    features: torch.Tensor | None = None

    @property
    def length(self) -> int:
        return self.key_mask.shape[1]

    @property
    def batch_size(self) -> int:
        return self.key_mask.shape[0]

    def concat(self, other: "KVCache | None") -> "KVCache":
        """A new cache with ``other``'s entries appended along the sequence axis."""
        if other is None:
            return self
        return KVCache(
            tuple(torch.cat([a, b], dim=2) for a, b in zip(self.keys, other.keys)),
            tuple(torch.cat([a, b], dim=2) for a, b in zip(self.values, other.values)),
            torch.cat([self.key_mask, other.key_mask], dim=1), self.features)

    def select(self, index: torch.Tensor) -> "KVCache":
        """The cache of the batch entries ``index`` (a new cache; this one is left as it is)."""
        pick = lambda t: None if t is None else t.index_select(0, index)  # noqa: E731
        return KVCache(tuple(map(pick, self.keys)), tuple(map(pick, self.values)),
                       pick(self.key_mask), pick(self.features))

    def repeat(self, n: int) -> "KVCache":
        """Each batch entry repeated n times (repeat_interleave), e.g. for many samples."""
        rep = lambda t: None if t is None else t.repeat_interleave(n, dim=0)  # noqa: E731
        return KVCache(tuple(map(rep, self.keys)), tuple(map(rep, self.values)),
                       rep(self.key_mask), rep(self.features))

    def detach(self) -> "KVCache":
        det = lambda t: None if t is None else t.detach()  # noqa: E731
        return KVCache(tuple(map(det, self.keys)), tuple(map(det, self.values)),
                       self.key_mask, det(self.features))


PrefixCache = KVCache


@runtime_checkable
class Backbone(Protocol):
    """What the action expert needs from a vision-language backbone."""

    depth: int
    heads: int
    head_dim: int
    feature_dim: int

    def encode_prefix(self, obs: Obs) -> KVCache: ...


# ----------------------------------------------------------------------------- layers
class RMSNorm(nn.Module):
    def __init__(self, width: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(width))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


def mlp(width: int, ratio: float) -> nn.Sequential:
    hidden = int(width * ratio)
    return nn.Sequential(nn.Linear(width, hidden), nn.GELU(approximate="tanh"),
                         nn.Linear(hidden, width))


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    b, n, _ = x.shape
    return x.view(b, n, heads, -1).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    b, h, n, d = x.shape
    return x.transpose(1, 2).reshape(b, n, h * d)


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor
           ) -> torch.Tensor:
    """Scaled dot-product attention; key_mask (B, Lk) or (B, Lq, Lk), True = attend.
    An all-true mask is dropped (the unmasked kernel is faster; same result)."""
    if bool(key_mask.all()):
        return F.scaled_dot_product_attention(q, k, v)
    mask = key_mask[:, None, None, :] if key_mask.dim() == 2 else key_mask[:, None]
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


class PrefixBlock(nn.Module):
    """Pre-norm transformer block split into ``qkv`` and ``finish`` so the same weights serve
    the cached path and the joint (recompute everything) reference path."""

    def __init__(self, width: int, heads: int, head_dim: int, mlp_ratio: float):
        super().__init__()
        self.heads = heads
        self.norm1 = RMSNorm(width)
        self.qkv_proj = nn.Linear(width, 3 * heads * head_dim)
        self.out = nn.Linear(heads * head_dim, width)
        self.norm2 = RMSNorm(width)
        self.mlp = mlp(width, mlp_ratio)

    def qkv(self, h: torch.Tensor):
        q, k, v = self.qkv_proj(self.norm1(h)).chunk(3, dim=-1)
        return split_heads(q, self.heads), split_heads(k, self.heads), split_heads(v, self.heads)

    def finish(self, h: torch.Tensor, attn: torch.Tensor) -> torch.Tensor:
        h = h + self.out(merge_heads(attn))
        return h + self.mlp(self.norm2(h))


class SpatialKeypoints(nn.Module):
    """Soft-argmax keypoints (Levine et al. 2016; Diffusion Policy's image pooling): K feature
    maps, each softmaxed over the image, give their expected image coordinates (x, y in [-1, 1]),
    a position finer than the grid of tokens; each keypoint becomes a token (a linear map of its
    coordinates, zero at first, plus the keypoint's own embedding)."""

    def __init__(self, channels: int, count: int, width: int):
        super().__init__()
        self.maps = nn.Conv2d(channels, count, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        self.proj = nn.Linear(2, width)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)
        self.embed = nn.Parameter(torch.randn(count, width) * 0.02)

    def coordinates(self, features: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) features -> (B, K, 2) expected (x, y), -1 at the left / top edge."""
        _, _, h, w = features.shape
        weights = (self.maps(features).flatten(2) / self.log_temperature.exp()).softmax(-1)
        gy, gx = torch.meshgrid(torch.linspace(-1, 1, h, device=features.device),
                                torch.linspace(-1, 1, w, device=features.device), indexing="ij")
        return weights @ torch.stack([gx.flatten(), gy.flatten()], -1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.proj(self.coordinates(features)) + self.embed


class ImageEncoder(nn.Module):
    """Small conv net from scratch: uint8 (B,H,W,3) -> tokens (B, N, width): one per cell of the
    last feature map, then (with `keypoints` K) K soft-argmax keypoints of the map one level finer."""

    def __init__(self, image_size: int, downsamples: int, channels: int, width: int, keypoints: int = 0):
        super().__init__()
        layers, c_in = [], 3
        for _ in range(downsamples):
            layers += [nn.Conv2d(c_in, channels, 3, stride=2, padding=1),
                       nn.GroupNorm(math.gcd(8, channels), channels), nn.SiLU()]
            c_in = channels
        self.net = nn.Sequential(*layers)
        self.image_size = image_size
        side = image_size // 2 ** downsamples
        self.num_tokens = side * side
        self.proj = nn.Linear(channels, width)
        self.pos = nn.Parameter(torch.randn(self.num_tokens, width) * 0.02)
        self.keypoints = None
        if keypoints:
            self.add_keypoints(keypoints, channels, width)

    def add_keypoints(self, count: int, channels: int, width: int) -> None:
        """K keypoint tokens after the grid's (read from the finer map where there is one)."""
        self.keypoints = SpatialKeypoints(channels, count, width)
        blocks = len(self.net) // 3
        self.keypoint_layer = 3 * (blocks - 1) - 1 if blocks >= 2 else len(self.net) - 1

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        if x.shape[-1] != self.image_size or x.shape[-2] != self.image_size:
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear",
                              antialias=True, align_corners=False)
        finer = None
        for i, layer in enumerate(self.net):
            x = layer(x)
            if self.keypoints is not None and i == self.keypoint_layer:
                finer = x
        tokens = self.proj(x.flatten(2).transpose(1, 2)) + self.pos
        if finer is None:
            return tokens
        return torch.cat([tokens, self.keypoints(finer)], dim=1)


class StateTokenizer(nn.Module):
    """Normalized proprio (B,S) -> S tokens: 256-bin embedding + per-dimension embedding, and
    with `continuous` the clipped value times a learned per-dimension direction (zero at first),
    so that nearby values read alike; the bins alone learn each value's token on its own."""

    def __init__(self, state_dim: int, bins: int, value_range: float, width: int, continuous: bool = False):
        super().__init__()
        self.bins, self.range = bins, value_range
        self.bin_embed = nn.Embedding(bins, width)
        self.dim_embed = nn.Parameter(torch.randn(state_dim, width) * 0.02)
        nn.init.normal_(self.bin_embed.weight, std=0.02)
        self.value_embed = nn.Parameter(torch.zeros(state_dim, width)) if continuous else None

    def make_continuous(self) -> None:
        """Add the continuous value directions (zero: the tokens are unchanged until trained)."""
        if self.value_embed is None:
            self.value_embed = nn.Parameter(torch.zeros_like(self.dim_embed))

    def discretize(self, state: torch.Tensor) -> torch.Tensor:
        r = self.range
        idx = ((state.clamp(-r, r) + r) / (2 * r) * (self.bins - 1)).round().long()
        return idx

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        tokens = self.bin_embed(self.discretize(state)) + self.dim_embed
        if self.value_embed is not None:
            tokens = tokens + state.clamp(-self.range, self.range).unsqueeze(-1) * self.value_embed
        return tokens


def as_batch_obs(obs: Obs, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Normalise an observation to batched tensors: image uint8 (B,H,W,3), state float32
    (B,S), instruction list[str]. Accepts numpy or torch, batched or single."""
    image = obs["image"]
    image = torch.as_tensor(np.asarray(image) if not torch.is_tensor(image) else image)
    if image.dim() == 3:
        image = image.unsqueeze(0)
    if image.dtype != torch.uint8:
        raise TypeError(f"image must be uint8 (B,H,W,3), got {image.dtype}")
    state = torch.as_tensor(obs["state"], dtype=torch.float32)
    if state.dim() == 1:
        state = state.unsqueeze(0)
    instr = obs["instruction"]
    instr = [instr] if isinstance(instr, str) else list(instr)
    if not (image.shape[0] == state.shape[0] == len(instr)):
        raise ValueError(f"batch sizes differ: image {image.shape[0]}, state {state.shape[0]}, "
                         f"instruction {len(instr)}")
    return {"image": image.to(device), "state": state.to(device), "instruction": instr}


class PrefixEncoder(nn.Module):
    """The built-in backbone: image + language + state tokens -> bidirectional transformer.

    Args:
        cfg: model config (widths, depth, tokenization).
        state_dim: proprio dimension S (S state tokens).
    """

    def __init__(self, cfg: FlowVLAConfig, state_dim: int):
        super().__init__()
        if cfg.width % cfg.heads:
            raise ValueError("width must be divisible by heads")
        self.depth, self.heads = cfg.depth, cfg.heads
        self.head_dim = cfg.width // cfg.heads
        self.feature_dim = cfg.width
        self.state_dim = state_dim
        self.image = ImageEncoder(cfg.image_size, cfg.image_downsamples, cfg.image_channels,
                                  cfg.width, keypoints=cfg.image_keypoints)
        self.text = TextEncoder(cfg.language, cfg.width, cfg.vocab_size, cfg.max_text_tokens)
        self.state = StateTokenizer(state_dim, cfg.state_bins, cfg.state_range, cfg.width,
                                    continuous=cfg.state_continuous)
        self.type_embed = nn.Parameter(torch.zeros(3, cfg.width))  # image, text, state
        self.vision = nn.ModuleList(  # image-only blocks before the joint prefix (SigLIP's role)
            PrefixBlock(cfg.width, cfg.heads, self.head_dim, cfg.mlp_ratio)
            for _ in range(cfg.vision_layers))
        self.blocks = nn.ModuleList(
            PrefixBlock(cfg.width, cfg.heads, self.head_dim, cfg.mlp_ratio)
            for _ in range(cfg.depth))
        self.final_norm = RMSNorm(cfg.width)

    def embed_prefix(self, obs: Obs) -> tuple[torch.Tensor, torch.Tensor]:
        """Prefix tokens (B, L, width) and their valid mask (B, L)."""
        device = self.type_embed.device
        obs = as_batch_obs(obs, device)
        img = self.image(obs["image"])
        for blk in self.vision:
            q, k, v = blk.qkv(img)
            img = blk.finish(img, F.scaled_dot_product_attention(q, k, v))
        img = img + self.type_embed[0]
        txt, txt_mask = self.text(obs["instruction"])
        txt = txt + self.type_embed[1]
        if obs["state"].shape[1] != self.state_dim:
            raise ValueError(f"state has {obs['state'].shape[1]} dims, model expects "
                             f"{self.state_dim}")
        st = self.state(obs["state"]) + self.type_embed[2]
        b = img.shape[0]
        ones = lambda n: torch.ones(b, n, dtype=torch.bool, device=device)  # noqa: E731
        tokens = torch.cat([img, txt, st], dim=1)
        mask = torch.cat([ones(img.shape[1]), txt_mask, ones(st.shape[1])], dim=1)
        return tokens, mask

    def pooled(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        w = mask.to(h.dtype).unsqueeze(-1)
        return (self.final_norm(h) * w).sum(1) / w.sum(1)

    def encode_prefix(self, obs: Obs) -> KVCache:
        h, mask = self.embed_prefix(obs)
        keys, values = [], []
        for blk in self.blocks:
            q, k, v = blk.qkv(h)
            h = blk.finish(h, attend(q, k, v, mask))
            # contiguous copies once per chunk: every denoising step concatenates them
            keys.append(k.contiguous())
            values.append(v.contiguous())
        features = self.pooled(h, mask)
        if mask.shape[0] == 1 and not bool(mask.all()):
            # one observation (the closed loop): drop the padded keys once, so no denoising
            # step needs a mask (masked keys contribute nothing; same result)
            keep = mask[0]
            keys = [k[:, :, keep] for k in keys]
            values = [v[:, :, keep] for v in values]
            mask = mask[:, keep]
        return KVCache(tuple(keys), tuple(values), mask, features)

