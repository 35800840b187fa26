"""Checkpoint round trip; mismatched and corrupt checkpoints are refused."""

import json

import numpy as np
import pytest
import torch
from policy_helpers import STATE_DIM, make_obs, wake_zero_init

from policies import checkpoint as ckpt
from policies.factory import build_policy
from policies.layout import ActionLayout
from policies.normalize import FeatureStats, Normalizer, compute_stats
from policies.runtime import LoadedPolicy
from policies.synthetic import SyntheticChunkDataset


def stats(layout):
    ds = SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=8)
    return compute_stats(ds)


@pytest.fixture
def saved(layout, tmp_path):
    torch.manual_seed(0)
    model = build_policy("haf", layout, STATE_DIM, "tiny")
    wake_zero_init(model)
    path = ckpt.save_checkpoint(tmp_path / "run" / "checkpoints" / "step_00000001", model,
                                stats(layout), "talos", step=1)
    return model, path


def test_round_trip(layout, saved):
    model, path = saved
    loaded = ckpt.load(path.parent.parent, expect_layout=layout, expect_robot="talos",
                       expect_state_dim=STATE_DIM)
    assert loaded.meta["model_kind"] == "haf" and loaded.meta["step"] == 1
    assert "git_commit" in loaded.meta
    for (k, a), b in zip(model.state_dict().items(), loaded.model.state_dict().values()):
        assert torch.equal(a, b), k
    obs = make_obs()
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    assert torch.equal(model.eval().sample_actions(obs, generator=g()),
                       loaded.model.sample_actions(obs, generator=g()))


@pytest.mark.parametrize("kind", ["flow", "act", "haf-armfirst"])
def test_round_trip_kinds(layout, tmp_path, kind):
    model = build_policy(kind, layout, STATE_DIM, "tiny")
    ckpt.save_checkpoint(tmp_path / "c", model, stats(layout), "talos")
    assert ckpt.load(tmp_path / "c").model.kind == kind


def test_mismatched_robot_layout_state_refused(layout, saved):
    _, path = saved
    with pytest.raises(ckpt.CheckpointMismatch, match="robot"):
        ckpt.load(path, expect_robot="g1")
    other = ActionLayout.from_sizes({"move": 5, "head": 0, "waist": 3, "manip": 14})
    with pytest.raises(ckpt.CheckpointMismatch, match="action layout"):
        ckpt.load(path, expect_layout=other)
    with pytest.raises(ckpt.CheckpointMismatch, match="state_dim"):
        ckpt.load(path, expect_state_dim=STATE_DIM + 1)


def test_corrupt_files_refused(saved):
    _, path = saved
    weights = path / ckpt.WEIGHTS
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(ckpt.CheckpointError, match="corrupt or truncated"):
        ckpt.load(path)
    weights.write_bytes(data)
    ckpt.load(path)  # intact again
    (path / ckpt.CONFIG).write_text("{not json")
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        ckpt.load(path)


def test_checksum_valid_but_wrong_weights_refused(layout, saved, tmp_path):
    """A file swapped in with a matching checksum but other shapes is still refused."""
    _, path = saved
    other = build_policy("haf", layout, STATE_DIM, "tiny", width=48, heads=2)
    p2 = ckpt.save_checkpoint(tmp_path / "other", other, stats(layout), "talos")
    meta = json.loads((path / ckpt.CONFIG).read_text())
    (path / ckpt.WEIGHTS).write_bytes((p2 / ckpt.WEIGHTS).read_bytes())
    meta["sha256"][ckpt.WEIGHTS] = json.loads((p2 / ckpt.CONFIG).read_text()
                                              )["sha256"][ckpt.WEIGHTS]
    (path / ckpt.CONFIG).write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="do not fit"):
        ckpt.load(path)


