"""Every policy kind overfits a tiny synthetic dataset; resume continues a run."""

import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from policy_helpers import STATE_DIM

from policies.factory import build_policy
from policies.synthetic import SyntheticChunkDataset
from policies.train import TrainConfig, lr_factor, train

FAST = TrainConfig(steps=200, batch_size=8, lr=3e-3, warmup_steps=20, log_every=25,
                   val_every=100, checkpoint_every=1000, ema_decay=0.99, progress=False,
                   tensorboard=False, robot="test-bot")


@pytest.fixture(scope="module")
def dataset():
    from policies.layout import ActionLayout
    layout = ActionLayout.from_sizes({"move": 5, "head": 2, "waist": 2, "manip": 16})
    return SyntheticChunkDataset(layout, STATE_DIM, horizon=16, size=16)


@pytest.mark.parametrize("kind", ["flow", "haf", "haf-alljoint", "haf-armfirst", "act"])
def test_overfits_tiny_dataset(kind, dataset, tmp_path):
    torch.manual_seed(0)
    model = build_policy(kind, dataset.layout, STATE_DIM, "tiny")
    out = train(model, dataset, FAST, tmp_path)
    assert out["step"] == FAST.steps
    assert out["train_loss"] < out["first_train_loss"] / 3, out["history"]
    assert out["checkpoint"] is not None


def test_resume_continues_from_last_checkpoint(dataset, tmp_path):
    """Resuming from the step-10 checkpoint of a 20-step run reproduces that run."""
    cfg = replace(FAST, steps=20, checkpoint_every=10, tensorboard=True)
    torch.manual_seed(0)
    m1 = build_policy("flow", dataset.layout, STATE_DIM, "tiny")
    full = train(m1, dataset, cfg, tmp_path / "a")
    (tmp_path / "b" / "checkpoints").mkdir(parents=True)
    shutil.copytree(tmp_path / "a" / "checkpoints" / "step_00000010",
                    tmp_path / "b" / "checkpoints" / "step_00000010")
    torch.manual_seed(1)  # resume must not depend on the fresh model's init
    m2 = build_policy("flow", dataset.layout, STATE_DIM, "tiny")
    resumed = train(m2, dataset, cfg, tmp_path / "b")
    assert resumed["step"] == 20
    for (k, a), b in zip(m1.state_dict().items(), m2.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), k
    assert resumed["val_loss"] == pytest.approx(full["val_loss"], rel=1e-5)
    assert any((tmp_path / "a" / "tb").iterdir())


def test_resume_of_an_oracle_run_checks_every_state_feature(dataset, tmp_path):
    """A model whose state is proprioception plus privileged numbers resumes (the proprioceptive
    width is compared with the checkpoint's, not the whole state's); other features are refused."""
    from policies.checkpoint import PROPRIO_KEY, CheckpointMismatch
    cfg = replace(FAST, steps=20, checkpoint_every=10)
    features = {PROPRIO_KEY: STATE_DIM - 6, "observation.privileged.oracle": 6}
    model = build_policy("flow", dataset.layout, STATE_DIM, "tiny")
    model.state_features = dict(features)
    train(model, dataset, replace(cfg, steps=10), tmp_path)
    again = build_policy("flow", dataset.layout, STATE_DIM, "tiny")
    again.state_features = dict(features)
    assert train(again, dataset, cfg, tmp_path)["step"] == 20
    other = build_policy("flow", dataset.layout, STATE_DIM, "tiny")
    other.state_features = {PROPRIO_KEY: STATE_DIM - 3, "observation.privileged.oracle": 3}
    with pytest.raises(CheckpointMismatch, match="state_dim differs"):
        train(other, dataset, replace(cfg, steps=30), tmp_path)


def test_lr_schedule_warmup_then_cosine():
    cfg = TrainConfig(steps=100, warmup_steps=10, min_lr_ratio=0.1)
    assert lr_factor(0, cfg) == pytest.approx(0.1)
    assert lr_factor(9, cfg) == pytest.approx(1.0)
    assert lr_factor(100, cfg) == pytest.approx(0.1)
    assert lr_factor(55, cfg) == pytest.approx(0.55)


