"""Fan-out of independent tasks (episodes, demonstrations, scans) over worker processes.

``map_tasks(fn, items, workers=..., address=...)`` applies a module-level function to each item
and returns the results in the items' order, whichever way they ran:

- ``address=None`` (default): local worker processes (``concurrent.futures``, spawn), ``workers``
  of them (default: the CPU count); ``workers=1`` runs in this process.
- ``address="local-dask"``: a Dask ``LocalCluster`` of ``workers`` processes on this machine.
- ``address="tcp://host:8786"`` (a running ``dask scheduler``): the cluster's workers. Needs the
  optional extra ``pip install 'drake_us[cluster]'`` (Dask distributed) on every machine.

Every task must carry its own seed (the item), so results are identical however they ran.
Dask distributed was chosen over Ray: it is pure Python (no raylet binary, a few MB), starts a
local cluster in about a second, and its futures API is the one ``concurrent.futures`` has.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class EngineError(RuntimeError):
    """The fan-out cannot start (bad address or worker count, Dask missing); says why."""


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def _progress_printer(desc: str, total: int, out=sys.stderr) -> Callable[[int], None]:
    t0 = time.perf_counter()
    last = [-1e9]

    def report(done: int) -> None:
        now = time.perf_counter()
        if done == total or now - last[0] >= 10.0:
            rate = done / max(now - t0, 1e-9) * 3600.0
            print(f"{desc}: {done}/{total} done, {now - t0:.0f} s, {rate:.0f} per hour",
                  file=out, flush=True)
            last[0] = now

    return report


def _dask_client(address: str, workers: int):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise EngineError(f"--address {address}: Dask distributed is not installed "
                          "(pip install 'drake_us[cluster]')") from None
    if address == "local-dask":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
        return Client(cluster), cluster
    if not address.startswith(("tcp://", "tls://")):
        raise EngineError(f"--address {address!r}: expected 'local-dask' or tcp://HOST:PORT of a "
                          "dask scheduler")
    try:
        return Client(address, timeout="10s"), None
    except OSError as e:
        raise EngineError(f"--address {address}: cannot reach the scheduler ({e})") from None


def map_tasks(fn: Callable[[T], R], items: Iterable[T], *, workers: int | None = None,
              address: str | None = None, desc: str = "tasks",
              progress: bool | Callable[[int], None] = False) -> list[R]:
    """``[fn(item) for item in items]``, fanned out (see the module docstring).

    ``fn`` must be importable by the workers (a module-level function; bind arguments with
    ``functools.partial``). An exception in a task is raised here, naming the item.
    """
    jobs: Sequence[T] = list(items)
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise EngineError(f"workers must be >= 1, got {workers}")
    report = (progress if callable(progress)
              else _progress_printer(desc, len(jobs)) if progress else (lambda done: None))
    results: list[Any] = [None] * len(jobs)
    if not jobs:
        return []
    if address is None and (workers == 1 or len(jobs) == 1):
        for i, item in enumerate(jobs):
            results[i] = _run(fn, item)
            report(i + 1)
        return results
    if address is None:
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=get_context("spawn")) as ex:
            futures = {ex.submit(_run, fn, item): i for i, item in enumerate(jobs)}
            for done, fut in enumerate(as_completed(futures), start=1):
                results[futures[fut]] = fut.result()
                report(done)
        return results
    client, cluster = _dask_client(address, workers)
    try:
        futures = client.map(_run, [fn] * len(jobs), jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        from distributed import as_completed as dask_completed

        for done, fut in enumerate(dask_completed(futures), start=1):
            results[index[fut.key]] = fut.result()
            report(done)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results


def _run(fn: Callable[[T], R], item: T) -> R:
    try:
        return fn(item)
    except Exception as e:
        raise RuntimeError(f"task {item!r}: {type(e).__name__}: {e}") from e
