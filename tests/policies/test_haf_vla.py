"""HAF-VLA: stage targets, teacher forcing, cross-stage caches, init from the base model."""

import pytest
import torch
from policy_helpers import STATE_DIM, make_batch, make_obs, wake_zero_init

from policies.configs import FlowVLAConfig
from policies.flow import flow_targets
from policies.flow_vla import FlowVLA
from policies.haf_vla import HAFVLA


def tiny_haf(layout, variant="full", seed=0):
    torch.manual_seed(seed)
    m = HAFVLA(FlowVLAConfig.tiny(), layout, STATE_DIM, variant)
    wake_zero_init(m, seed)
    return m.eval()


def fixed_noise(layout, b=3):
    g = torch.Generator().manual_seed(5)
    return torch.randn(3, b, 16, layout.dim, generator=g), torch.rand(3, b, generator=g)


def test_stage_targets_zero_on_inactive_dims(layout):
    m = tiny_haf(layout)
    a, eps = torch.randn(2, 16, 25), torch.randn(2, 16, 25)
    for s in (1, 2, 3):
        mask = m.stage_mask(s)
        x, u = flow_targets(a, eps, torch.rand(2), mask)
        assert torch.all(x[..., ~mask] == 0) and torch.all(u[..., ~mask] == 0)
        assert torch.allclose(u[..., mask], (a - eps)[..., mask])


@pytest.mark.parametrize("variant,sizes", [("full", (7, 9, 25)), ("armfirst", (16, 18, 25)),
                                           ("alljoint", (25, 25, 25))])
def test_variant_masks(layout, variant, sizes):
    m = tiny_haf(layout, variant)
    assert tuple(int(m.stage_mask(s).sum()) for s in (1, 2, 3)) == sizes


def test_stage_losses_follow_their_masks(layout):
    """Changing only manip ground truth changes stage 3's loss only (teacher-forced caches
    and targets of stages 1-2 see masked ground truth); changing move changes all three."""
    m = tiny_haf(layout)
    batch = make_batch(layout)
    noise, tau = fixed_noise(layout)
    _, base = m.compute_loss(batch, noise=noise, tau=tau)
    manip = batch["actions"].clone()
    manip[..., layout.slice("manip")] += 1.0
    _, info = m.compute_loss(dict(batch, actions=manip), noise=noise, tau=tau)
    assert info["loss_stage1"] == pytest.approx(base["loss_stage1"], abs=1e-6)
    assert info["loss_stage2"] == pytest.approx(base["loss_stage2"], abs=1e-6)
    assert info["loss_stage3"] != pytest.approx(base["loss_stage3"], abs=1e-4)
    move = batch["actions"].clone()
    move[..., layout.slice("move")] += 1.0
    _, info = m.compute_loss(dict(batch, actions=move), noise=noise, tau=tau)
    for s in (1, 2, 3):
        assert info[f"loss_stage{s}"] != pytest.approx(base[f"loss_stage{s}"], abs=1e-4)
    assert base["loss"] == pytest.approx(sum(base[f"loss_stage{s}"] for s in (1, 2, 3)),
                                         rel=1e-5)


def test_stage_losses_ignore_padded_steps(layout):
    m = tiny_haf(layout)
    batch = make_batch(layout)
    noise, tau = fixed_noise(layout)
    # the step mask reaches every stage loss (masked_flow_loss is tested on its own)
    loss, _ = m.compute_loss(batch, noise=noise, tau=tau)
    all_valid = dict(batch, action_mask=torch.ones_like(batch["action_mask"]))
    loss_all, _ = m.compute_loss(all_valid, noise=noise, tau=tau)
    assert not torch.allclose(loss, loss_all)


@pytest.mark.parametrize("stages", [None, torch.tensor([1, 3, 2])])
def test_stage_losses_leave_out_masked_channels(layout, stages):
    m = tiny_haf(layout)                            # all stages per sample, or sample 1 trains stage 3
    batch = make_batch(layout)
    noise, tau = fixed_noise(layout)
    channels = torch.ones(3, layout.dim, dtype=torch.bool)
    channels[1, layout.slice("manip")] = False
    masked = dict(batch, channel_mask=channels)
    # move sample 1's arm targets, and each stage's noise so that its noisy input stays the same
    d = torch.zeros_like(batch["actions"])
    d[1, :, layout.slice("manip")] = 5.0
    moved_noise = noise - (tau / (1 - tau))[..., None, None] * d

    def loss(b, actions=None, noise=noise):
        b = b if actions is None else dict(b, actions=actions)
        return m.compute_loss(b, noise=noise, tau=tau, stages=stages)[0]

    assert torch.allclose(loss(masked, batch["actions"] + d, moved_noise), loss(masked))
    assert not torch.allclose(loss(batch, batch["actions"] + d, moved_noise), loss(batch))


def test_teacher_forcing_uses_ground_truth(layout, monkeypatch):
    m = tiny_haf(layout)
    batch = make_batch(layout)
    noise, tau = fixed_noise(layout)
    seen = []
    original = m.encode_stage_cache

    def spy(stage_actions, stage, cache, extra_kv=None):
        seen.append((stage, stage_actions.clone()))
        return original(stage_actions, stage, cache, extra_kv)

    monkeypatch.setattr(m, "encode_stage_cache", spy)
    loss_a, _ = m.compute_loss(batch, noise=noise, tau=tau)
    assert [s for s, _ in seen] == [1, 2]
    assert all(torch.equal(a, batch["actions"]) for _, a in seen)  # masked inside Cache_theta
    # a model whose sampled stage outputs are garbage trains identically: training never
    # samples; the loss is a function of the ground truth only
    monkeypatch.setattr(m, "sample_actions", lambda *a, **k: torch.full((3, 16, 25), 1e3))
    loss_b, _ = m.compute_loss(batch, noise=noise, tau=tau)
    assert torch.equal(loss_a, loss_b)


