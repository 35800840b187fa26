"""One executor for many rollouts: serial, local processes, or Ray.

`run_map(fn, configs, backend=...)` applies a module-level function to each config and
returns the results in the order of `configs`. The simulator is built inside the worker from
the config (a Drake diagram cannot be pickled), so `fn` and each config must be picklable:
a module-level function and a small dataclass or dict.

Failure handling is per item: an exception raised by `fn` for one config becomes that item's
result, ``{"error": "<Type>: <message>", "traceback": "..."}``, and the other items go on.
`on_result(index, result)` is called in the calling process as each item finishes (in
completion order), so callers can write results incrementally and resume a job later.
On KeyboardInterrupt the pending work is cancelled, the pool is shut down, `on_result` has
been called for every item that finished, and the KeyboardInterrupt is raised again.

Backends:
  serial:  a plain loop in this process.
  process: `concurrent.futures.ProcessPoolExecutor` with the "spawn" start method (Drake and
           OpenMP are not fork safe), one single-threaded worker per core asked for.
  ray:     Ray tasks (`pip install 'haf-drake[scale]'`); `ray_address=None` starts a local
           Ray with `num_cpus=workers`; `ray_address="auto"`, "HEAD_IP:6379" (a `ray start
           --head` cluster) or "ray://host:10001" attaches to a running cluster. A Ray started
           here is left running for later calls; call `ray.shutdown()` when done. A dict
           result (an error dict too) gains ``result["ray_node"] = {"node_id", "node_ip",
           "pid"}``: the Ray node and worker process it ran on (a key the function already
           set is left alone).

This module does not import pydrake (workers import what `fn` needs).
"""

from __future__ import annotations

import argparse
import operator
import os
import sys
import time
import traceback
from typing import Any, Callable, Sequence

from .argtypes import count

BACKENDS = ("serial", "process", "ray")

# Thread pools that would oversubscribe the cores when several rollouts run side by side.
_THREAD_ENV_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)

OnResult = Callable[[int, Any], None]


# ----------------------------------------------------------------------------- helpers


def error_result(exc: BaseException, tb: str | None = None) -> dict:
    """The result recorded for an item whose rollout raised `exc`."""
    if tb is None:
        tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return {"error": f"{type(exc).__name__}: {exc}", "traceback": tb}


def is_error(result: Any) -> bool:
    """True for a result produced by `error_result` (a failed item)."""
    return isinstance(result, dict) and "error" in result and "traceback" in result


def limit_threads() -> None:
    """Make this process single-threaded for BLAS/OpenMP/torch (called in each worker).

    The environment variables take effect for libraries loaded afterwards; torch, if it is
    already imported, is limited directly (it is not imported here: that costs seconds).
    """
    for name in _THREAD_ENV_VARS:
        os.environ[name] = "1"
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # pragma: no cover - exotic torch builds
            pass


def _call_safely(fn: Callable[[Any], Any], config: Any) -> Any:
    """Run one rollout; an exception becomes an error dict (KeyboardInterrupt propagates)."""
    try:
        return fn(config)
    except Exception as exc:  # noqa: BLE001 - one bad rollout must not lose the others
        return error_result(exc)


RAY_NODE_KEY = "ray_node"


def _ray_task(fn: Callable[[Any], Any], config: Any) -> Any:
    limit_threads()
    result = _call_safely(fn, config)
    if isinstance(result, dict) and RAY_NODE_KEY not in result:
        result[RAY_NODE_KEY] = ray_node()
    return result


def ray_node() -> dict:
    """Where this Ray task runs: ``{"node_id", "node_ip", "pid"}`` (call inside a Ray worker)."""
    import ray

    return {"node_id": ray.get_runtime_context().get_node_id(),
            "node_ip": ray.util.get_node_ip_address(), "pid": os.getpid()}


def _check_args(backend: str, workers: int) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    try:
        ok = not isinstance(workers, bool) and operator.index(workers) >= 1
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")


def _progress_bar(total: int, progress: bool, desc: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not progress, unit="it", dynamic_ncols=True)


# ----------------------------------------------------------------------------- run_map


def run_map(
    fn: Callable[[Any], Any],
    configs: Sequence[Any],
    *,
    backend: str = "serial",
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool = True,
    desc: str = "rollouts",
    on_result: OnResult | None = None,
) -> list:
    """Apply `fn` to each config; return the results in the order of `configs`.

    Args:
      fn: module-level (picklable) function of one config returning a picklable result.
      configs: the rollout configs (small picklable dataclasses or dicts).
      backend: one of BACKENDS.
      workers: parallel workers (process, ray; ignored by serial), >= 1.
      ray_address: Ray cluster to attach to (None: start a local Ray with `workers` CPUs).
      progress: show a tqdm progress bar.
      desc: the progress bar's label.
      on_result: called as `on_result(index, result)` in this process as each item
        finishes, failed items included (their result is an error dict).

    Returns:
      One result per config, in order; a failed item's result is
      ``{"error": "<Type>: <message>", "traceback": "..."}``.

    Raises:
      ValueError: unknown backend or workers < 1.
      RuntimeError: backend "ray" without Ray installed.
      KeyboardInterrupt: re-raised after pending work was cancelled and `on_result` was
        called for every finished item.
    """
    _check_args(backend, workers)
    configs = list(configs)
    if backend == "ray":
        ray = _import_ray()  # fail early, even for an empty job
    if not configs:
        return []
    if backend == "ray":
        _ensure_ray(ray, operator.index(workers), ray_address)  # before the bar: Ray logs while starting
    results: list = [None] * len(configs)

    def report(index: int, result: Any) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)

    with _progress_bar(len(configs), progress, desc) as bar:

        def done(index: int, result: Any) -> None:
            report(index, result)
            bar.update(1)

        if backend == "serial":
            _run_serial(fn, configs, done)
        elif backend == "process":
            _run_process(fn, configs, operator.index(workers), done)
        else:
            _run_ray(ray, fn, configs, done)
    return results


