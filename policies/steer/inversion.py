"""Flow reversal (paper eq. 5, section 4.3): demonstrated chunk -> its initial noise.

Sampling integrates dX/dtau = v(X, tau) forward with Euler from tau = 0 (noise) to 1 (data).
Inversion integrates the same frozen field backward with the same number of steps:

    x_k = x_{k+1} - dt * v(x_{k+1}, tau_{k+1}),   tau_j = j / N,  from x_N = A* to x_0.

That is the paper's numerical backward integration (no learned inverse). Optionally,
``refine_iters`` fixed-point iterations solve x_k = x_{k+1} - dt v(x_k, tau_k) exactly, so
the forward Euler sampler regenerates the chunk (round-trip error -> 0 when the iteration
contracts). For HAF-VLA only stage 3 is inverted, conditioned on stage-1/2 caches
teacher-forced from the demonstrated chunk.
"""

from __future__ import annotations

import torch

from ..backbone import Obs
from ..flow import VelocityFn, euler_integrate


@torch.no_grad()
def invert_flow(velocity_fn: VelocityFn, actions: torch.Tensor, num_steps: int,
                refine_iters: int = 0) -> torch.Tensor:
    """Noise (B,H,D) whose Euler flow with ``num_steps`` steps ends (about) at ``actions``."""
    dt = 1.0 / num_steps
    x = actions
    b = actions.shape[0]
    for k in reversed(range(num_steps)):
        t_next = torch.full((b,), (k + 1) * dt, dtype=x.dtype, device=x.device)
        t_k = torch.full((b,), k * dt, dtype=x.dtype, device=x.device)
        x_next = x
        x = x_next - dt * velocity_fn(x_next, t_next)
        for _ in range(refine_iters):
            x = x_next - dt * velocity_fn(x, t_k)
    return x


@torch.no_grad()
def round_trip(velocity_fn: VelocityFn, actions: torch.Tensor, num_steps: int,
               refine_iters: int = 0) -> dict[str, torch.Tensor | float]:
    """Invert, then regenerate; errors of the regenerated chunk against the input."""
    noise = invert_flow(velocity_fn, actions, num_steps, refine_iters)
    recon = euler_integrate(velocity_fn, noise, num_steps)
    err = recon - actions
    return {"noise": noise, "reconstruction": recon, "max_abs": float(err.abs().max()),
            "rmse": float(err.pow(2).mean().sqrt()),
            "relative": float(err.norm() / actions.norm().clamp_min(1e-12))}


def velocity_fn_for(model, obs: Obs, actions: torch.Tensor | None = None) -> VelocityFn:
    """The frozen velocity field that steering acts on: the single-stage model's, or HAF
    stage 3's with stage-1/2 caches teacher-forced from ``actions`` (the demonstration)."""
    cache = model.encode_prefix(obs)
    if model.kind == "flow":
        return lambda x, t: model.velocity(x, t, cache)
    if actions is None:
        raise ValueError("HAF inversion needs the demonstrated chunk for teacher forcing")
    extra = model.teacher_forced_caches(cache, actions)
    return lambda x, t: model.velocity(x, t, cache, extra, stage=3)


@torch.no_grad()
def invert_chunks(model, obs: Obs, actions: torch.Tensor, num_steps: int | None = None,
                  refine_iters: int = 0) -> torch.Tensor:
    """Demonstrated normalized chunks (B,H,D) -> the (stage-3) noise that generates them."""
    steps = num_steps or model.config.num_steps
    return invert_flow(velocity_fn_for(model, obs, actions), actions, steps, refine_iters)
