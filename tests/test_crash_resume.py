"""Crash safety (issue 19): `collect`, `train`, `eval` and `steer` run as real subprocesses are
SIGKILLed, then the identical command is rerun to completion. Nothing finished is lost, nothing
is duplicated, and the result equals an uninterrupted run's (wall-time fields aside).

Two kinds of kill: at a seeded random moment within the uninterrupted run's wall time (the
process may have finished by then), and at a named point of its file writes, by a driver around
the CLI (`KILL_DRIVER`): `after:GLOB:N` dies (an audit hook) at the first file write that
follows the N-th write (open for writing, or rename onto) of a path matching GLOB; `torn:GLOB:N`
dies halfway through the first write() into the N-th file opened for writing whose path matches
GLOB. The named points are the windows between two writes that a resume must bridge. The first
named point of each command runs by default; the others and the random kills are slow.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest

from haf_drake.cli import main

KILL_DRIVER = r'''
import builtins, fnmatch, io, os, signal, sys

MODE, GLOB, NTH = os.environ["HAF_KILL"].rsplit(":", 2) if os.environ.get("HAF_KILL") else ("", "", "0")
NTH, seen, armed = int(NTH), 0, False


def die():
    os.kill(os.getpid(), signal.SIGKILL)


def matches(path):
    return isinstance(path, (str, bytes, os.PathLike)) and fnmatch.fnmatch(os.path.abspath(os.fsdecode(path)), GLOB)


def written(event, args):
    """The path an audit event writes to, or None."""
    if event == "os.rename":
        return args[1]
    if event == "open":
        path, mode, flags = args
        if mode is None:
            return path if flags & (os.O_WRONLY | os.O_RDWR) else None
        return path if set(mode) & set("wax+") else None
    return None


def after(event, args):
    global seen, armed
    path = written(event, args)
    if path is None or isinstance(path, int):
        return
    if armed:
        die()
    if matches(path):
        seen += 1
        armed = seen == NTH


class Torn:
    def __init__(self, f):
        self._f = f

    def write(self, data):
        self._f.write(data[: max(1, len(data) // 2)])
        self._f.flush()
        die()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()

    def __getattr__(self, name):
        return getattr(self._f, name)


real_open = io.open


def torn_open(file, mode="r", *args, **kwargs):
    global seen
    f = real_open(file, mode, *args, **kwargs)
    if set(mode) & set("wa+") and matches(file):
        seen += 1
        if seen == NTH:
            return Torn(f)
    return f


if MODE == "after":
    sys.addaudithook(after)
elif MODE == "torn":
    builtins.open = io.open = torn_open
from haf_drake.cli import main

sys.exit(main(sys.argv[1:]))
'''

TIMING = {"wall_time_s", "rollout_time_s", "rtf", "policy_ms_mean", "latency_ms_mean"}


def _untimed(obj):
    """`obj` without its wall-time fields, at any depth."""
    if isinstance(obj, dict):
        return {k: _untimed(v) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [_untimed(v) for v in obj]
    return obj


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _files(root: Path) -> set[str]:
    """Every file under `root`, relative; aside: TensorBoard's event files (one per process) and
    the temporary file a write killed halfway may leave (never read)."""
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and "tfevents" not in p.name and p.suffix != ".tmp"}


class Runner:
    """Runs `haf-drake ARGS` in a folder of its own, through the kill driver."""

    def __init__(self, root: Path):
        self.root = root
        self.driver = root / "kill_driver.py"
        self.driver.write_text(KILL_DRIVER)
        self.env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}

    def start(self, cwd: Path, args: list[str], kill: str | None = None) -> subprocess.Popen:
        """`kill`: a kill point of the driver, {cwd} standing for the run's folder."""
        cwd.mkdir(parents=True, exist_ok=True)
        env = {**self.env, "HAF_KILL": kill.replace("{cwd}", str(cwd)) if kill else ""}
        with open(cwd / "log.txt", "ab") as log:
            return subprocess.Popen([sys.executable, str(self.driver), *args], cwd=cwd, env=env, stdout=log,
                                    stderr=subprocess.STDOUT)

    def run(self, cwd: Path, args: list[str], kill: str | None = None) -> int:
        rc = self.start(cwd, args, kill).wait(timeout=600)
        if kill is None:
            assert rc == 0, (cwd / "log.txt").read_text()[-3000:]
        return rc

    def timed(self, cwd: Path, args: list[str]) -> float:
        t0 = time.perf_counter()
        self.run(cwd, args)
        return time.perf_counter() - t0

    def kill_at_random(self, cwd: Path, args: list[str], expected_s: float, seed: str) -> int:
        """SIGKILL at a seeded random moment within `expected_s`; the exit code (0: it finished first)."""
        delay = random.Random(zlib.crc32(seed.encode())).uniform(0.3, 1.0) * expected_s
        proc = self.start(cwd, args)
        try:
            return proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            return proc.wait()

    def crash_and_resume(self, cwd: Path, args: list[str], kill: str) -> None:
        """Killed at the named point (it must get there), then rerun to completion."""
        assert self.run(cwd, args, kill) == -signal.SIGKILL, (cwd / "log.txt").read_text()[-2000:]
        self.run(cwd, args)


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    return Runner(tmp_path_factory.mktemp("crash"))


