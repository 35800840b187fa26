"""Single-stage pi0.5-style flow-matching VLA (the "generalist" and the pi0.5 baseline).

Flow convention (paper eq. 3): tau = 0 is noise, tau = 1 is data;
X_tau = (1 - tau) eps + tau A, target u = A - eps; sampling runs ``num_steps`` (default 10)
Euler steps from tau = 0 to 1. Training times: ``cfg.time_distribution`` ("uniform" as the
paper's eq. 3 by default, for the baseline and HAF alike so the comparison is fair; "beta"
skews toward noise as pi0).

The prefix is encoded once per inference into an immutable :class:`KVCache`; every Euler step
runs only the action expert. :meth:`FlowVLA.velocity_uncached` is the reference path that
recomputes prefix and action tokens in one joint pass under a block attention mask (prefix
tokens do not see action tokens), used to test the cache and to benchmark without it.

Inputs are normalized (see :mod:`policies.normalize`); batches are dicts with "image" uint8
(B,H,W,3), "state" (B,S), "instruction" list[str], and for training "actions" (B,H,D) and
optional "action_mask" (B,H) bool (False = padded step past the episode end, ignored) and
"channel_mask" (B,D) bool (False = a channel this sample does not train).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import nn

from .action_expert import ActionExpert
from .augment import grey_like
from .backbone import Backbone, KVCache, Obs, PrefixEncoder, as_batch_obs, attend
from .configs import FlowVLAConfig
from .flow import euler_integrate, flow_targets, loss_masks, masked_flow_loss, sample_time
from .layout import ActionLayout
from .policy_base import ChunkPolicyMixin


class AuxHead(nn.Module):
    """A training-only perception head: numbers of the scene (e.g. where the item is, relative to
    the pelvis) predicted from the pooled prefix features, so that the prefix learns to encode
    them. Its targets are standardized by the spread (`mean`, `std` buffers) set by whoever
    adds the head; sampling never runs it."""

    def __init__(self, width: int, dims: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, width), nn.GELU(approximate="tanh"), nn.Linear(width, dims))
        nn.init.zeros_(self.net[-1].weight)      # starts at the mean: no gradient into the prefix at first
        nn.init.zeros_(self.net[-1].bias)
        self.register_buffer("mean", torch.zeros(dims))
        self.register_buffer("std", torch.ones(dims))

    def loss(self, features: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Mean squared standardized error, and the RMS error in the targets' own units."""
        err = self.net(features) - (target.float() - self.mean) / self.std
        rms = float((err.detach() * self.std).pow(2).mean().sqrt())
        return err.pow(2).mean(), {"aux_loss": float(err.detach().pow(2).mean()), "aux_rms": rms}


