"""Single-stage flow VLA: losses, prefix cache, determinism."""

import pytest
import torch
from policy_helpers import STATE_DIM, make_batch, make_obs, wake_zero_init

from policies.backbone import Backbone
from policies.configs import FlowVLAConfig
from policies.flow import euler_integrate, flow_targets, masked_flow_loss, sample_time
from policies.flow_vla import FlowVLA


def tiny_flow(layout, seed=0, wake=True):
    torch.manual_seed(seed)
    m = FlowVLA(FlowVLAConfig.tiny(), layout, STATE_DIM)
    if wake:
        wake_zero_init(m, seed)
    return m.eval()


def test_backbone_protocol(layout):
    assert isinstance(tiny_flow(layout).backbone, Backbone)


def test_flow_targets_convention():
    a, eps = torch.randn(2, 4, 3), torch.randn(2, 4, 3)
    x0, u = flow_targets(a, eps, torch.zeros(2))
    x1, _ = flow_targets(a, eps, torch.ones(2))
    assert torch.allclose(x0, eps) and torch.allclose(x1, a) and torch.allclose(u, a - eps)
    # Euler integration of the exact velocity u goes from noise to data
    out = euler_integrate(lambda x, t: u, eps, 10)
    assert torch.allclose(out, a, atol=1e-5)


def test_masked_loss_ignores_padded_steps_and_nothing_else():
    g = torch.Generator().manual_seed(0)
    v = torch.randn(2, 8, 5, generator=g, requires_grad=True)
    u = torch.randn(2, 8, 5, generator=g)
    mask = torch.ones(2, 8, dtype=torch.bool)
    mask[1, 5:] = False
    loss = masked_flow_loss(v, u, mask)
    loss.backward()
    nonzero = v.grad.abs() > 0
    assert torch.equal(nonzero, mask[..., None].expand_as(nonzero))  # every valid entry counts
    v2 = v.detach().clone()
    v2[1, 5:] += 100.0
    assert torch.allclose(masked_flow_loss(v2, u, mask), loss)
    expected = ((v - u).pow(2)[mask]).mean()
    assert torch.allclose(loss, expected)


def test_time_distributions_in_range():
    g = torch.Generator().manual_seed(0)
    for dist in ("uniform", "beta"):
        t = sample_time(4000, dist, g)
        assert float(t.min()) > 0 and float(t.max()) < 1
    # beta is skewed toward the noise end tau = 0
    assert float(sample_time(4000, "beta", g).mean()) < 0.45


def test_cached_prefix_sampling_equals_full_attention(layout):
    m = tiny_flow(layout)
    obs = make_obs()
    a = m.sample_actions(obs, generator=torch.Generator().manual_seed(3))
    b = m.sample_actions(obs, generator=torch.Generator().manual_seed(3), use_prefix_cache=False)
    assert a.shape == (3, 16, 25)
    assert torch.allclose(a, b, atol=1e-5, rtol=0)


def test_prefix_cache_not_mutated_by_sampling(layout):
    m = tiny_flow(layout)
    obs = make_obs()
    cache = m.encode_prefix(obs)
    before = [k.clone() for k in cache.keys] + [v.clone() for v in cache.values]
    m.sample_actions(obs, cache=cache, generator=torch.Generator().manual_seed(0))
    after = list(cache.keys) + list(cache.values)
    assert all(torch.equal(x, y) for x, y in zip(before, after))


