"""Flow-matching primitives shared by the VLAs and by flow inversion.

Convention (the paper's, eq. 3): tau = 0 is Gaussian noise, tau = 1 is data,

    X_tau = (1 - tau) * eps + tau * A,      target velocity  u = A - eps,

and sampling integrates dX/dtau = v(X, tau) with explicit Euler from tau = 0 to 1
(tau_k = k / N, k = 0..N-1). (openpi uses the opposite end for noise.) Stage masks m
(paper eq. 3) zero both the noisy input and the target on inactive dimensions.
"""

from __future__ import annotations

from typing import Callable

import torch

VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def sample_time(batch: int, distribution: str, generator: torch.Generator | None = None,
                beta: tuple[float, float] = (1.5, 1.0), device=None) -> torch.Tensor:
    """Flow times tau in (0, 1), shape (B,). "uniform" is eq. 3; "beta" draws s ~ Beta(a, b)
    and returns tau = 1 - s (mass toward the noise end, as pi0's Beta(1.5, 1))."""
    if distribution == "uniform":
        tau = torch.rand(batch, generator=generator, device=device)
    elif distribution == "beta":
        a, b = beta
        if b != 1.0:
            raise ValueError("only Beta(a, 1) is supported (seeded inverse-CDF sampling)")
        u = torch.rand(batch, generator=generator, device=device)
        tau = 1.0 - u ** (1.0 / a)  # Beta(a, 1) has CDF s**a; tau = 1 - s
    else:
        raise ValueError(f"unknown time distribution {distribution!r}")
    return tau.clamp(1e-3, 1.0 - 1e-3)


def flow_targets(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor,
                 dim_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Masked noisy input X_tau and target u (eq. 3). actions, noise (B,H,D); tau (B,);
    dim_mask (D,) bool or None (all active)."""
    t = tau.view(-1, 1, 1)
    x = (1.0 - t) * noise + t * actions
    u = actions - noise
    if dim_mask is not None:
        m = dim_mask.to(actions.dtype)
        x, u = x * m, u * m
    return x, u


def masked_mean(err: torch.Tensor, step_mask: torch.Tensor | None = None,
                channel_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of a (B,H,D) per-entry error over the valid steps and trained channels. step_mask
    (B,H) bool, True = real (non padded) step; channel_mask (B,D) bool, False = a dimension this
    sample does not train."""
    if step_mask is None and channel_mask is None:
        return err.mean()
    w = torch.ones_like(err)
    if step_mask is not None:
        w = w * step_mask.to(err.dtype).unsqueeze(-1)
    if channel_mask is not None:
        w = w * channel_mask.to(err.dtype).unsqueeze(1)
    return (err * w).sum() / w.sum().clamp_min(1.0)


def masked_flow_loss(velocity: torch.Tensor, target: torch.Tensor,
                     step_mask: torch.Tensor | None = None,
                     channel_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error over valid steps and ALL trained dimensions (eq. 4's 1/(HD)
    normalisation, restricted to valid steps); masks as in :func:`masked_mean`."""
    return masked_mean((velocity - target).pow(2), step_mask, channel_mask)


def loss_masks(batch, device) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """A batch's "action_mask" (B,H) and "channel_mask" (B,D) on `device` (None where absent);
    a "channel_weight" (D,) (the training loop's per-group loss weights) multiplies the channel
    mask, which then weights each channel's error in :func:`masked_mean`."""
    steps, channels = (None if batch.get(k) is None else torch.as_tensor(batch[k]).to(device)
                       for k in ("action_mask", "channel_mask"))
    weight = batch.get("channel_weight")
    if weight is not None:
        weight = torch.as_tensor(weight, dtype=torch.float32).to(device)
        rows = len(batch["actions"])
        channels = weight.expand(rows, -1) if channels is None else channels.to(weight.dtype) * weight
    return steps, channels


def euler_integrate(velocity_fn: VelocityFn, x0: torch.Tensor, num_steps: int,
                    dim_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Integrate from tau = 0 (noise x0) to tau = 1 with ``num_steps`` Euler steps."""
    m = None if dim_mask is None else dim_mask.to(x0.dtype)
    x = x0 if m is None else x0 * m
    dt = 1.0 / num_steps
    for k in range(num_steps):
        tau = torch.full((x.shape[0],), k * dt, dtype=x.dtype, device=x.device)
        x = x + dt * velocity_fn(x, tau)
        if m is not None:
            x = x * m
    return x
