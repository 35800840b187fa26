"""ACT baseline: a CVAE transformer with action chunking (Zhao et al. 2023), same
observation interface as the VLAs.

Training: a posterior encoder reads [CLS, state, action chunk] (padded steps masked out) and
gives q(z | obs, A); the decoder fuses [z, state, image tokens, instruction tokens] and H
learned queries decode the chunk. Loss = masked L1 + kl_weight * KL(q || N(0, I)).
Inference uses z = 0 (the prior mean); ``noise`` is accepted and ignored.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import nn

from .backbone import ImageEncoder, Obs, as_batch_obs
from .configs import ACTConfig
from .flow import loss_masks, masked_mean
from .language import TextEncoder
from .layout import ActionLayout
from .policy_base import ChunkPolicyMixin


def _encoder(width: int, heads: int, ratio: float, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(width, heads, int(width * ratio), dropout=0.0,
                                       batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class ACTPolicy(ChunkPolicyMixin, nn.Module):
    """Args:
        cfg: ACT config.
        layout: action layout (D = layout.dim).
        state_dim: proprio dimension.
    """

    kind = "act"

    def __init__(self, cfg: ACTConfig, layout: ActionLayout, state_dim: int):
        super().__init__()
        self.config, self.layout, self.state_dim = cfg, layout, state_dim
        w, h, d = cfg.width, cfg.horizon, layout.dim
        self.image = ImageEncoder(cfg.image_size, cfg.image_downsamples, cfg.image_channels, w)
        self.text = TextEncoder(cfg.language, w, cfg.vocab_size, cfg.max_text_tokens)
        self.state_proj = nn.Linear(state_dim, w)
        self.action_proj = nn.Linear(d, w)
        self.cls = nn.Parameter(torch.zeros(1, 1, w))
        self.posterior_pos = nn.Parameter(torch.randn(2 + h, w) * 0.02)
        self.posterior = _encoder(w, cfg.heads, cfg.mlp_ratio, cfg.encoder_layers)
        self.latent_head = nn.Linear(w, 2 * cfg.latent_dim)
        self.latent_proj = nn.Linear(cfg.latent_dim, w)
        self.obs_type = nn.Parameter(torch.zeros(4, w))  # latent, state, image, text
        self.fusion = _encoder(w, cfg.heads, cfg.mlp_ratio, cfg.fusion_layers)
        self.queries = nn.Parameter(torch.randn(h, w) * 0.02)
        dec_layer = nn.TransformerDecoderLayer(w, cfg.heads, int(w * cfg.mlp_ratio),
                                               dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(dec_layer, cfg.decoder_layers)
        self.head = nn.Linear(w, d)

    def _decode(self, obs: dict, z: torch.Tensor) -> torch.Tensor:
        img = self.image(obs["image"]) + self.obs_type[2]
        txt, txt_mask = self.text(obs["instruction"])
        b = img.shape[0]
        tokens = torch.cat([(self.latent_proj(z) + self.obs_type[0]).unsqueeze(1),
                            (self.state_proj(obs["state"]) + self.obs_type[1]).unsqueeze(1),
                            img, txt + self.obs_type[3]], dim=1)
        valid = torch.cat([torch.ones(b, 2 + img.shape[1], dtype=torch.bool,
                                      device=img.device), txt_mask], 1)
        memory = self.fusion(tokens, src_key_padding_mask=~valid)
        queries = self.queries.unsqueeze(0).expand(b, -1, -1)
        out = self.decoder(queries, memory, memory_key_padding_mask=~valid)
        return self.head(out)

    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None,
                     **_: Any) -> tuple[torch.Tensor, dict]:
        obs = as_batch_obs(batch, self.device)
        actions = batch["actions"].to(self.device, torch.float32)
        b, h, _ = actions.shape
        step_mask, channel_mask = loss_masks(batch, self.device)
        if step_mask is None:
            step_mask = torch.ones(b, h, dtype=torch.bool, device=self.device)
        seq = torch.cat([self.cls.expand(b, -1, -1),
                         self.state_proj(obs["state"]).unsqueeze(1),
                         self.action_proj(actions)], 1) + self.posterior_pos[: 2 + h]
        pad = torch.cat([torch.zeros(b, 2, dtype=torch.bool, device=self.device), ~step_mask], 1)
        mu, logvar = self.latent_head(self.posterior(seq, src_key_padding_mask=pad)[:, 0]
                                      ).chunk(2, -1)
        eps = torch.randn(mu.shape, generator=generator).to(mu)
        z = mu + eps * (0.5 * logvar).exp()
        pred = self._decode(obs, z)
        l1 = masked_mean((pred - actions).abs(), step_mask, channel_mask)
        kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
        loss = l1 + self.config.kl_weight * kl
        return loss, {"loss": float(loss.detach()), "l1": float(l1.detach()),
                      "kl": float(kl.detach())}

    @torch.no_grad()
    def sample_actions(self, obs: Obs, noise: torch.Tensor | None = None, **_: Any
                       ) -> torch.Tensor:
        obs = as_batch_obs(obs, self.device)
        z = torch.zeros(len(obs["instruction"]), self.config.latent_dim, device=self.device)
        return self._decode(obs, z)