def test_cross_stage_caches_come_from_previous_clean_output(layout, monkeypatch):
    m = tiny_haf(layout)
    obs = make_obs()
    seen = []
    original = m.encode_stage_cache

    def spy(stage_actions, stage, cache, extra_kv=None):
        seen.append(stage_actions.clone())
        return original(stage_actions, stage, cache, extra_kv)

    monkeypatch.setattr(m, "encode_stage_cache", spy)
    out, st = m.sample_actions(obs, generator=torch.Generator().manual_seed(0),
                               return_stages=True)
    assert torch.equal(seen[0], st["stage_actions"][0])
    assert torch.equal(seen[1], st["stage_actions"][1])
    assert torch.equal(out, st["stage_actions"][2])
    # stage outputs are zero outside their masks
    for s in (1, 2):
        assert torch.all(st["stage_actions"][s - 1][..., ~m.stage_mask(s)] == 0)
    # the stage-1 cache re-encodes exactly stage 1's output
    c1 = original(st["stage_actions"][0], 1, st["prefix"])
    assert all(torch.equal(a, b) for a, b in zip(c1.keys, st["stage_caches"][0].keys))


def test_haf_cached_equals_uncached_and_seeded(layout):
    m = tiny_haf(layout)
    obs = make_obs()
    a = m.sample_actions(obs, generator=torch.Generator().manual_seed(1))
    b = m.sample_actions(obs, generator=torch.Generator().manual_seed(1), use_prefix_cache=False)
    c = m.sample_actions(obs, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(a, b, atol=1e-5, rtol=0) and torch.equal(a, c)


def test_stage3_noise_hook(layout):
    m = tiny_haf(layout)
    obs = make_obs()
    z = torch.randn(3, 16, 25)
    a = m.sample_actions(obs, stage3_noise=z, generator=torch.Generator().manual_seed(1))
    b = m.sample_actions(obs, stage3_noise=z, generator=torch.Generator().manual_seed(1))
    c = m.sample_actions(obs, stage3_noise=z + 1, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and not torch.allclose(a, c)


def test_init_from_flow_matches_base_velocity(layout):
    torch.manual_seed(0)
    base = FlowVLA(FlowVLAConfig.tiny(), layout, STATE_DIM)
    wake_zero_init(base)  # a "trained" base: non-zero modulations
    with torch.no_grad():
        for blk in base.expert.blocks:
            blk.cache_gate.zero_()  # never trained in a single-stage model
    haf = HAFVLA.from_flow_vla(base)
    obs, batch = make_obs(), make_batch(layout)
    cache = base.encode_prefix(obs)
    x, tau = torch.randn(3, 16, 25), torch.full((3,), 0.3)
    extra = haf.teacher_forced_caches(cache, batch["actions"])
    assert extra is not None and extra.length == 32
    with torch.no_grad():
        v_base = base.velocity(x, tau, cache)
        v_haf = haf.velocity(x, tau, haf.encode_prefix(obs), extra, stage=3)
    assert torch.allclose(v_base, v_haf, atol=1e-6)
    # and HAF's stage-3 sample with the same noise equals the base sample (nothing leaks in)
    z = torch.randn(3, 16, 25)
    assert torch.allclose(haf.sample_actions(obs, stage3_noise=z), base.sample_actions(obs, z),
                          atol=1e-5)


def test_sampled_stage_loss_is_eq4_in_expectation(layout):
    """One stage per sample, counted three times: the batch trained all on stage s gives 3 L_s,
    so the mean over s is eq. 4's sum exactly; a mixed batch gives each sample its own stage
    loss (the per-stage losses of the samples that drew it)."""
    m = tiny_haf(layout)
    batch = make_batch(layout)
    b = batch["actions"].shape[0]
    noise, tau = fixed_noise(layout, b)
    full, info = m.compute_loss(batch, noise=noise, tau=tau)
    per_stage = [m.compute_loss(batch, noise=noise, tau=tau, stages=torch.full((b,), s))[0] for s in (1, 2, 3)]
    for s, loss in zip((1, 2, 3), per_stage):
        assert float(loss.detach()) == pytest.approx(3 * info[f"loss_stage{s}"], rel=1e-5)
    assert float(sum(per_stage).detach() / 3) == pytest.approx(float(full.detach()), rel=1e-5)
    # Mixed: every sample's loss is what the full computation gives it for its stage.
    stages = torch.tensor([3, 1, 2][:b] + [1] * max(0, b - 3))
    mixed, _ = m.compute_loss(batch, noise=noise, tau=tau, stages=stages)
    one = [[m.compute_loss({k: (v[i:i + 1] if torch.is_tensor(v) else v[i:i + 1]) for k, v in batch.items()},
                           noise=noise[:, i:i + 1], tau=tau[:, i:i + 1])[1][f"loss_stage{s}"]
            for s in (1, 2, 3)] for i in range(b)]
    expected = sum(3 * one[i][int(stages[i]) - 1] for i in range(b)) / b
    assert float(mixed.detach()) == pytest.approx(expected, rel=1e-4)
    m.stage_loss = "sampled"
    loss, _ = m.compute_loss(batch)
    loss.backward()                                        # trains: gradients reach the stage embedding
    assert m.stage_embed.grad is not None
