"""argparse types of the `haf-drake` options, and the checks of its outputs.

Every value is checked at parse time: a bad one is refused by argparse with the option and the
value named (``argument --duration: '-1': needs a number > 0``). Outputs are checked before any
work starts: `output_file` / `output_folder` at parse time (where the path lies), then
`check_outputs` (what an existing target holds: a folder or JSON of another kind is refused
unless ``--force``). This module imports nothing heavy; names of tasks, scenarios and the like
are looked up in the modules that own them only when such an option is given.
"""

from __future__ import annotations

import argparse
import math
import os
from collections import Counter
from pathlib import Path
from typing import Callable

SEED_MAX = 2**32 - 1          # numpy's seed range
MAX_SEEDS = 100_000           # more seeds than this in one list is a typo, not a study

# What marks a folder each subcommand writes (the writers own the names: policies.lerobot,
# policies.checkpoint and policies.train, policies.steer.steering.STEER_META, haf_drake.experiments.figure7).
FOLDER_MARKERS = {"dataset": "meta/info.json", "training run": "checkpoints", "checkpoint": "model.safetensors",
                  "steer run": "steer.json", "figure7 grid": "figure7.json"}
OUT_KINDS = {"collect": "dataset", "regenerate": "dataset", "train": "training run", "steer": "steer run",
             "figure7": "figure7 grid", "export": "checkpoint"}


def _refuse(text: str, why: str):
    raise argparse.ArgumentTypeError(f"{text!r}: {why}")


def integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """An int in [low, high] (high: unbounded when None)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            _refuse(text, "not an integer")
        if value < low or (high is not None and value > high):
            _refuse(text, f"needs an integer >= {low}" + ("" if high is None else f" and <= {high}"))
        return value
    return parse


def real(low: float | None = None, high: float | None = None, *, above: bool = False) -> Callable[[str], float]:
    """A finite float, >= low (> low with `above`) and <= high (unbounded where None)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            _refuse(text, "not a number")
        if not math.isfinite(value):
            _refuse(text, "needs a finite number")
        if low is not None and (value <= low if above else value < low):
            _refuse(text, f"needs a number {'>' if above else '>='} {low:g}")
        if high is not None and value > high:
            _refuse(text, f"needs a number <= {high:g}")
        return value
    return parse


count = integer(1)                    # episodes, steps, threads, repeats, horizon, workers, ...
natural = integer(0)                  # held-out episodes, refinement iterations, ...
seed = integer(0, SEED_MAX)
positive = real(0.0, above=True)      # durations, forces, resolutions, learning rates, sizes
non_negative = real(0.0)              # noise scales, latencies
probability = real(0.0, 1.0)          # dropout rates


def seed_list(text: str) -> list[int]:
    """'0-9', '0,3,5' or both ('0-4,9'): distinct non-negative seeds, ranges with A <= B."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo, hi = seed(a), seed(b if sep else a)
        except argparse.ArgumentTypeError:
            _refuse(text, "expected seeds as A-B or A,B,C (integers 0..2**32-1), e.g. 0-9 or 0,3,5")
        if lo > hi:
            _refuse(text, f"the range {part} needs A <= B")
        if len(seeds) + hi - lo + 1 > MAX_SEEDS:
            _refuse(text, f"more than {MAX_SEEDS} seeds")
        seeds += range(lo, hi + 1)
    if not seeds:
        _refuse(text, "expected seeds, e.g. 0-9 or 0,3,5")
    twice = [s for s, n in Counter(seeds).items() if n > 1]
    if twice:
        _refuse(text, f"seed {twice[0]} is listed twice")
    return seeds


def seed_count_or_list(text: str) -> list[int]:
    """A count N (seeds 0..N-1) or a `seed_list`."""
    if text.strip().isdigit():
        n = count(text.strip())
        if n > MAX_SEEDS:
            _refuse(text, f"more than {MAX_SEEDS} seeds")
        return list(range(n))
    return seed_list(text)


def window(text: str) -> tuple[float, float]:
    """`A-B` seconds with 0 <= A <= B."""
    try:
        a, b = (float(v) for v in text.split("-"))
    except ValueError:
        _refuse(text, "expected A-B in seconds, e.g. 4-16")
    if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a <= b):
        _refuse(text, "needs 0 <= A <= B")
    return a, b


def weights(text: str) -> tuple[tuple[str, float], ...]:
    """`NAME=W[,NAME=W...]` with each W positive and finite, e.g. `move=4`."""
    pairs = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, eq, value = part.partition("=")
        try:
            w = float(value)
        except ValueError:
            w = float("nan")
        if eq and name.strip() and math.isfinite(w) and w > 0:
            pairs.append((name.strip(), w))
        else:
            pairs = []
            break
    if not pairs:
        _refuse(text, "expected NAME=W with W > 0, comma separated, e.g. move=4")
    return tuple(pairs)


def checked(parse: Callable[[str], object]) -> Callable[[str], object]:
    """`parse` as an argparse type: its ValueError (a SpecError, an unknown name) becomes the
    option's error message."""
    def arg(text: str):
        try:
            return parse(text)
        except (ValueError, OSError) as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    return arg


