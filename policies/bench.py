"""Latency and size measurements of the VLAs and of HAF-Steer (``haf-drake bench vla|steer``).

Every figure is measured next to a same-run baseline and the variants are interleaved
round-robin over the repeats (after a warm-up), so the noise of a shared machine hits them
equally; each is reported as median and 90th percentile seconds.

* :func:`vla_latency`: on ONE set of backbone weights, HAF-VLA (3 stages x N steps) and the
  single-stage model with N and 3N steps, each with and without the prefix KV cache; the
  ratio HAF / single(N), the prefix-cache speed-ups, the agreement of cached and uncached
  samples from the same noise, parameter counts, and the training step time of both models.
* :func:`steer_timings`: SAC updates per second vs one twin-critic forward+backward, flow
  inversion per chunk (single-stage, HAF stage 3) vs one forward sample of the same model,
  actor time per decision (sample z, IDCT to noise) vs the VLA's chunk sampling.

The models are untrained (timing does not depend on the values); their zero-initialised
gates and modulations get small random values so that every path really computes and the
cached / uncached comparison is not vacuous.
"""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import numpy as np
import torch

from .factory import build_policy, haf_from_flow
from .layout import ActionLayout

HAF_TARGET_RATIO = 1.6   # issue 5: HAF (3 x 10) / single (10) latency, the paper's 0.12 / 0.075 s


def parameter_count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def interleaved_times(fns: dict[str, Callable[[], Any]], repeats: int, warmup: int = 1
                      ) -> dict[str, list[float]]:
    """Wall-clock seconds of every function, ``repeats`` times each, round-robin with the
    starting variant rotated every round (after ``warmup`` untimed rounds)."""
    names = list(fns)
    for _ in range(warmup):
        for k in names:
            fns[k]()
    times: dict[str, list[float]] = {k: [] for k in names}
    for r in range(repeats):
        s = r % len(names)
        for k in names[s:] + names[:s]:
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
    return times


def summarize(times: list[float]) -> dict[str, float]:
    return {"median": statistics.median(times), "p90": float(np.percentile(times, 90)),
            "min": min(times), "n": len(times)}


