"""Build a policy by kind name: flow | haf | haf-alljoint | haf-armfirst | act."""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import nn

from .configs import ACTConfig, FlowVLAConfig
from .language import resolve_language
from .layout import ActionLayout

HAF_VARIANT_OF_KIND = {"haf": "full", "haf-alljoint": "alljoint", "haf-armfirst": "armfirst"}
KINDS = ("flow", *HAF_VARIANT_OF_KIND, "act")


def config_class(kind: str) -> type:
    if kind not in KINDS:
        raise ValueError(f"unknown policy kind {kind!r}; one of {KINDS}")
    return ACTConfig if kind == "act" else FlowVLAConfig


def make_config(kind: str, config: str | Mapping[str, Any] | Any = "tiny", **overrides):
    """A config for ``kind`` from a preset name ("tiny" | "small" | "default", and "base"
    for the flow VLAs), a dict, or a config object; ``overrides`` replace fields.
    ``language="auto"`` is resolved here."""
    cls = config_class(kind)
    if isinstance(config, str):
        presets = ("tiny", "small", "default") + (("base",) if hasattr(cls, "base") else ())
        if config not in presets:
            raise ValueError(f"unknown preset {config!r} for {kind}: {' | '.join(presets)}")
        cfg = cls() if config == "default" else getattr(cls, config)()
    elif isinstance(config, Mapping):
        cfg = cls.from_dict(dict(config))
    else:
        cfg = config
    if overrides:
        cfg = cfg.replace(**overrides)
    return cfg.replace(language=resolve_language(cfg.language))


def build_policy(kind: str, layout: ActionLayout, state_dim: int,
                 config: str | Mapping[str, Any] | Any = "tiny", **overrides) -> nn.Module:
    cfg = make_config(kind, config, **overrides)
    if kind == "flow":
        from .flow_vla import FlowVLA
        return FlowVLA(cfg, layout, state_dim)
    if kind == "act":
        from .act import ACTPolicy
        return ACTPolicy(cfg, layout, state_dim)
    from .haf_vla import HAFVLA
    return HAFVLA(cfg, layout, state_dim, HAF_VARIANT_OF_KIND[kind])


def haf_from_flow(flow_model: nn.Module, kind: str = "haf") -> nn.Module:
    """HAF-VLA of the given kind initialised from a trained single-stage flow VLA."""
    from .haf_vla import HAFVLA
    if getattr(flow_model, "kind", None) != "flow":
        raise ValueError(f"--init needs a single-stage flow checkpoint, got "
                         f"{getattr(flow_model, 'kind', None)!r}")
    return HAFVLA.from_flow_vla(flow_model, HAF_VARIANT_OF_KIND[kind])


def with_extra_state(flow_model: nn.Module, extra_dims: int, seed: int = 0) -> nn.Module:
    """The same single-stage flow VLA reading `extra_dims` more state numbers, appended to its
    state: each a new state token whose per-dimension embedding is drawn as a new model's
    (seeded); every trained weight is kept. Fine-tuning an oracle-perception variant from a
    vision model uses it (its 6 oracle numbers become 6 more state tokens)."""
    if getattr(flow_model, "kind", None) != "flow":
        raise ValueError(f"extra state tokens need a single-stage flow model, got "
                         f"{getattr(flow_model, 'kind', None)!r}")
    if extra_dims < 1:
        raise ValueError(f"extra_dims must be positive, got {extra_dims}")
    backbone = flow_model.backbone
    old = backbone.state.dim_embed
    g = torch.Generator().manual_seed(seed)
    new = torch.randn(extra_dims, old.shape[1], generator=g) * 0.02
    backbone.state.dim_embed = nn.Parameter(torch.cat([old.detach(), new.to(old)]))
    value = backbone.state.value_embed
    if value is not None:                         # continuous tokens: the new ones start at zero
        backbone.state.value_embed = nn.Parameter(torch.cat([value.detach(), torch.zeros_like(new).to(value)]))
    backbone.state_dim += extra_dims
    flow_model.state_dim += extra_dims
    return flow_model


