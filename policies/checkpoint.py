"""Run checkpoints: one folder per checkpoint, written atomically.

Folder contents:
    config.json        model kind, model config, action layout, robot, state dim, git commit,
                       step, and the SHA-256 of every other file (written last)
    stats.json         normalization statistics (:class:`~policies.normalize.Normalizer`)
    model.safetensors  inference weights (the EMA weights when training used EMA)
    optim.pt           optional training state for resume (raw weights, optimizer, ...)

A run folder keeps checkpoints under ``checkpoints/step_XXXXXXXX``; :func:`load` accepts a
run folder (latest checkpoint) or a checkpoint folder. Loading refuses a robot, action layout
or state dimension other than the expected one (naming the field), and a corrupt or
truncated file (checksum), before any model is built: no half-loaded model is returned.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from .layout import ActionLayout
from .normalize import Normalizer

FORMAT_VERSION = 1
CONFIG, STATS, WEIGHTS, TRAIN_STATE = "config.json", "stats.json", "model.safetensors", "optim.pt"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read (missing, corrupt, truncated)."""


class CheckpointMismatch(ValueError):
    """A readable checkpoint made for another robot / action layout / state dimension."""


@dataclass
class Checkpoint:
    model: nn.Module
    normalizer: Normalizer
    meta: dict[str, Any]
    path: Path

    @property
    def layout(self) -> ActionLayout:
        return ActionLayout.from_dict(self.meta["action_layout"])


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def git_commit() -> str | None:
    """The repository's HEAD commit (with '-dirty' when the tree has changes), if any."""
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "policies"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except Exception:
        return None
    return sha + ("-dirty" if dirty else "")


PROPRIO_KEY = "observation.state"


def state_features(meta: Mapping[str, Any]) -> dict[str, int]:
    """What a checkpoint's state input is made of: feature key -> width, in order (checkpoints
    without the field read the proprioception alone)."""
    return dict(meta.get("state_features") or {PROPRIO_KEY: int(meta["state_dim"])})


ARM_SPACES = ("joint", "hand")


def arm_space(meta: Mapping[str, Any]) -> str:
    """How a checkpoint's arm channels are expressed (checkpoints without the field: joints)."""
    space = meta.get("arm_space", "joint")
    if space not in ARM_SPACES:
        raise ValueError(f"arm_space {space!r}, expected one of {ARM_SPACES}")
    return space


BASE_SPACES = ("velocity", "goal")


def base_space(meta: Mapping[str, Any]) -> str:
    """How a checkpoint's base motion is expressed (`controllers.base_goal`; checkpoints without
    the field: velocity commands)."""
    space = meta.get("base_space", "velocity")
    if space not in BASE_SPACES:
        raise ValueError(f"base_space {space!r}, expected one of {BASE_SPACES}")
    return space


def model_meta(model: nn.Module, robot: str) -> dict[str, Any]:
    features = model.state_features or {PROPRIO_KEY: int(model.state_dim)}
    if sum(features.values()) != int(model.state_dim):
        raise ValueError(f"state features {features} do not add up to state_dim {model.state_dim}")
    names = {k: list(v) for k, v in (model.channel_names or {}).items()}
    return {"format_version": FORMAT_VERSION, "model_kind": model.kind, "channel_names": names,
            "model_config": model.config.to_dict(), "action_layout": model.layout.to_dict(),
            "robot": robot, "state_dim": int(model.state_dim), "state_features": dict(features),
            "arm_space": model.arm_space, "base_space": model.base_space}


def _remove_stale(path: Path) -> None:
    """Delete the temporary and set-aside folders that killed writes of `path` left beside it."""
    for stale in [*path.parent.glob(f".{path.name}.tmp-*"), *path.parent.glob(f".{path.name}.old-*")]:
        shutil.rmtree(stale, ignore_errors=True)


