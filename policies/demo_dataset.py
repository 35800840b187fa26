"""Torch dataset over LeRobot v3 demonstration folders (torch + numpy + pyarrow + PyAV); the
format and its writer are :mod:`policies.lerobot`.

Items follow the training contract of :mod:`policies.synthetic` (consumed by
:mod:`policies.train`): {"image": uint8 (H,W,3), "state": float32 (S,), "instruction": str,
"actions": float32 (horizon, A), "action_mask": bool (horizon,), "episode_index": int,
"frame_index": int}, "channel_mask": bool (A,) once :meth:`DemoDataset.skip_channels` has taken
channels of some episodes out of training, and "aux": float32 (X,) with `aux_features`. The
chunk starts at the item's frame; past the episode end it repeats the last action and the mask
is False (as LeRobot pads).

State, action and task columns of every episode are loaded at construction; each episode's
video is decoded whole on first use and kept in an LRU cache bounded by ``cache_bytes``.
Use :meth:`DemoDataset.compute_normalizer` rather than ``normalize.compute_stats`` on this
dataset: it gives the same statistics from the parquet data without decoding any video.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import av
import numpy as np
import pyarrow.parquet as pq
from torch.utils.data import Dataset

from .normalize import FeatureStats, Normalizer

STATE_KEY, ACTION_KEY = "observation.state", "action"
INDEX_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _read_json(path: Path) -> dict:
    """A JSON object from `path` (ValueError naming the file otherwise)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"cannot read {path}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"corrupt {path}: a JSON {type(data).__name__}, not an object")
    return data


def _vector(table, key: str) -> np.ndarray:
    """list<float> column -> (N, D) float32."""
    col = table.column(key).combine_chunks()
    flat = col.flatten().to_numpy(zero_copy_only=False).astype(np.float32)
    return flat.reshape(len(col), -1)


def decode_video(path: Path, start: float, stop: float, fps: float) -> np.ndarray:
    """RGB frames (T,H,W,3) of ``path`` whose timestamps lie in [start, stop)."""
    tol = 0.5 / fps
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        stream.thread_type = "AUTO"
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(stream)
                  if start - tol <= f.time < stop - tol]
    return np.stack(frames) if frames else np.zeros((0, 0, 0, 3), np.uint8)


def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> np.ndarray:
    """Per-column weighted quantile (inverted CDF) of (N, D) samples with weights (N,)."""
    order = np.argsort(x, axis=0, kind="stable")
    cw = np.cumsum(w[order], axis=0)
    k = np.minimum((cw < q * cw[-1]).sum(0), len(x) - 1)
    return np.take_along_axis(x, order, 0)[k, np.arange(x.shape[1])]


