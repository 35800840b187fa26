"""The rollout executor: same ordered results on every backend, per-item failures, Ctrl-C.

Kept light (2 workers, a handful of items): the machine is shared with Drake simulations.
The toy functions live in `haf_drake.experiments.executor` so spawned and Ray workers can import them.
"""

import argparse
import importlib.util
import subprocess
import sys
import time

import pytest

from haf_drake.experiments.executor import (
    BACKENDS,
    _selftest_square,
    _selftest_threads,
    add_executor_args,
    is_error,
    resolve_backend,
    run_map,
)

# Item 0 sleeps so that completion order differs from submission order on parallel backends;
# item 2 fails.
CONFIGS = [
    {"x": 0, "sleep": 0.3},
    {"x": 1},
    {"x": 2, "fail": True},
    {"x": 3, "sleep": 0.05},
    {"x": 4},
]


def _check(results, calls):
    assert len(results) == len(CONFIGS)
    for i, (config, result) in enumerate(zip(CONFIGS, results)):
        if config.get("fail"):
            assert is_error(result)
            assert result["error"] == "ValueError: bad config 2"
            assert "_selftest_square" in result["traceback"]
        else:
            assert not is_error(result)
            assert (result["x"], result["y"]) == (i, i * i)
    # on_result: once per item, failed item included, with the same result object's content.
    assert sorted(i for i, _ in calls) == list(range(len(CONFIGS)))
    for i, result in calls:
        assert result == results[i]


def _strip_pid(results):
    return [{k: v for k, v in r.items() if k not in ("pid", "traceback", "ray_node")} for r in results]


def test_serial_and_process_agree_with_a_failing_item():
    serial_calls, process_calls = [], []
    serial = run_map(
        _selftest_square, CONFIGS, progress=False,
        on_result=lambda i, r: serial_calls.append((i, r)),
    )
    _check(serial, serial_calls)
    assert [i for i, _ in serial_calls] == list(range(len(CONFIGS)))  # serial: in order

    process = run_map(
        _selftest_square, CONFIGS, backend="process", workers=2, progress=False,
        on_result=lambda i, r: process_calls.append((i, r)),
    )
    _check(process, process_calls)
    assert _strip_pid(process) == _strip_pid(serial)
    # Work really ran elsewhere, and item 0 (slow) finished after some later item.
    import os

    assert all(r["pid"] != os.getpid() for r in process if not is_error(r))
    assert [i for i, _ in process_calls] != list(range(len(CONFIGS)))


def test_process_workers_are_single_threaded():
    results = run_map(_selftest_threads, [0, 1], backend="process", workers=2, progress=False)
    for env in results:
        assert env["OMP_NUM_THREADS"] == "1"
        assert env["MKL_NUM_THREADS"] == "1"
        assert env["OPENBLAS_NUM_THREADS"] == "1"


def test_serial_keyboard_interrupt_keeps_finished_items():
    calls = []
    configs = [0, 1, {"x": 2, "interrupt": True}, 3]
    with pytest.raises(KeyboardInterrupt):
        run_map(_selftest_square, configs, progress=False,
                on_result=lambda i, r: calls.append(i))
    assert calls == [0, 1]


def test_process_keyboard_interrupt_cancels_and_keeps_finished_items():
    calls = []
    # Items 0 and 1 finish at once; item 2 "sees Ctrl-C" after 0.3 s while item 3 would run
    # for 20 s: the interrupt must come back promptly, with items 0 and 1 reported.
    configs = [0, 1, {"x": 2, "sleep": 0.3, "interrupt": True}, {"x": 3, "sleep": 20},
               {"x": 4, "sleep": 20}]
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_map(_selftest_square, configs, backend="process", workers=2, progress=False,
                on_result=lambda i, r: calls.append(i))
    assert time.monotonic() - t0 < 15
    assert sorted(calls) == [0, 1]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed")
def test_ray_matches_serial():
    import ray

    configs = [{"x": 0, "sleep": 0.2}, {"x": 1}, {"x": 2, "fail": True}, {"x": 3}]
    calls = []
    try:
        results = run_map(
            _selftest_square, configs, backend="ray", workers=2, progress=False,
            on_result=lambda i, r: calls.append(i),
        )
        node_id = ray.get_runtime_context().get_node_id()
    finally:
        ray.shutdown()
    serial = run_map(_selftest_square, configs, progress=False)
    assert _strip_pid(results) == _strip_pid(serial)
    assert results[2]["error"] == "ValueError: bad config 2"
    assert sorted(calls) == [0, 1, 2, 3]
    # Each result, the failed one too, says where it ran: the local Ray's one node, a worker.
    for r in results:
        assert r["ray_node"]["node_id"] == node_id
        assert r["ray_node"]["pid"] == r.get("pid", r["ray_node"]["pid"])
    assert all("ray_node" not in r for r in serial)


def test_ray_task_keeps_a_ray_node_key_it_did_not_set(monkeypatch):
    from haf_drake.experiments.executor import _THREAD_ENV_VARS, _ray_task

    for name in _THREAD_ENV_VARS:  # _ray_task limits threads: restored after the test
        monkeypatch.setenv(name, "2")
    assert _ray_task(dict, {"ray_node": "mine", "x": 1}) == {"ray_node": "mine", "x": 1}
    assert _ray_task(int, 3) == 3  # not a dict: returned as is


def test_ray_missing_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` fail
    with pytest.raises(RuntimeError, match=r"pip install 'haf-drake\[scale\]'"):
        run_map(_selftest_square, [1], backend="ray", progress=False)


@pytest.mark.parametrize("backend", ["threads", "", "Serial"])
def test_bad_backend_refused(backend):
    with pytest.raises(ValueError) as err:
        run_map(_selftest_square, [1], backend=backend, progress=False)
    for name in BACKENDS:
        assert name in str(err.value)


@pytest.mark.parametrize("workers", [0, -1, 1.5])
def test_bad_workers_refused(workers):
    with pytest.raises(ValueError, match="workers"):
        run_map(_selftest_square, [1], backend="process", workers=workers, progress=False)


def test_empty_and_progress_bar(capsys):
    assert run_map(_selftest_square, [], backend="process", workers=2) == []
    assert _strip_pid(run_map(_selftest_square, [2, 3], desc="toy")) == [
        {"x": 2, "y": 4}, {"x": 3, "y": 9},
    ]
    assert "toy" in capsys.readouterr().err


def test_executor_args():
    parser = add_executor_args(argparse.ArgumentParser())
    args = parser.parse_args([])
    assert (args.workers, args.backend, args.ray_address) == (1, None, None)
    assert resolve_backend(args) == "serial"
    assert resolve_backend(parser.parse_args(["--workers", "4"])) == "process"
    assert resolve_backend(parser.parse_args(["--workers", "4", "--backend", "serial"])) == "serial"
    assert resolve_backend(parser.parse_args(["--ray-address", "auto"])) == "ray"
    args = parser.parse_args(["--backend", "ray", "--ray-address", "ray://head:10001"])
    assert (resolve_backend(args), args.ray_address) == ("ray", "ray://head:10001")
    with pytest.raises(SystemExit):
        parser.parse_args(["--backend", "threads"])
    with pytest.raises(SystemExit):                 # refused at parse time, naming --workers
        parser.parse_args(["--workers", "0"])
    with pytest.raises(ValueError):
        resolve_backend(argparse.Namespace(workers=0))


def test_no_pydrake_at_import():
    code = "import sys, haf_drake.experiments.executor; assert 'pydrake' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