def names(valid: Callable[[], object], what: str) -> Callable[[str], list[str]]:
    """A comma separated list of names, each in `valid()` (looked up on use)."""
    def parse(text: str) -> list[str]:
        given, known = [n.strip() for n in text.split(",") if n.strip()], list(valid())
        if not given:
            _refuse(text, f"expected comma separated {what}s; valid: {', '.join(known)}")
        for n in given:
            if n not in known:
                _refuse(text, f"unknown {what} {n!r}; valid: {', '.join(known)}")
        return given
    return parse


def _task(name: str) -> str:
    from ..tasks.specs import load_task

    load_task(name)              # an unknown name lists the valid ones; a malformed file names the field
    return name


def _tasks(text: str) -> list[str]:
    from ..tasks.specs import task_names

    given = task_names() if text == "all" else [t.strip() for t in text.split(",") if t.strip()]
    if not given:
        raise ValueError(f"{text!r}: expected comma separated task names, or all")
    return [_task(t) for t in given]


def _latency(text: str):
    from ..agents.vla_policy import parse_latency

    return parse_latency(text)


task = checked(_task)
tasks = checked(_tasks)
latency = checked(_latency)


def existing_file(text: str) -> str:
    """The path of a file that exists (an input)."""
    if not Path(text).is_file():
        _refuse(text, "no such file")
    return text


def existing_folder(text: str) -> str:
    """The path of a folder that exists (an input)."""
    if not Path(text).is_dir():
        _refuse(text, "no such folder")
    return text


def dataset_meta(text: str) -> str:
    """A dataset folder with its meta/info.json (an input)."""
    if not (Path(text) / FOLDER_MARKERS["dataset"]).is_file():
        _refuse(text, f"not a dataset folder (no {FOLDER_MARKERS['dataset']})")
    return text


# ---------------------------------------------------------------- outputs

def _place(text: str) -> Path:
    """Refuse a path that cannot be created: an existing ancestor must be a writable folder."""
    if not text.strip():
        _refuse(text, "an empty path")
    path = Path(text)
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        _refuse(text, f"{parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        _refuse(text, f"{parent} is not writable")
    return path


def output_file(text: str) -> str:
    """A file to write (--json, --record): creatable, and not a folder."""
    if _place(text).is_dir():
        _refuse(text, "a folder, not a file")
    return text


def output_folder(text: str) -> str:
    """A folder to write (--out): creatable, and not a file."""
    path = _place(text)
    if path.exists() and not path.is_dir():
        _refuse(text, "a file, not a folder")
    return text


def folder_kind(path: str | Path) -> str | None:
    """What a folder holds, by the marker its writer leaves (`FOLDER_MARKERS`), or None."""
    path = Path(path)
    return next((kind for kind, marker in FOLDER_MARKERS.items() if (path / marker).exists()), None)


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse, before any work, an `--out` folder or a `--json` file holding another kind of
    result (unless --force)."""
    from .report import check_json_target

    if getattr(args, "force", False):
        return
    kind, out = OUT_KINDS.get(args.command), getattr(args, "out", None)
    if kind and out:
        held = folder_kind(out)
        if held not in (None, kind):
            raise ValueError(f"--out {out} holds a {held} ({FOLDER_MARKERS[held]}), not a {kind}: "
                             "use another folder, or --force")
    if getattr(args, "json", None):
        check_json_target(args.json, args.command, option="--json")