class FlowVLA(ChunkPolicyMixin, nn.Module):
    """Args:
        cfg: model config.
        layout: action layout (D = layout.dim).
        state_dim: proprio dimension.
        backbone: optional replacement backbone (must satisfy :class:`Backbone`).
    """

    kind = "flow"

    def __init__(self, cfg: FlowVLAConfig, layout: ActionLayout, state_dim: int,
                 backbone: Backbone | None = None):
        super().__init__()
        self.config, self.layout, self.state_dim = cfg, layout, state_dim
        self.backbone = backbone if backbone is not None else PrefixEncoder(cfg, state_dim)
        bb = self.backbone
        self.expert = ActionExpert(cfg.horizon, layout.dim, cfg.expert_width, bb.depth,
                                   bb.heads, bb.head_dim,
                                   cfg.expert_mlp_ratio or cfg.mlp_ratio)
        self.aux_head = AuxHead(cfg.width, cfg.aux_dims) if cfg.aux_dims else None

    # ------------------------------------------------------------------ core pieces
    def encode_prefix(self, obs: Obs) -> KVCache:
        """Run the prefix once; the returned cache is shared, read-only, by all steps."""
        return self.backbone.encode_prefix(obs)

    def velocity(self, x: torch.Tensor, tau: torch.Tensor, cache: KVCache,
                 extra_kv: KVCache | None = None, stage: int | None = None) -> torch.Tensor:
        if stage is not None:
            raise ValueError("a single-stage FlowVLA has no stages")
        return self.expert(x, tau, cache, extra_kv)

    def velocity_uncached(self, obs: Obs, x: torch.Tensor, tau: torch.Tensor,
                          extra_kv: KVCache | None = None,
                          cond_offset: torch.Tensor | None = None) -> torch.Tensor:
        """Reference velocity: prefix + action tokens in one joint pass (no prefix cache)."""
        bb = self.backbone
        if not isinstance(bb, PrefixEncoder):
            raise TypeError("velocity_uncached needs the built-in PrefixEncoder backbone")
        if tau.dim() == 0:
            tau = tau.expand(x.shape[0])
        hp, prefix_mask = bb.embed_prefix(obs)
        cond = self.expert.condition(tau, cond_offset)
        hs = self.expert.embed(x)
        b, lp, h = hp.shape[0], hp.shape[1], x.shape[1]
        key_mask = torch.cat([prefix_mask, torch.ones(b, h, dtype=torch.bool,
                                                      device=x.device)], 1)
        allow = key_mask[:, None, :].expand(b, lp + h, lp + h).clone()
        allow[:, :lp, lp:] = False  # prefix tokens never attend to action tokens
        for layer, (pb, eb) in enumerate(zip(bb.blocks, self.expert.blocks)):
            qp, kp, vp = pb.qkv(hp)
            qs, ks, vs, gate = eb.qkv(hs, cond)
            out = attend(torch.cat([qp, qs], 2), torch.cat([kp, ks], 2),
                         torch.cat([vp, vs], 2), allow)
            attn_s = out[:, :, lp:] + eb.extra_attention(qs, extra_kv, layer)
            hp = pb.finish(hp, out[:, :, :lp])
            hs = eb.finish(hs, attn_s, gate, cond)
        return self.expert.head(hs, cond)

    # ------------------------------------------------------------------ training
    def compute_loss(self, batch: Mapping[str, Any], noise: torch.Tensor | None = None,
                     tau: torch.Tensor | None = None,
                     generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        """Flow-matching loss on a normalized batch; padded steps are ignored."""
        actions = batch["actions"].to(self.device, torch.float32)
        step_mask, channel_mask = loss_masks(batch, self.device)
        cache = self.encode_prefix(batch)
        if noise is None:
            noise = torch.randn(actions.shape, generator=generator).to(actions)
        if tau is None:
            tau = sample_time(actions.shape[0], self.config.time_distribution, generator,
                              (self.config.beta_a, self.config.beta_b)).to(actions)
        x, u = flow_targets(actions, noise, tau)
        loss = masked_flow_loss(self.expert(x, tau, cache), u, step_mask, channel_mask)
        info = {}
        if self.aux_head is not None and batch.get("aux") is not None:
            aux_loss, info = self.aux_head.loss(cache.features, torch.as_tensor(batch["aux"]).to(self.device))
            loss = loss + self.config.aux_weight * aux_loss
        return loss, {"loss": float(loss.detach()), **info}

    # ------------------------------------------------------------------ inference
    def _noise(self, batch: int, generator: torch.Generator | None) -> torch.Tensor:
        return torch.randn(batch, self.horizon, self.action_dim, generator=generator
                           ).to(self.device)

    def encode_imageless_prefix(self, obs: Obs) -> KVCache:
        """The prefix of the observation with a grey image: what guidance steers away from."""
        obs = as_batch_obs(obs, self.device)
        return self.encode_prefix(dict(obs, image=grey_like(obs["image"])))

    @torch.no_grad()
    def sample_actions(self, obs: Obs, noise: torch.Tensor | None = None,
                       num_steps: int | None = None, generator: torch.Generator | None = None,
                       use_prefix_cache: bool = True, cache: KVCache | None = None,
                       guidance: float = 1.0, imageless: KVCache | None = None,
                       guided: torch.Tensor | None = None) -> torch.Tensor:
        """Sample a normalized chunk (B, H, D) by Euler integration from noise. `guidance` w != 1:
        classifier-free guidance on the image, v = v_grey + w (v - v_grey), with v_grey the
        velocity given a grey image (`imageless`, the cache of :meth:`encode_imageless_prefix`),
        on the channels `guided` (D,) bool (None: all; the others keep v); meaningful for a model
        trained with image dropout."""
        obs = as_batch_obs(obs, self.device)
        steps = num_steps or self.config.num_steps
        noise = self._noise(len(obs["instruction"]), generator) if noise is None else noise
        if guidance != 1.0:
            if not use_prefix_cache:
                raise ValueError("guidance runs on the prefix cache")
            cache = cache if cache is not None else self.encode_prefix(obs)
            grey = imageless if imageless is not None else self.encode_imageless_prefix(obs)
            gain = (guidance - 1.0) * (1.0 if guided is None else guided.to(noise))

            def fn(x, t):
                v = self.expert(x, t, cache)
                return v + gain * (v - self.expert(x, t, grey))
        elif use_prefix_cache:
            cache = cache if cache is not None else self.encode_prefix(obs)
            fn = lambda x, t: self.expert(x, t, cache)  # noqa: E731
        else:
            fn = lambda x, t: self.velocity_uncached(obs, x, t)  # noqa: E731
        return euler_integrate(fn, noise.to(self.device), steps)