def test_normalizer_fails_loudly(layout):
    norm = stats(layout)
    with pytest.raises(KeyError, match="no normalization statistics"):
        norm.normalize("velocity", np.zeros(3))
    with pytest.raises(ValueError, match="last dimension"):
        norm.normalize("actions", np.zeros((2, 7)))
    with pytest.raises(KeyError, match="missing"):
        Normalizer.from_dict({"stats": {"state": norm.stats["state"].to_dict()}},
                             required=("state", "actions"))
    x = torch.randn(4, 16, layout.dim)
    assert torch.allclose(norm.unnormalize("actions", norm.normalize("actions", x)), x,
                          atol=1e-5)
    q = Normalizer({"a": FeatureStats.from_samples(np.random.default_rng(0).normal(
        size=(500, 3)))}, {"a": "quantile"})
    y = q.normalize("a", np.array([q.stats["a"].q99]))
    assert np.allclose(y, 1.0, atol=1e-6)


def test_loaded_policy_raw_units(layout, saved):
    _, path = saved
    pol = LoadedPolicy(path, expect_layout=layout, expect_robot="talos")
    obs = make_obs(1)
    chunk = pol.predict_chunk(obs["image"][0].numpy(), obs["state"][0].numpy(),
                              obs["instruction"][0])
    assert chunk.shape == (16, layout.dim) and np.isfinite(chunk).all()
    assert pol.last_latency_s > 0


def test_fp16_export_loads_and_predicts_alike(layout, saved, tmp_path):
    model, path = saved
    model.state_features = {"observation.state": STATE_DIM}
    out = ckpt.export_half(path.parent.parent, tmp_path / "export")
    meta = ckpt.read_meta(out)
    assert meta["extra"]["weights_dtype"] == "float16" and not (out / ckpt.TRAIN_STATE).exists()
    from safetensors.torch import load_file

    assert {t.dtype for t in load_file(str(out / ckpt.WEIGHTS)).values()} <= {torch.float16, torch.int64}
    half = ckpt.load(out).model
    assert all(p.dtype == torch.float32 for p in half.parameters())
    obs = make_obs()
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    a = model.eval().sample_actions(obs, generator=g())
    b = half.sample_actions(obs, generator=g())
    assert torch.allclose(a, b, atol=2e-2) and not torch.equal(a, b)


def test_an_averaged_export_holds_the_mean_of_the_weights_and_refuses_other_models(layout, saved, tmp_path):
    model, path = saved
    norm = ckpt.load(path).normalizer
    shifted = build_policy("haf", layout, STATE_DIM, "tiny")
    shifted.load_state_dict({k: v + 0.5 if v.is_floating_point() else v for k, v in model.state_dict().items()})
    other = ckpt.save_checkpoint(tmp_path / "shifted", shifted, norm, "talos", step=2)
    out = ckpt.export_half(path, tmp_path / "mean", average=[other])
    assert ckpt.read_meta(out)["extra"]["averaged_with"] == [str(other)]
    mean = ckpt.load(out).model.state_dict()
    for k, v in model.state_dict().items():
        if v.is_floating_point():
            assert torch.allclose(mean[k], (v + 0.25).half().float(), atol=1e-3), k
    renormed = ckpt.save_checkpoint(tmp_path / "renormed", shifted, _perturbed(norm), "talos")
    with pytest.raises(ckpt.CheckpointError, match="normalization statistics differ"):
        ckpt.export_half(path, tmp_path / "refused", average=[renormed])
    wider = ckpt.save_checkpoint(tmp_path / "wider", build_policy("haf", layout, STATE_DIM, "tiny", width=48, heads=2),
                                 norm, "talos")
    with pytest.raises(ckpt.CheckpointError, match="model_config differ"):
        ckpt.export_half(path, tmp_path / "refused", average=[wider])
    assert not (tmp_path / "refused").exists()


def _perturbed(norm: Normalizer) -> Normalizer:
    d = json.loads(json.dumps(norm.to_dict()))
    first = next(iter(d["stats"].values()))
    first["mean"] = [m + 1.0 for m in first["mean"]]
    return Normalizer.from_dict(d)


