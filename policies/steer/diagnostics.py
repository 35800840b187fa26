"""Diagnostics of a steering run's offline data (torch + numpy; reported in its ``steer.json``).

* :func:`demo_round_trip`: flow reversal checked on demonstrated chunks: invert, regenerate from
  that noise, and from the noise after the codec (DCT truncation with zero or noise fill, or
  DSRL's repeat), with the noise energy the truncation keeps and the regenerated chunks' jerk.
* :func:`held_out_chunk_error`: how close the BC-initialised steered actor's chunks (and the
  base model's, from fresh noise) come to held-out demonstrations.

Demonstrations are those of :func:`policies.steer.steering.offline_episodes`.
"""

from __future__ import annotations

import numpy as np
import torch

from ..flow import euler_integrate
from .inversion import round_trip, velocity_fn_for
from .spectral import idct_pad, kept_energy_fraction
from .steering import SteeredPolicy


def demo_round_trip(vla, demos: list[dict], codec, max_chunks: int = 32, refine_iters: int = 0) -> dict:
    """Flow reversal checked on demonstrated chunks (normalized units): invert with the sampler's
    step count, regenerate from that noise ("inversion"), and from the noise after the codec
    ("codec": DCT truncation to K coefficients, or DSRL's repeat)."""
    obs, chunks = [], []
    for d in demos:
        for o, a in zip(d["obs"][:-1], d["actions"]):
            obs.append(o)
            chunks.append(a)
    obs, chunks = obs[:max_chunks], torch.as_tensor(np.stack(chunks[:max_chunks]))
    batch = _demo_batch(obs)
    fn = velocity_fn_for(vla, batch, chunks)
    steps = vla.config.num_steps
    plain = round_trip(fn, chunks, steps, refine_iters)
    coded = euler_integrate(fn, codec.decode(codec.encode(plain["noise"])), steps)
    result = {"chunks": len(obs), "inversion_rmse": plain["rmse"], "inversion_relative": plain["relative"],
              "codec_rmse": float((coded - chunks).pow(2).mean().sqrt()), "codec_relative": _relative(coded, chunks)}
    if codec.kind == "spectral":
        result.update(_fill_comparison(fn, plain["noise"], chunks, codec, coded, steps))
    return result


def _relative(x, ref) -> float:
    return float((x - ref).norm() / ref.norm().clamp_min(1e-12))


def _fill_comparison(fn, noise, chunks, codec, coded, steps: int) -> dict:
    """The two inverses of the K-coefficient truncation (zero padding, the paper; fresh Gaussian
    noise in the dropped coefficients): the chunks they regenerate, their error and their jerk
    (third difference RMS in normalized units per control step), and the noise energy kept.
    `coded` is the chunk already regenerated with the codec's own fill."""

    def jerk(a):
        return float(torch.diff(a, n=3, dim=-2).pow(2).mean().sqrt())

    fills = {"demonstrated": {"jerk": jerk(chunks)}}
    for fill in ("zero", "noise"):
        regen = coded if fill == codec.fill else euler_integrate(
            fn, idct_pad(codec.coefficients(noise), codec.horizon, fill, torch.Generator().manual_seed(0)), steps)
        fills[fill] = {"relative": _relative(regen, chunks), "jerk": jerk(regen)}
    return {"energy_kept": kept_energy_fraction(noise, codec.k), "energy_kept_white": codec.k / codec.horizon,
            "fills": fills}


def held_out_chunk_error(vla, agent, codec, demos: list[dict], num_steps: int | None = None) -> dict:
    """How close chunks come to the demonstrated ones at held-out demonstrations' decision points
    (relative error, normalized units): the deterministic steered actor's, and the base model's
    from fresh Gaussian noise."""
    steered = SteeredPolicy(vla, agent, codec, num_steps=num_steps)
    generator = torch.Generator().manual_seed(0)
    chunks: dict[str, list] = {"steered": [], "base": [], "demonstrated": []}
    with torch.no_grad():
        for d in demos:
            batch = _demo_batch(d["obs"][:-1])
            chunks["steered"].append(steered.act(batch, deterministic=True)["actions"])
            chunks["base"].append(vla.sample_actions(batch, num_steps=num_steps, generator=generator))
            chunks["demonstrated"].append(torch.as_tensor(d["actions"]))
    ref = torch.cat(chunks.pop("demonstrated"))
    return {"chunks": len(ref), **{k: _relative(torch.cat(v), ref) for k, v in chunks.items()}}


def _demo_batch(obs: list[dict]) -> dict:
    return {"image": np.stack([o["image"] for o in obs]), "state": np.stack([o["state"] for o in obs]),
            "instruction": [o["instruction"] for o in obs]}
