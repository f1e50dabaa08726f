"""The whole evaluation: per task train-or-reuse, measure, write; then the five-task summary.

    from drake_us.evaluation import run_evaluation
    run_evaluation("data/benchmark.h5", ["intra-patient"], "docs/results")

Output layout (``out``): ``<task>/{table.md, results.csv, results.json, errors.npz,
boxplots.png, tsne.png}``, ``summary.{md,csv,json}``, ``boxplots.png`` (all tasks) and
``run.json`` (command, machine, date, settings); the model cache defaults to ``out/models``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from drake_us.demos.dataset import DatasetError
from drake_us.demos.generate import GenerationConfig, generate_dataset
from drake_us.demos.splits import TASKS, canonical_task_name
from drake_us.evaluation.harness import TaskResult, evaluate_task
from drake_us.evaluation.models import EvaluationError, dataset_identity, get_task_models
from drake_us.evaluation.report import tsne_picture, write_summary, write_task
from drake_us.evaluation.settings import MeasureSettings, TrainSettings, full_settings

# The --quick set: every one of the five tasks has train and test volunteers
# (4 male/Normal/25, 13 female/Overweight/67, 23 female/Normal/24 = inter-patient test).
QUICK_VOLUNTEERS = (4, 13, 23)
QUICK_DURATION_S = 5.0


def quick_generation_config() -> Any:

    return GenerationConfig(seed=0, volunteers=QUICK_VOLUNTEERS, demos=5,
                            duration_s=QUICK_DURATION_S, align_s=(1.0, 1.5))


def make_quick_dataset(path: str | Path, workers: int | None = None,
                       progress: bool = False) -> Path:
    """Generate (or reuse, if it holds exactly this configuration) the small ``--quick`` set:
    3 volunteers x 5 demonstrations x 5 s at 10 Hz (750 frames)."""

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    # The file is this function's cache: an older generation of it is replaced, anything else kept.
    return generate_dataset(p, quick_generation_config(), workers=workers, progress=progress,
                            replace_generated=True)[0]


def machine_description() -> str:
    return (f"{os.cpu_count()}-core CPU ({platform.machine()}, {platform.system()}), "
            f"Python {platform.python_version()}")


def run_evaluation(data: str | Path, tasks: Sequence[str], out: str | Path,
                   train: TrainSettings | None = None, measure: MeasureSettings | None = None,
                   models_dir: str | Path | None = None, retrain: bool = False,
                   progress: bool = True, command: str | None = None,
                   log: Callable[[str], None] | None = None) -> list[TaskResult]:
    """Evaluate ``tasks`` on ``data``, writing everything under ``out``; returns the results."""
    from tqdm import tqdm


    d_train, d_measure = full_settings()
    train = train or d_train
    measure = measure or d_measure
    log = log or (lambda s: print(s, file=sys.stderr))
    data = Path(data)
    out = Path(out)
    if not data.is_file():
        raise EvaluationError(f"{data}: no such data-set file")
    try:
        tasks = list(TASKS) if list(tasks) == ["all"] else [canonical_task_name(t)
                                                            for t in tasks]
        if len(set(tasks)) != len(tasks):
            raise ValueError(f"a task is named twice in {tasks}")
    except ValueError as e:
        raise EvaluationError(str(e)) from None
    if not tasks:
        raise EvaluationError("no tasks to evaluate")
    models_dir = Path(models_dir) if models_dir is not None else out / "models"
    try:
        ident = dataset_identity(data)
    except DatasetError as e:
        raise EvaluationError(str(e)) from None
    log(f"drake-us evaluate: outputs -> {out}, model cache -> {models_dir}")
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    meta = {"command": command, "data": str(data), "data_identity": ident,
            "machine": machine_description(), "started_utc": started, "tasks": tasks,
            "torch_threads": _torch_threads(), "train": train.to_dict(),
            "measure": measure.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    results: list[TaskResult] = []
    bar = tqdm(tasks, desc="evaluate", unit="task", disable=not progress)
    for task in bar:
        bar.set_postfix(task=task, stage="models")
        try:
            models = get_task_models(data, task, models_dir, train, measure.state_variant,
                                     data_identity=ident, retrain=retrain, progress=progress,
                                     log=log)
            bar.set_postfix(task=task, stage="measure")
            res = evaluate_task(str(data), task, models, measure, progress=progress)
        except DatasetError as e:
            raise EvaluationError(str(e)) from None
        (out / task).mkdir(parents=True, exist_ok=True)
        if measure.tsne_nodes > 0:
            bar.set_postfix(task=task, stage="t-SNE")
            t_tsne = time.perf_counter()
            res.info["tsne"] = tsne_picture(out / task / "tsne.png", models.nodes_v,
                                            models.nodes_w, models.skill.policy,
                                            measure.tsne_nodes, measure.seed, task,
                                            measure.tsne_iter)
            res.info["stage_seconds"]["tsne"] = time.perf_counter() - t_tsne
        write_task(out / task, res, meta)
        results.append(res)
        log(f"{task}: {res.info['test_frames']} test frames, "
            f"{'reused' if models.reused else 'trained'} models, measured in "
            f"{res.info['evaluate_seconds']:.0f} s ("
            + ", ".join(f"{k} {v:.0f} s" for k, v in res.info["stage_seconds"].items())
            + f") -> {out / task}")
        # The summary and run.json after every task: a run stopped part-way leaves a summary
        # of exactly the tasks it finished (run.json: tasks_done beside the tasks asked for).
        meta["tasks_done"] = [r.task for r in results]
        meta["finished_utc"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
        write_summary(out, results, meta)
        (out / "run.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
    return results


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())
