"""A plain training loop for every policy kind, usable by a CLI.

``train(model, dataset, cfg, out_dir, resume=True)``: AdamW, linear warmup then cosine decay,
gradient clipping, EMA weights (checkpoints store the EMA weights for inference and the raw
weights + optimizer for resume), a held-out validation loss (EMA weights, fixed noise seed),
periodic checkpoints under ``out_dir/checkpoints`` with resume from the latest, TensorBoard
scalars under ``out_dir/tb`` (skipped with a warning when tensorboard is missing) and a tqdm
progress bar. The dataset yields the dict items of :mod:`policies.synthetic`; raw units are
normalized with statistics computed on the training split (or given) and saved with
every checkpoint.
"""

from __future__ import annotations

import math
import shutil
import warnings
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler, Subset

from . import checkpoint as ckpt
from .augment import AugmentConfig, augment_images, drop_images
from .normalize import Normalizer, compute_stats


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 1000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-2
    warmup_steps: int = 100
    min_lr_ratio: float = 0.1
    grad_clip: float = 1.0
    ema_decay: float = 0.999          # 0 disables EMA
    val_fraction: float = 0.1         # of the episodes (whole episodes held out), or of the items
    val_episodes: int | None = None   # held-out episodes (overrides val_fraction when the data has episodes)
    val_by_source: bool = True        # val_fraction of each source folder, by the folder's own seed
    augment: bool = True              # random shift, brightness and contrast on training images
    image_dropout: float = 0.0        # fraction of training images replaced by grey (oracle variants)
    grasp_focus: float = 1.0          # recorded: the weight of grasp decisions in the passed item_weights
    stop_focus: float = 1.0           # recorded: the weight of the decisions before each stop of the walk
    source_weights: tuple[tuple[str, float], ...] = ()   # recorded: sampling weight per dataset folder
    group_weights: tuple[tuple[str, float], ...] = ()   # loss weight per action group, e.g. (("move", 4.0),)
    val_every: int = 200
    val_batches: int = 4
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    log_every: int = 25
    seed: int = 0
    num_workers: int = 0
    robot: str = "unknown"
    tensorboard: bool = True
    progress: bool = True
    device: str = "cpu"


