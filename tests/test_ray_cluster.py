"""A real Ray cluster, not only local Ray (issue 19).

The slow test starts a Ray head and a second Ray node as separate processes on this machine
(`ray start --head`, then `ray start --address`), each with one CPU, runs `haf-drake eval
--backend ray --ray-address 127.0.0.1:PORT --workers 2` against them, and checks from the
`ray_node` of each rollout row that the two rollouts ran on the two nodes. The same eval on the
serial backend is timed beside it and the speed-up printed, not asserted (it depends on the
machine's load). Every Ray process the test starts is in one of two sessions of its own
(`start_new_session`), and the teardown ends exactly those sessions: no `ray stop`, which would
also stop any other Ray on the machine.

The fast test checks that an eval keeps the `ray_node` of each row in its --json and in the
per-rollout partial file.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from haf_drake.experiments import evaluate
from haf_drake.experiments.executor import RAY_NODE_KEY

HAS_RAY = importlib.util.find_spec("ray") is not None
CLI = "import sys; from haf_drake.cli import main; sys.exit(main(sys.argv[1:]))"
RAY = [sys.executable, "-m", "ray.scripts.scripts"]
# The cheapest real evaluation: the scripted expert, one task, two seeds, 3 s episodes (longer with
# HAF_RAY_TEST_DURATION=SECONDS, where the speed-up is less dominated by Ray's start-up).
EVAL = ["eval", "--policy", "scripted", "--tasks", "toy_storage", "--seeds", "2",
        "--duration", os.environ.get("HAF_RAY_TEST_DURATION", "3")]

# Connects to the cluster as a driver, waits for two live nodes and prints their ids.
WAIT_FOR_NODES = r'''
import json, sys, time
import ray
ray.init(address=sys.argv[1], log_to_driver=False)
deadline = time.monotonic() + float(sys.argv[2])
while True:
    alive = [n["NodeID"] for n in ray.nodes() if n["Alive"]]
    if len(alive) >= 2 or time.monotonic() > deadline:
        break
    time.sleep(0.5)
print(json.dumps(alive))
'''


# ----------------------------------------------------------------------------- fast


def test_eval_rows_keep_where_they_ran(tmp_path, monkeypatch):
    """`eval`'s rows (--json and the partial file; error rows too) keep a worker's `ray_node`."""
    where = {"node_id": "ab" * 28, "node_ip": "10.0.0.7", "pid": 4242}
    seen_in_partial = []
    out = tmp_path / "eval.json"
    partial = out.with_suffix(".partial.jsonl")

    def fake_run_map(fn, configs, *, on_result=None, **_kw):
        results = []
        for i, cfg in enumerate(configs):
            if cfg.seed == 1:
                r = {"error": "ValueError: boom", "traceback": "...", RAY_NODE_KEY: where}
            else:
                r = {"task": cfg.task, "seed": cfg.seed, "ood": cfg.ood, "score": 100.0, "fell": False,
                     "milestones": [1, 1, 1], "policy": cfg.policy, RAY_NODE_KEY: where}
            on_result(i, r)
            seen_in_partial.append([json.loads(line) for line in partial.read_text().splitlines()])
            results.append(r)
        return results

    monkeypatch.setattr(evaluate, "run_map", fake_run_map)
    result = evaluate.evaluate_to(out, "scripted", ["toy_storage"], [0, 1], progress=False)
    assert [row[RAY_NODE_KEY] for row in seen_in_partial[-1]] == [where, where]
    assert "traceback" not in seen_in_partial[-1][1]
    written = json.loads(out.read_text())
    assert [r[RAY_NODE_KEY] for r in written["rollouts"]] == [where, where]
    assert written["rollouts"][1]["error"] == "ValueError: boom"
    assert result["tasks"]["toy_storage"]["errors"] == 1
    assert not partial.exists()


# ----------------------------------------------------------------------------- slow


def _free_ports(n: int) -> list[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _env() -> dict:
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)  # the address is always given explicitly
    return env


def _session_pids(sids: set[int]) -> list[int]:
    """The processes whose session is one of `sids` (the sessions this test started)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()  # state ppid pgrp session ...
        if int(fields[3]) in sids:
            pids.append(int(entry))
    return pids


def _end_sessions(procs: list[subprocess.Popen], grace: float = 30.0) -> list[int]:
    """SIGTERM each `ray start --block` (it stops its node), then SIGKILL whatever is left of
    their sessions; returns the pids that were still there for SIGKILL."""
    sids = {p.pid for p in procs}
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    while _session_pids(sids) and time.monotonic() < deadline:
        time.sleep(0.5)
    left = _session_pids(sids)
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=10)
    return left