@pytest.fixture(scope="module")
def demos(runner):
    """Two short toy-storage rollouts as a dataset, and a tiny flow VLA trained on them."""
    data, vla = runner.root / "demos", runner.root / "vla"
    assert main(["collect", "--task", "toy_storage", "--episodes", "2", "--out", str(data), "--duration", "1",
                 "--keep-failed"]) == 0
    assert main(["train", "--policy", "flow", "--data", str(data), "--out", str(vla), "--steps", "3",
                 "--batch-size", "4", "--language", "learned", "--threads", "1"]) == 0
    return data, vla


class Reference:
    """The uninterrupted run of a command, timed; `case` gives an interrupted run its folder."""

    def __init__(self, runner: Runner, name: str, args: list[str]):
        self.runner, self.name, self.args = runner, name, args
        self.cwd = runner.root / name / "uninterrupted"
        self.wall_s = runner.timed(self.cwd, args)

    def case(self, label: str) -> Path:
        return self.runner.root / self.name / label


# ---------------------------------------------------------------- the four commands

COLLECT = ["collect", "--task", "toy_storage", "--episodes", "3", "--duration", "0.5", "--keep-failed",
           "--out", "data", "--json", "collect.json"]
EVAL = ["eval", "--policy", "scripted", "--tasks", "toy_storage", "--seeds", "0-2", "--duration", "0.5",
        "--json", "eval.json"]


def _train_args(data: Path) -> list[str]:
    return ["train", "--policy", "flow", "--data", str(data), "--out", "run", "--steps", "20", "--batch-size", "4",
            "--language", "learned", "--threads", "1", "--json", "train.json"]


def _steer_args(data: Path, vla: Path) -> list[str]:
    return ["steer", "--vla", str(vla), "--method", "haf-steer", "--task", "toy_storage", "--data", str(data),
            "--out", "hs", "--episodes", "2", "--duration", "1", "--bc-steps", "5", "--utd", "2",
            "--json", "steer.json"]


@pytest.fixture(scope="module")
def ref_collect(runner):
    return Reference(runner, "collect", COLLECT)


@pytest.fixture(scope="module")
def ref_train(runner, demos):
    return Reference(runner, "train", _train_args(demos[0]))


@pytest.fixture(scope="module")
def ref_eval(runner):
    return Reference(runner, "eval", EVAL)


@pytest.fixture(scope="module")
def ref_steer(runner, demos):
    return Reference(runner, "steer", _steer_args(*demos))


def _check_collect(cwd: Path, ref: Path) -> None:
    """The same episodes (seeds 0-2 once each, data and meta rows), attempts and summary."""
    import pyarrow.parquet as pq

    from policies.lerobot import validate_dataset

    assert validate_dataset(cwd / "data")["episodes"] == 3
    meta, ref_meta = ([pq.read_table(p).to_pylist()[0] for p in sorted(root.glob("data/meta/episodes/*/*.parquet"))]
                      for root in (cwd, ref))
    assert [m["seed"] for m in meta] == [0, 1, 2]
    assert meta == ref_meta
    for p in sorted((ref / "data/data").rglob("*.parquet")):
        assert pq.read_table(cwd / p.relative_to(ref)).equals(pq.read_table(p))
    attempts = "data/meta/haf_attempts.jsonl"
    assert _untimed(_jsonl(cwd / attempts)) == _untimed(_jsonl(ref / attempts))
    assert _untimed(json.loads((cwd / "collect.json").read_text())) == \
        _untimed(json.loads((ref / "collect.json").read_text()))
    assert _files(cwd / "data") == _files(ref / "data")