def group_channel_weights(layout, group_weights) -> torch.Tensor:
    """The (D,) loss weight of every action channel: its group's weight in `group_weights`
    (name, weight) pairs, 1 for the groups not named. Unknown groups and weights that are not
    positive and finite are refused."""
    w = torch.ones(layout.dim)
    for name, weight in group_weights:
        if name not in layout.groups:
            raise ValueError(f"unknown action group {name!r} for a loss weight; the groups are "
                             f"{', '.join(layout.groups)}")
        if not (math.isfinite(weight) and weight > 0):
            raise ValueError(f"the loss weight of group {name!r} must be positive and finite, got {weight}")
        a, b = layout.groups[name]
        w[a:b] = float(weight)
    return w


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warmup to 1, then cosine decay to ``min_lr_ratio`` at ``cfg.steps``."""
    if step < cfg.warmup_steps:
        return (step + 1) / max(1, cfg.warmup_steps)
    frac = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    cos = 0.5 * (1 + math.cos(math.pi * min(1.0, frac)))
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * cos


class EMA:
    """Exponential moving average of a model's floating-point state (with decay warmup)."""

    def __init__(self, model: nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for k, v in model.state_dict().items():
            if v.dtype.is_floating_point:
                self.shadow[k].mul_(d).add_(v.detach(), alpha=1 - d)
            else:
                self.shadow[k].copy_(v)

    def swap(self, model: nn.Module) -> dict[str, torch.Tensor]:
        """Load EMA weights into the model; returns the raw weights to restore."""
        raw = {k: v.detach().clone() for k, v in model.state_dict().items()}
        model.load_state_dict(self.shadow)
        return raw


def _held_out_count(n: int, fraction: float, count: int | None) -> int:
    if count is not None:
        if not 0 <= count < n:
            raise ValueError(f"cannot hold out {count} of {n} episodes for validation (need 0 <= N < {n})")
        return count
    return max(1, int(round(n * fraction))) if fraction > 0 and n >= 2 else 0


def split_dataset(dataset: Dataset, val_fraction: float, seed: int, val_episodes: int | None = None,
                  by_source: bool = True):
    """(train, validation) subsets. A dataset of episodes (with ``item_episodes``, the episode of
    every item) is split by whole episodes, so validation never sees a neighbour of a training
    frame; other datasets are split by items.

    With ``by_source`` and a dataset that names the source of every episode (``episode_sources``,
    e.g. its folder), each source holds out ``floor(fraction x its episodes)`` drawn by a seed of
    its own name: adding a folder leaves the others' held-out episodes as they were, and a small
    folder (a takeover round of a few episodes) gives all of them to training. An explicit
    ``val_episodes`` count (or ``by_source=False``, runs from before this split) draws from all
    episodes at once."""
    rng = np.random.default_rng(seed)
    episodes = getattr(dataset, "item_episodes", None)
    if episodes is None:
        n = len(dataset)
        n_val = _held_out_count(n, val_fraction, None)
        perm = rng.permutation(n).tolist()
        return Subset(dataset, perm[n_val:]), (Subset(dataset, perm[:n_val]) if n_val else None)
    episodes = np.asarray(episodes)
    n_eps = int(episodes.max()) + 1 if len(episodes) else 0
    sources = getattr(dataset, "episode_sources", None)
    if by_source and val_episodes is None and sources is not None:
        held = _held_out_by_source(list(sources), val_fraction, seed)
    else:
        held = rng.permutation(n_eps)[:_held_out_count(n_eps, val_fraction, val_episodes)]
    is_val = np.isin(episodes, held)
    train_items, val_items = np.flatnonzero(~is_val).tolist(), np.flatnonzero(is_val).tolist()
    return Subset(dataset, train_items), (Subset(dataset, val_items) if val_items else None)


def _held_out_by_source(sources: list[str], fraction: float, seed: int) -> list[int]:
    """Episodes held out: floor(fraction x n) of each source's n, each source drawn by its own
    seed; at least one (from the largest source) when nothing else is held and there are two."""
    if fraction <= 0:
        return []
    groups: dict[str, list[int]] = {}
    for e, name in enumerate(sources):
        groups.setdefault(name, []).append(e)
    def rng(name: str) -> np.random.Generator:          # a source's own draw: stable as sources are added
        return np.random.default_rng([seed, zlib.crc32(name.encode())])

    held = []
    for name, eps in sorted(groups.items()):
        held += rng(name).permutation(eps)[:int(len(eps) * fraction)].tolist()
    if not held and len(sources) >= 2:
        name, eps = max(sorted(groups.items()), key=lambda kv: len(kv[1]))
        held = [int(rng(name).choice(eps))]
    return sorted(held)


def _subset_weights(item_weights: np.ndarray | None, subset: Dataset) -> np.ndarray | None:
    """The weights of a subset's items (weights given for the dataset it indexes)."""
    if item_weights is None:
        return None
    return np.asarray(item_weights)[np.asarray(subset.indices)] if isinstance(subset, Subset) else item_weights


def held_out_episodes(subset: Subset | None) -> list[int]:
    """Episodes (indices into the dataset's episode list) of a validation subset."""
    if subset is None:
        return []
    episodes = np.asarray(subset.dataset.item_episodes)[np.asarray(subset.indices, dtype=int)]
    return sorted(set(episodes.tolist()))


class StepBatchSampler(Sampler):
    """Batch of step s = the first ``batch_size`` of a permutation seeded by (seed, s), so a
    resumed run sees exactly the batches the uninterrupted run would have seen. With
    ``weights`` (one per item) the batch is drawn without replacement in proportion to them."""

    def __init__(self, n: int, batch_size: int, seed: int, start: int, stop: int,
                 weights: np.ndarray | None = None):
        self.n, self.bs, self.seed, self.start, self.stop = n, min(batch_size, n), seed, start, stop
        self.weights = None if weights is None else torch.as_tensor(np.asarray(weights, dtype=np.float64))
        if self.weights is not None and (len(self.weights) != n or not bool(torch.all(self.weights > 0))):
            raise ValueError(f"sampling weights: need {n} positive values, got {len(self.weights)}")

    def __iter__(self) -> Iterator[list[int]]:
        for s in range(self.start, self.stop):
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + s)
            if self.weights is None:
                yield torch.randperm(self.n, generator=g)[: self.bs].tolist()
            else:
                yield torch.multinomial(self.weights, self.bs, replacement=False, generator=g).tolist()

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