def _wait_for_port(port: int, proc: subprocess.Popen, log: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"ray head exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
            return
        time.sleep(0.5)
    pytest.fail(f"ray head did not listen on {port} in {timeout:.0f} s:\n{log.read_text()[-3000:]}")


NODE_PORTS = 6 + 8  # node manager, object manager, metrics, agent (2), runtime env agent; 8 worker ports


@contextlib.contextmanager
def two_node_cluster(timeout: float = 180.0):
    """A Ray head and a second node on this machine, one CPU each: yields (address, node ids)."""
    temp = Path(tempfile.mkdtemp(prefix="hafray", dir="/tmp"))  # short: Ray's socket paths live here
    # Every port of both nodes is given (two nodes on one machine must not share the defaults).
    port, *ports = _free_ports(1 + 2 * NODE_PORTS + 2)
    procs: list[subprocess.Popen] = []

    def start(name: str, own: list[int], extra: list[str]) -> subprocess.Popen:
        cmd = [*RAY, "start", "--block", "--num-cpus", "1", "--object-store-memory", str(100 * 2**20),
               "--disable-usage-stats", "--node-manager-port", str(own[0]), "--object-manager-port", str(own[1]),
               "--metrics-export-port", str(own[2]), "--dashboard-agent-listen-port", str(own[3]),
               "--dashboard-agent-grpc-port", str(own[4]), "--runtime-env-agent-port", str(own[5]),
               "--worker-port-list", ",".join(map(str, own[6:])), *extra]
        log = open(temp / f"{name}.log", "w")
        try:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=_env(), start_new_session=True)
        finally:
            log.close()
        procs.append(proc)
        return proc

    try:
        head = start("head", ports[:NODE_PORTS],
                     ["--head", "--port", str(port), "--temp-dir", str(temp), "--include-dashboard=false",
                      "--dashboard-port", str(ports[-2]), "--ray-client-server-port", str(ports[-1])])
        _wait_for_port(port, head, temp / "head.log", timeout)
        address = f"127.0.0.1:{port}"
        start("node2", ports[NODE_PORTS:2 * NODE_PORTS], ["--address", address])
        out = subprocess.run([sys.executable, "-c", WAIT_FOR_NODES, address, str(timeout)], env=_env(),
                             capture_output=True, text=True, timeout=timeout + 60)
        assert out.returncode == 0, out.stderr[-3000:]
        nodes = json.loads(out.stdout.strip().splitlines()[-1])
        if len(nodes) < 2:
            logs = "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in sorted(temp.glob("*.log")))
            pytest.fail(f"the second Ray node did not join in {timeout:.0f} s (nodes: {nodes}):\n{logs}")
        yield address, nodes
    finally:
        left = _end_sessions(procs)
        shutil.rmtree(temp, ignore_errors=True)
        assert not _session_pids({p.pid for p in procs}), "Ray processes outlived the test"
        if left:
            print(f"ray: {len(left)} processes needed SIGKILL")


def _eval(tmp_path: Path, name: str, backend_args: list[str]) -> tuple[dict, float, str]:
    """Run `haf-drake eval` in a subprocess: (its --json, its wall time, its output)."""
    out = tmp_path / f"{name}.json"
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", CLI, *EVAL, "--json", str(out), *backend_args], cwd=tmp_path,
                         env=_env(), capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return json.loads(out.read_text()), wall, run.stdout + run.stderr


@pytest.mark.slow
@pytest.mark.skipif(not HAS_RAY, reason="ray not installed")
def test_eval_on_a_two_node_ray_cluster(tmp_path, capsys):
    serial, serial_wall, _ = _eval(tmp_path, "serial", ["--backend", "serial"])
    with two_node_cluster() as (address, nodes):
        ray, ray_wall, log = _eval(tmp_path, "ray", ["--backend", "ray", "--ray-address", address, "--workers", "2"])

    rows = ray["rollouts"]
    assert len(rows) == 2 and all("error" not in r for r in rows), log[-3000:]
    ran_on = [r[RAY_NODE_KEY]["node_id"] for r in rows]
    assert set(ran_on) == set(nodes) and len(set(ran_on)) == 2, (ran_on, nodes)
    # Same rollouts as serially (a deterministic simulation), wherever they ran.
    untimed = ("wall_time_s", "rtf", "policy_ms_mean", "latency_ms_mean", RAY_NODE_KEY)
    assert [{k: v for k, v in r.items() if k not in untimed} for r in rows] == \
           [{k: v for k, v in r.items() if k not in untimed} for r in serial["rollouts"]]

    with capsys.disabled():
        print(f"\nray cluster {address}: rollouts ran on nodes {ran_on} (pids "
              f"{[r[RAY_NODE_KEY]['pid'] for r in rows]})\n"
              f"eval {' '.join(EVAL[1:])}: serial {serial_wall:.1f} s, ray 2 nodes x 1 CPU {ray_wall:.1f} s, "
              f"speed-up {serial_wall / ray_wall:.2f}x (rollout wall times: serial "
              f"{[round(r['wall_time_s'], 1) for r in serial['rollouts']]} s, ray "
              f"{[round(r['wall_time_s'], 1) for r in rows]} s)")
