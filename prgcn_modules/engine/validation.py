"""The validation a training run scores after its epochs: a split of the run's data, evaluated
with the engine's evaluation (:func:`build_validation`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torch import nn

from .config import RunConfig
from .runlog import MetricsLog


def build_validation(
    config: RunConfig,
    root: Path,
    objects: Mapping[str, Any],
    *,
    trainer_log: Path,
    kind: str = "object",
):
    """``validate(model)`` over the first ``train.val_samples`` samples of the eval split
    (loaded once; for a frame model, frames), or None without that split. Logs the trivial
    baseline's level on the same samples once (``{"event": "baseline"}``) for the curves
    (when, the task of ``kind`` decides: :meth:`~prgcn_modules.engine.task.Task.validation`)."""
    from dataclasses import replace

    from .datasets import open_bop
    from .task import get_task

    if not (root / config.data.eval_split).is_dir():
        return None
    task = get_task(kind)
    bop = open_bop(root, config.data.eval_split, config.data)
    dataset = task.dataset(bop, config.data, train=False, seed=config.train.seed)
    collate = task.collate_fn()
    samples = []
    for index in range(len(dataset)):
        if len(samples) >= config.train.val_samples:
            break
        try:
            samples.append(dataset[index])
        except (ValueError, OSError):  # skip-and-count happens in the real evaluation
            continue
    if not samples:
        return None
    size = config.eval.batch_size
    batches = [collate(samples[i : i + size]) for i in range(0, len(samples), size)]

    def metrics(report) -> dict[str, float]:
        return {
            "ADD(-S) < 0.1d": report.mean.add_or_adds_accuracy,
            "ADD(-S) AUC": report.mean.add_or_adds_auc,
        }

    def log_baseline(report, count: int) -> None:
        MetricsLog(trainer_log).write(
            {"event": "baseline", "samples": count, "metrics": metrics(report)}
        )

    score = task.validation(
        batches,
        objects,
        config=replace(config.eval, max_samples=None),
        bf16=config.train.bf16,
        samples=len(samples),
        log_baseline=log_baseline,
    )

    def validate(model: nn.Module) -> dict[str, float]:
        return metrics(score(model))

    return validate