def test_seeded_sampling_deterministic(layout):
    m = tiny_flow(layout)
    obs = make_obs()
    a = m.sample_actions(obs, generator=torch.Generator().manual_seed(7))
    b = m.sample_actions(obs, generator=torch.Generator().manual_seed(7))
    c = m.sample_actions(obs, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.allclose(a, c)


def test_masked_loss_leaves_out_the_masked_channels_of_their_samples():
    g = torch.Generator().manual_seed(1)
    v = torch.randn(2, 8, 5, generator=g, requires_grad=True)
    u = torch.randn(2, 8, 5, generator=g)
    steps = torch.ones(2, 8, dtype=torch.bool)
    steps[0, 6:] = False
    channels = torch.ones(2, 5, dtype=torch.bool)
    channels[1, :3] = False                       # sample 1 trains no channel 0-2
    loss = masked_flow_loss(v, u, steps, channels)
    loss.backward()
    keep = steps[..., None] & channels[:, None, :]
    assert torch.equal(v.grad.abs() > 0, keep)
    assert torch.allclose(loss, (v - u).pow(2)[keep].mean())
    assert torch.allclose(masked_flow_loss(v, u, None, torch.ones(2, 5, dtype=torch.bool)),
                          masked_flow_loss(v, u))


def test_a_channel_mask_keeps_those_targets_out_of_the_loss(layout):
    m = tiny_flow(layout)
    batch = make_batch(layout)
    g = torch.Generator().manual_seed(3)
    noise, tau = torch.randn(batch["actions"].shape, generator=g), torch.rand(3, generator=g)
    channels = torch.ones(3, layout.dim, dtype=torch.bool)
    channels[2, layout.slice("move")] = False
    masked = dict(batch, channel_mask=channels)
    # move sample 2's move targets, and its noise so that the noisy input X_tau stays the same
    d = torch.zeros_like(noise)
    d[2, :, layout.slice("move")] = 5.0
    moved = dict(actions=batch["actions"] + d, noise=noise - (tau / (1 - tau))[:, None, None] * d, tau=tau)

    def loss(b, actions=None, noise=noise, tau=tau):
        return m.compute_loss(b if actions is None else dict(b, actions=actions), noise=noise, tau=tau)[0]

    assert torch.allclose(loss(masked, **moved), loss(masked))
    assert not torch.allclose(loss(batch, **moved), loss(batch))


def test_loss_uses_all_conditioning(layout):
    m = tiny_flow(layout)
    batch = make_batch(layout)
    noise = torch.randn(3, 16, 25, generator=torch.Generator().manual_seed(0))
    tau = torch.full((3,), 0.4)
    base, _ = m.compute_loss(batch, noise=noise, tau=tau)
    for key, change in (("image", lambda x: 255 - x), ("state", lambda x: x + 1.0),
                        ("instruction", lambda x: ["put the toy in the box"] * 3)):
        other = dict(batch, **{key: change(batch[key])})
        assert not torch.allclose(m.compute_loss(other, noise=noise, tau=tau)[0], base), key


def test_single_observation_cache_drops_padding_and_matches_full_attention(layout):
    m = tiny_flow(layout)
    obs = make_obs(1)
    obs["instruction"] = ["go"]  # short: most text positions are padding
    full_len = m.backbone.embed_prefix(obs)[1].shape[1]
    cache = m.encode_prefix(obs)
    assert cache.length < full_len and bool(cache.key_mask.all())
    g = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    a = m.sample_actions(obs, generator=g())
    b = m.sample_actions(obs, generator=g(), use_prefix_cache=False)
    assert torch.allclose(a, b, atol=1e-5, rtol=0)
    # the compacted cache gives the same pooled features as a batch that keeps the padding
    two = m.encode_prefix({k: (v * 2 if k == "instruction" else torch.cat([v, v]))
                           for k, v in obs.items()})
    assert torch.allclose(two.features[:1], cache.features, atol=1e-6)


def test_vision_tower_and_expert_mlp_ratio_in_both_paths(layout):
    torch.manual_seed(0)
    m = FlowVLA(FlowVLAConfig.tiny(vision_layers=1, expert_mlp_ratio=3.0), layout, STATE_DIM)
    wake_zero_init(m)
    m.eval()
    assert len(m.backbone.vision) == 1
    assert m.expert.blocks[0].mlp[0].out_features == 3 * m.config.expert_width
    obs = make_obs()
    a = m.sample_actions(obs, generator=torch.Generator().manual_seed(1))
    b = m.sample_actions(obs, generator=torch.Generator().manual_seed(1), use_prefix_cache=False)
    assert torch.allclose(a, b, atol=1e-5, rtol=0)


def test_base_preset_has_pi05_proportions(layout):
    from policies.factory import build_policy
    m = build_policy("flow", layout, 70, "base")
    cfg = m.config
    assert cfg.horizon == 100 and cfg.num_steps == 10 and cfg.vision_layers >= 1
    assert cfg.expert_width * 4 <= cfg.width and cfg.mlp_ratio > (cfg.expert_mlp_ratio or 0)
    prefix = sum(p.numel() for p in m.backbone.parameters())
    expert = sum(p.numel() for p in m.expert.parameters())
    assert prefix > 10 * expert and 3e6 < prefix + expert < 15e6
    assert m.backbone.image.num_tokens == 784                  # pi0.5: three 256-token views
    assert cfg.vision_layers == 1.5 * cfg.depth                 # SigLIP 27 layers : Gemma 18


def test_extra_state_tokens_keep_the_trained_weights_and_are_read(layout):
    from policies.factory import with_extra_state

    m = tiny_flow(layout)
    trained = {k: v.clone() for k, v in m.state_dict().items()}
    wide = with_extra_state(m, 2, seed=1)
    assert wide.state_dim == wide.backbone.state_dim == STATE_DIM + 2
    for k, v in wide.state_dict().items():          # every trained weight kept; two embedding rows added
        old = trained[k]
        assert torch.equal(v[:old.shape[0]], old) and (v.shape == old.shape or k.endswith("dim_embed"))
    obs = make_obs()
    extra = torch.randn(3, 2, generator=torch.Generator().manual_seed(5))
    near = dict(obs, state=torch.cat([obs["state"], extra], 1))
    far = dict(obs, state=torch.cat([obs["state"], extra + 2.0], 1))
    a = wide.sample_actions(near, generator=torch.Generator().manual_seed(3))
    b = wide.sample_actions(far, generator=torch.Generator().manual_seed(3))
    assert a.shape == (3, 16, 25) and not torch.allclose(a, b)       # the new tokens reach the actions
    batch = make_batch(layout)
    batch["state"] = near["state"]
    wide.train()
    wide.compute_loss(batch)[0].backward()
    assert wide.backbone.state.dim_embed.grad[STATE_DIM:].abs().sum() > 0
    with pytest.raises(ValueError, match="positive"):
        with_extra_state(wide, 0)


def test_a_new_image_size_resamples_the_position_grid_keeps_the_rest_and_round_trips(layout, tmp_path):
    from policies import checkpoint as ckpt
    from policies.factory import with_image_size
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    m = tiny_flow(layout)
    trained = {k: v.clone() for k, v in m.state_dict().items()}
    old_pos = m.backbone.image.pos.detach().clone()              # (4 x 4 tokens, width) at 32 px
    big = with_image_size(m, 64)
    assert big.config.image_size == 64 and big.backbone.image.num_tokens == 64
    for k, v in big.state_dict().items():
        if not k.endswith("image.pos"):
            assert torch.equal(v, trained[k]), k
    pos = big.backbone.image.pos.detach().T.reshape(-1, 8, 8)
    assert torch.allclose(pos.mean(dim=(1, 2)), old_pos.mean(0), atol=0.01)   # a smooth resampling
    a = big.sample_actions(make_obs(image_size=64), generator=torch.Generator().manual_seed(0))
    assert a.shape == (3, 16, 25) and torch.isfinite(a).all()
    stats = compute_stats(SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=4))
    ckpt.save_checkpoint(tmp_path / "ck", big, stats, "talos", step=1)
    back = ckpt.load(tmp_path / "ck").model
    assert back.config.image_size == 64 and torch.equal(back.backbone.image.pos, big.backbone.image.pos)
    with pytest.raises(ValueError, match="multiple of 8"):
        with_image_size(big, 60)


