"""Steering a frozen VLA through its (stage-3) initial noise (paper eq. 9).

:class:`SteeredPolicy` turns an observation into a chunk: features x = [pooled prefix
features, normalized proprio] -> actor z -> codec decode (IDCT_K, or DSRL's repeat) ->
noise -> the frozen VLA's sampler (``noise`` for the single-stage model, ``stage3_noise``
for HAF-VLA). :func:`build_offline_buffer` makes the offline replay buffer from
demonstrations (flow inversion, DCT, eq. 5 statistics, sparse terminal reward) cut at the
closed loop's decision points by :func:`offline_episodes`; :func:`hold_out` keeps some of them
out of it to early-stop BC on.
:func:`steer_meta` / :func:`check_steer_meta` tie a steering run to the exact VLA weights
and robot, refusing one made for another.
"""

from __future__ import annotations

import hashlib
from typing import Any, Iterable, Mapping

import numpy as np
import torch
from torch import nn

from ..atomic import write_atomic
from ..backbone import Obs, as_batch_obs
from ..checkpoint import CheckpointMismatch
from .inversion import invert_chunks
from .sac import ReplayBuffer, SpectralSAC, episode_transitions
from .spectral import DSRLCodec, SpectralCodec


def freeze(model: nn.Module) -> nn.Module:
    """Eval mode and no gradients: the VLA stays fixed during steering."""
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def vla_fingerprint(model: nn.Module) -> str:
    """SHA-256 over the model's state dict (names, shapes, bytes), 16 hex digits."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(str(tuple(v.shape)).encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@torch.no_grad()
def steer_features(model: nn.Module, obs: Obs, cache=None) -> torch.Tensor:
    """Actor/critic observation: pooled prefix features and the (normalized) state."""
    obs = as_batch_obs(obs, model.device)
    cache = cache if cache is not None else model.encode_prefix(obs)
    return torch.cat([cache.features, obs["state"]], -1)


def feature_dim(model: nn.Module) -> int:
    return model.config.width + model.state_dim


class SteeredPolicy:
    """Args:
        vla: frozen FlowVLA or HAFVLA (normalized inputs).
        agent: the steering SAC agent (or anything with ``act(x, deterministic)``).
        codec: SpectralCodec (HAF-Steer, Noise BC) or DSRLCodec.
    """

    def __init__(self, vla: nn.Module, agent: SpectralSAC, codec: SpectralCodec | DSRLCodec,
                 num_steps: int | None = None):
        self.vla, self.agent, self.codec = freeze(vla), agent, codec
        self.num_steps = num_steps
        self.generator = torch.Generator().manual_seed(0)

    @torch.no_grad()
    def act(self, obs: Obs, deterministic: bool = False) -> dict[str, torch.Tensor]:
        """Returns {"actions" (B,H,D) normalized, "z" latent, "noise", "features"}."""
        obs = as_batch_obs(obs, self.vla.device)
        cache = self.vla.encode_prefix(obs)
        x = steer_features(self.vla, obs, cache)
        z = self.agent.act(x, deterministic)
        noise = self.codec.decode(z, self.generator)
        if self.vla.kind == "flow":
            a = self.vla.sample_actions(obs, noise=noise, num_steps=self.num_steps, cache=cache)
        else:
            a = self.vla.sample_actions(obs, stage3_noise=noise, num_steps=self.num_steps,
                                        cache=cache, generator=self.generator)
        return {"actions": a, "z": z, "noise": noise, "features": x}


def offline_episodes(dataset, normalizer, execute: int = 40):
    """Each demonstration as {"obs": decision-point observations plus the last frame,
    "actions": (T, H, D) normalized demonstrated chunks, "success"}."""
    for ep, row in enumerate(dataset.episodes):
        arr = dataset.episode_arrays(ep)
        n = len(arr["action"])
        ticks = list(range(0, n, execute))
        state = normalizer.normalize("state", arr["state"].astype(np.float32))
        obs = [{"image": arr["frames"][t], "state": state[t], "instruction": arr["instruction"]}
               for t in ticks + [n - 1]]
        chunks = np.stack([dataset.chunk(ep, t)[0] for t in ticks]).astype(np.float32)
        yield {"obs": obs, "actions": normalizer.normalize("actions", chunks),
               "success": bool(row.get("success", True))}


def hold_out(offline, demos: list[dict], n: int, seed: int):
    """(training buffer, held-out buffer, held-out demonstrations): `n` demonstrations drawn
    with `seed`; `offline` holds the transitions of all `demos`, in order."""
    starts = np.cumsum([0, *(len(d["actions"]) for d in demos)])
    held = sorted(np.random.default_rng(seed).choice(len(demos), n, replace=False).tolist())
    kept = [e for e in range(len(demos)) if e not in held]

    def rows(episodes):
        return [i for e in episodes for i in range(starts[e], starts[e + 1])]
    return offline.subset(rows(kept)), offline.subset(rows(held)), [demos[e] for e in held]


@torch.no_grad()
def build_offline_buffer(vla: nn.Module, episodes: Iterable[Mapping[str, Any]],
                         codec: SpectralCodec | DSRLCodec, refine_iters: int = 0,
                         capacity: int | None = None):
    """Offline buffer D_off (eq. 6) from demonstrations.

    Each episode: {"obs": list of T+1 observations (normalized state), "actions": (T,H,D)
    normalized demonstrated chunks, "success": bool}. Chunks are inverted to noise; a
    SpectralCodec gets coefficient statistics fitted over all of them (eq. 5).
    Returns (buffer, codec with statistics, z* of every transition).
    """
    episodes = list(episodes)
    feats, noises = [], []
    for ep in episodes:
        obs_list = list(ep["obs"])
        batch = {"image": torch.stack([torch.as_tensor(np.asarray(o["image"])) for o in obs_list]),
                 "state": torch.stack([torch.as_tensor(o["state"]).float() for o in obs_list]),
                 "instruction": [o["instruction"] for o in obs_list]}
        feats.append(steer_features(vla, batch))
        t = len(obs_list) - 1
        head = {k: v[:t] for k, v in batch.items()}
        noises.append(invert_chunks(vla, head, torch.as_tensor(ep["actions"]).float(),
                                    refine_iters=refine_iters))
    if isinstance(codec, SpectralCodec):
        codec = codec.with_stats(torch.cat([codec.coefficients(n) for n in noises]))
    zs = [codec.encode(n) for n in noises]
    n_total = sum(len(z) for z in zs)
    buf = ReplayBuffer(feats[0].shape[1], codec.latent_dim, capacity or max(1, n_total))
    for ep, f, z in zip(episodes, feats, zs):
        tr = episode_transitions(f.numpy(), z.numpy(), bool(ep["success"]),
                                 bool(ep.get("terminated", True)))
        buf.add_batch(tr["obs"], tr["action"], tr["reward"], tr["next_obs"], tr["done"])
    return buf, codec, torch.cat(zs)


def steer_meta(vla: nn.Module, vla_meta: Mapping[str, Any], method: str,
               codec: SpectralCodec | DSRLCodec) -> dict[str, Any]:
    """Metadata a steering run stores: which VLA (weights fingerprint), robot, layout."""
    return {"method": method, "vla_fingerprint": vla_fingerprint(vla),
            "robot": vla_meta.get("robot"), "action_layout": vla.layout.to_dict(),
            "vla_kind": vla.kind, "codec": codec.to_dict()}


def check_steer_meta(meta: Mapping[str, Any], vla: nn.Module, robot: str | None = None) -> None:
    """Refuse a steering run made for another VLA or robot, naming what differs."""
    if robot is not None and meta.get("robot") != robot:
        raise CheckpointMismatch(f"steer run robot differs: made for {meta.get('robot')!r}, "
                                 f"expected {robot!r}")
    if meta.get("action_layout") != vla.layout.to_dict():
        raise CheckpointMismatch("steer run action layout differs from the VLA's")
    if meta.get("vla_kind") != vla.kind:
        raise CheckpointMismatch(f"steer run was made for a {meta.get('vla_kind')!r} VLA, "
                                 f"this one is {vla.kind!r}")
    fp = vla_fingerprint(vla)
    if meta.get("vla_fingerprint") != fp:
        raise CheckpointMismatch(f"steer run was made for VLA weights "
                                 f"{meta.get('vla_fingerprint')}, this VLA is {fp}")


STEER_META, STEER_WEIGHTS = "steer.json", "agent.safetensors"


def save_steer_run(path, agent: SpectralSAC, codec: SpectralCodec | DSRLCodec,
                   meta: Mapping[str, Any]) -> None:
    """Write a steering checkpoint: agent weights (safetensors), codec, SAC config, meta; each
    file atomically."""
    import dataclasses
    import json
    from pathlib import Path

    from safetensors.torch import save_file

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    weights = {k: v.detach().contiguous() for k, v in agent.state_dict().items()}
    write_atomic(path / STEER_WEIGHTS, lambda tmp: save_file(weights, str(tmp)))
    doc = {**dict(meta), "codec": codec.to_dict(), "sac_config": dataclasses.asdict(agent.cfg),
           "obs_dim": agent.obs_dim, "act_dim": agent.act_dim}
    write_atomic(path / STEER_META, lambda tmp: tmp.write_text(json.dumps(doc, indent=2)))


def load_steer_run(path, vla: nn.Module, robot: str | None = None):
    """Load (agent, codec, meta) after checking the run was made for this VLA and robot."""
    import json
    from pathlib import Path

    from safetensors.torch import load_file

    from ..checkpoint import CheckpointError
    from .sac import SACConfig
    from .spectral import codec_from_dict

    path = Path(path)
    try:
        meta = json.loads((path / STEER_META).read_text())
        weights = load_file(str(path / STEER_WEIGHTS))
    except Exception as e:
        raise CheckpointError(f"cannot read steer run {path}: {e}") from e
    check_steer_meta(meta, vla, robot)
    agent = SpectralSAC(meta["obs_dim"], meta["act_dim"], 1.0, SACConfig(**meta["sac_config"]))
    agent.load_state_dict(weights, strict=True)
    return agent, codec_from_dict(meta["codec"]), meta
