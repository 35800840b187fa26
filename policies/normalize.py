"""Normalization statistics for state and actions, shipped with every checkpoint.

Models see normalized tensors; :class:`Normalizer` maps raw robot units in and out. Modes:
``meanstd`` ((x - mean) / std) or ``quantile`` (q01..q99 mapped to [-1, 1]). Asking for a key
without statistics, or a tensor whose last dimension differs from the statistics, raises
(silently skipping normalization is a known bug class of VLA code bases).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import torch

MODES = ("meanstd", "quantile")
STD_FLOOR = 1e-3
UNSEEN_SCALE = 1e9          # the scale of an entry the model is not to see (Normalizer.without)


@dataclass(frozen=True)
class FeatureStats:
    mean: np.ndarray
    std: np.ndarray
    q01: np.ndarray
    q99: np.ndarray

    @classmethod
    def from_samples(cls, x: np.ndarray) -> "FeatureStats":
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.asarray(x).shape[-1])
        return cls(x.mean(0), x.std(0), np.quantile(x, 0.01, axis=0),
                   np.quantile(x, 0.99, axis=0))

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    def to_dict(self) -> dict[str, list[float]]:
        return {k: np.asarray(getattr(self, k), dtype=float).tolist()
                for k in ("mean", "std", "q01", "q99")}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FeatureStats":
        missing = {"mean", "std", "q01", "q99"} - set(d)
        if missing:
            raise KeyError(f"normalization statistics lack fields {sorted(missing)}")
        arrs = {k: np.asarray(d[k], dtype=np.float64) for k in ("mean", "std", "q01", "q99")}
        dims = {a.shape for a in arrs.values()}
        if len(dims) != 1:
            raise ValueError(f"normalization statistics have inconsistent shapes {dims}")
        return cls(**arrs)


class Normalizer:
    """Args:
        stats: per key ("state", "actions", ...) statistics.
        modes: per key mode; keys absent here use ``meanstd``.
    """

    def __init__(self, stats: Mapping[str, FeatureStats], modes: Mapping[str, str] | None = None):
        self.stats = dict(stats)
        self.modes = {k: (modes or {}).get(k, "meanstd") for k in self.stats}
        for k, m in self.modes.items():
            if m not in MODES:
                raise ValueError(f"unknown normalization mode {m!r} for {k!r}")

    def _affine(self, key: str, like: torch.Tensor):
        if key not in self.stats:
            raise KeyError(f"no normalization statistics for {key!r}; have {sorted(self.stats)}")
        s = self.stats[key]
        if like.shape[-1] != s.dim:
            raise ValueError(f"{key!r} has last dimension {like.shape[-1]}, statistics have "
                             f"{s.dim}")
        if self.modes[key] == "meanstd":
            center, scale = s.mean, np.maximum(s.std, STD_FLOOR)
        else:
            center, scale = (s.q99 + s.q01) / 2, np.maximum((s.q99 - s.q01) / 2, STD_FLOOR)
        t = lambda a: torch.as_tensor(a, dtype=like.dtype, device=like.device)  # noqa: E731
        return t(center), t(scale)

    def normalize(self, key: str, x):
        xt = torch.as_tensor(x, dtype=torch.float32) if not torch.is_tensor(x) else x.float()
        c, s = self._affine(key, xt)
        out = (xt - c) / s
        return out if torch.is_tensor(x) else out.numpy()

    def unnormalize(self, key: str, x):
        xt = torch.as_tensor(x, dtype=torch.float32) if not torch.is_tensor(x) else x.float()
        c, s = self._affine(key, xt)
        out = xt * s + c
        return out if torch.is_tensor(x) else out.numpy()

    def normalize_batch(self, batch: Mapping[str, Any], keys: Iterable[str] = ("state", "actions")
                        ) -> dict[str, Any]:
        """A copy of the batch with ``keys`` normalized (each must be present)."""
        out = dict(batch)
        for k in keys:
            if k in batch:
                out[k] = self.normalize(k, batch[k])
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"modes": dict(self.modes),
                "stats": {k: v.to_dict() for k, v in self.stats.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], required: Iterable[str] = ()) -> "Normalizer":
        if "stats" not in d:
            raise KeyError("normalization file has no 'stats' entry")
        norm = cls({k: FeatureStats.from_dict(v) for k, v in d["stats"].items()},
                   d.get("modes"))
        norm.require(required)
        return norm

    def extended(self, key: str, other: "Normalizer") -> "Normalizer":
        """A copy whose `key` statistics keep this normalizer's for its dimensions and take
        `other`'s for the dimensions beyond them (a model given more state inputs keeps the
        units its trained ones were learned in)."""
        mine, theirs = self.stats[key], other.stats[key]
        if theirs.dim <= mine.dim:
            raise ValueError(f"{key!r}: {theirs.dim} dimensions do not extend {mine.dim}")
        joined = FeatureStats(*(np.concatenate([getattr(mine, f), getattr(theirs, f)[mine.dim:]])
                                for f in ("mean", "std", "q01", "q99")))
        return Normalizer({**self.stats, key: joined}, self.modes)

    def with_channels(self, key: str, other: "Normalizer", channels: Sequence[int]) -> "Normalizer":
        """A copy whose `key` statistics take `other`'s for the dimensions `channels` (channels
        relabelled into other units, e.g. a goal-space base) and keep this one's elsewhere."""
        mine, theirs = self.stats[key], other.stats[key]
        if theirs.dim != mine.dim:
            raise ValueError(f"{key!r}: {theirs.dim} dimensions, these statistics have {mine.dim}")
        idx = list(channels)
        fields = {}
        for f in ("mean", "std", "q01", "q99"):
            a = np.array(getattr(mine, f), dtype=np.float64, copy=True)
            a[idx] = np.asarray(getattr(theirs, f))[idx]
            fields[f] = a
        return Normalizer({**self.stats, key: FeatureStats(**fields)}, self.modes)

    def without(self, key: str, channels: Sequence[int]) -> "Normalizer":
        """A copy that normalizes the dimensions `channels` of `key` to zero, whatever their
        value (mean 0, scale UNSEEN_SCALE): the model trained and run with it never sees them
        (e.g. the measured base velocity, which demonstrations tie to the distance still to walk)."""
        s = self.stats[key]
        idx = list(channels)
        fields = {f: np.array(getattr(s, f), dtype=np.float64, copy=True) for f in ("mean", "std", "q01", "q99")}
        for f, v in (("mean", 0.0), ("std", UNSEEN_SCALE), ("q01", -UNSEEN_SCALE), ("q99", UNSEEN_SCALE)):
            fields[f][idx] = v
        return Normalizer({**self.stats, key: FeatureStats(**fields)}, self.modes)

    def unseen(self, key: str) -> list[int]:
        """The dimensions of `key` that `without` hid."""
        return [int(i) for i in np.flatnonzero(np.asarray(self.stats[key].std) >= UNSEEN_SCALE)]

    def require(self, keys: Iterable[str], dims: Mapping[str, int] | None = None) -> None:
        """Raise unless statistics exist for ``keys`` (with the given dimensions)."""
        missing = [k for k in keys if k not in self.stats]
        if missing:
            raise KeyError(f"normalization statistics missing for {missing}; have "
                           f"{sorted(self.stats)}")
        for k, d in (dims or {}).items():
            if self.stats[k].dim != d:
                raise ValueError(f"normalization statistics for {k!r} have dimension "
                                 f"{self.stats[k].dim}, expected {d}")


def compute_stats(dataset, modes: Mapping[str, str] | None = None,
                  max_items: int | None = None) -> Normalizer:
    """Statistics of "state" and of the valid (unpadded) "actions" steps of a dataset."""
    n = len(dataset) if max_items is None else min(len(dataset), max_items)
    states, actions = [], []
    for i in range(n):
        item = dataset[i]
        states.append(np.asarray(item["state"], dtype=np.float64))
        a = np.asarray(item["actions"], dtype=np.float64)
        m = item.get("action_mask")
        actions.append(a if m is None else a[np.asarray(m, dtype=bool)])
    return Normalizer({"state": FeatureStats.from_samples(np.stack(states)),
                       "actions": FeatureStats.from_samples(np.concatenate(actions))}, modes)
