"""Action expert: a transformer over the H action tokens, conditioned on flow time.

Layer l of the expert attends jointly to the prefix's layer-l keys/values (read from the
immutable :class:`~policies.backbone.KVCache`) and to its own action tokens (bidirectional
within the chunk). Extra cached keys/values (HAF cross-stage caches) enter through a second,
decoupled attention whose per-head gate is zero-initialised, so a model with untrained gates
behaves exactly as if there were no extra cache (this is what lets HAF-VLA start from the
single-stage model's behaviour).

Time conditioning is adaptive RMSNorm (pi0.5 style): a conditioning vector (time embedding,
plus HAF's stage embedding) produces scale/shift/gate for every norm through zero-initialised
linear layers (adaLN-Zero), so the residual branches start closed.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .backbone import KVCache, attend, merge_heads, mlp, split_heads


def time_embedding(tau: torch.Tensor, width: int, min_period: float = 4e-3,
                   max_period: float = 4.0) -> torch.Tensor:
    """Sinusoidal embedding of tau in [0, 1], shape (B, width)."""
    half = width // 2
    frac = torch.linspace(0.0, 1.0, half, device=tau.device, dtype=torch.float32)
    period = min_period * (max_period / min_period) ** frac
    ang = 2 * math.pi * tau.float().view(-1, 1) / period
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class AdaRMSNorm(nn.Module):
    """RMSNorm whose scale, shift and residual gate come from a conditioning vector."""

    def __init__(self, width: int, cond_width: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.modulation = nn.Linear(cond_width, 3 * width)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor):
        scale, shift, gate = self.modulation(cond).unsqueeze(1).chunk(3, dim=-1)
        normed = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps)
        return normed * (1 + scale) + shift, gate


class ExpertBlock(nn.Module):
    def __init__(self, width: int, heads: int, head_dim: int, mlp_ratio: float):
        super().__init__()
        self.heads = heads
        self.norm1 = AdaRMSNorm(width, width)
        self.qkv_proj = nn.Linear(width, 3 * heads * head_dim)
        self.out = nn.Linear(heads * head_dim, width)
        self.norm2 = AdaRMSNorm(width, width)
        self.mlp = mlp(width, mlp_ratio)
        self.cache_gate = nn.Parameter(torch.zeros(heads))  # cross-stage cache attention

    def qkv(self, h: torch.Tensor, cond: torch.Tensor):
        normed, gate = self.norm1(h, cond)
        q, k, v = self.qkv_proj(normed).chunk(3, dim=-1)
        return (split_heads(q, self.heads), split_heads(k, self.heads),
                split_heads(v, self.heads), gate)

    def extra_attention(self, q: torch.Tensor, extra: KVCache | None, layer: int):
        if extra is None:
            return 0.0
        out = attend(q, extra.keys[layer], extra.values[layer], extra.key_mask)
        return self.cache_gate.view(1, -1, 1, 1) * out

    def finish(self, h: torch.Tensor, attn: torch.Tensor, gate: torch.Tensor,
               cond: torch.Tensor) -> torch.Tensor:
        h = h + gate * self.out(merge_heads(attn))
        normed, gate2 = self.norm2(h, cond)
        return h + gate2 * self.mlp(normed)


class ActionExpert(nn.Module):
    """Velocity network v(x, tau | prefix cache, extra caches, conditioning offset).

    Args:
        horizon: H action tokens.
        action_dim: D.
        width: expert width (may differ from the prefix width).
        depth, heads, head_dim: must match the prefix cache's layers and heads.
        mlp_ratio: MLP hidden ratio.
    """

    def __init__(self, horizon: int, action_dim: int, width: int, depth: int, heads: int,
                 head_dim: int, mlp_ratio: float):
        super().__init__()
        self.horizon, self.action_dim, self.width = horizon, action_dim, width
        self.in_proj = nn.Linear(action_dim, width)
        self.pos = nn.Parameter(torch.randn(horizon, width) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(),
                                      nn.Linear(width, width))
        self.blocks = nn.ModuleList(ExpertBlock(width, heads, head_dim, mlp_ratio)
                                    for _ in range(depth))
        self.final_norm = AdaRMSNorm(width, width)
        self.out_proj = nn.Linear(width, action_dim)

    def condition(self, tau: torch.Tensor, cond_offset: torch.Tensor | None) -> torch.Tensor:
        c = self.time_mlp(time_embedding(tau, self.width))
        return c if cond_offset is None else c + cond_offset

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        return self.in_proj(x) + self.pos[: x.shape[1]]

    def head(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.out_proj(self.final_norm(h, cond)[0])

    def _run(self, x, tau, prefix: KVCache, extra: KVCache | None,
             cond_offset: torch.Tensor | None, keys_only: bool):
        if tau.dim() == 0:
            tau = tau.expand(x.shape[0])
        cond = self.condition(tau, cond_offset)
        h = self.embed(x)
        own_mask = torch.ones(x.shape[0], x.shape[1], dtype=torch.bool, device=x.device)
        mask = torch.cat([prefix.key_mask, own_mask], dim=1)
        keys, values = [], []
        for layer, blk in enumerate(self.blocks):
            q, k, v, gate = blk.qkv(h, cond)
            keys.append(k)
            values.append(v)
            if keys_only and layer == len(self.blocks) - 1:
                break  # the last layer's output is not needed for a cache
            attn = attend(q, torch.cat([prefix.keys[layer], k], 2),
                          torch.cat([prefix.values[layer], v], 2), mask)
            attn = attn + blk.extra_attention(q, extra, layer)
            h = blk.finish(h, attn, gate, cond)
        if not keys_only:
            return h, cond, None
        # contiguous once: every later denoising step attends to these cross-stage entries
        return h, cond, KVCache(tuple(k.contiguous() for k in keys),
                                tuple(v.contiguous() for v in values), own_mask)

    def forward(self, x: torch.Tensor, tau: torch.Tensor, prefix: KVCache,
                extra: KVCache | None = None, cond_offset: torch.Tensor | None = None
                ) -> torch.Tensor:
        """x (B,H,D), tau (B,) -> velocity (B,H,D)."""
        h, cond, _ = self._run(x, tau, prefix, extra, cond_offset, keys_only=False)
        return self.head(h, cond)

    def action_kv(self, x: torch.Tensor, tau: torch.Tensor, prefix: KVCache,
                  extra: KVCache | None = None, cond_offset: torch.Tensor | None = None
                  ) -> KVCache:
        """Per-layer keys/values of the action tokens for input x (HAF's Cache_theta)."""
        return self._run(x, tau, prefix, extra, cond_offset, keys_only=True)[2]
