"""haf_drake.bench.policy (``haf-drake bench vla|steer``) on the tiny preset, few repeats."""

import json

import pytest

from haf_drake.bench.policy import bench_steer, bench_vla


@pytest.fixture(scope="module")
def vla():
    return bench_vla("tiny", repeats=2, warmup=1, threads=1)


def test_bench_vla_keys_ratios_and_agreement(vla):
    json.dumps(vla)  # JSON-able
    variants = {f"{m}_{c}" for m in ("haf_3x10", "single_10", "single_30")
                for c in ("cached", "uncached")}
    assert set(vla["latency_s"]) == variants | {"prefix_encode"}
    for row in vla["latency_s"].values():
        assert 0 < row["min"] <= row["median"] <= row["p90"] and row["n"] == 2
    assert set(vla["ratios"]) == {"haf_3x10_over_single_10", "haf_3x10_over_single_30",
                                  "single_30_over_single_10", "prefix_over_single_step"}
    assert all(r > 0 for r in vla["ratios"].values())
    assert set(vla["prefix_cache_speedup"]) == {"haf_3x10", "single_10", "single_30"}
    assert all(r > 0 for r in vla["prefix_cache_speedup"].values())
    # the cached and uncached samplers agree from the same noise
    assert max(vla["cached_vs_uncached_max_abs"].values()) < 1e-4
    p = vla["params"]
    assert p["prefix"] + p["expert"] == p["flow"]
    assert p["haf"] == p["flow"] + p["haf_extra"] > p["flow"]
    assert vla["action_dim"] == 25 and vla["state_dim"] == 38 and vla["threads"] == 1
    assert vla["target"]["met"] == (vla["ratios"]["haf_3x10_over_single_10"] <= 1.6)


def test_bench_vla_step_count_is_honoured():
    out = bench_vla("tiny", repeats=1, warmup=0, num_steps=2)
    assert {"haf_3x2_cached", "single_6_uncached"} <= set(out["latency_s"])


def test_bench_steer_keys_and_ratios():
    out = bench_steer(seed=0, config="tiny", repeats=2, batch_size=32, threads=1)
    json.dumps(out)
    assert set(out["latency_s"]) == {"sac_update", "critic_forward_backward", "invert_single",
                                     "sample_single", "invert_haf_stage3", "sample_haf",
                                     "actor_decision", "steer_features"}
    assert out["latent_dim"] == 8 * 25 and out["obs_dim"] == 32 + 38
    assert out["sac_updates_per_s"] > 0 and out["critic_forward_backward_per_s"] > 0
    assert len(out["ratios"]) == 5 and all(r > 0 for r in out["ratios"].values())