@torch.no_grad()
def validation_metrics(model: nn.Module, loader: DataLoader, normalizer: Normalizer,
                       max_batches: int, seed: int = 1234) -> dict[str, float]:
    """Mean loss, and mean of every other figure the loss reports, over the first batches with
    a fixed generator (deterministic)."""
    was_training = model.training
    model.eval()
    g = torch.Generator().manual_seed(seed)
    records = []
    for i, batch in enumerate(loader):
        if i >= max_batches:
            break
        loss, info = model.compute_loss(normalizer.normalize_batch(batch), generator=g)
        records.append({**info, "loss": float(loss)})
    model.train(was_training)
    if not records:
        return {"loss": float("nan")}
    return {k: float(np.mean([r[k] for r in records])) for k in records[0]}


def _writer(out_dir: Path, enabled: bool):
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception as e:  # tensorboard not installed
        warnings.warn(f"TensorBoard logging skipped: {e}")
        return None
    return SummaryWriter(str(out_dir / "tb"))


def _probe_progress(history: list[dict]) -> tuple[float, int]:
    """Best probe score so far and validations since it improved, from the logged history."""
    best, stale = math.inf, 0
    for h in history:
        if "probe_score" in h:
            if h["probe_score"] < best:
                best, stale = h["probe_score"], 0
            else:
                stale += 1
    return best, stale