@pytest.mark.parametrize("kind", ["flow", "haf", "act"])
def test_group_loss_weights_weight_each_channels_error_and_refuse_unknown_groups(kind, dataset, tmp_path):
    from policy_helpers import make_batch

    from policies.flow import loss_masks, masked_mean
    from policies.train import group_channel_weights

    layout = dataset.layout
    w = group_channel_weights(layout, (("move", 4.0), ("head", 0.5)))
    assert w[:5].tolist() == [4.0] * 5 and w[5:7].tolist() == [0.5] * 2 and w[7:].eq(1).all()
    batch = make_batch(layout, batch=3)
    batch["channel_mask"] = torch.ones(3, layout.dim, dtype=torch.bool)
    batch["channel_mask"][0, :5] = False                       # a sample that trains no base motion
    _, channels = loss_masks({**batch, "channel_weight": w}, "cpu")
    err = torch.rand(3, 16, layout.dim)
    hand = (err * channels[:, None]).sum() / (16 * channels.sum())
    assert channels[0, :5].eq(0).all() and channels[1, :5].eq(4).all()   # the mask still masks
    assert torch.isclose(masked_mean(err, None, channels), hand)
    torch.manual_seed(0)
    model = build_policy(kind, layout, STATE_DIM, "tiny")
    plain = model.compute_loss(batch, generator=torch.Generator().manual_seed(3))[0]
    same = model.compute_loss({**batch, "channel_weight": torch.ones(layout.dim)},
                              generator=torch.Generator().manual_seed(3))[0]
    moved = model.compute_loss({**batch, "channel_weight": w}, generator=torch.Generator().manual_seed(3))[0]
    assert torch.isclose(plain, same) and not torch.isclose(plain, moved)
    out = train(model, dataset, replace(FAST, steps=4, group_weights=(("move", 4.0),)), tmp_path)
    assert out["step"] == 4 and torch.isfinite(torch.tensor(out["train_loss"]))
    with pytest.raises(ValueError, match="unknown action group 'base'.*move, head, waist, manip"):
        group_channel_weights(layout, (("base", 2.0),))
    with pytest.raises(ValueError, match="positive and finite"):
        group_channel_weights(layout, (("move", float("nan")),))


class _Episodes:
    """A stand-in dataset of whole episodes from named folders (10 items each)."""

    def __init__(self, folders: dict[str, int]):
        self.episode_sources = [name for name, n in folders.items() for _ in range(n)]
        self.item_episodes = np.repeat(np.arange(len(self.episode_sources)), 10)

    def __len__(self):
        return len(self.item_episodes)


def _held(ds, **kw):
    from policies.train import held_out_episodes, split_dataset
    _, val = split_dataset(ds, 0.1, 0, **kw)
    return [ds.episode_sources[e] + f"/{e - ds.episode_sources.index(ds.episode_sources[e])}"
            for e in held_out_episodes(val)]


def test_validation_holds_out_a_share_of_each_folder_stable_as_folders_are_added():
    base = _held(_Episodes({"clean": 30, "dart": 20, "takeover": 9}))
    assert sorted(h.split("/")[0] for h in base) == ["clean"] * 3 + ["dart"] * 2   # 9 episodes: all train
    grown = _held(_Episodes({"clean": 30, "more": 40, "dart": 20, "takeover": 9}))
    assert set(base) < set(grown) and sum(h.startswith("more/") for h in grown) == 4
    assert len(_held(_Episodes({"a": 3, "b": 2}))) == 1            # too small to share: one from the largest
    assert len(_held(_Episodes({"a": 30, "b": 9}), val_episodes=2)) == 2   # an explicit count: one draw
    old = _held(_Episodes({"a": 30, "b": 9}), by_source=False)     # runs from before: one draw of 10 %
    assert len(old) == 4