def _run_serial(fn, configs, done: OnResult) -> None:
    for index, config in enumerate(configs):
        done(index, _call_safely(fn, config))


def _run_process(fn, configs, workers: int, done: OnResult) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=limit_threads,
    )
    futures: dict = {}
    reported: set = set()

    def collect(future) -> None:
        index = futures[future]
        if index in reported:
            return
        try:
            result = future.result()
        except KeyboardInterrupt:  # the worker saw Ctrl-C too
            raise
        except BaseException as exc:  # noqa: BLE001 - crash, unpicklable result, ...
            result = error_result(exc)
        reported.add(index)
        done(index, result)

    try:
        for index, config in enumerate(configs):
            futures[pool.submit(_call_safely, fn, config)] = index
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=futures.__getitem__):
                collect(future)
    except KeyboardInterrupt:
        for future in futures:
            future.cancel()
        # Keep whatever finished before the interrupt.
        for future in sorted(futures, key=futures.__getitem__):
            if future.done() and not future.cancelled():
                try:
                    collect(future)
                except KeyboardInterrupt:
                    pass
        _shutdown_pool(pool, abandon=True)
        raise
    except BaseException:
        _shutdown_pool(pool, abandon=True)
        raise
    pool.shutdown(wait=True)


def _shutdown_pool(pool, abandon: bool) -> None:
    """Shut the pool down; with `abandon`, also stop workers still running a rollout."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    if not abandon:
        return
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + 5.0
    for proc in processes:
        proc.join(timeout=max(0.0, deadline - time.monotonic()))


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "backend 'ray' needs Ray: pip install 'haf-drake[scale]'"
        ) from exc
    return ray


def _ensure_ray(ray, workers: int, ray_address: str | None) -> None:
    if not ray.is_initialized():
        kwargs: dict = {"include_dashboard": False, "log_to_driver": False}
        if ray_address is None:
            # "local" always starts a fresh local instance (no auto-attach to a stale one).
            ray.init(address="local", num_cpus=workers, **kwargs)
        else:
            ray.init(address=ray_address, **kwargs)


def _run_ray(ray, fn, configs, done: OnResult) -> None:
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
    fn_ref = ray.put(fn)
    refs: dict = {}
    reported: set = set()

    def collect(ref) -> None:
        index = refs[ref]
        if index in reported:
            return
        try:
            result = ray.get(ref)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: BLE001 - task/worker failure
            result = error_result(exc)
        reported.add(index)
        done(index, result)

    try:
        for index, config in enumerate(configs):
            refs[remote.remote(fn_ref, config)] = index
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                collect(ref)
    except KeyboardInterrupt:
        unfinished = [ref for ref, index in refs.items() if index not in reported]
        if unfinished:
            ready, not_ready = ray.wait(unfinished, num_returns=len(unfinished), timeout=0)
            for ref in not_ready:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - already finished or gone
                    pass
            for ref in sorted(ready, key=refs.__getitem__):
                try:
                    collect(ref)
                except KeyboardInterrupt:
                    pass
        raise


# ----------------------------------------------------------------------------- CLI glue


def add_executor_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add --workers, --backend and --ray-address to `parser` (see `resolve_backend`)."""
    group = parser.add_argument_group("parallel rollouts")
    group.add_argument(
        "--workers", type=count, default=1, help="parallel rollout workers (default: 1)"
    )
    group.add_argument(
        "--backend",
        choices=BACKENDS,
        default=None,
        help="where rollouts run (default: serial if --workers 1, else process; "
        "ray needs pip install 'haf-drake[scale]')",
    )
    group.add_argument(
        "--ray-address",
        default=None,
        help="Ray cluster to attach to, e.g. auto, HEAD_IP:6379 or ray://head:10001 "
        "(default: start a local Ray)",
    )
    return parser


def resolve_backend(args: argparse.Namespace) -> str:
    """The backend for parsed args: --backend, else serial for 1 worker, else process.

    A --ray-address without --backend means ray.
    """
    workers = getattr(args, "workers", 1)
    if workers is None or workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers!r}")
    backend = getattr(args, "backend", None)
    if backend is not None:
        return backend
    if getattr(args, "ray_address", None):
        return "ray"
    return "serial" if workers == 1 else "process"


# ----------------------------------------------------------------------------- self test
# Small module-level functions importable by spawned and Ray workers (used by the tests).


def _selftest_square(config: Any) -> dict:
    """config: an int, or a dict with "x", optional "sleep" (s) and "fail"/"interrupt"."""
    if not isinstance(config, dict):
        config = {"x": config}
    time.sleep(float(config.get("sleep", 0.0)))
    if config.get("fail"):
        raise ValueError(f"bad config {config['x']}")
    if config.get("interrupt"):
        raise KeyboardInterrupt
    return {"x": config["x"], "y": config["x"] ** 2, "pid": os.getpid()}


def _selftest_threads(_config: Any) -> dict:
    return {name: os.environ.get(name) for name in _THREAD_ENV_VARS}
