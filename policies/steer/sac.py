"""Mixed offline-online SAC in the normalized spectral action space (paper eq. 7-8).

* :class:`ReplayBuffer` of VLA-level transitions (x, z, r, x', done), its checkpoint in
  ``state_dict``;
  :func:`episode_transitions` applies the sparse terminal reward (1 on the last transition of
  a successful episode, else 0).
* :class:`SquashedGaussianActor`: z = bound * tanh(u), u ~ N(mu(x), sigma(x)), per-coefficient
  bounds; its mean action bound * tanh(mu) is mu_psi of eq. 7.
* :class:`TwinCritic`: two MLPs with LayerNorm; target copies updated by Polyak averaging.
* :class:`SpectralSAC`: BC initialisation (eq. 7, actor only), then updates on mixed batches
  whose offline share decays on a schedule (:func:`offline_ratio`); SAC losses use the whole
  batch, the BC term only its offline part (eq. 8); learned entropy temperature;
  ``utd`` gradient updates per environment step; ``full_state_dict`` is everything a resumed
  run restores (weights, optimizers, update count, random generators).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class SACConfig:
    hidden: int = 256
    layers: int = 2
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    polyak: float = 0.005
    init_alpha: float = 0.1
    target_entropy: float | None = None   # default: -latent_dim / 2
    bc_weight: float = 1.0               # lambda_BC of eq. 8
    q_normalize: bool = False            # TD3+BC: scale the Q term by 1 / mean|Q|
    batch_size: int = 256
    utd: int = 20                        # gradient updates per environment step
    offline_ratio_start: float = 0.5     # RLPD's 50/50 to start
    offline_ratio_end: float = 0.1
    offline_ratio_decay_updates: int = 20_000
    log_std_min: float = -5.0
    log_std_max: float = 1.0
    seed: int = 0


def offline_ratio(update: int, cfg: SACConfig) -> float:
    """Share of offline samples in a batch: linear decay from start to end, then constant."""
    frac = min(1.0, update / max(1, cfg.offline_ratio_decay_updates))
    return cfg.offline_ratio_start + (cfg.offline_ratio_end - cfg.offline_ratio_start) * frac


class ReplayBuffer:
    """Fixed-capacity ring buffer of (obs, action, reward, next_obs, done) as float32."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 100_000):
        self.capacity, self.size, self.ptr = capacity, 0, 0
        self.data = {"obs": np.zeros((capacity, obs_dim), np.float32),
                     "action": np.zeros((capacity, act_dim), np.float32),
                     "reward": np.zeros(capacity, np.float32),
                     "next_obs": np.zeros((capacity, obs_dim), np.float32),
                     "done": np.zeros(capacity, np.float32)}

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, done) -> None:
        self.add_batch(np.asarray(obs)[None], np.asarray(action)[None], np.asarray([reward]),
                       np.asarray(next_obs)[None], np.asarray([done]))

    def add_batch(self, obs, action, reward, next_obs, done) -> None:
        vals = {"obs": obs, "action": action, "reward": reward, "next_obs": next_obs,
                "done": done}
        n = len(reward)
        for i in range(n):
            for k, v in vals.items():
                self.data[k][self.ptr] = np.asarray(v[i], dtype=np.float32)
            self.ptr = (self.ptr + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        idx = rng.integers(0, self.size, n)
        return {k: torch.from_numpy(v[idx]) for k, v in self.data.items()}

    def everything(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v[:self.size]) for k, v in self.data.items()}

    def state_dict(self) -> dict[str, Any]:
        """The buffer for a checkpoint: its capacity, write position and filled part
        ({"capacity", "ptr", "data": the first ``len(self)`` rows of each array})."""
        n = len(self)
        return {"capacity": self.capacity, "ptr": self.ptr, "data": {k: v[:n].copy() for k, v in self.data.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what `state_dict` returned, into a buffer of the same capacity and sizes."""
        data = state["data"]
        rows = {k: v.shape[1:] for k, v in self.data.items()}
        given = {k: np.shape(data[k])[1:] for k in rows}
        if state["capacity"] != self.capacity or given != rows:
            raise ValueError(f"replay buffer state (capacity {state['capacity']}, rows {given}) does not fit "
                             f"this buffer (capacity {self.capacity}, rows {rows})")
        n = len(data["reward"])
        for k, v in self.data.items():
            v[:] = 0.0
            v[:n] = data[k]
        self.size, self.ptr = n, state["ptr"]

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> "ReplayBuffer":
        """A new buffer holding what `state_dict` returned."""
        data = state["data"]
        buf = cls(data["obs"].shape[1], data["action"].shape[1], state["capacity"])
        buf.load_state_dict(state)
        return buf

    def subset(self, idx) -> "ReplayBuffer":
        """A new buffer holding the transitions at `idx` (positions in insertion order, before
        the ring wraps)."""
        idx = np.asarray(idx, dtype=int)
        out = ReplayBuffer(self.data["obs"].shape[1], self.data["action"].shape[1], max(1, len(idx)))
        if len(idx):
            out.add_batch(*(self.data[k][idx] for k in ("obs", "action", "reward", "next_obs", "done")))
        return out


def episode_transitions(obs: np.ndarray, actions: np.ndarray, success: bool,
                        terminated: bool = True) -> dict[str, np.ndarray]:
    """Transitions of one episode with the sparse terminal reward.

    Args:
        obs: (T+1, O) observations at the decision points, the last one after the episode.
        actions: (T, A) spectral actions taken.
        success: reward 1 on the last transition when true.
        terminated: done on the last transition (False for a time-limit truncation).
    """
    obs, actions = np.asarray(obs, np.float32), np.asarray(actions, np.float32)
    t = len(actions)
    if len(obs) != t + 1:
        raise ValueError(f"need T+1 = {t + 1} observations for {t} actions, got {len(obs)}")
    reward, done = np.zeros(t, np.float32), np.zeros(t, np.float32)
    reward[-1] = 1.0 if success else 0.0
    done[-1] = 1.0 if terminated else 0.0
    return {"obs": obs[:-1], "action": actions, "reward": reward, "next_obs": obs[1:],
            "done": done}


def _mlp(inp: int, out: int, hidden: int, layers: int, layer_norm: bool) -> nn.Sequential:
    mods, d = [], inp
    for _ in range(layers):
        mods += [nn.Linear(d, hidden)] + ([nn.LayerNorm(hidden)] if layer_norm else []) + \
                [nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out))
    return nn.Sequential(*mods)


class SquashedGaussianActor(nn.Module):
    """pi_psi(z | x) with z = bound * tanh(u); ``bound`` (A,) per coefficient."""

    def __init__(self, obs_dim: int, act_dim: int, bound: torch.Tensor | float, cfg: SACConfig):
        super().__init__()
        self.net = _mlp(obs_dim, 2 * act_dim, cfg.hidden, cfg.layers, layer_norm=True)
        self.register_buffer("bound", torch.as_tensor(bound, dtype=torch.float32).expand(
            act_dim).clone())
        self.log_std_range = (cfg.log_std_min, cfg.log_std_max)

    def forward(self, x: torch.Tensor, deterministic: bool = False,
                generator: torch.Generator | None = None):
        """Returns (z, log_prob (B,), mean action bound * tanh(mu))."""
        mu, log_std = self.net(x).chunk(2, -1)
        lo, hi = self.log_std_range
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(log_std) + 1)
        mean_action = self.bound * torch.tanh(mu)
        if deterministic:
            return mean_action, torch.zeros(x.shape[0], device=x.device), mean_action
        u = mu + log_std.exp() * torch.randn(mu.shape, generator=generator).to(mu)
        logp = (-0.5 * ((u - mu) / log_std.exp()).pow(2) - log_std
                - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log |d z / d u| = log bound + log(1 - tanh(u)^2), computed stably
        logp = logp - (torch.log(self.bound) + 2 * (math.log(2) - u - F.softplus(-2 * u))
                       ).sum(-1)
        return self.bound * torch.tanh(u), logp, mean_action


class TwinCritic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, cfg: SACConfig):
        super().__init__()
        self.q1 = _mlp(obs_dim + act_dim, 1, cfg.hidden, cfg.layers, layer_norm=True)
        self.q2 = _mlp(obs_dim + act_dim, 1, cfg.hidden, cfg.layers, layer_norm=True)

    def forward(self, x: torch.Tensor, z: torch.Tensor):
        xz = torch.cat([x, z], -1)
        return self.q1(xz).squeeze(-1), self.q2(xz).squeeze(-1)


class SpectralSAC(nn.Module):
    """Actor, twin critics, target critics and temperature; the VLA is not in here.

    Args:
        obs_dim: steering observation size (VLA features + proprio).
        act_dim: latent size (K * D for HAF-Steer, D for DSRL).
        bound: per-coefficient action bound (scalar or (act_dim,)).
        cfg: hyper-parameters.
    """

    def __init__(self, obs_dim: int, act_dim: int, bound: torch.Tensor | float = 3.0,
                 cfg: SACConfig = SACConfig()):
        super().__init__()
        self.cfg, self.obs_dim, self.act_dim = cfg, obs_dim, act_dim
        torch.manual_seed(cfg.seed)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, bound, cfg)
        self.critic = TwinCritic(obs_dim, act_dim, cfg)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_alpha)))
        self.target_entropy = (cfg.target_entropy if cfg.target_entropy is not None
                               else -act_dim / 2)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.rng = np.random.default_rng(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.updates = 0

    def full_state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs beyond the constructor's arguments: the weights
        (``state_dict()``, the module's: actor, critics, target critics, temperature; what a
        steer run's ``agent.safetensors`` holds), the three optimizers, the target critics again
        (for states written before the weights were), the update count and both random
        generators. A steer run's ``online_state.pt`` holds these keys."""
        return {"agent": self.state_dict(), "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict(), "alpha_opt": self.alpha_opt.state_dict(),
                "critic_target": self.critic_target.state_dict(), "updates": self.updates, "rng": self.rng,
                "generator": self.generator.get_state()}

    def load_full_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what `full_state_dict` returned. A state without ``agent`` (written before the
        weights were part of it) keeps the weights already loaded (``agent.safetensors``)."""
        if "agent" in state:
            self.load_state_dict(state["agent"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.updates, self.rng = state["updates"], state["rng"]
        self.generator.set_state(state["generator"])

    @torch.no_grad()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self.actor(x, deterministic, self.generator)[0]

    def bc_pretrain(self, offline: ReplayBuffer, steps: int, batch_size: int | None = None
                    ) -> list[float]:
        """Eq. 7: regress the actor's mean action onto the expert spectral actions."""
        losses = []
        for _ in range(steps):
            loss = self._bc_loss(offline.sample(batch_size or self.cfg.batch_size, self.rng))
            self.actor_opt.zero_grad(set_to_none=True)
            loss.backward()
            self.actor_opt.step()
            losses.append(float(loss.detach()))
        return losses

    def bc_pretrain_early_stopped(self, offline: ReplayBuffer, holdout: ReplayBuffer, max_steps: int,
                                  eval_every: int = 50) -> dict[str, Any]:
        """Eq. 7 with early stopping: up to `max_steps` BC steps, the actor scored on all of
        `holdout` (transitions of held-out demonstrations) every `eval_every` steps; the best
        actor is kept. Returns the training losses, the held-out curve [(step, loss)] and the
        chosen step."""
        def snapshot():
            return copy.deepcopy((self.actor.state_dict(), self.actor_opt.state_dict()))

        def held_out_loss() -> float:
            with torch.no_grad():
                return float(self._bc_loss(holdout.everything()))

        curve, best, losses = [(0, held_out_loss())], snapshot(), []
        while len(losses) < max_steps:
            losses += self.bc_pretrain(offline, min(eval_every, max_steps - len(losses)))
            curve.append((len(losses), held_out_loss()))
            if not math.isfinite(curve[-1][1]):
                raise FloatingPointError(f"BC: held-out loss {curve[-1][1]} after {len(losses)} steps")
            if curve[-1][1] < min(loss for _, loss in curve[:-1]):
                best = snapshot()
        best_step, best_loss = min(curve, key=lambda c: c[1])
        self.actor.load_state_dict(best[0])            # the weights and Adam's moments of that step
        self.actor_opt.load_state_dict(best[1])
        return {"losses": losses, "holdout": curve, "best_step": best_step, "best_holdout_loss": best_loss}

    def _bc_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return (self.actor(batch["obs"], deterministic=True)[2] - batch["action"]).pow(2).sum(-1).mean()

    def _mixed_batch(self, offline: ReplayBuffer | None, online: ReplayBuffer | None):
        n = self.cfg.batch_size
        ratio = offline_ratio(self.updates, self.cfg)
        if offline is None or len(offline) == 0:
            ratio = 0.0
        if online is None or len(online) == 0:
            ratio = 1.0
        n_off = int(round(n * ratio))
        parts = []
        if n_off:
            parts.append(offline.sample(n_off, self.rng))
        if n - n_off:
            parts.append(online.sample(n - n_off, self.rng))
        batch = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        is_offline = torch.zeros(n, dtype=torch.bool)
        is_offline[:n_off] = True
        return batch, is_offline

    def update(self, offline: ReplayBuffer | None, online: ReplayBuffer | None
               ) -> dict[str, float]:
        """One gradient step of critics, actor and temperature on a mixed batch."""
        b, is_off = self._mixed_batch(offline, online)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            z2, logp2, _ = self.actor(b["next_obs"], generator=self.generator)
            q_next = torch.min(*self.critic_target(b["next_obs"], z2)) - alpha * logp2
            target = b["reward"] + self.cfg.gamma * (1 - b["done"]) * q_next
        q1, q2 = self.critic(b["obs"], b["action"])
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        z, logp, mean_action = self.actor(b["obs"], generator=self.generator)
        q = torch.min(*self.critic(b["obs"], z))
        q_scale = 1.0 / q.abs().mean().detach().clamp_min(1e-6) if self.cfg.q_normalize else 1.0
        actor_loss = (alpha * logp - q_scale * q).mean()
        bc = torch.zeros(())
        if is_off.any():
            bc = (mean_action[is_off] - b["action"][is_off]).pow(2).sum(-1).mean()
            actor_loss = actor_loss + self.cfg.bc_weight * bc
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        with torch.no_grad():
            for p, pt in zip(self.critic.parameters(), self.critic_target.parameters()):
                pt.lerp_(p, self.cfg.polyak)
        self.updates += 1
        return {"critic_loss": float(critic_loss.detach()),
                "actor_loss": float(actor_loss.detach()), "bc_loss": float(bc.detach()),
                "alpha": float(alpha), "q": float(q.detach().mean()),
                "offline_ratio": float(is_off.float().mean())}

    def train_step(self, offline: ReplayBuffer | None, online: ReplayBuffer | None
                   ) -> dict[str, float]:
        """``utd`` updates, e.g. after each new environment transition."""
        info: dict[str, Any] = {}
        for _ in range(self.cfg.utd):
            info = self.update(offline, online)
        return info