def test_continuous_state_tokens_start_as_the_same_model_read_values_smoothly_and_round_trip(layout, tmp_path):
    from policies import checkpoint as ckpt
    from policies.backbone import StateTokenizer
    from policies.factory import with_continuous_state, with_extra_state
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    m = tiny_flow(layout)
    obs = make_obs()
    before = m.sample_actions(obs, generator=torch.Generator().manual_seed(3))
    smooth = with_continuous_state(m)
    assert smooth.config.state_continuous and smooth.backbone.state.value_embed.shape == (STATE_DIM, 32)
    assert torch.equal(smooth.sample_actions(obs, generator=torch.Generator().manual_seed(3)), before)
    batch = make_batch(layout)
    smooth.train()
    smooth.compute_loss(batch)[0].backward()
    assert smooth.backbone.state.value_embed.grad.abs().sum() > 0        # trained from the first step
    smooth.eval()
    tok = StateTokenizer(1, 256, 3.0, 4, continuous=True)
    with torch.no_grad():
        tok.bin_embed.weight.zero_()
        tok.value_embed.fill_(1.0)
    x = torch.tensor([[0.1], [0.1 + 1e-3], [5.0]])
    t = tok(x)
    assert torch.allclose(t[1] - t[0], torch.full((1, 4), 1e-3), atol=1e-6)  # within one bin, still told apart
    assert torch.allclose(t[2] - tok.dim_embed, torch.full((1, 4), 3.0))     # clipped to the range as the bins
    wide = with_extra_state(smooth, 2, seed=1)
    assert wide.backbone.state.value_embed.shape == (STATE_DIM + 2, 32)
    assert not wide.backbone.state.value_embed[STATE_DIM:].any()
    stats = compute_stats(SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=4))
    fresh = with_continuous_state(tiny_flow(layout))
    ckpt.save_checkpoint(tmp_path / "ck", fresh, stats, "talos", step=1)
    back = ckpt.load(tmp_path / "ck").model
    assert back.config.state_continuous
    assert torch.equal(back.backbone.state.value_embed, fresh.backbone.state.value_embed)
    assert tiny_flow(layout).backbone.state.value_embed is None                # off unless asked


