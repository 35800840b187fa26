"""HAF-Steer: flow inversion round trip, SAC on a bandit, offline ratio, frozen VLA."""

import numpy as np
import pytest
import torch
from policy_helpers import STATE_DIM, make_obs
from torch.utils.data import default_collate

from policies.checkpoint import CheckpointMismatch
from policies.factory import build_policy
from policies.steer.inversion import invert_chunks, round_trip, velocity_fn_for
from policies.steer.sac import ReplayBuffer, SACConfig, SpectralSAC, episode_transitions, offline_ratio
from policies.steer.spectral import DSRLCodec, SpectralCodec
from policies.steer.steering import (
    SteeredPolicy,
    build_offline_buffer,
    check_steer_meta,
    feature_dim,
    steer_features,
    steer_meta,
)
from policies.synthetic import SyntheticChunkDataset
from policies.train import TrainConfig, train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Tiny flow and HAF models trained briefly on the synthetic set, and a normalized batch."""
    from policies.layout import ActionLayout
    layout = ActionLayout.from_sizes({"move": 5, "head": 2, "waist": 2, "manip": 16})
    ds = SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=16)
    cfg = TrainConfig(steps=120, batch_size=8, lr=3e-3, warmup_steps=20, val_fraction=0,
                      checkpoint_every=10_000, ema_decay=0, progress=False, tensorboard=False)
    models = {}
    for kind in ("flow", "haf"):
        torch.manual_seed(0)
        m = build_policy(kind, layout, STATE_DIM, "tiny")
        out = train(m, ds, cfg, tmp_path_factory.mktemp(kind))
        models[kind] = m.eval()
    batch = out["normalizer"].normalize_batch(default_collate([ds[i] for i in range(4)]))
    return models, batch


@pytest.mark.parametrize("kind", ["flow", "haf"])
def test_inversion_round_trip(trained, kind):
    models, batch = trained
    m = models[kind]
    fn = velocity_fn_for(m, batch, batch["actions"])
    plain = round_trip(fn, batch["actions"], 10)
    refined = round_trip(fn, batch["actions"], 10, refine_iters=10)
    assert plain["relative"] < 0.2
    assert refined["relative"] < 1e-4
    noise = invert_chunks(m, batch, batch["actions"], refine_iters=10)
    assert torch.allclose(noise, refined["noise"])
    if kind == "flow":  # the recovered noise regenerates the chunk through the sampler
        assert torch.allclose(m.sample_actions(batch, noise=noise), batch["actions"],
                              atol=1e-3)


def test_offline_ratio_schedule():
    cfg = SACConfig(offline_ratio_start=0.5, offline_ratio_end=0.1,
                    offline_ratio_decay_updates=100)
    assert offline_ratio(0, cfg) == pytest.approx(0.5)
    assert offline_ratio(50, cfg) == pytest.approx(0.3)
    assert offline_ratio(100, cfg) == pytest.approx(0.1)
    assert offline_ratio(10_000, cfg) == pytest.approx(0.1)
    agent = SpectralSAC(3, 2, 1.0, SACConfig(hidden=16, batch_size=20, offline_ratio_start=0.5,
                                             offline_ratio_end=0.0,
                                             offline_ratio_decay_updates=4))
    off, on = ReplayBuffer(3, 2, 50), ReplayBuffer(3, 2, 50)
    for buf in (off, on):
        buf.add_batch(np.zeros((20, 3)), np.zeros((20, 2)), np.zeros(20), np.zeros((20, 3)),
                      np.ones(20))
    ratios = [agent.update(off, on)["offline_ratio"] for _ in range(5)]
    assert ratios == pytest.approx([0.5, 0.4, 0.25, 0.15, 0.0], abs=0.051)


def test_sparse_terminal_reward():
    obs, act = np.arange(8, dtype=float).reshape(4, 2), np.zeros((3, 5))
    tr = episode_transitions(obs, act, success=True)
    assert tr["reward"].tolist() == [0, 0, 1] and tr["done"].tolist() == [0, 0, 1]
    assert np.array_equal(tr["next_obs"], obs[1:])
    assert episode_transitions(obs, act, success=False)["reward"].sum() == 0
    with pytest.raises(ValueError):
        episode_transitions(obs[:3], act, True)


def test_sac_solves_quadratic_bandit():
    cfg = SACConfig(hidden=64, batch_size=64, utd=2, actor_lr=1e-3, critic_lr=1e-3,
                    alpha_lr=1e-3, init_alpha=0.05, offline_ratio_start=0.0,
                    offline_ratio_end=0.0)
    rng = np.random.default_rng(0)
    w = rng.normal(0, 0.7, (4, 2)).astype(np.float32)
    agent = SpectralSAC(2, 4, 2.0, cfg)
    buf = ReplayBuffer(2, 4, 1000)

    def regret():
        x = rng.normal(size=(256, 2)).astype(np.float32)
        a = agent.act(torch.from_numpy(x), deterministic=True).numpy()
        return float(((a - x @ w.T) ** 2).sum(1).mean())

    before = regret()
    for _ in range(400):
        x = rng.normal(size=2).astype(np.float32)
        a = agent.act(torch.from_numpy(x)[None])[0].numpy()
        buf.add(x, a, -float(((a - w @ x) ** 2).sum()), x, 1.0)
        if len(buf) >= 64:
            agent.train_step(None, buf)
    assert regret() < 0.15 < before


def test_bc_init_regresses_expert_actions():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(64, 3)).astype(np.float32)
    z = np.tanh(x @ rng.normal(size=(3, 4))).astype(np.float32)
    buf = ReplayBuffer(3, 4, 64)
    buf.add_batch(x, z, np.zeros(64), x, np.ones(64))
    agent = SpectralSAC(3, 4, 2.0, SACConfig(hidden=64, batch_size=64, actor_lr=3e-3))
    critic_before = [p.clone() for p in agent.critic.parameters()]
    losses = agent.bc_pretrain(buf, 300)
    assert losses[-1] < 0.05 * losses[0]
    assert all(torch.equal(a, b) for a, b in zip(critic_before, agent.critic.parameters()))


def test_bc_early_stopping_keeps_the_actor_that_fits_held_out_demonstrations_best():
    """Labels that are noise: fitting the 8 training ones more only hurts the held-out ones."""
    rng = np.random.default_rng(0)

    def buffer(n):
        x = rng.normal(size=(n, 3)).astype(np.float32)
        buf = ReplayBuffer(3, 4, n)
        buf.add_batch(x, rng.normal(scale=0.5, size=(n, 4)), np.zeros(n), x, np.ones(n))
        return buf

    train, holdout = buffer(8), buffer(64)
    agent = SpectralSAC(3, 4, 2.0, SACConfig(hidden=64, batch_size=8, actor_lr=3e-3))
    early = agent.bc_pretrain_early_stopped(train, holdout, 400, eval_every=50)
    assert [step for step, _ in early["holdout"]] == list(range(0, 401, 50)) and len(early["losses"]) == 400
    assert early["best_holdout_loss"] == min(loss for _, loss in early["holdout"])
    assert early["best_step"] < 400 and early["holdout"][-1][1] > early["best_holdout_loss"]
    with torch.no_grad():                                 # the kept actor is the best one, not the last
        assert float(agent._bc_loss(holdout.everything())) == pytest.approx(early["best_holdout_loss"], rel=1e-6)
    assert len(train.subset([1, 3])) == 2 and torch.equal(train.subset([1, 3]).everything()["obs"],
                                                          train.everything()["obs"][[1, 3]])


def test_sac_and_replay_buffer_resume_from_their_state_dicts(tmp_path):
    """A resumed agent (weights, optimizers, update count, both generators) and its buffers
    (a ring that has wrapped) carry on exactly as the uninterrupted ones, through torch.save."""
    rng = np.random.default_rng(0)
    cfg = SACConfig(hidden=32, batch_size=16, utd=3)
    agent, buf = SpectralSAC(3, 4, 2.0, cfg), ReplayBuffer(3, 4, capacity=40)
    for _ in range(3):                                       # 60 transitions: the ring wraps
        x = rng.normal(size=(20, 3)).astype(np.float32)
        buf.add_batch(x, rng.normal(size=(20, 4)), rng.random(20), x, np.zeros(20))
        agent.train_step(buf, buf)
    torch.save({**agent.full_state_dict(), "online": buf.state_dict()}, tmp_path / "state.pt")
    state = torch.load(tmp_path / "state.pt", weights_only=False)
    assert {"agent", "actor_opt", "critic_opt", "alpha_opt", "critic_target", "updates", "rng",
            "generator"} <= set(state)                     # the keys of a steer run's online_state.pt
    resumed = SpectralSAC(3, 4, 2.0, SACConfig(hidden=32, batch_size=16, utd=3, seed=1))
    resumed.load_full_state_dict(state)
    again = ReplayBuffer.from_state_dict(state["online"])
    assert (len(again), again.ptr, again.capacity) == (len(buf), buf.ptr, 40)
    assert all(np.array_equal(again.data[k], buf.data[k]) for k in buf.data)
    assert resumed.updates == agent.updates == 9
    assert agent.train_step(buf, buf) == resumed.train_step(again, again)
    x = torch.from_numpy(rng.normal(size=(5, 3)).astype(np.float32))
    assert torch.equal(agent.act(x), resumed.act(x))
    for a, b in zip(agent.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    older = {k: v for k, v in state.items() if k != "agent"}  # a state written before the weights were
    weights_only = SpectralSAC(3, 4, 2.0, cfg)
    weights_only.load_state_dict(state["agent"])
    weights_only.load_full_state_dict(older)
    assert all(torch.equal(a, b) for a, b in zip(weights_only.state_dict().values(), state["agent"].values()))
    with pytest.raises(ValueError, match="capacity 40"):
        ReplayBuffer(3, 4, capacity=10).load_state_dict(state["online"])


@pytest.mark.parametrize("kind,method", [("flow", "haf-steer"), ("haf", "haf-steer"),
                                         ("haf", "dsrl")])
def test_steering_keeps_vla_frozen(trained, kind, method):
    models, batch = trained
    vla = models[kind]
    before = {k: v.clone() for k, v in vla.state_dict().items()}
    h, d = vla.horizon, vla.action_dim
    codec = SpectralCodec(h, d, 8) if method == "haf-steer" else DSRLCodec(h, d)
    episodes = [{"obs": [{k: batch[k][i] for k in ("image", "state", "instruction")}
                         for i in range(3)] + [{k: batch[k][3] for k in ("image", "state",
                                                                         "instruction")}],
                 "actions": batch["actions"][:3], "success": True}]
    offline, codec, z_star = build_offline_buffer(vla, episodes, codec)
    assert len(offline) == 3 and z_star.shape == (3, codec.latent_dim)
    agent = SpectralSAC(feature_dim(vla), codec.latent_dim, 3.0,
                        SACConfig(hidden=32, batch_size=8, utd=2))
    agent.bc_pretrain(offline, 5)
    policy = SteeredPolicy(vla, agent, codec)
    online = ReplayBuffer(feature_dim(vla), codec.latent_dim, 100)
    for _ in range(3):
        out = policy.act(batch)
        assert out["actions"].shape == (4, h, d)
        x2 = steer_features(vla, batch)
        for i in range(4):
            online.add(out["features"][i], out["z"][i], 0.0, x2[i], 0.0)
        agent.train_step(offline, online)
    after = vla.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert not any(p.requires_grad for p in vla.parameters())


def test_steer_run_for_other_vla_refused(trained):
    models, _ = trained
    vla = models["haf"]
    meta = steer_meta(vla, {"robot": "talos"}, "haf-steer", SpectralCodec(16, 25))
    check_steer_meta(meta, vla, robot="talos")
    with pytest.raises(CheckpointMismatch, match="robot"):
        check_steer_meta(meta, vla, robot="g1")
    with pytest.raises(CheckpointMismatch, match="flow"):
        check_steer_meta(meta, models["flow"])
    other = build_policy("haf", vla.layout, STATE_DIM, "tiny")
    with pytest.raises(CheckpointMismatch, match="weights"):
        check_steer_meta(meta, other)


def test_steered_haf_uses_decoded_noise_as_stage3_noise(trained):
    models, _ = trained
    vla = models["haf"]
    codec = SpectralCodec(16, 25, 8)
    z = torch.randn(2, codec.latent_dim)
    obs = make_obs(2)
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    direct = vla.sample_actions(obs, stage3_noise=codec.decode(z), generator=g())

    class Fixed:
        def act(self, x, deterministic=False):
            return z

    policy = SteeredPolicy(vla, Fixed(), codec)
    policy.generator = g()
    assert torch.allclose(policy.act(obs)["actions"], direct, atol=1e-6)


def test_steer_run_save_load(trained, tmp_path):
    from policies.steer.steering import load_steer_run, save_steer_run
    models, batch = trained
    vla = models["flow"]
    codec = SpectralCodec(16, 25, 8)
    agent = SpectralSAC(feature_dim(vla), codec.latent_dim, 2.5, SACConfig(hidden=16))
    save_steer_run(tmp_path / "s", agent, codec, steer_meta(vla, {"robot": "talos"},
                                                             "haf-steer", codec))
    agent2, codec2, meta = load_steer_run(tmp_path / "s", vla, robot="talos")
    x = steer_features(vla, batch)
    assert torch.equal(agent.act(x, True), agent2.act(x, True))
    assert float(agent2.actor.bound[0]) == 2.5 and codec2.k == 8
    with pytest.raises(CheckpointMismatch):
        load_steer_run(tmp_path / "s", models["haf"])