@pytest.mark.parametrize("kind", ["flow", "haf"])
def test_sample_mean_averages_independent_draws(layout, kind):
    from policies.runtime import sample_mean

    torch.manual_seed(0)
    model = build_policy(kind, layout, STATE_DIM, "tiny").eval()
    wake_zero_init(model)
    obs = make_obs(2)
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    one = model.sample_actions(obs, generator=g())
    assert torch.equal(sample_mean(model, obs, 1, g()), one)                  # K = 1: the plain sample
    gen = g()
    draws = torch.stack([model.sample_actions(obs, generator=gen) for _ in range(4)])
    mean = sample_mean(model, obs, 4, g())
    assert torch.allclose(mean, draws.mean(0), atol=1e-5)
    assert (draws.std(0) > 1e-4).any()                                          # the draws differ
    with pytest.raises(ValueError, match="at least 1"):
        sample_mean(model, obs, 0, g())


def test_coherent_mean_keeps_the_mode_the_previous_chunk_is_in():
    from policies.runtime import coherent_mean

    left, right = torch.full((1, 10, 2), -1.0), torch.full((1, 10, 2), 1.0)
    chunks = torch.stack([left + 0.1, right, left - 0.1, right + 0.2, right - 0.2])     # (K=5, B=1, H, D)
    assert torch.allclose(coherent_mean(chunks, None, 2), chunks.mean(0))               # first chunk: all
    kept = coherent_mean(chunks, torch.full((1, 4, 2), -0.9), 2)                        # 4 rows still planned
    assert torch.allclose(kept, left)                                                   # the two left samples
    kept = coherent_mean(chunks, torch.full((1, 4, 2), 1.1), 3)
    assert torch.allclose(kept, right)
    assert torch.equal(coherent_mean(chunks, torch.zeros(1, 0, 2), 2), chunks.mean(0))  # nothing left to match
    with pytest.raises(ValueError, match="keep"):
        coherent_mean(chunks, None, 6)


def test_loaded_policy_samples_refuse_a_given_noise(layout, saved):
    _, path = saved
    pol = LoadedPolicy(path, expect_layout=layout, expect_robot="talos", samples=3)
    obs = make_obs(1)
    args = (obs["image"][0].numpy(), obs["state"][0].numpy(), obs["instruction"][0])
    assert np.isfinite(pol.predict_chunk(*args)).all()
    with pytest.raises(ValueError, match="one sample"):
        pol.predict_chunk(*args, stage3_noise=torch.zeros(1, 16, layout.dim))
    coherent = LoadedPolicy(path, expect_layout=layout, expect_robot="talos", samples=3, coherent=1)
    first = coherent.predict_chunk(*args)
    assert np.isfinite(coherent.predict_chunk(*args, previous=first[8:])).all()
    with pytest.raises(ValueError, match="coherent 3"):
        LoadedPolicy(path, expect_layout=layout, expect_robot="talos", samples=3, coherent=3)


def test_loaded_policy_guides_a_flow_model_and_refuses_guidance_elsewhere(layout, saved, tmp_path):
    _, haf_path = saved
    with pytest.raises(ValueError, match="single-stage flow model, not 'haf'"):
        LoadedPolicy(haf_path, expect_layout=layout, expect_robot="talos", guidance=2.0)
    torch.manual_seed(0)
    flow = build_policy("flow", layout, STATE_DIM, "tiny")
    wake_zero_init(flow)
    path = ckpt.save_checkpoint(tmp_path / "flow", flow, stats(layout), "talos", step=1)
    obs = make_obs(1)
    args = (obs["image"][0].numpy(), obs["state"][0].numpy(), obs["instruction"][0])
    chunks = {(w, k): LoadedPolicy(path, expect_layout=layout, expect_robot="talos", guidance=w, samples=k,
                                   seed=3).predict_chunk(*args) for w in (1.0, 3.0) for k in (1, 2)}
    assert all(np.isfinite(c).all() for c in chunks.values())
    assert not np.allclose(chunks[1.0, 1], chunks[3.0, 1]) and not np.allclose(chunks[1.0, 2], chunks[3.0, 2])