def aggregate_stats(parts: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Count-weighted combination of stats.json entries (min/max/mean/std/count)."""
    a = [{k: np.asarray(v, np.float64) for k, v in p.items()} for p in parts]
    n = np.array([p["count"].reshape(-1)[0] for p in a])
    n = n.reshape(-1, *([1] * a[0]["mean"].ndim))
    means = np.stack([p["mean"] for p in a])
    mean = (n * means).sum(0) / n.sum()
    var = (n * (np.stack([p["std"] for p in a]) ** 2 + (means - mean) ** 2)).sum(0) / n.sum()
    return {"min": np.min([p["min"] for p in a], 0), "max": np.max([p["max"] for p in a], 0),
            "mean": mean, "std": np.sqrt(var), "count": np.array([int(n.sum())])}


class _Root:
    """One LeRobot v3 folder: info, tasks, episode rows and per-episode tabular data."""

    def __init__(self, path: Path):
        self.path = path
        info_path = path / "meta" / "info.json"
        if not info_path.exists():
            raise ValueError(f"{path} is not a LeRobot dataset (no meta/info.json)")
        self.info = _read_json(info_path)
        try:
            feats = self.info["features"]
            self.state_names = feats[STATE_KEY]["names"]
            self.action_names = feats[ACTION_KEY]["names"]
            self.extra_keys = [k for k, f in feats.items() if f["dtype"] == "float32"
                               and k not in (STATE_KEY, ACTION_KEY, "timestamp")]
        except (KeyError, TypeError, AttributeError) as e:
            raise ValueError(f"malformed {info_path}: features: {e!r}") from None
        try:
            tasks = pq.read_table(path / "meta" / "tasks.parquet").to_pylist()
            self.tasks = {r["task_index"]: r["task"] for r in tasks}
            files = sorted((path / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
            rows = [r for p in files for r in pq.read_table(p).to_pylist()]
            self.rows = sorted(rows, key=lambda r: r["episode_index"])
        except (OSError, KeyError, ValueError) as e:      # pyarrow.ArrowInvalid is a ValueError
            raise ValueError(f"{path}: unreadable meta/tasks.parquet or meta/episodes: {e}") from None

    def file(self, kind: str, row: dict, image_key: str) -> Path:
        if kind == "data":
            return self.path / self.info["data_path"].format(
                chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        v = f"videos/{image_key}"
        return self.path / self.info["video_path"].format(
            video_key=image_key, chunk_index=row[f"{v}/chunk_index"],
            file_index=row[f"{v}/file_index"])

    def table(self, row: dict, columns: list[str] | None = None):
        """The episode's frames as a pyarrow table, sorted by frame index."""
        t = pq.read_table(self.file("data", row, ""), columns=columns,
                          filters=[("episode_index", "=", row["episode_index"])])
        if t.num_rows != row["length"]:
            raise ValueError(f"{self.path} episode {row['episode_index']}: data has "
                             f"{t.num_rows} frames, meta says {row['length']}")
        return t.sort_by("frame_index")


class DemoDataset(Dataset):
    """All frames of all episodes of one or more LeRobot v3 roots.

    Args:
        roots: dataset folder(s); they must agree on fps, state/action names and image shape.
        horizon: length of the action chunk of each item.
        image_key: video feature giving the item's image.
        cache_frames: keep decoded episodes in an LRU cache (else decode on every item).
        cache_bytes: bound of that cache (the most recent episode is always kept).
        state_features: float vector features concatenated, in order, into each item's
            "state" (default: the proprioception alone; the oracle-perception variant adds
            ``observation.privileged.oracle``).
        action_map, action_names: relabel each episode's actions (T, A) -> (T, A') at load, e.g.
            into hand space (``controllers.hand_space``), with the new channels' names.
        map_features: float vector features the relabelling also reads: ``action_map(action,
            {key: (T, D) array})`` (e.g. the pelvis poses a goal-space base needs).
        aux_features: float vector features concatenated into each item's "aux", a training-only
            target the model does not read (e.g. the oracle numbers a vision model's perception
            head learns to predict).
    """

    def __init__(self, roots: str | Path | Iterable[str | Path], horizon: int = 100, *,
                 image_key: str = "observation.images.head", cache_frames: bool = True,
                 cache_bytes: int = 512 * 2**20, state_features: Sequence[str] = (STATE_KEY,),
                 action_map: Callable[[np.ndarray], np.ndarray] | None = None,
                 action_names: Sequence[str] | None = None, aux_features: Sequence[str] = (),
                 map_features: Sequence[str] = ()):
        paths = [roots] if isinstance(roots, (str, Path)) else list(roots)
        if not paths:
            raise ValueError("DemoDataset needs at least one root")
        self.state_keys, self.aux_keys = list(state_features), list(aux_features)
        self.map_keys = list(map_features)
        if self.map_keys and action_map is None:
            raise ValueError("map_features are read by an action_map; none given")
        if not self.state_keys or self.state_keys[0] != STATE_KEY:
            raise ValueError(f"state_features must start with {STATE_KEY!r}, got {self.state_keys}")
        if (action_map is None) != (action_names is None):
            raise ValueError("action_map and action_names go together")
        self.action_map = action_map
        self._action_names = None if action_names is None else list(action_names)
        self.horizon, self.image_key = int(horizon), image_key
        self.cache_frames, self.cache_bytes = cache_frames, int(cache_bytes)
        self._roots = [_Root(Path(p)) for p in paths]
        self._check_agree()
        self._eps = [self._load_episode(i, r) for i, root in enumerate(self._roots)
                     for r in root.rows]
        self._starts = np.cumsum([0] + [len(e["action"]) for e in self._eps])
        # The episode (index into `episodes`) of every item: validation holds out whole episodes.
        self.item_episodes = np.repeat(np.arange(len(self._eps)), np.diff(self._starts))
        # The folder of every episode: validation holds out a share of each (policies.train.split_dataset).
        self.episode_sources = [self._roots[e["root"]].path.name for e in self._eps]
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._channel_masks: dict[int, np.ndarray] = {}

    # -- construction

    def _check_agree(self) -> None:
        first = self._roots[0]
        if self.image_key not in first.info["features"]:
            raise ValueError(f"{first.path} has no feature {self.image_key!r}")
        key0 = lambda r: {"fps": r.info["fps"], "state names": r.state_names,  # noqa: E731
                         "action names": r.action_names,
                         "image shape": r.info["features"].get(self.image_key, {}).get("shape")}
        for root in self._roots:
            feats = root.info["features"]
            for role, keys in (("state_features", self.state_keys), ("aux_features", self.aux_keys),
                               ("map_features", self.map_keys)):
                missing = [k for k in keys if k not in feats or feats[k]["dtype"] != "float32"]
                if missing:
                    raise ValueError(f"{root.path} has no float feature {missing[0]!r} ({role}); "
                                     f"recollect it with this code's `haf-drake collect`")
        key = lambda r: {**key0(r), "state features": [r.info["features"][k]["names"]  # noqa: E731
                                                          for k in self.state_keys]}
        ref = key(first)
        for root in self._roots[1:]:
            for field, value in key(root).items():
                if value != ref[field]:
                    raise ValueError(f"datasets disagree on {field}: {first.path} has "
                                     f"{ref[field]!r}, {root.path} has {value!r}")

    def _load_episode(self, root_index: int, row: dict) -> dict:
        root = self._roots[root_index]
        keys = list(dict.fromkeys([*self.state_keys, *self.aux_keys, *self.map_keys]))
        t = root.table(row, [*keys, ACTION_KEY, "task_index", "frame_index"])
        state = np.concatenate([_vector(t, k) for k in self.state_keys], axis=1)
        aux = np.concatenate([_vector(t, k) for k in self.aux_keys], axis=1) if self.aux_keys else None
        action = _vector(t, ACTION_KEY)
        if self.action_map is not None:
            extra = {k: _vector(t, k) for k in self.map_keys}
            mapped = self.action_map(action, extra) if self.map_keys else self.action_map(action)
            action = np.asarray(mapped, np.float32)
            if action.shape[1] != len(self._action_names):
                raise ValueError(f"action_map gives {action.shape[1]} channels, action_names "
                                 f"has {len(self._action_names)}")
        return {"root": root_index, "row": row, "state": state, "aux": aux,
                "action": action, "task_index": t.column("task_index").to_numpy()}

    # -- properties

    @property
    def fps(self) -> int:
        return self._roots[0].info["fps"]

    @property
    def state_dim(self) -> int:
        return sum(self.state_features.values())

    @property
    def state_features(self) -> dict[str, int]:
        """Each feature of the items' "state", in order, with its width."""
        feats = self._roots[0].info["features"]
        return {k: int(feats[k]["shape"][0]) for k in self.state_keys}

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    @property
    def state_names(self) -> list[str]:
        feats = self._roots[0].info["features"]
        return [n for k in self.state_keys for n in feats[k]["names"]]

    @property
    def recorded_action_names(self) -> list[str]:
        """The action channels as the datasets hold them (before any `action_map`)."""
        return list(self._roots[0].action_names)

    @property
    def action_names(self) -> list[str]:
        """The items' action channels: the datasets' own, or those of `action_map`."""
        return list(self._action_names or self.recorded_action_names)

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return tuple(self._roots[0].info["features"][self.image_key]["shape"])

    @property
    def decoded_bytes(self) -> int:
        """Memory the decoded frames of every episode take (what a cache must hold so that
        random batches never decode an episode twice)."""
        return len(self) * int(np.prod(self.image_shape))

    @property
    def episodes(self) -> list[dict]:
        """One dict per episode (meta/episodes row without its stats columns, ``info``
        parsed), plus ``root``; indexed like :meth:`episode_arrays`."""
        out = []
        for e in self._eps:
            row = {k: v for k, v in e["row"].items() if not k.startswith("stats/")}
            row["info"] = json.loads(row.get("info") or "{}")
            out.append(row | {"root": str(self._roots[e["root"]].path)})
        return out

    @property
    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """meta/stats.json (combined count-weighted over roots), values as arrays."""
        per_root = [_read_json(r.path / "meta" / "stats.json") for r in self._roots]
        keys = [k for k in per_root[0] if all(k in s for s in per_root)]
        return {k: aggregate_stats([s[k] for s in per_root]) for k in keys}

    # -- items

    def __len__(self) -> int:
        return int(self._starts[-1])

    def item_index(self, ep: int, t: int) -> int:
        """The item of frame ``t`` of episode ``ep``."""
        return int(self._starts[ep]) + int(t)

    def _locate(self, i: int) -> tuple[int, int]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} frames")
        i %= len(self)
        ep = int(np.searchsorted(self._starts, i, side="right") - 1)
        return ep, i - int(self._starts[ep])

    def chunk(self, ep: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Actions (horizon, A) from step ``t`` of episode ``ep``, padded, and their mask."""
        action = self._eps[ep]["action"]
        idx = np.arange(t, t + self.horizon)
        return action[np.minimum(idx, len(action) - 1)], idx < len(action)

    def aux_values(self, items: Iterable[int]) -> np.ndarray:
        """The "aux" of the given items (N, X), read without decoding any video."""
        if not self.aux_keys:
            raise ValueError("this dataset was opened without aux_features")
        return np.stack([self._eps[ep]["aux"][t] for ep, t in map(self._locate, map(int, items))])

    def skip_channels(self, episodes: Iterable[int], channels: Sequence[str]) -> None:
        """Take the action `channels` (names of :attr:`action_names`) of `episodes` (indices
        into :attr:`episodes`) out of training: from now on every item carries a
        "channel_mask", False on those channels of those episodes' items."""
        names = self.action_names
        unknown = [c for c in channels if c not in names]
        if unknown:
            raise ValueError(f"unknown action channels {unknown}; the datasets have {names}")
        keep = np.array([n not in channels for n in names])
        for ep in episodes:
            if not 0 <= int(ep) < len(self._eps):
                raise IndexError(f"episode {ep} out of range for {len(self._eps)} episodes")
            self._channel_masks[int(ep)] = keep & self._channel_masks.get(int(ep), True)

    def __getitem__(self, i: int) -> dict:
        ep, t = self._locate(int(i))
        e = self._eps[ep]
        actions, mask = self.chunk(ep, t)
        item = {"image": self.frames(ep)[t].copy(), "state": e["state"][t].copy(),
                "instruction": self._roots[e["root"]].tasks[int(e["task_index"][t])],
                "actions": actions, "action_mask": mask,
                "episode_index": int(e["row"]["episode_index"]), "frame_index": t}
        if e["aux"] is not None:
            item["aux"] = e["aux"][t].copy()
        if self._channel_masks:
            item["channel_mask"] = self._channel_masks.get(ep, np.ones(len(self.action_names), bool)).copy()
        return item

    # -- video

    def frames(self, ep: int) -> np.ndarray:
        """Decoded frames (T,H,W,3) of episode ``ep`` (cached)."""
        if ep in self._cache:
            self._cache.move_to_end(ep)
            return self._cache[ep]
        frames = self._decode(ep)
        if self.cache_frames:
            self._cache[ep] = frames
            while len(self._cache) > 1 and sum(f.nbytes for f in self._cache.values()) > \
                    self.cache_bytes:
                self._cache.popitem(last=False)
        return frames

    def _decode(self, ep: int) -> np.ndarray:
        e = self._eps[ep]
        root, row, v = self._roots[e["root"]], e["row"], f"videos/{self.image_key}"
        path = root.file("video", row, self.image_key)
        frames = decode_video(path, row[f"{v}/from_timestamp"], row[f"{v}/to_timestamp"],
                              self.fps)
        if len(frames) != row["length"] or frames.shape[1:] != self.image_shape:
            raise ValueError(f"{path}: decoded {frames.shape} frames, episode "
                             f"{row['episode_index']} has {row['length']} of {self.image_shape}")
        return frames

    # -- whole episodes and statistics

    def episode_arrays(self, ep: int) -> dict[str, Any]:
        """Episode ``ep`` (index into :attr:`episodes`) whole: "state" (T,S), "action" (T,A),
        "frames" (T,H,W,3), "timestamp" (T,), "instruction", and each extra feature."""
        e = self._eps[ep]
        root = self._roots[e["root"]]
        table = root.table(e["row"], [*root.extra_keys, "timestamp", "frame_index"])
        return {"state": e["state"].copy(), "action": e["action"].copy(),
                "frames": self.frames(ep), "timestamp": table.column("timestamp").to_numpy(),
                "instruction": root.tasks[int(e["task_index"][0])],
                "episode_index": int(e["row"]["episode_index"]), "root": str(root.path),
                **{k: _vector(table, k) for k in root.extra_keys}}

    def compute_normalizer(self, indices: Iterable[int] | None = None,
                           modes: dict[str, str] | None = None) -> Normalizer:
        """The statistics ``normalize.compute_stats`` would give over items ``indices``
        (default all), without decoding video: state over the items' frames, actions over
        the valid steps of their chunks (each step weighted by how many chunks hold it)."""
        items = np.arange(len(self)) if indices is None else np.asarray(list(indices), int)
        if len(items) == 0:
            raise ValueError("no items to compute normalization statistics from")
        items %= len(self)
        eps = np.searchsorted(self._starts, items, side="right") - 1
        weights = np.zeros(len(self))
        np.add.at(weights, items, 1.0)                       # item starts a chunk ...
        ends = items + self.horizon
        np.add.at(weights, ends[ends < self._starts[eps + 1]], -1.0)  # ... that ends here
        for a, b in zip(self._starts[:-1], self._starts[1:]):  # running sum per episode
            weights[a:b] = np.cumsum(weights[a:b])
        state = np.concatenate([e["state"] for e in self._eps])[items].astype(np.float64)
        action = np.concatenate([e["action"] for e in self._eps]).astype(np.float64)
        keep = weights > 0
        return Normalizer({"state": FeatureStats.from_samples(state),
                           "actions": _weighted_stats(action[keep], weights[keep])}, modes)


def _weighted_stats(x: np.ndarray, w: np.ndarray) -> FeatureStats:
    mean = (w[:, None] * x).sum(0) / w.sum()
    std = np.sqrt((w[:, None] * (x - mean) ** 2).sum(0) / w.sum())
    return FeatureStats(mean, std, _weighted_quantile(x, w, 0.01), _weighted_quantile(x, w, 0.99))