def train(model: nn.Module, dataset: Dataset, cfg: TrainConfig, out_dir: str | Path,
          resume: bool = True, normalizer: Normalizer | None = None,
          val_dataset: Dataset | None = None, probe: Callable | None = None,
          patience: int | None = None, item_weights: np.ndarray | None = None) -> dict[str, Any]:
    """Train ``model`` (any policy with ``compute_loss``) and checkpoint into ``out_dir``.

    ``probe(model, normalizer) -> dict`` (with a ``score_m`` to minimise, e.g. open-loop errors in
    robot units on held-out episodes) runs on the EMA weights at every validation; the best
    weights so far are kept in ``out_dir/best`` (which loading a run prefers), and with
    ``patience`` training stops after that many validations without improvement.

    ``item_weights`` (one per item of ``dataset``, or of the dataset it is a ``Subset`` of) draws
    batches in proportion to them, e.g. to oversample the grasps.

    Returns a summary dict: step, train_loss (mean of the last log window), val_loss,
    checkpoint (path of the last one), history (list of logged dicts), and with a probe
    best_step, best_probe and stopped_early.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    model.to(device).train()
    train_ds, val_ds = (dataset, val_dataset) if val_dataset is not None else \
        split_dataset(dataset, cfg.val_fraction, cfg.seed, cfg.val_episodes, cfg.val_by_source)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg))
    ema = EMA(model, cfg.ema_decay) if cfg.ema_decay > 0 else None
    step, history, window = 0, [], []     # window: the losses since the last logged record
    if not resume:
        shutil.rmtree(out_dir / "best", ignore_errors=True)    # a restart's best is its own
    latest = ckpt.list_checkpoints(out_dir) if resume else []
    if latest:
        meta = ckpt.read_meta(latest[-1])
        features = model.state_features or {ckpt.PROPRIO_KEY: int(model.state_dim)}
        ckpt.check_compatible(meta, model.layout, cfg.robot, features[ckpt.PROPRIO_KEY],
                              where=f"resume checkpoint {latest[-1]}", expect_features=features)
        state = ckpt.load_train_state(latest[-1])
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        if ema is not None and state.get("ema") is not None:
            ema.shadow = state["ema"]
        step, history = int(state["step"]), list(state.get("history", []))
        window = list(state.get("window", []))
        normalizer = ckpt.load(latest[-1]).normalizer
        torch.set_rng_state(state["torch_rng"])
    if normalizer is None:
        normalizer = compute_stats(train_ds)
    normalizer.require(("state", "actions"), {"state": model.state_dim,
                                              "actions": model.action_dim})

    # loaders get their own generators: iterating one must not consume the global RNG
    batches = iter(DataLoader(train_ds, num_workers=cfg.num_workers,
                              generator=torch.Generator().manual_seed(cfg.seed), batch_sampler=
                              StepBatchSampler(len(train_ds), cfg.batch_size, cfg.seed, step,
                                               cfg.steps, _subset_weights(item_weights, train_ds))))
    val_loader = (DataLoader(val_ds, batch_size=cfg.batch_size, shuffle=False,
                             generator=torch.Generator().manual_seed(cfg.seed))
                  if val_ds is not None else None)
    writer = _writer(out_dir, cfg.tensorboard)
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=cfg.steps, initial=step, desc=f"train {model.kind}", leave=False)
    val_loss = float("nan")
    last_path = latest[-1] if latest else None
    best_score, stale = _probe_progress(history)
    stopped_early = patience is not None and stale >= patience > 0

    def save(at_step: int) -> Path:
        weights = ema.shadow if ema is not None else model.state_dict()
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(),
                 "scheduler": sched.state_dict(), "step": at_step,
                 "ema": ema.shadow if ema is not None else None, "history": history, "window": window,
                 "torch_rng": torch.get_rng_state()}
        p = ckpt.save_checkpoint(out_dir / "checkpoints" / f"step_{at_step:08d}", model,
                                 normalizer, cfg.robot, at_step, weights, state,
                                 {"train_config": asdict(cfg)})
        for old in ckpt.list_checkpoints(out_dir)[:-cfg.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)
        return p

    augment = AugmentConfig() if cfg.augment else None
    channel_weight = group_channel_weights(model.layout, cfg.group_weights) if cfg.group_weights else None
    while step < cfg.steps and not stopped_early:
        batch = next(batches)
        if augment is not None and torch.is_tensor(batch.get("image")):
            g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step + 7)   # per step: resumable
            batch["image"] = augment_images(batch["image"], augment, g)
        if cfg.image_dropout > 0 and torch.is_tensor(batch.get("image")):
            g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step + 11)
            batch["image"] = drop_images(batch["image"], cfg.image_dropout, g)
        batch = normalizer.normalize_batch(batch)
        if channel_weight is not None:
            batch["channel_weight"] = channel_weight
        loss, info = model.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
        opt.step()
        sched.step()
        if ema is not None:
            ema.update(model, step)
        step += 1
        window.append(info["loss"])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{info['loss']:.4f}")
        if step % cfg.log_every == 0 or step == cfg.steps:
            rec = {"step": step, "loss": float(np.mean(window)), "grad_norm": grad_norm,
                   "lr": sched.get_last_lr()[0],
                   **{k: v for k, v in info.items() if k != "loss"}}
            history.append(rec)
            window = []
            if writer is not None:
                for k, v in rec.items():
                    if k != "step":
                        writer.add_scalar(f"train/{k}", v, step)
        if val_loader is not None and (step % cfg.val_every == 0 or step == cfg.steps):
            raw = ema.swap(model) if ema is not None else None
            val = validation_metrics(model, val_loader, normalizer, cfg.val_batches)
            val_loss = val.pop("loss")
            rec = {"step": step, "val_loss": val_loss, **{f"val_{k}": v for k, v in val.items()}}
            if probe is not None:
                metrics = probe(model, normalizer)
                rec.update({f"probe/{k}": v for k, v in metrics.items()}, probe_score=metrics["score_m"])
                if metrics["score_m"] < best_score:
                    best_score, stale = metrics["score_m"], 0
                    ckpt.save_checkpoint(out_dir / "best", model, normalizer, cfg.robot, step, model.state_dict(),
                                         None, {"train_config": asdict(cfg), "probe": metrics})
                else:
                    stale += 1
                stopped_early = patience is not None and stale >= patience > 0
            if raw is not None:
                model.load_state_dict(raw)
            history.append(rec)
            if writer is not None:
                for k, v in rec.items():
                    if k != "step":
                        writer.add_scalar(f"val/{k}" if "/" not in k else k, v, step)
        if step % cfg.checkpoint_every == 0 or step == cfg.steps or stopped_early:
            last_path = save(step)
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    train_losses = [h["loss"] for h in history if "loss" in h]
    extra = {}
    if probe is not None:
        probed = [h for h in history if "probe_score" in h]
        best = min(probed, key=lambda h: h["probe_score"]) if probed else None
        extra = {"best_step": best["step"] if best else None, "stopped_early": stopped_early,
                 "best_probe": {k[6:]: v for k, v in best.items() if k.startswith("probe/")} if best else None}
    return {"step": step, **extra, "train_loss": train_losses[-1] if train_losses else float("nan"),
            "first_train_loss": train_losses[0] if train_losses else float("nan"),
            "val_loss": val_loss, "checkpoint": str(last_path) if last_path else None,
            "history": history, "normalizer": normalizer}