def test_keypoints_find_a_bright_cell_finer_than_the_grid_and_ride_in_the_checkpoint(layout, tmp_path):
    from policies import checkpoint as ckpt
    from policies.backbone import SpatialKeypoints
    from policies.factory import with_image_keypoints
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    kp = SpatialKeypoints(1, 1, 4)
    with torch.no_grad():
        kp.maps.weight.fill_(1.0)
        kp.maps.bias.zero_()
        kp.log_temperature.fill_(-3.0)                       # sharp: the argmax
    f = torch.zeros(1, 1, 16, 16)
    f[0, 0, 3, 12] = 5.0                                     # row 3, column 12 of 16
    xy = kp.coordinates(f)[0, 0]
    assert torch.allclose(xy, torch.tensor([-1 + 2 * 12 / 15, -1 + 2 * 3 / 15]), atol=1e-3)
    assert torch.equal(kp(f), kp.embed.expand(1, 1, 4))       # the coordinates' map starts at zero

    m = tiny_flow(layout)
    trained = {k: v.clone() for k, v in m.state_dict().items()}
    grid = m.backbone.image.num_tokens
    seen = with_image_keypoints(m, 4, seed=1)
    assert seen.config.image_keypoints == 4 and all(torch.equal(v, trained[k]) for k, v in seen.state_dict().items()
                                                    if k in trained)
    obs = make_obs()
    assert seen.backbone.image(obs["image"]).shape == (3, grid + 4, 32)   # from the 8 x 8 map of the 32 px image
    batch = make_batch(layout)
    seen.train()
    for _ in range(2):                                       # the first step opens the coordinates' map
        seen.zero_grad()
        seen.compute_loss(batch)[0].backward()
        with torch.no_grad():
            for p in seen.parameters():
                if p.grad is not None:
                    p -= 1e-2 * p.grad
    assert seen.backbone.image.keypoints.maps.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="add them once"):
        with_image_keypoints(seen, 4)
    stats = compute_stats(SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=4))
    ckpt.save_checkpoint(tmp_path / "ck", seen.eval(), stats, "talos", step=1)
    back = ckpt.load(tmp_path / "ck").model
    assert back.config.image_keypoints == 4
    assert torch.allclose(back.backbone.image(obs["image"]), seen.backbone.image(obs["image"]))


def test_a_normalizer_extended_keeps_its_units_and_takes_the_new_dims():
    import numpy as np

    from policies.normalize import FeatureStats, Normalizer

    def norm(mean):
        mean = np.asarray(mean, float)
        return Normalizer({"state": FeatureStats(mean, mean + 1, mean - 1, mean + 2)})

    base, data = norm([1.0, 2.0]), norm([9.0, 9.0, 3.0])
    joined = base.extended("state", data).stats["state"]
    assert joined.mean.tolist() == [1.0, 2.0, 3.0] and joined.std.tolist() == [2.0, 3.0, 4.0]
    with pytest.raises(ValueError, match="do not extend"):
        data.extended("state", base)