def wake_gates(model: torch.nn.Module, seed: int = 0, std: float = 0.1,
               names: tuple[str, ...] = ("modulation", "cache_gate", "stage_embed")) -> None:
    """Random values N(0, std) for the zero-initialised parameters of an untrained model
    (adaLN modulations, cross-stage cache gates, stage embeddings), so that its output
    depends on every input and every path computes."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if any(n in name for n in names):
                p.copy_(torch.randn(p.shape, generator=g) * std)


def bench_obs(state_dim: int, image_size: int, seed: int = 0, batch: int = 1) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"image": torch.randint(0, 256, (batch, image_size, image_size, 3), generator=g,
                                   dtype=torch.uint8),
            "state": torch.randn(batch, state_dim, generator=g),
            "instruction": ["put the toy in the box"] * batch}


def build_pair(layout: ActionLayout, state_dim: int, config: Any, seed: int = 0):
    """(single-stage FlowVLA, HAF-VLA initialised from it: same backbone and expert weights,
    its own cache gates and stage embedding), both woken (:func:`wake_gates`), eval mode."""
    torch.manual_seed(seed)
    flow = build_policy("flow", layout, state_dim, config).eval()
    wake_gates(flow, seed)
    haf = haf_from_flow(flow, "haf").eval()
    wake_gates(haf, seed + 1, names=("cache_gate", "stage_embed"))
    return flow, haf


def train_step_timings(models: dict[str, torch.nn.Module], state_dim: int, batch_size: int,
                       repeats: int, seed: int = 0, warmup: int = 1) -> dict[str, Any]:
    """Seconds per training step (compute_loss + backward + AdamW step, batch
    ``batch_size``) of copies of the given models, interleaved round-robin."""
    import copy
    fns = {}
    for name, model in models.items():
        m = copy.deepcopy(model).train()
        for p in m.parameters():
            p.requires_grad_(True)
        opt = torch.optim.AdamW(m.parameters(), lr=1e-4)
        batch = bench_obs(state_dim, m.config.image_size, seed, batch_size)
        g = torch.Generator().manual_seed(seed)
        batch["actions"] = torch.randn(batch_size, m.horizon, m.action_dim, generator=g)

        def step(m=m, opt=opt, batch=batch, g=g):
            with torch.enable_grad():
                loss, _ = m.compute_loss(batch, generator=g)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
                opt.step()
        fns[name] = step
    return {k: summarize(v) for k, v in interleaved_times(fns, repeats, warmup).items()}


def _set_threads(threads: int | None) -> int:
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    return before


@torch.no_grad()
def vla_latency(layout: ActionLayout, state_dim: int, config: Any = "small",
                num_steps: int = 10, repeats: int = 10, seed: int = 0, warmup: int = 1,
                threads: int | None = None, train_batch: int = 8, train_repeats: int = 3
                ) -> dict[str, Any]:
    """Latency per chunk (batch 1) of HAF (3 x N), single (N) and single (3N), each with and
    without the prefix cache, on the same weights; see the module docstring. With
    ``train_batch`` > 0 also the training step time of both models at that batch size."""
    before = _set_threads(threads)
    try:
        flow, haf = build_pair(layout, state_dim, config, seed)
        obs = bench_obs(state_dim, flow.config.image_size, seed)
        h, d = flow.horizon, layout.dim
        g = torch.Generator().manual_seed(seed + 7)
        noise = torch.randn(3, 1, h, d, generator=g)
        n3 = 3 * num_steps
        hk, s1, s3 = f"haf_3x{num_steps}", f"single_{num_steps}", f"single_{n3}"
        fns = {}
        for cached in (True, False):
            tag = "cached" if cached else "uncached"
            fns[f"{hk}_{tag}"] = lambda c=cached: haf.sample_actions(
                obs, noise=noise, num_steps=num_steps, use_prefix_cache=c)
            fns[f"{s1}_{tag}"] = lambda c=cached: flow.sample_actions(
                obs, noise=noise[0], num_steps=num_steps, use_prefix_cache=c)
            fns[f"{s3}_{tag}"] = lambda c=cached: flow.sample_actions(
                obs, noise=noise[0], num_steps=n3, use_prefix_cache=c)
        fns["prefix_encode"] = lambda: flow.encode_prefix(obs)
        times = interleaved_times(fns, repeats, warmup)
        lat = {k: summarize(v) for k, v in times.items()}
        med = {k: v["median"] for k, v in lat.items()}
        agree = {k: float((fns[f"{k}_cached"]() - fns[f"{k}_uncached"]()).abs().max())
                 for k in (hk, s1)}
        cache = flow.encode_prefix(obs)
        train = (train_step_timings({"flow": flow, "haf": haf}, state_dim, train_batch,
                                    train_repeats, seed, warmup) if train_batch > 0 else {})
        ratio = med[f"{hk}_cached"] / med[f"{s1}_cached"]
        return {
            "config": config if isinstance(config, str) else "custom",
            "model_config": flow.config.to_dict(), "horizon": h, "action_dim": d,
            "state_dim": state_dim, "layout": layout.to_dict()["groups"],
            "num_steps": num_steps, "repeats": repeats, "threads": torch.get_num_threads(),
            "prefix_tokens": cache.length,
            "params": {"flow": parameter_count(flow), "haf": parameter_count(haf),
                       "prefix": parameter_count(flow.backbone),
                       "expert": parameter_count(flow.expert),
                       "haf_extra": parameter_count(haf) - parameter_count(flow)},
            "latency_s": lat,
            "ratios": {
                f"haf_3x{num_steps}_over_single_{num_steps}": ratio,
                f"haf_3x{num_steps}_over_single_{n3}": med[f"{hk}_cached"] / med[f"{s3}_cached"],
                f"single_{n3}_over_single_{num_steps}": med[f"{s3}_cached"] / med[f"{s1}_cached"],
                "prefix_over_single_step": med["prefix_encode"] / max(
                    1e-12, (med[f"{s3}_cached"] - med[f"{s1}_cached"]) / (n3 - num_steps)),
            },
            "prefix_cache_speedup": {k: med[f"{k}_uncached"] / med[f"{k}_cached"]
                                     for k in (hk, s1, s3)},
            "cached_vs_uncached_max_abs": agree,
            "train_step_s": train, "train_batch": train_batch,
            "target": {"haf_over_single_max": HAF_TARGET_RATIO,
                       "met": bool(ratio <= HAF_TARGET_RATIO)},
        }
    finally:
        torch.set_num_threads(before)


def _filled_buffer(obs_dim: int, act_dim: int, n: int, rng: np.random.Generator):
    from .steer.sac import ReplayBuffer
    buf = ReplayBuffer(obs_dim, act_dim, n)
    buf.data["obs"][:] = rng.normal(size=(n, obs_dim))
    buf.data["next_obs"][:] = rng.normal(size=(n, obs_dim))
    buf.data["action"][:] = rng.uniform(-1, 1, size=(n, act_dim))
    buf.data["reward"][:] = rng.random(n) < 0.05
    buf.data["done"][:] = buf.data["reward"]
    buf.size = n
    return buf


def steer_timings(layout: ActionLayout, state_dim: int, config: Any = "small", k: int = 8,
                  batch_size: int = 256, repeats: int = 10, seed: int = 0, warmup: int = 1,
                  sac_hidden: int = 256, threads: int | None = None) -> dict[str, Any]:
    """HAF-Steer hot paths next to their baselines; see the module docstring."""
    from .steer.inversion import invert_chunks
    from .steer.sac import SACConfig, SpectralSAC
    from .steer.spectral import SpectralCodec
    from .steer.steering import feature_dim, steer_features

    before = _set_threads(threads)
    try:
        flow, haf = build_pair(layout, state_dim, config, seed)
        obs = bench_obs(state_dim, flow.config.image_size, seed)
        h, d = flow.horizon, layout.dim
        codec = SpectralCodec(h, d, k)
        obs_dim, act_dim = feature_dim(flow), codec.latent_dim
        cfg = SACConfig(hidden=sac_hidden, batch_size=batch_size, seed=seed)
        agent = SpectralSAC(obs_dim, act_dim, 3.0, cfg)
        rng = np.random.default_rng(seed)
        offline = _filled_buffer(obs_dim, act_dim, 4 * batch_size, rng)
        online = _filled_buffer(obs_dim, act_dim, 4 * batch_size, rng)
        b = offline.sample(batch_size, rng)

        def critic_fb():
            q1, q2 = agent.critic(b["obs"], b["action"])
            agent.critic.zero_grad(set_to_none=True)
            (q1.square().mean() + q2.square().mean()).backward()

        with torch.no_grad():
            chunk = flow.sample_actions(obs, generator=torch.Generator().manual_seed(seed))
            x = steer_features(flow, obs)

        def with_grad(f):
            def run():
                with torch.enable_grad():
                    return f()
            return run

        fns = {
            "sac_update": with_grad(lambda: agent.update(offline, online)),
            "critic_forward_backward": with_grad(critic_fb),
            "invert_single": lambda: invert_chunks(flow, obs, chunk),
            "sample_single": lambda: flow.sample_actions(obs),
            "invert_haf_stage3": lambda: invert_chunks(haf, obs, chunk),
            "sample_haf": lambda: haf.sample_actions(obs),
            "actor_decision": lambda: codec.decode(agent.act(x)),  # sample z, IDCT_K -> noise
            "steer_features": lambda: steer_features(flow, obs),
        }
        with torch.no_grad():
            times = interleaved_times(fns, repeats, warmup)
        lat = {n: summarize(v) for n, v in times.items()}
        med = {n: v["median"] for n, v in lat.items()}
        steps = flow.config.num_steps
        return {
            "config": config if isinstance(config, str) else "custom", "horizon": h,
            "action_dim": d, "state_dim": state_dim, "k": k, "latent_dim": act_dim,
            "obs_dim": obs_dim, "batch_size": batch_size, "sac_hidden": sac_hidden,
            "num_steps": steps, "repeats": repeats, "threads": torch.get_num_threads(),
            "params": {"actor": parameter_count(agent.actor),
                       "critics": parameter_count(agent.critic), "vla": parameter_count(flow)},
            "latency_s": lat,
            "sac_updates_per_s": 1.0 / med["sac_update"],
            "critic_forward_backward_per_s": 1.0 / med["critic_forward_backward"],
            "ratios": {
                "sac_update_over_critic_forward_backward":
                    med["sac_update"] / med["critic_forward_backward"],
                "invert_single_over_sample_single": med["invert_single"] / med["sample_single"],
                "invert_haf_stage3_over_sample_haf":
                    med["invert_haf_stage3"] / med["sample_haf"],
                "actor_decision_over_sample_single": med["actor_decision"] / med["sample_single"],
                "actor_decision_over_sample_haf": med["actor_decision"] / med["sample_haf"],
            },
        }
    finally:
        torch.set_num_threads(before)