def save_checkpoint(path: str | Path, model: nn.Module, normalizer: Normalizer, robot: str,
                    step: int = 0, state_dict: Mapping[str, torch.Tensor] | None = None,
                    train_state: Mapping[str, Any] | None = None,
                    extra: Mapping[str, Any] | None = None) -> Path:
    """Write a checkpoint folder atomically (temporary folder, then rename).

    Args:
        state_dict: weights to store (default: ``model.state_dict()``), e.g. EMA weights.
        train_state: optional resume state saved as optim.pt.
        extra: extra JSON-able metadata stored under ``"extra"``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(path)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    tmp.mkdir()
    sd = state_dict if state_dict is not None else model.state_dict()
    save_file({k: v.detach().cpu().contiguous() for k, v in sd.items()}, str(tmp / WEIGHTS))
    (tmp / STATS).write_text(json.dumps(normalizer.to_dict()))
    files = [WEIGHTS, STATS]
    if train_state is not None:
        torch.save(dict(train_state), tmp / TRAIN_STATE)
        files.append(TRAIN_STATE)
    meta = {**model_meta(model, robot), "step": int(step), "git_commit": git_commit(),
            "sha256": {f: _sha256(tmp / f) for f in files}, "extra": dict(extra or {})}
    (tmp / CONFIG).write_text(json.dumps(meta, indent=2))
    if path.exists():
        old = path.parent / f".{path.name}.old-{os.getpid()}"
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, path)
    return path


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    d = Path(run_dir) / "checkpoints"
    if not d.is_dir():
        return []
    return sorted((p for p in d.glob("step_*") if (p / CONFIG).exists()), key=lambda p: p.name)


def resolve(path: str | Path) -> Path:
    """A checkpoint folder, or of a run folder its best checkpoint (``best/``, kept by training
    with an open-loop probe) or else its latest."""
    path = Path(path)
    if (path / CONFIG).exists():
        return path
    if (path / "best" / CONFIG).exists():
        return path / "best"
    ckpts = list_checkpoints(path)
    if not ckpts:
        raise CheckpointError(f"no checkpoint at {path} (no {CONFIG} and no checkpoints/)")
    return ckpts[-1]


META_FIELDS = {"format_version": int, "model_kind": str, "model_config": dict, "action_layout": dict,
               "robot": str, "state_dim": int, "sha256": dict}


def read_meta(path: str | Path) -> dict[str, Any]:
    """The checked fields of a checkpoint's config.json (CheckpointError naming the file and
    the field)."""
    path = resolve(path)
    try:
        meta = json.loads((path / CONFIG).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"corrupt or unreadable {path / CONFIG}: {e}") from e
    if not isinstance(meta, dict):
        raise CheckpointError(f"corrupt {path / CONFIG}: a JSON {type(meta).__name__}, not an object "
                              "of checkpoint fields")
    for key, kind in META_FIELDS.items():
        if key not in meta:
            raise CheckpointError(f"{path / CONFIG} lacks field {key!r}")
        if not isinstance(meta[key], kind) or isinstance(meta[key], bool):
            raise CheckpointError(f"{path / CONFIG}: field {key!r} holds {meta[key]!r}, expected "
                                  f"{kind.__name__}")
    if meta["format_version"] != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {meta['format_version']}, this code "
                              f"reads {FORMAT_VERSION}")
    try:
        ActionLayout.from_dict(meta["action_layout"])
        state_features(meta)
        arm_space(meta)
        base_space(meta)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise CheckpointError(f"{path / CONFIG}: malformed action_layout, state_features, arm_space or base_space "
                              f"({e!r})") from e
    return meta


def check_compatible(meta: Mapping[str, Any], expect_layout: ActionLayout | None = None,
                     expect_robot: str | None = None, expect_state_dim: int | None = None,
                     where: str = "checkpoint", expect_names: Mapping[str, Sequence[str]] | None = None,
                     expect_features: Mapping[str, int] | None = None) -> None:
    """Raise :class:`CheckpointMismatch` naming the first field that differs. `expect_state_dim`
    is the proprioceptive width; `expect_features` (feature -> width, e.g. with privileged oracle
    numbers) the whole state. `expect_names` ("state", "actions": channel names in order) is
    checked against the names the checkpoint was trained with, where it records them."""
    if expect_robot is not None and meta["robot"] != expect_robot:
        raise CheckpointMismatch(f"{where} robot differs: it was made for {meta['robot']!r}, "
                                 f"expected {expect_robot!r}")
    if expect_layout is not None:
        diff = ActionLayout.from_dict(meta["action_layout"]).describe_difference(expect_layout)
        if diff:
            raise CheckpointMismatch(f"{where} {diff} (checkpoint vs expected)")
    proprio = state_features(meta).get(PROPRIO_KEY)
    if expect_state_dim is not None and proprio != int(expect_state_dim):
        raise CheckpointMismatch(f"{where} state_dim differs: {proprio} vs expected "
                                 f"{expect_state_dim} ({PROPRIO_KEY})")
    if expect_features is not None and state_features(meta) != dict(expect_features):
        raise CheckpointMismatch(f"{where} state features differ: {state_features(meta)} vs "
                                 f"expected {dict(expect_features)}")
    recorded = meta.get("channel_names") or {}
    for key, want in (expect_names or {}).items():
        have = recorded.get(key)
        if have is None:
            continue
        diff = next((i for i, (a, b) in enumerate(zip(have, want)) if a != b), None)
        if diff is not None or len(have) != len(want):
            at = diff if diff is not None else min(len(have), len(want))
            raise CheckpointMismatch(f"{where} {key} channel {at} differs: trained on "
                                     f"{have[at] if at < len(have) else 'nothing'!r}, the loop gives "
                                     f"{want[at] if at < len(want) else 'nothing'!r}")


def verify_files(path: Path, meta: Mapping[str, Any], names=(WEIGHTS, STATS)) -> None:
    for name in names:
        f = path / name
        if not f.exists():
            raise CheckpointError(f"{f} is missing")
        want = meta["sha256"].get(name)
        if want is None or _sha256(f) != want:
            raise CheckpointError(f"{f} is corrupt or truncated (checksum mismatch)")


def load(path: str | Path, expect_layout: ActionLayout | None = None,
         expect_robot: str | None = None, expect_state_dim: int | None = None,
         map_location: str | torch.device = "cpu",
         expect_names: Mapping[str, Sequence[str]] | None = None) -> Checkpoint:
    """Load a checkpoint (folder or run folder) after checking it fits the robot."""
    from .factory import build_policy

    path = resolve(path)
    meta = read_meta(path)
    check_compatible(meta, expect_layout, expect_robot, expect_state_dim, expect_names=expect_names)
    verify_files(path, meta)
    try:
        weights = load_file(str(path / WEIGHTS), device=str(map_location))
        normalizer = Normalizer.from_dict(json.loads((path / STATS).read_text()),
                                          required=("state", "actions"))
    except Exception as e:
        raise CheckpointError(f"cannot read {path}: {e}") from e
    layout = ActionLayout.from_dict(meta["action_layout"])
    normalizer.require(("state", "actions"),
                       {"state": int(meta["state_dim"]), "actions": layout.dim})
    try:
        model = build_policy(meta["model_kind"], layout, int(meta["state_dim"]),
                             meta["model_config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path / CONFIG}: no {meta['model_kind']!r} model can be built "
                              f"from its model_config: {e}") from e
    try:
        model.load_state_dict(weights, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"weights in {path} do not fit a {meta['model_kind']} model "
                              f"with its config: {e}") from e
    features = state_features(meta)
    if sum(features.values()) != int(meta["state_dim"]):
        raise CheckpointError(f"{path / CONFIG}: state_features {features} do not add up to "
                              f"state_dim {meta['state_dim']}")
    model.state_features = features
    model.arm_space = arm_space(meta)
    model.base_space = base_space(meta)
    model.channel_names = meta.get("channel_names") or None
    return Checkpoint(model.to(map_location).eval(), normalizer, meta, path)


def load_train_state(path: str | Path) -> dict[str, Any]:
    """The resume state (optim.pt) of a checkpoint, checksum-verified."""
    path = resolve(path)
    meta = read_meta(path)
    verify_files(path, meta, (TRAIN_STATE,))
    return torch.load(path / TRAIN_STATE, map_location="cpu", weights_only=True)


def export_half(src: str | Path, dst: str | Path, average: Sequence[str | Path] = ()) -> Path:
    """Write checkpoint ``src`` (or a run's best/latest) as a self-contained fp16 checkpoint at
    ``dst``: weights in float16 (floating tensors only), normalizer and config, no optimizer
    state. It loads like any checkpoint (into float32 parameters). With ``average``, the weights
    are the uniform mean of ``src``'s and those checkpoints' (fine-tunes of one model with one
    normalizer: the same kind, config, layout and statistics, else refused)."""
    c = load(src)
    sd = c.model.state_dict()
    others = [load(o) for o in average]
    for o in others:
        _check_same_model(c, o)
    if others:
        other_sds = [o.model.state_dict() for o in others]
        sd = {k: torch.stack([v.float()] + [o[k].float() for o in other_sds]).mean(0).to(v.dtype)
              if v.is_floating_point() else v for k, v in sd.items()}
    half = {k: v.half() if v.is_floating_point() else v for k, v in sd.items()}
    extra = {**c.meta.get("extra", {}), "exported_from": str(c.path), "weights_dtype": "float16"}
    if others:
        extra["averaged_with"] = [str(o.path) for o in others]
    return save_checkpoint(dst, c.model, c.normalizer, c.meta["robot"], step=int(c.meta.get("step", 0)),
                           state_dict=half, extra=extra)


def _check_same_model(a: Checkpoint, b: Checkpoint) -> None:
    """Refuse to average two checkpoints that are not the same model with the same normalizer."""
    for key in ("model_kind", "model_config", "action_layout", "state_dim", "state_features", "arm_space",
                "base_space", "robot"):
        if a.meta.get(key) != b.meta.get(key):
            raise CheckpointError(f"cannot average {a.path} and {b.path}: their {key} differ")
    if a.normalizer.to_dict() != b.normalizer.to_dict():
        raise CheckpointError(f"cannot average {a.path} and {b.path}: their normalization statistics differ")
    if a.model.state_dict().keys() != b.model.state_dict().keys():
        raise CheckpointError(f"cannot average {a.path} and {b.path}: their parameters differ")