def test_a_perception_head_learns_its_numbers_round_trips_and_leaves_sampling_alone(layout, tmp_path):
    from policies import checkpoint as ckpt
    from policies.factory import with_aux_head
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    m = tiny_flow(layout)
    obs = make_obs()
    before = m.sample_actions(obs, generator=torch.Generator().manual_seed(3))
    batch = make_batch(layout)
    mean, std = torch.tensor([0.5, -0.2]), torch.tensor([0.1, 0.3])
    level = torch.tensor([-1.0, 0.0, 1.0])                              # the numbers: each image's brightness
    batch["image"] = (128 + 60 * level).to(torch.uint8)[:, None, None, None].expand_as(batch["image"]).clone()
    batch["aux"] = mean + std * level[:, None]
    plain = float(m.compute_loss(batch, generator=torch.Generator().manual_seed(1))[0].detach())   # no head: aux unread
    m = with_aux_head(m, mean, std, weight=0.5, seed=2)
    assert (m.config.aux_dims, m.config.aux_weight) == (2, 0.5)
    assert torch.equal(m.sample_actions(obs, generator=torch.Generator().manual_seed(3)), before)   # never read
    loss, info = m.compute_loss(batch, generator=torch.Generator().manual_seed(1))
    zero_start = ((batch["aux"] - mean) / std).pow(2).mean()            # the last layer starts at zero
    assert float(loss.detach()) == pytest.approx(plain + 0.5 * float(zero_start), rel=1e-5)
    assert info["aux_rms"] == pytest.approx(float((batch["aux"] - mean).pow(2).mean().sqrt()), rel=1e-5)
    m.train()
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    for _ in range(60):
        opt.zero_grad()
        m.compute_loss(batch, generator=torch.Generator().manual_seed(1))[0].backward()
        opt.step()
    m.eval()
    assert m.compute_loss(batch, generator=torch.Generator().manual_seed(1))[1]["aux_loss"] < 0.2 * float(zero_start)
    assert m.backbone.image.pos.grad.abs().sum() > 0                     # it trains the perception
    stats = compute_stats(SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=4))
    ckpt.save_checkpoint(tmp_path / "ck", m, stats, "talos", step=1)
    back = ckpt.load(tmp_path / "ck").model
    assert back.config.aux_dims == 2 and torch.equal(back.aux_head.std, std)
    assert torch.equal(with_aux_head(back, mean, std, weight=1.0).aux_head.net[0].weight, m.aux_head.net[0].weight)
    with pytest.raises(ValueError, match="predicts 2 numbers, not 3"):
        with_aux_head(back, torch.zeros(3), torch.ones(3), weight=1.0)
    with pytest.raises(ValueError, match="positive spread"):
        with_aux_head(tiny_flow(layout), mean, torch.tensor([0.1, 0.0]), weight=1.0)


def test_image_guidance_steers_away_from_the_grey_image_velocity(layout):
    from policies.augment import grey_like
    from policies.flow import euler_integrate
    from policies.runtime import check_guidance, draw_samples

    m = tiny_flow(layout)
    obs = make_obs()
    noise = torch.randn(3, 16, 25, generator=torch.Generator().manual_seed(4))
    plain = m.sample_actions(obs, noise=noise)
    assert torch.equal(m.sample_actions(obs, noise=noise, guidance=1.0), plain)
    cache = m.encode_prefix(obs)
    grey = m.encode_prefix(dict(obs, image=grey_like(obs["image"])))
    assert not torch.allclose(cache.keys[0], grey.keys[0])                  # the grey image is another prefix

    def guided(x, t):
        v_grey = m.expert(x, t, grey)
        return v_grey + 2.0 * (m.expert(x, t, cache) - v_grey)
    expected = euler_integrate(guided, noise, m.config.num_steps)
    with torch.no_grad():
        assert torch.allclose(m.sample_actions(obs, noise=noise, guidance=2.0), expected, atol=1e-6)
    move = layout.mask("move")                                               # only the base motion guided

    def guided_move(x, t):
        v = m.expert(x, t, cache)
        return v + move.float() * (v - m.expert(x, t, grey))
    with torch.no_grad():
        assert torch.allclose(m.sample_actions(obs, noise=noise, guidance=2.0, guided=move),
                              euler_integrate(guided_move, noise, m.config.num_steps), atol=1e-6)
    g = lambda: torch.Generator().manual_seed(9)  # noqa: E731
    two = draw_samples(m, obs, 2, g(), guidance=2.0)
    assert two.shape == (2, 3, 16, 25) and not torch.allclose(two, draw_samples(m, obs, 2, g()))
    with pytest.raises(ValueError, match="at least 1"):
        check_guidance("flow", 0.5)
    with pytest.raises(ValueError, match="single-stage flow model, not 'haf'"):
        check_guidance("haf", 2.0)
    with pytest.raises(ValueError, match="unknown action group 'legs'; the model has move\\+head"):
        check_guidance("flow", 2.0, "move+legs", layout)
    with pytest.raises(ValueError, match="give guidance > 1"):
        check_guidance("flow", 1.0, "move", layout)
    assert draw_samples(m, obs, 1, g(), guidance=2.0, guide="move").shape == (1, 3, 16, 25)