def _same(a, b) -> bool:
    """Equal nested containers of tensors and plain values."""
    import torch

    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return torch.equal(a, b) if torch.is_tensor(a) else a == b


def _check_train(cwd: Path, ref: Path) -> None:
    """The same files: checkpoints (weights, training state, config), best weights, curve. The
    training state compares loaded: its pickle shares equal strings differently after a resume."""
    import torch

    assert _files(cwd / "run") == _files(ref / "run")
    for name in _files(ref / "run"):
        ours, theirs = cwd / "run" / name, ref / "run" / name
        if name.endswith("optim.pt"):
            assert _same(torch.load(ours, weights_only=True), torch.load(theirs, weights_only=True)), name
        elif name.endswith("config.json"):
            metas = [json.loads(p.read_text()) for p in (ours, theirs)]
            for meta in metas:
                meta["sha256"].pop("optim.pt", None)
            assert metas[0] == metas[1], name
        else:
            assert ours.read_bytes() == theirs.read_bytes(), name
    assert json.loads((cwd / "train.json").read_text()) == json.loads((ref / "train.json").read_text())


def _check_eval(cwd: Path, ref: Path) -> None:
    """One rollout per seed, the same result; the partial file dropped."""
    result = json.loads((cwd / "eval.json").read_text())
    assert [(r["task"], r["seed"]) for r in result["rollouts"]] == [("toy_storage", s) for s in range(3)]
    assert _untimed(result) == _untimed(json.loads((ref / "eval.json").read_text()))
    assert not (cwd / "eval.partial.jsonl").exists()


def _check_steer(cwd: Path, ref: Path) -> None:
    """The same episode rows (one each), agent weights and summary."""
    rows = _jsonl(cwd / "hs/episodes.jsonl")
    assert [r["episode"] for r in rows] == [0, 1]
    assert _untimed(rows) == _untimed(_jsonl(ref / "hs/episodes.jsonl"))
    assert (cwd / "hs/agent.safetensors").read_bytes() == (ref / "hs/agent.safetensors").read_bytes()
    assert _untimed(json.loads((cwd / "steer.json").read_text())) == \
        _untimed(json.loads((ref / "steer.json").read_text()))
    assert _files(cwd / "hs") == _files(ref / "hs")


CHECKS = {"collect": _check_collect, "train": _check_train, "eval": _check_eval, "steer": _check_steer}

KILLS = {   # command: {case: kill point}; the first case of each runs by default, the others are slow
    "collect": {"episode-written": "after:{cwd}/data/meta/episodes/chunk-000/file-000.parquet:1",  # its commit
                "attempt-logged": "after:{cwd}/data/meta/haf_attempts.jsonl:2"},
    "train": {"best-moved-aside": "after:{cwd}/run/.best.old-*:1",          # the old best out, the new not in
              "checkpointed": "after:{cwd}/run/checkpoints/step_00000010:1"},    # resumes from step 10
    "eval": {"torn-partial": "torn:{cwd}/eval.partial.jsonl*:2"},            # the second rollout's
    "steer": {"row-written": "after:{cwd}/hs/episodes.jsonl:2",              # the first online episode's row
              "meta-written": "after:{cwd}/hs/steer.json:2"},                # its weights and meta, not its state
}
CASES = [pytest.param(command, case, id=f"{command}-{case}", marks=() if i == 0 else pytest.mark.slow)
         for command, kills in KILLS.items() for i, case in enumerate([*kills, "random"])]


@pytest.mark.parametrize("command, case", CASES)
def test_killed_run_resumes_exactly(request, runner, command, case):
    """Killed at the case's point (`random`: a seeded moment of the uninterrupted run's wall time),
    rerun to completion: the uninterrupted result."""
    ref = request.getfixturevalue(f"ref_{command}")
    cwd = ref.case(case)
    if case == "random":
        runner.kill_at_random(cwd, ref.args, ref.wall_s, command)
        runner.run(cwd, ref.args)
    else:
        runner.crash_and_resume(cwd, ref.args, KILLS[command][case])
    CHECKS[command](cwd, ref.cwd)
