"""Scoring frame models (the scene task's, e.g. PVN3D-style: one whole frame per sample): one
record per object instance, the instances found, the masks' IoU (:func:`evaluate_scene_model`).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from ..errors import InputError
from ..report import (
    SampleRecord,
    build_report,
)
from .bop_results import PoseEstimate
from .config import EvalConfig
from .scoring import (
    EvaluationResult,
    Predictor,
    pose_errors,
    report_settings,
    sample_records,
    unwrap_sample,
)

# --------------------------------------------------------------------------------------------
# frame models (e.g. PVN3D-style): one record per object instance


def _scene_rows(
    batch: Mapping[str, torch.Tensor],
    lookup: Mapping[int, int],
    targets: Mapping[tuple[int, int, int], int] | None = None,
):
    """``(b, i, class index)`` of every real instance row of a scene batch (model classes);
    with ``targets`` (``{(scene_id, im_id, obj_id): inst_count}``), only the first
    ``inst_count`` instances of each target."""
    counts = batch["num_instances"].tolist()
    obj_ids = batch["obj_id"].tolist()
    rows = []
    for b, count in enumerate(counts):
        used: dict[int, int] = {}
        for i in range(int(count)):
            obj_id = int(obj_ids[b][i])
            if obj_id not in lookup:
                raise InputError(
                    f"the evaluation data holds object id {obj_id} the model was not trained "
                    f"on (it knows {sorted(lookup)})"
                )
            if targets is not None:
                key = (int(batch["scene_id"][b]), int(batch["im_id"][b]), obj_id)
                if used.get(obj_id, 0) >= targets.get(key, 0):
                    continue
                used[obj_id] = used.get(obj_id, 0) + 1
            rows.append((b, i, lookup[obj_id]))
    return rows


def _instance_points(batch: Mapping[str, torch.Tensor], rows) -> tuple[torch.Tensor, torch.Tensor]:
    """The observed (ground-truth labelled) scene points of each row, padded: ``(R, L, 3)``
    and their counts ``(R,)`` (the trivial baseline's input)."""
    clouds = [batch["points"][b][batch["instance_ids"][b] == i] for b, i, _ in rows]
    lengths = torch.tensor([len(c) for c in clouds], dtype=torch.int64)
    padded = torch.zeros(len(rows), max(1, int(lengths.max()) if len(rows) else 1), 3)
    for r, cloud in enumerate(clouds):
        padded[r, : len(cloud)] = cloud.float()
    return padded, lengths


def instance_ious(
    segmentation: torch.Tensor, instance_ids: torch.Tensor, rows: Sequence[tuple[int, int, int]]
) -> list[float]:
    """Per instance row ``(b, i, class)``: the IoU, over frame ``b``'s scene points, of the
    points whose predicted label (the argmax of ``segmentation`` ``(B, N, O + 1)``, class 0 the
    background) is ``class + 1`` and the instance's own points (``instance_ids[b] == i``).
    Two instances of one class share the class's points (one instance per class, as PVN3D);
    an instance with no point of its own and none predicted scores 0."""
    labels = segmentation.detach().float().argmax(dim=-1).cpu()
    instance_ids = instance_ids.cpu()
    values = []
    for b, i, cls in rows:
        predicted = labels[b] == cls + 1
        truth = instance_ids[b] == i
        union = int((predicted | truth).sum())
        values.append(int((predicted & truth).sum()) / union if union else 0.0)
    return values


def evaluate_scene_model(
    model: torch.nn.Module,
    batches: Iterable[Any],
    *,
    objects: Mapping[str, Any],
    device: torch.device | str = "cpu",
    bf16: bool = False,
    config: EvalConfig | None = None,
    object_names: Mapping[int, str] | None = None,
    progress: Callable[[int], None] | None = None,
    baseline: Predictor | None = None,
    targets: Mapping[tuple[int, int, int], int] | None = None,
) -> EvaluationResult:
    """Score a frame model (``forward_batch``, ``estimate_poses``) per object instance, as
    :func:`evaluate_predictions` scores an object model: the same records, report, estimates.

    For every frame the model runs once (``model.forward_batch``) and
    ``model.estimate_poses(output, batch)`` gives a pose per instance row; each real instance
    (``num_instances`` per frame) becomes one record, its model points, diameter and symmetry
    taken from ``objects`` (the checkpoint's object list). An instance the model did not find
    (NaN pose) is a failure with infinite ADD and ADD-S, never a dropped sample
    (``result.missed`` counts them). The trivial baseline is fed each instance's observed
    scene points (its ground-truth labelled points). The time of an estimate is its frame's
    model time; ``seconds_per_sample`` is per instance.

    Args:
        model: the scene model.
        batches: :func:`~prgcn_modules.data.scene.collate_scenes` batches (or LoadedBatch
            pairs); ``obj_index`` is derived here from ``obj_id`` and ``objects["obj_ids"]``.
        objects: ``obj_ids``, ``diameters``, ``symmetric``, ``points`` ``(O, P, 3)``.
        config, object_names, progress, baseline: as :func:`evaluate_predictions`.
        targets: ``{(scene_id, im_id, obj_id): inst_count}`` (``test_targets_bop19.json``):
            only those instances are scored; None scores every instance.

    Raises:
        InputError: no instance could be evaluated, or an unknown object id.
    """
    config = config or EvalConfig()
    device = torch.device(device)
    names = dict(object_names or {})
    lookup = {int(o): c for c, o in enumerate(objects["obj_ids"])}
    model_points = torch.as_tensor(objects["points"], dtype=torch.float32)
    diameters = [float(d) for d in objects["diameters"]]
    symmetric = [bool(v) for v in objects["symmetric"]]
    records: list[SampleRecord] = []
    baseline_records: list[SampleRecord] = []
    estimates: list[PoseEstimate] = []
    truths: list[tuple[np.ndarray, np.ndarray]] = []
    skipped, missed = 0, 0
    ious: list[float] = []
    reasons: dict[str, int] = {}
    model_seconds = 0.0
    was_training = model.training
    model.eval()
    try:
        clock = time.perf_counter()
        for item in batches:
            loading = time.perf_counter() - clock  # the loader's time: frames, scene points
            batch, bad = unwrap_sample(item, reasons)
            skipped += bad
            if batch is None:
                clock = time.perf_counter()
                continue
            rows = _scene_rows(batch, lookup, targets)
            if config.max_samples is not None:
                if len(records) >= config.max_samples:
                    break
                rows = rows[: config.max_samples - len(records)]
            obj_index = torch.full_like(batch["obj_index"], -1)
            for b, i, cls in rows:
                obj_index[b, i] = cls
            inputs = {key: value.to(device) for key, value in batch.items()}
            inputs["obj_index"] = obj_index.to(device)
            start = time.perf_counter()
            with (
                torch.inference_mode(),
                torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=bf16),
            ):
                output = model.forward_batch(inputs)
            with torch.inference_mode():
                poses = model.estimate_poses(output, inputs)
            elapsed = time.perf_counter() - start
            model_seconds += elapsed
            frames = int(batch["points"].shape[0])
            classes = torch.tensor([cls for _, _, cls in rows], dtype=torch.int64)
            bs = torch.tensor([b for b, _, _ in rows], dtype=torch.int64)
            ins = torch.tensor([i for _, i, _ in rows], dtype=torch.int64)
            truth = {
                "rotation": batch["rotation"][bs, ins],
                "translation": batch["translation"][bs, ins],
                "model_points": model_points[classes],
            }
            rotation = poses.rotation.cpu()[bs, ins]
            translation = poses.translation.cpu()[bs, ins]
            score = poses.score.detach().float().cpu()[bs, ins]
            add_errors, adds_errors = pose_errors(rotation, translation, truth)
            missed += int((~poses.found.cpu()[bs, ins]).sum())
            segmentation = getattr(output, "segmentation", None)
            if segmentation is not None:
                ious += instance_ious(segmentation, batch["instance_ids"], rows)
            table = [(int(objects["obj_ids"][c]), diameters[c], symmetric[c]) for _, _, c in rows]
            if baseline is not None:
                points, lengths = _instance_points(batch, rows)
                base_r, base_t, _ = baseline(
                    {"points": points, "lengths": lengths, "obj_index": classes}
                )
                baseline_records += sample_records(
                    table, *pose_errors(base_r, base_t, truth), names
                )
            records += sample_records(table, add_errors, adds_errors, names)
            truths += [
                (truth["rotation"][r].double().numpy(), truth["translation"][r].double().numpy())
                for r in range(len(rows))
            ]
            scene_ids = batch["scene_id"].tolist()
            im_ids = batch["im_id"].tolist()
            for r, (b, _, _) in enumerate(rows):
                value = float(score[r])
                estimates.append(
                    PoseEstimate(
                        scene_id=int(scene_ids[b]),
                        im_id=int(im_ids[b]),
                        obj_id=table[r][0],
                        score=value if math.isfinite(value) else 0.0,
                        rotation=rotation[r].double().numpy(),
                        translation=translation[r].double().numpy(),
                        time_s=(loading + elapsed) / frames,
                    )
                )
            if progress is not None:
                progress(len(rows))
            clock = time.perf_counter()
    finally:
        model.train(was_training)
    if not records:
        raise InputError(
            f"no object instance could be evaluated ({skipped} frames skipped"
            + (f": {reasons}" if reasons else "")
            + ")"
        )
    settings = report_settings(config)
    return EvaluationResult(
        baseline=build_report(baseline_records, **settings) if baseline_records else None,
        baseline_records=baseline_records,
        report=build_report(records, **settings),
        records=records,
        estimates=estimates,
        truths=truths,
        skipped=skipped,
        skip_reasons=reasons,
        seconds_per_sample=model_seconds / len(records),
        missed=missed,
        mask_iou=statistics.fmean(ious) if ious else None,
    )
