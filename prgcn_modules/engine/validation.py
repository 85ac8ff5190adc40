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
    (loaded once; for a scene model, frames), or None without that split. Logs the trivial
    baseline's level on the same samples once (``{"event": "baseline"}``) for the curves (a
    scene model: at its first validation, from the same pass)."""
    from dataclasses import replace

    from .baseline import baseline_predictor
    from .datasets import open_bop, open_sample_dataset, sample_collate
    from .evaluate import (
        evaluate_model,
        evaluate_predictions,
        evaluate_scene_model,
        remap_obj_index,
    )

    if not (root / config.data.eval_split).is_dir():
        return None
    bop = open_bop(root, config.data.eval_split, config.data)
    dataset = open_sample_dataset(bop, config.data, train=False, seed=config.train.seed, kind=kind)
    collate = sample_collate(kind)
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
    collated = (collate(samples[i : i + size]) for i in range(0, len(samples), size))
    eval_config = replace(config.eval, max_samples=None)

    def metrics(report) -> dict[str, float]:
        return {
            "ADD(-S) < 0.1d": report.mean.add_or_adds_accuracy,
            "ADD(-S) AUC": report.mean.add_or_adds_auc,
        }

    if kind == "scene":
        scene_batches = list(collated)
        pending = [baseline_predictor(objects["mean_rotations"])]

        def validate_scenes(model: nn.Module) -> dict[str, float]:
            device = next(model.parameters()).device
            result = evaluate_scene_model(
                model,
                scene_batches,
                objects=objects,
                device=device,
                bf16=config.train.bf16,
                config=eval_config,
                baseline=pending.pop() if pending else None,
            )
            if result.baseline is not None:
                MetricsLog(trainer_log).write(
                    {
                        "event": "baseline",
                        "samples": len(result.records),
                        "metrics": metrics(result.baseline),
                    }
                )
            return metrics(result.report)

        return validate_scenes
    batches = list(remap_obj_index(collated, objects["obj_ids"]))

    baseline = evaluate_predictions(
        baseline_predictor(objects["mean_rotations"]), batches, config=eval_config
    )
    MetricsLog(trainer_log).write(
        {"event": "baseline", "samples": len(samples), "metrics": metrics(baseline.report)}
    )

    def validate(model: nn.Module) -> dict[str, float]:
        device = next(model.parameters()).device
        result = evaluate_model(
            model, batches, device=device, bf16=config.train.bf16, config=eval_config
        )
        return metrics(result.report)

    return validate