def with_aux_head(flow_model: nn.Module, mean, std, weight: float, seed: int = 0) -> nn.Module:
    """The same single-stage flow VLA with a training-only perception head (`flow_vla.AuxHead`)
    that predicts len(mean) numbers from its pooled prefix, standardized by `mean` and `std`,
    its squared error added to the loss times `weight`. A model that has one keeps it (its
    weights and standardization) and takes the new weight."""
    from .flow_vla import AuxHead

    if getattr(flow_model, "kind", None) != "flow":
        raise ValueError(f"a perception head needs a single-stage flow model, got "
                         f"{getattr(flow_model, 'kind', None)!r}")
    mean, std = torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(std, dtype=torch.float32)
    if mean.shape != std.shape or mean.dim() != 1 or not len(mean) or not bool((std > 0).all()):
        raise ValueError("the perception head needs one mean and one positive spread per number")
    if weight <= 0:
        raise ValueError(f"the perception head's loss weight must be positive, got {weight}")
    cfg = flow_model.config
    if flow_model.aux_head is not None:
        if cfg.aux_dims != len(mean):
            raise ValueError(f"the model's perception head predicts {cfg.aux_dims} numbers, not {len(mean)}")
    else:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            flow_model.aux_head = AuxHead(cfg.width, len(mean)).to(flow_model.device)
        flow_model.aux_head.mean.copy_(mean)
        flow_model.aux_head.std.copy_(std)
    flow_model.config = cfg.replace(aux_dims=len(mean), aux_weight=float(weight))
    return flow_model


def with_continuous_state(flow_model: nn.Module) -> nn.Module:
    """The same single-stage flow VLA whose state tokens also carry their values continuously
    (`StateTokenizer.make_continuous`: the new directions start at zero, so the fine-tuning starts
    from the same function). Every trained weight is kept."""
    if getattr(flow_model, "kind", None) != "flow":
        raise ValueError(f"continuous state tokens need a single-stage flow model, got "
                         f"{getattr(flow_model, 'kind', None)!r}")
    flow_model.backbone.state.make_continuous()
    flow_model.config = flow_model.config.replace(state_continuous=True)
    return flow_model


def with_image_keypoints(flow_model: nn.Module, count: int, seed: int = 0) -> nn.Module:
    """The same single-stage flow VLA with `count` soft-argmax keypoint tokens among its image
    tokens (`backbone.SpatialKeypoints`: coordinates finer than the token grid; their linear map
    starts at zero, so at first each is a constant token). Every trained weight is kept."""
    if getattr(flow_model, "kind", None) != "flow":
        raise ValueError(f"keypoint tokens need a single-stage flow model, got {getattr(flow_model, 'kind', None)!r}")
    cfg = flow_model.config
    if count < 1 or cfg.image_keypoints:
        raise ValueError(f"keypoints: {count} asked, the model has {cfg.image_keypoints} (add them once, at least 1)")
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        flow_model.backbone.image.add_keypoints(count, cfg.image_channels, cfg.width)
    flow_model.backbone.image.to(flow_model.device)
    flow_model.config = cfg.replace(image_keypoints=count)
    return flow_model


def with_image_size(flow_model: nn.Module, image_size: int) -> nn.Module:
    """The same single-stage flow VLA at another input resolution: the conv weights kept, the
    image tokens' position embeddings resampled bicubically to the new token grid (as a ViT is
    fine-tuned at a higher resolution than it was trained at). Every other weight is kept."""
    if getattr(flow_model, "kind", None) != "flow":
        raise ValueError(f"a new image size needs a single-stage flow model, got "
                         f"{getattr(flow_model, 'kind', None)!r}")
    enc, cfg = flow_model.backbone.image, flow_model.config
    step = 2 ** cfg.image_downsamples
    if image_size < step or image_size % step:
        raise ValueError(f"image size {image_size} must be a multiple of {step} (2**image_downsamples)")
    old_side, side = cfg.image_size // step, image_size // step
    grid = enc.pos.detach().T.reshape(1, -1, old_side, old_side)
    pos = F.interpolate(grid, size=(side, side), mode="bicubic", align_corners=False)
    enc.pos = nn.Parameter(pos.reshape(-1, side * side).T.contiguous())
    enc.image_size, enc.num_tokens = image_size, side * side
    flow_model.config = cfg.replace(image_size=image_size)
    return flow_model
