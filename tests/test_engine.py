"""The fan-out engine: local processes and a local Dask cluster give the same ordered results."""

from __future__ import annotations

import functools
import importlib.util

import pytest

from drake_us.engine import EngineError, map_tasks

TASK = functools.partial(pow, 3)  # picklable by reference: 3 ** item


def test_in_process_and_local_processes_agree():
    items = [5, 0, 7, 2, 9]
    seen = []
    assert map_tasks(TASK, items, workers=1, progress=seen.append) == [3 ** i for i in items]
    assert seen == [1, 2, 3, 4, 5]
    assert map_tasks(TASK, items, workers=2) == [3 ** i for i in items]
    assert map_tasks(TASK, [], workers=2) == []


def test_errors_name_the_task_and_bad_settings():
    with pytest.raises(RuntimeError, match="task 'x'"):
        map_tasks(TASK, ["x"], workers=1)
    with pytest.raises(EngineError, match="workers"):
        map_tasks(TASK, [1], workers=0)
    with pytest.raises(EngineError, match="address"):
        map_tasks(TASK, [1, 2], workers=2, address="nowhere:1")


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                    reason="Dask distributed not installed (the 'cluster' extra)")
def test_local_dask_cluster_gives_identical_results():
    items = [4, 1, 6]
    assert map_tasks(TASK, items, workers=2, address="local-dask") == [3 ** i for i in items]
