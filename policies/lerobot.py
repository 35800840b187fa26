"""Demonstration datasets in the LeRobot v3 layout (numpy + pyarrow + PyAV; no Drake).

Layout under ``root``::

    meta/info.json                        schema, totals, path templates, our ``haf_task``
    meta/stats.json                       per-feature min/max/mean/std/count over all frames
    meta/tasks.parquet                    task_index, task (the instruction)
    meta/episodes/chunk-CCC/file-FFF.parquet   one row per episode (one file per episode)
    data/chunk-CCC/file-FFF.parquet       the episode's frames (one file per episode)
    videos/observation.images.head/chunk-CCC/file-FFF.mp4

:class:`LeRobotWriter` appends one episode at a time, crash-safely: video and data go to
temporary names and are renamed, the episode's meta row is written last (it is the commit
point), then ``info.json``/``stats.json`` are rewritten atomically. Reopening a root deletes
files no episode row references, so an interrupted run leaves only complete episodes.
:func:`validate_dataset` checks a root; :class:`policies.demo_dataset.DemoDataset` reads it.
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterable

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .atomic import TMP_SUFFIX, write_atomic, write_text_atomic

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
IMAGE_KEY = "observation.images.head"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INDEX_KEYS = ("frame_index", "episode_index", "index", "task_index")
ENCODERS = ("libx264", "h264", "mpeg4")  # preference order
IMAGE_STAT_FRAMES = 64                   # frames per episode sampled for image stats
_VID = f"videos/{IMAGE_KEY}"


class DatasetError(RuntimeError):
    """A dataset on disk is missing files, inconsistent or unreadable."""


class DatasetMismatch(DatasetError, ValueError):
    """An existing dataset was written for another task, robot or schema."""


# ---------------------------------------------------------------- files


def write_json(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2))


def write_parquet(path: Path, table: pa.Table) -> None:
    write_atomic(path, lambda tmp: pq.write_table(table, tmp))


def read_json(path: Path) -> dict:
    """A JSON object from a dataset file (DatasetError naming the file otherwise)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DatasetError(f"missing dataset file {path}") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"corrupt dataset file {path}: {e}") from None
    if not isinstance(data, dict):
        raise DatasetError(f"corrupt dataset file {path}: a JSON {type(data).__name__}, not an object")
    return data


def read_rows(path: Path) -> list[dict]:
    try:
        return pq.read_table(path).to_pylist()
    except (OSError, pa.ArrowException) as e:
        raise DatasetError(f"unreadable parquet file {path}: {e}") from None


