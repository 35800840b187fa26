"""HAF-VLA: hierarchical action flow over nested action sets (paper section 3, eq. 1-4).

One set of weights (a :class:`FlowVLA`'s backbone and action expert) plus a trainable stage
embedding e_s (zero-initialised) added to the expert's conditioning vector.

* Stage masks m_1 < m_2 < m_3 come from the :class:`ActionLayout` (eq. 1); variants:
  ``full`` (move+head, +waist, +manip), ``armfirst`` (manip, +waist, +move+head) and
  ``alljoint`` (every stage denoises all dimensions, caches kept).
* Training (eq. 3-4): each stage draws its own noise and tau; the noisy input and target are
  masked (inactive dimensions get zero target velocity); the three stage losses are summed
  with equal weights. Cross-stage caches are teacher-forced from the masked ground truth:
  C_s = Cache_theta(m_s * A | P, C_<s, e_s).
* Inference (eq. 2): stages run in sequence from independent noise; each clean stage output
  is re-encoded (Cache_theta = the shared expert at tau = 1, its per-layer keys/values) and
  appended to the extra cache of later stages; only stage 3 is returned.
* Cache_theta enters the expert through a decoupled attention with zero-initialised per-head
  gates, so :meth:`HAFVLA.from_flow_vla` starts exactly at the single-stage model's
  behaviour (stage-3 velocity equals the base velocity).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import nn

from .backbone import Backbone, KVCache, Obs, as_batch_obs
from .configs import FlowVLAConfig
from .flow import euler_integrate, flow_targets, loss_masks, masked_flow_loss, sample_time
from .flow_vla import FlowVLA
from .layout import ARM_FIRST, DEFAULT_HIERARCHY, ActionLayout
from .policy_base import ChunkPolicyMixin

VARIANT_ORDERS: dict[str, tuple[str, ...] | None] = {
    "full": DEFAULT_HIERARCHY, "armfirst": ARM_FIRST, "alljoint": None}
VARIANT_KINDS = {"full": "haf", "alljoint": "haf-alljoint", "armfirst": "haf-armfirst"}
NUM_STAGES = 3


class HAFVLA(ChunkPolicyMixin, nn.Module):
    """Args:
        cfg: model config (shared with the single-stage model).
        layout: action layout; stage masks are built from its groups.
        state_dim: proprio dimension.
        variant: "full" | "alljoint" | "armfirst".
        backbone: optional replacement backbone.
    """

    def __init__(self, cfg: FlowVLAConfig, layout: ActionLayout, state_dim: int,
                 variant: str = "full", backbone: Backbone | None = None):
        super().__init__()
        if variant not in VARIANT_ORDERS:
            raise ValueError(f"unknown HAF variant {variant!r}; one of {list(VARIANT_ORDERS)}")
        self.variant = variant
        self.stage_loss = "all"        # training: "all" (eq. 4) or "sampled" (one stage a sample; compute_loss)
        self.base = FlowVLA(cfg, layout, state_dim, backbone)
        self.stage_embed = nn.Parameter(torch.zeros(NUM_STAGES, cfg.expert_width))
        order = VARIANT_ORDERS[variant]
        masks = (layout.stage_masks(order) if order is not None
                 else torch.ones(NUM_STAGES, layout.dim, dtype=torch.bool))
        if masks.shape[0] != NUM_STAGES:
            raise ValueError(f"HAF needs {NUM_STAGES} stages, order {order} gives "
                             f"{masks.shape[0]}")
        self.register_buffer("stage_masks", masks, persistent=False)

    @classmethod
    def from_flow_vla(cls, base: FlowVLA, variant: str = "full") -> "HAFVLA":
        """HAF-VLA initialised from a trained single-stage model: all shared weights copied,
        new parameters (stage embedding) zero and cache gates zero, so stage 3 starts with
        exactly the base model's velocity field."""
        model = cls(base.config, base.layout, base.state_dim, variant).to(base.device)
        model.base.load_state_dict(base.state_dict(), strict=True)
        with torch.no_grad():
            model.stage_embed.zero_()
            for blk in model.base.expert.blocks:
                blk.cache_gate.zero_()
        return model

    # properties shared with FlowVLA --------------------------------------------------
    kind = property(lambda self: VARIANT_KINDS[self.variant])
    config = property(lambda self: self.base.config)
    layout = property(lambda self: self.base.layout)
    state_dim = property(lambda self: self.base.state_dim)

    # ------------------------------------------------------------------ core pieces
    def encode_prefix(self, obs: Obs) -> KVCache:
        return self.base.encode_prefix(obs)

    def stage_mask(self, stage: int) -> torch.Tensor:
        """Bool mask (D,) of stage 1, 2 or 3."""
        return self.stage_masks[stage - 1]

    def velocity(self, x: torch.Tensor, tau: torch.Tensor, cache: KVCache,
                 extra_kv: KVCache | None = None, stage: int = NUM_STAGES) -> torch.Tensor:
        """v_theta(x, tau; P, C_<s, e_s) for stage s in 1..3."""
        return self.base.expert(x, tau, cache, extra_kv, self.stage_embed[stage - 1])

    def encode_stage_cache(self, stage_actions: torch.Tensor, stage: int, cache: KVCache,
                           extra_kv: KVCache | None = None) -> KVCache:
        """Cache_theta(A^s | P, C_<s, e_s): the clean stage chunk (masked to stage s) run
        through the shared expert at tau = 1; its per-layer keys/values."""
        m = self.stage_mask(stage).to(stage_actions.dtype)
        tau = torch.ones(stage_actions.shape[0], device=stage_actions.device)
        return self.base.expert.action_kv(stage_actions * m, tau, cache, extra_kv,
                                          self.stage_embed[stage - 1])

    def teacher_forced_caches(self, cache: KVCache, actions: torch.Tensor,
                              upto_stage: int = NUM_STAGES) -> KVCache | None:
        """Extra cache seen by ``upto_stage`` when earlier stages are teacher-forced from the
        ground-truth chunk (training; HAF-Steer's stage-3 inversion)."""
        extra = None
        for s in range(1, upto_stage):
            c = self.encode_stage_cache(actions, s, cache, extra)
            extra = c if extra is None else extra.concat(c)
        return extra

    # ------------------------------------------------------------------ training
    def compute_loss(self, batch: Mapping[str, Any], noise: torch.Tensor | None = None,
                     tau: torch.Tensor | None = None, generator: torch.Generator | None = None,
                     stages: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
        """Eq. 4: equal-weight sum of the three masked stage losses. noise (3,B,H,D) and
        tau (3,B) may be given for reproducibility.

        With ``stage_loss == "sampled"`` (or ``stages`` (B,) in 1..3 given) each sample trains one
        stage, drawn uniformly, and its loss counts three times: eq. 4 in expectation, for two
        expert passes a sample (the stage's velocity, and the teacher-forced caches below it)
        instead of five."""
        cfg = self.config
        actions = batch["actions"].to(self.device, torch.float32)
        masks = loss_masks(batch, self.device)
        b = actions.shape[0]
        cache = self.encode_prefix(batch)
        if noise is None:
            noise = torch.randn((NUM_STAGES, *actions.shape), generator=generator).to(actions)
        if tau is None:
            tau = torch.stack([sample_time(b, cfg.time_distribution, generator,
                                           (cfg.beta_a, cfg.beta_b))
                               for _ in range(NUM_STAGES)]).to(actions)
        if stages is None and self.stage_loss == "sampled":
            stages = torch.randint(1, NUM_STAGES + 1, (b,), generator=generator)
        if stages is not None:
            return self._sampled_stage_loss(actions, masks, cache, noise, tau, stages.to(self.device))
        extra, total, info = None, 0.0, {}
        for s in range(1, NUM_STAGES + 1):
            x, u = flow_targets(actions, noise[s - 1], tau[s - 1], self.stage_mask(s))
            loss_s = masked_flow_loss(self.velocity(x, tau[s - 1], cache, extra, s), u, *masks)
            total = total + loss_s
            info[f"loss_stage{s}"] = float(loss_s.detach())
            if s < NUM_STAGES:  # teacher forcing: caches from masked ground truth
                c = self.encode_stage_cache(actions, s, cache, extra)
                extra = c if extra is None else extra.concat(c)
        info["loss"] = float(total.detach())
        return total, info

    def _sampled_stage_loss(self, actions, masks, cache, noise, tau, stages) -> tuple[torch.Tensor, dict]:
        """Each sample's own stage loss, times the number of stages, averaged over the batch."""
        b = actions.shape[0]
        total, info = actions.new_zeros(()), {}
        rows = torch.arange(b, device=actions.device)       # samples still needing a lower stage's cache
        extra = None                                        # teacher-forced caches of those rows
        for s in range(1, NUM_STAGES + 1):
            mine = (stages[rows] == s).nonzero().squeeze(1)
            if len(mine):
                idx = rows[mine]
                sub_extra = None if extra is None else extra.select(mine)
                x, u = flow_targets(actions[idx], noise[s - 1][idx], tau[s - 1][idx], self.stage_mask(s))
                loss_s = masked_flow_loss(self.velocity(x, tau[s - 1][idx], cache.select(idx), sub_extra, s), u,
                                          *(None if m is None else m[idx] for m in masks))
                total = total + NUM_STAGES * loss_s * (len(idx) / b)
                info[f"loss_stage{s}"] = float(loss_s.detach())
            if s < NUM_STAGES:
                later = (stages[rows] > s).nonzero().squeeze(1)
                if not len(later):
                    break
                sub_extra = None if extra is None else extra.select(later)
                rows = rows[later]
                c = self.encode_stage_cache(actions[rows], s, cache.select(rows), sub_extra)
                extra = c if sub_extra is None else sub_extra.concat(c)
        info["loss"] = float(total.detach())
        return total, info

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def sample_actions(self, obs: Obs, noise: torch.Tensor | None = None,
                       stage3_noise: torch.Tensor | None = None, num_steps: int | None = None,
                       generator: torch.Generator | None = None, use_prefix_cache: bool = True,
                       cache: KVCache | None = None, return_stages: bool = False):
        """Three stages in sequence (eq. 2); returns stage 3's normalized chunk (B,H,D).

        Args:
            noise: (3,B,H,D) initial noise of every stage (else drawn from ``generator`` in
                stage order).
            stage3_noise: (B,H,D) replaces stage 3's initial noise (HAF-Steer's hook);
                stages 1-2 still use their own noise.
            use_prefix_cache: False recomputes the prefix inside every network call
                (reference / benchmark path).
            return_stages: also return a dict with every stage's chunk and cache.
        """
        obs = as_batch_obs(obs, self.device)
        b = len(obs["instruction"])
        steps = num_steps or self.config.num_steps
        if noise is None:
            noise = torch.stack([self.base._noise(b, generator) for _ in range(NUM_STAGES)])
        noise = list(noise.to(self.device).unbind(0))
        if stage3_noise is not None:
            noise[NUM_STAGES - 1] = stage3_noise.to(self.device)
        if use_prefix_cache:
            cache = cache if cache is not None else self.encode_prefix(obs)
        extra, outs, caches = None, [], []
        for s in range(1, NUM_STAGES + 1):
            if use_prefix_cache:
                fn = lambda x, t, s=s, e=extra: self.velocity(x, t, cache, e, s)  # noqa: E731
            else:
                fn = lambda x, t, s=s, e=extra: self.base.velocity_uncached(  # noqa: E731
                    obs, x, t, e, self.stage_embed[s - 1])
            a = euler_integrate(fn, noise[s - 1], steps, self.stage_mask(s))
            outs.append(a)
            if s < NUM_STAGES:
                p = cache if use_prefix_cache else self.encode_prefix(obs)
                c = self.encode_stage_cache(a, s, p, extra)
                caches.append(c)
                extra = c if extra is None else extra.concat(c)
        if return_stages:
            return outs[-1], {"stage_actions": outs, "stage_caches": caches, "prefix": cache,
                              "noise": noise}
        return outs[-1]
