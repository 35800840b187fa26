"""Latency and size measurements of the VLAs (for ``haf-drake bench vla``).

Measures, side by side in one run on the same backbone weights: HAF-VLA (3 stages x N
steps), single-stage with N and 3N steps, each with and without the prefix KV cache, and the
parameter counts. Times are medians of ``repeats`` calls of ``sample_actions`` (batch 1).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import torch

from .factory import build_policy, haf_from_flow
from .layout import ActionLayout


def parameter_count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


@torch.no_grad()
def vla_latency(layout: ActionLayout, state_dim: int, config: str = "small",
                num_steps: int = 10, repeats: int = 5, seed: int = 0,
                image_size: int | None = None) -> dict[str, Any]:
    torch.manual_seed(seed)
    flow = build_policy("flow", layout, state_dim, config).eval()
    haf = haf_from_flow(flow, "haf").eval()
    side = image_size or flow.config.image_size
    g = torch.Generator().manual_seed(seed)
    obs = {"image": torch.randint(0, 256, (1, side, side, 3), generator=g, dtype=torch.uint8),
           "state": torch.randn(1, state_dim, generator=g), "instruction": ["pick up the toy"]}
    rows = {}
    for cached in (True, False):
        tag = "cached" if cached else "uncached"
        rows[f"haf_3x{num_steps}_{tag}"] = _median_time(
            lambda: haf.sample_actions(obs, num_steps=num_steps, use_prefix_cache=cached),
            repeats)
        for n in (num_steps, 3 * num_steps):
            rows[f"single_{n}_{tag}"] = _median_time(
                lambda n=n: flow.sample_actions(obs, num_steps=n, use_prefix_cache=cached),
                repeats)
    c = "_cached"
    return {"config": config, "horizon": flow.horizon, "action_dim": layout.dim,
            "state_dim": state_dim, "threads": torch.get_num_threads(),
            "latency_s": rows,
            "params": {"flow": parameter_count(flow), "haf": parameter_count(haf)},
            "ratio_haf_over_single10": rows[f"haf_3x{num_steps}{c}"]
            / rows[f"single_{num_steps}{c}"],
            "prefix_cache_speedup_single10": rows[f"single_{num_steps}_uncached"]
            / rows[f"single_{num_steps}{c}"],
            "prefix_cache_speedup_haf": rows[f"haf_3x{num_steps}_uncached"]
            / rows[f"haf_3x{num_steps}{c}"]}