def episode_rows(root: str | Path) -> list[dict]:
    """The episode rows of a dataset's meta/episodes, in episode order (DatasetError unless 0..N-1)."""
    files = sorted((Path(root) / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    rows = sorted((r for p in files for r in read_rows(p)), key=lambda r: r["episode_index"])
    if [r["episode_index"] for r in rows] != list(range(len(rows))):
        raise DatasetError(f"episode indices in {root}/meta/episodes are not 0..N-1")
    return rows


def locate(episode_index: int) -> dict[str, int]:
    """Chunk and file index of an episode (one file per episode)."""
    return {"chunk_index": episode_index // CHUNKS_SIZE, "file_index": episode_index % CHUNKS_SIZE}


# ---------------------------------------------------------------- video


def pick_encoder(requested: str | None = None) -> str:
    """The requested encoder, else the first of :data:`ENCODERS` this PyAV build has."""
    have = av.codecs_available
    if requested is not None:
        if requested not in have:
            raise ValueError(f"video encoder {requested!r} not in this PyAV build")
        return requested
    for name in ENCODERS:
        if name in have:
            return name
    raise RuntimeError(f"PyAV has none of the video encoders {ENCODERS}")


def encoder_options(encoder: str, height: int, width: int, fps: int) -> dict[str, str]:
    """x264 at crf 18; mpeg4 at a high bitrate; a keyframe every second either way."""
    if encoder in ("libx264", "h264"):
        return {"crf": "18", "preset": "fast", "g": str(fps)}
    return {"b": str(max(4_000_000, 2 * height * width * fps)), "g": str(fps)}


def encode_video(path: Path, frames: np.ndarray, fps: int, encoder: str) -> None:
    """Write uint8 (T,H,W,3) RGB frames to an mp4 at ``path`` (atomically)."""
    def write(tmp: Path) -> None:
        with av.open(str(tmp), "w", format="mp4") as out:
            h, w = frames.shape[1:3]
            stream = out.add_stream(encoder, rate=fps, options=encoder_options(encoder, h, w, fps))
            stream.height, stream.width, stream.pix_fmt = h, w, "yuv420p"
            for i, rgb in enumerate(frames):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
                frame.pts, frame.time_base = i, Fraction(1, fps)
                out.mux(stream.encode(frame))
            out.mux(stream.encode())
    write_atomic(path, write)


def video_frame_count(path: Path) -> int:
    """Frames in the first video stream, from the container's metadata."""
    with av.open(str(path)) as c:
        return int(c.streams.video[0].frames)


# ---------------------------------------------------------------- statistics

STAT_KEYS = ("min", "max", "mean", "std", "count")


def feature_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """Per-column min/max/mean/std/count of a (N, D) array."""
    x = np.asarray(x, np.float64).reshape(len(x), -1)
    return {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0),
            "count": np.array([len(x)])}


def image_stats(frames: np.ndarray, max_frames: int = IMAGE_STAT_FRAMES) -> dict[str, np.ndarray]:
    """Per-channel stats in [0, 1] over evenly spaced frames."""
    idx = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), max_frames)).astype(int))
    s = feature_stats(frames[idx].reshape(-1, frames.shape[-1]) / 255.0)
    s["count"] = np.array([len(idx)])
    return s


def aggregate_stats(parts: Iterable[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Combine per-episode stats exactly (count-weighted mean and pooled variance)."""
    parts = list(parts)
    n = np.array([p["count"][0] for p in parts], np.float64)[:, None]
    means = np.stack([p["mean"] for p in parts])
    mean = (n * means).sum(0) / n.sum()
    var = (n * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(0) / n.sum()
    return {"min": np.min([p["min"] for p in parts], 0), "max": np.max([p["max"] for p in parts], 0),
            "mean": mean, "std": np.sqrt(var), "count": np.array([int(n.sum())])}


# ---------------------------------------------------------------- schema


def make_features(state_names: list[str], action_names: list[str],
                  image_shape: tuple[int, int, int], extra: dict[str, list[str]],
                  fps: int, encoder: str) -> dict[str, dict]:
    """The ``features`` entry of info.json."""
    h, w, c = image_shape
    codec = "h264" if encoder in ("libx264", "h264") else encoder
    vec = lambda names: {"dtype": "float32", "shape": [len(names)], "names": list(names)}  # noqa: E731
    feats = {IMAGE_KEY: {"dtype": "video", "shape": [h, w, c],
                         "names": ["height", "width", "channels"],
                         "info": {"video.height": h, "video.width": w, "video.codec": codec,
                                  "video.encoder": encoder, "video.pix_fmt": "yuv420p",
                                  "video.is_depth_map": False, "video.fps": fps,
                                  "video.channels": c, "has_audio": False}},
             "observation.state": vec(state_names), "action": vec(action_names),
             **{k: vec(v) for k, v in extra.items()},
             "timestamp": {"dtype": "float32", "shape": [1], "names": None}}
    feats.update({k: {"dtype": "int64", "shape": [1], "names": None} for k in INDEX_KEYS})
    return feats


def vector_keys(features: dict[str, dict]) -> list[str]:
    """Keys of the float vector features (state, action, extras), in info.json order."""
    return [k for k, f in features.items() if f["dtype"] == "float32" and k != "timestamp"]


def _video_info(info: dict | None) -> dict:
    return ((info or {}).get("features") or {}).get(IMAGE_KEY, {}).get("info", {})


def _stat_fields(features: dict[str, dict]) -> list[pa.Field]:
    return [pa.field(f"stats/{k}/{s}", pa.list_(pa.int64() if s == "count" else pa.float64()))
            for k in features for s in STAT_KEYS]


def episode_schema(features: dict[str, dict]) -> pa.Schema:
    """Columns of meta/episodes: LeRobot v3's, ours (seed ... info), per-episode stats."""
    fields = [pa.field("episode_index", pa.int64()), pa.field("tasks", pa.list_(pa.string())),
              pa.field("length", pa.int64())]
    ints = ["data/chunk_index", "data/file_index", "dataset_from_index", "dataset_to_index",
            f"{_VID}/chunk_index", f"{_VID}/file_index"]
    fields += [pa.field(k, pa.int64()) for k in ints]
    fields += [pa.field(f"{_VID}/from_timestamp", pa.float64()),
               pa.field(f"{_VID}/to_timestamp", pa.float64()),
               pa.field("meta/episodes/chunk_index", pa.int64()),
               pa.field("meta/episodes/file_index", pa.int64()),
               pa.field("seed", pa.int64()), pa.field("score", pa.float64()),
               pa.field("milestones", pa.list_(pa.bool_())), pa.field("success", pa.bool_()),
               pa.field("fell", pa.bool_()), pa.field("ood", pa.bool_()),
               pa.field("info", pa.string())]
    return pa.schema(fields + _stat_fields(features))


def tasks_table(tasks: dict[str, int]) -> pa.Table:
    """meta/tasks.parquet: columns task_index and task; pandas metadata makes ``task`` the
    index, as LeRobot (which reads it with pandas) expects."""
    col = lambda name, kind: {"name": name, "field_name": name, "pandas_type": kind,  # noqa: E731
                              "numpy_type": "int64" if kind == "int64" else "object",
                              "metadata": None}
    meta = {"index_columns": ["task"], "columns": [col("task_index", "int64"),
                                                   col("task", "unicode")],
            "column_indexes": [], "creator": {"library": "pyarrow", "version": pa.__version__},
            "pandas_version": "2.2.0"}
    table = pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()),
                      "task": pa.array(list(tasks), pa.string())})
    return table.replace_schema_metadata({"pandas": json.dumps(meta)})


def _list_column(x: np.ndarray) -> pa.Array:
    """(T, D) float array -> list<float32> column."""
    x = np.ascontiguousarray(x, np.float32)
    offsets = np.arange(0, x.size + 1, x.shape[1], dtype=np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(x.reshape(-1)))


def _check_array(name: str, x: np.ndarray, shape: tuple) -> None:
    if x.shape != shape:
        raise ValueError(f"{name} has shape {x.shape}, expected {shape}")


# ---------------------------------------------------------------- writer


class LeRobotWriter:
    """Append-only writer of a LeRobot v3 dataset; reopening an existing root resumes it.

    Args:
        root: dataset folder (created if missing).
        fps: frame rate of data and video.
        robot: robot name (``robot_type``).
        task: task family name (our ``haf_task`` key).
        state_names, action_names: names of the state and action vector entries.
        image_shape: (H, W, 3) of the head camera frames; H and W must be even.
        extra_features: additional float vector features, key -> entry names
            (e.g. ``{"observation.privileged.object_poses": [...]}``).
        codec: PyAV encoder name; default: the first of :data:`ENCODERS` available. An
            existing root keeps the encoder recorded in its info.json.

    Raises:
        DatasetMismatch: ``root`` holds a dataset of another task, robot, fps or schema.
        DatasetError: its meta files are unreadable or inconsistent.
    """

    def __init__(self, root: str | Path, *, fps: int, robot: str, task: str,
                 state_names: list[str], action_names: list[str],
                 image_shape: tuple[int, int, int],
                 extra_features: dict[str, list[str]] | None = None, codec: str | None = None):
        self.root = Path(root)
        h, w, c = image_shape
        if c != 3 or h % 2 or w % 2:
            raise ValueError(f"image_shape must be (even H, even W, 3), got {tuple(image_shape)}")
        self.fps, self.robot, self.task = int(fps), robot, task
        self.image_shape = (int(h), int(w), int(c))
        extra = {k: list(v) for k, v in (extra_features or {}).items()}
        info_path = self.root / "meta" / "info.json"
        old = read_json(info_path) if info_path.exists() else None
        self.encoder = pick_encoder(_video_info(old).get("video.encoder") or codec)
        self.features = make_features(state_names, action_names, self.image_shape, extra,
                                      self.fps, self.encoder)
        if old is not None:
            try:
                self._check_same(old)
            except (KeyError, TypeError, AttributeError) as e:
                raise DatasetError(f"malformed {info_path}: {e!r}") from None
        self._schema = episode_schema(self.features)
        self._episodes = self._load_episodes()
        self._tasks = self._load_tasks()
        self._remove_orphans()
        self._write_summary()

    # -- opening

    def _check_same(self, old: dict) -> None:
        """Raise :class:`DatasetMismatch` naming the first field that differs."""
        was, now = old.get("features", {}), self.features
        names = lambda feats, key: feats.get(key, {}).get("names")  # noqa: E731
        extras = lambda feats: {k: feats[k]["names"] for k in vector_keys(feats)  # noqa: E731
                                if k not in ("observation.state", "action")}
        checks = [("haf_task", old.get("haf_task"), self.task),
                  ("robot_type", old.get("robot_type"), self.robot),
                  ("fps", old.get("fps"), self.fps),
                  ("state names", names(was, "observation.state"),
                   names(now, "observation.state")),
                  ("action names", names(was, "action"), names(now, "action")),
                  ("image shape", was.get(IMAGE_KEY, {}).get("shape"), list(self.image_shape)),
                  ("extra features", extras(was), extras(now))]
        for field, theirs, ours in checks:
            if theirs != ours:
                raise DatasetMismatch(f"dataset {self.root} has {field} {theirs!r}, this writer "
                                      f"has {ours!r}")

    def _load_episodes(self) -> list[dict]:
        rows = episode_rows(self.root)
        for r in rows:                              # resuming onto missing frames would hide the loss
            for kind, path in self._paths(r["episode_index"]).items():
                if not path.is_file():
                    raise DatasetError(f"{self.root}: episode {r['episode_index']} (seed {r.get('seed')}) has no "
                                       f"{kind} file {path}; rebuild the dataset (`haf-drake regenerate`)")
        return rows

    def _load_tasks(self) -> dict[str, int]:
        path = self.root / "meta" / "tasks.parquet"
        rows = read_rows(path) if path.exists() else []
        used = {t for r in self._episodes for t in r["tasks"]}
        tasks = {r["task"]: r["task_index"] for r in sorted(rows, key=lambda r: r["task_index"])}
        while tasks and next(reversed(tasks)) not in used:  # added by an unfinished episode
            tasks.popitem()
        if len(tasks) < len(rows):
            self._write_tasks(tasks)
        return tasks

    def _write_tasks(self, tasks: dict[str, int]) -> None:
        write_parquet(self.root / "meta" / "tasks.parquet", tasks_table(tasks))

    def _remove_orphans(self) -> None:
        """Delete temporary files, and data/video/episode files that no episode row
        references (left by an interrupted :meth:`add_episode`)."""
        refs = {p for r in self._episodes for p in self._paths(r["episode_index"]).values()}
        owned = [self.root / sub for sub in ("data", "videos", "meta/episodes")]
        for p in [*(self.root / "meta").rglob(f"*{TMP_SUFFIX}"), *(q for d in owned for q in d.rglob("*"))]:
            if p.is_file() and p not in refs:
                p.unlink()

    # -- paths and summaries

    def _paths(self, ep: int) -> dict[str, Path]:
        loc = locate(ep)
        return {"data": self.root / DATA_PATH.format(**loc),
                "video": self.root / VIDEO_PATH.format(video_key=IMAGE_KEY, **loc),
                "meta": self.root / EPISODES_PATH.format(**loc)}

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def num_frames(self) -> int:
        return sum(r["length"] for r in self._episodes)

    def finished_seeds(self) -> set[int]:
        """Seeds of the episodes already written (for resuming a collection run)."""
        return {int(r["seed"]) for r in self._episodes}

    def _info(self) -> dict:
        n = self.num_episodes
        return {"codebase_version": CODEBASE_VERSION, "robot_type": self.robot,
                "haf_task": self.task, "total_episodes": n, "total_frames": self.num_frames,
                "total_tasks": len(self._tasks), "chunks_size": CHUNKS_SIZE,
                "data_files_size_in_mb": 100, "video_files_size_in_mb": 500, "fps": self.fps,
                "splits": {"train": f"0:{n}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH,
                "features": self.features}

    def _stats(self) -> dict:
        out = {}
        for key, feat in self.features.items():
            parts = [{s: np.asarray(r[f"stats/{key}/{s}"]) for s in STAT_KEYS}
                     for r in self._episodes]
            if not parts:
                continue
            agg = aggregate_stats(parts)
            shape = (-1, 1, 1) if feat["dtype"] == "video" else (-1,)
            out[key] = {s: (v if s == "count" else v.reshape(shape)).tolist()
                        for s, v in agg.items()}
        return out

    def _write_summary(self) -> None:
        write_json(self.root / "meta" / "info.json", self._info())
        write_json(self.root / "meta" / "stats.json", self._stats())

    def _task_index(self, instruction: str) -> int:
        if instruction not in self._tasks:
            self._tasks[instruction] = len(self._tasks)
            self._write_tasks(self._tasks)
        return self._tasks[instruction]

    # -- appending

    def add_episode(self, frames: np.ndarray, state: np.ndarray, action: np.ndarray,
                    instruction: str, *, seed: int, score: float, milestones: list[bool],
                    success: bool, fell: bool = False, ood: bool = False,
                    extras: dict[str, np.ndarray] | None = None,
                    info: dict | None = None) -> int:
        """Write one episode (frames uint8 (T,H,W,3), state (T,S), action (T,A)); returns
        its episode index."""
        columns = self._columns(frames, state, action, extras or {})
        t = len(frames)
        ep, start = self.num_episodes, self.num_frames
        task = self._task_index(instruction)
        columns |= {"timestamp": np.arange(t, dtype=np.float32) / np.float32(self.fps),
                    "frame_index": np.arange(t), "episode_index": np.full(t, ep),
                    "index": start + np.arange(t), "task_index": np.full(t, task)}
        paths = self._paths(ep)
        encode_video(paths["video"], frames, self.fps, self.encoder)
        write_parquet(paths["data"], pa.table(
            {k: _list_column(v) if v.ndim == 2 else pa.array(v) for k, v in columns.items()}))
        stats = {k: feature_stats(v) for k, v in columns.items()} | {IMAGE_KEY: image_stats(frames)}
        row = self._episode_row(ep, t, start, instruction, stats, seed=int(seed),
                                score=float(score), milestones=[bool(m) for m in milestones],
                                success=bool(success), fell=bool(fell), ood=bool(ood),
                                info=json.dumps(info or {}))
        write_parquet(paths["meta"], pa.Table.from_pylist([row], schema=self._schema))
        self._episodes.append(row)
        self._write_summary()
        return ep

    def _columns(self, frames, state, action, extras) -> dict[str, np.ndarray]:
        """Validate the episode arrays; returns the float vector columns."""
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.ndim != 4 or len(frames) == 0:
            raise ValueError(f"frames must be non-empty uint8 (T,H,W,3), got {frames.dtype} "
                             f"{frames.shape}")
        t = len(frames)
        _check_array("frames", frames, (t, *self.image_shape))
        arrays = {"observation.state": state, "action": action, **extras}
        unknown = set(arrays) - set(vector_keys(self.features))
        missing = set(vector_keys(self.features)) - set(arrays)
        if unknown or missing:
            raise ValueError(f"extras: unknown {sorted(unknown)}, missing {sorted(missing)}")
        out = {}
        for key in vector_keys(self.features):
            out[key] = np.asarray(arrays[key], np.float32)
            _check_array(key, out[key], (t, self.features[key]["shape"][0]))
        return out

    def _episode_row(self, ep: int, t: int, start: int, instruction: str,
                     stats: dict[str, dict], **ours) -> dict:
        loc = locate(ep)
        row = {"episode_index": ep, "tasks": [instruction], "length": t,
               "data/chunk_index": loc["chunk_index"], "data/file_index": loc["file_index"],
               "dataset_from_index": start, "dataset_to_index": start + t,
               f"{_VID}/chunk_index": loc["chunk_index"], f"{_VID}/file_index": loc["file_index"],
               f"{_VID}/from_timestamp": 0.0, f"{_VID}/to_timestamp": t / self.fps,
               "meta/episodes/chunk_index": loc["chunk_index"],
               "meta/episodes/file_index": loc["file_index"], **ours}
        for key, s in stats.items():
            row |= {f"stats/{key}/{k}": np.asarray(v).reshape(-1).tolist() for k, v in s.items()}
        return row


# ---------------------------------------------------------------- validation


def validate_dataset(root: str | Path) -> dict:
    """Check that every referenced file exists and lengths agree; returns a summary."""
    root = Path(root)
    if not (root / "meta" / "info.json").exists():
        raise DatasetError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    try:
        return _validate(root)
    except (KeyError, TypeError, IndexError) as e:
        raise DatasetError(f"malformed dataset {root}: meta/info.json or meta/episodes lacks or garbles "
                           f"{e!r}") from None


def _validate(root: Path) -> dict:
    info = read_json(root / "meta" / "info.json")
    read_json(root / "meta" / "stats.json")
    rows = episode_rows(root)
    tasks_path = root / "meta" / "tasks.parquet"
    tasks = {r["task"] for r in read_rows(tasks_path)} if tasks_path.exists() else set()
    frames = 0
    for r in rows:
        _validate_episode(root, info, r, frames, tasks)
        frames += r["length"]
    if (len(rows), frames) != (info["total_episodes"], info["total_frames"]):
        raise DatasetError(f"{root}: info.json counts {info['total_episodes']} episodes / "
                           f"{info['total_frames']} frames, meta/episodes has {len(rows)} / {frames}")
    feats = info["features"]
    return {"episodes": len(rows), "frames": frames, "fps": info["fps"], "tasks": len(tasks),
            "robot": info.get("robot_type"), "haf_task": info.get("haf_task"),
            "codec": feats[IMAGE_KEY]["info"]["video.codec"],
            "image_shape": tuple(feats[IMAGE_KEY]["shape"]),
            "state_dim": feats["observation.state"]["shape"][0],
            "action_dim": feats["action"]["shape"][0]}


def _validate_episode(root: Path, info: dict, row: dict, start: int, tasks: set[str]) -> None:
    ep, t = row["episode_index"], row["length"]
    where = f"{root} episode {ep}"
    if (row["dataset_from_index"], row["dataset_to_index"]) != (start, start + t):
        raise DatasetError(f"{where}: index range {row['dataset_from_index']}.."
                           f"{row['dataset_to_index']} does not follow the previous episodes")
    if not set(row["tasks"]) <= tasks:
        raise DatasetError(f"{where}: tasks {row['tasks']} missing from meta/tasks.parquet")
    data = root / info["data_path"].format(chunk_index=row["data/chunk_index"],
                                           file_index=row["data/file_index"])
    video = root / info["video_path"].format(video_key=IMAGE_KEY,
                                             chunk_index=row[f"{_VID}/chunk_index"],
                                             file_index=row[f"{_VID}/file_index"])
    for p in (data, video):
        if not p.is_file():
            raise DatasetError(f"{where}: missing file {p}")
    table = pq.read_table(data, filters=[("episode_index", "=", ep)])
    if table.num_rows != t:
        raise DatasetError(f"{where}: {data} has {table.num_rows} frames, meta says {t}")
    n_video = round((row[f"{_VID}/to_timestamp"] - row[f"{_VID}/from_timestamp"]) * info["fps"])
    if n_video != t or (row[f"{_VID}/from_timestamp"] == 0 and video_frame_count(video) < t):
        raise DatasetError(f"{where}: video {video} does not hold {t} frames")
