"""Scoring pose estimates per object sample: ADD and ADD-S of every sample against its ground
truth (:func:`pose_errors`), for a model (:func:`evaluate_model`) or any predictor
(:func:`evaluate_predictions`), into an :class:`EvaluationResult`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import InputError
from ..metrics import add, add_s
from ..report import (
    PoseReport,
    SampleRecord,
    build_report,
)
from .bop19 import Bop19Report
from .bop_results import PoseEstimate
from .config import EvalConfig
from .models import INPUT_KEYS, forward_batch
from .refinement import (
    RefinementReport,
    build_refinement_report,
    cloud_distances,
    refinement_records,
)

#: ``predict(batch) -> (R (B,3,3), t (B,3), score (B,))``, or a 4-tuple whose last item is
#: the refined cloud ``(B, M, 3)`` (or None) of a model with PRN (its report: refinement.py),
#: or a 5-tuple whose last item is the estimator's pose before refinement ``(R, t)`` (or None).
Predictor = Callable[[Mapping[str, torch.Tensor]], tuple[torch.Tensor, ...]]


@dataclass
class EvaluationResult:
    """What :func:`evaluate_predictions` measured."""

    report: PoseReport
    records: list[SampleRecord]
    estimates: list[PoseEstimate]
    skipped: int = 0  # samples that could not be made (skip-and-count)
    skip_reasons: dict[str, int] = field(default_factory=dict)
    seconds_per_sample: float = float("nan")  # model time per object sample
    files: dict[str, Path] = field(default_factory=dict)
    baseline: PoseReport | None = None  # the trivial baseline on the same samples (baseline.py)
    refinement: RefinementReport | None = None  # PRN's clouds vs the complete GT (refinement.py)
    missed: int = 0  # objects a scene model did not find (counted as failures, error inf)
    #: a scene model with a segmentation: the mean over instances of the IoU between the points
    #: labelled with the instance's class and the instance's own points (0..1); None otherwise
    mask_iou: float | None = None
    baseline_records: list[SampleRecord] = field(default_factory=list)  # the baseline's records
    #: the estimator's pose before refinement, scored like ``report`` (a model whose output has
    #: ``estimate_rotation`` / ``estimate_translation``, e.g. DenseFusion-style; else None)
    estimator: PoseReport | None = None
    estimator_records: list[SampleRecord] = field(default_factory=list)  # the estimator's records
    #: the GT pose ``(R (3, 3), t (3,) metres)`` of each record, in the order of ``records``
    truths: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    #: the BOP19 scores (AR_VSD, AR_MSSD, AR_MSPD, AR) of the estimates, when computed
    bop19: Bop19Report | None = None


def pose_errors(
    rotation: torch.Tensor,
    translation: torch.Tensor,
    batch: Mapping[str, torch.Tensor],
    *,
    eval_points: Mapping[int, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """ADD and ADD-S (metres, ``(B,)`` each) of estimated poses against a batch's ground truth.

    Args:
        rotation: (B, 3, 3) estimated rotations.
        translation: (B, 3) estimated translations, metres.
        batch: the collated batch: ``"rotation"`` (B,3,3), ``"translation"`` (B,3),
            ``"model_points"`` (B,P,3) object frame (and ``"obj_id"`` (B,) with
            ``eval_points``).
        eval_points: optional ``{obj_id: (P_o, 3) metres}`` points to score on instead of the
            batch's sampled ``model_points`` (``eval.add_points=models_eval``: the BOP
            toolkit's evaluation vertices), padded per batch, padding ignored.

    A non-finite estimate (a diverged model) gets error ``inf``: it counts as a miss.
    """
    lengths = None
    if eval_points is None:
        model_points = batch["model_points"].to(torch.float64)
    else:
        clouds = [eval_points[int(o)] for o in batch["obj_id"].tolist()]
        lengths = torch.tensor([len(c) for c in clouds], dtype=torch.int64)
        model_points = torch.zeros(
            len(clouds), int(lengths.max()), 3, dtype=torch.float64, device=batch["rotation"].device
        )
        for row, cloud in enumerate(clouds):
            model_points[row, : len(cloud)] = cloud.to(torch.float64)
    R_gt = batch["rotation"].to(torch.float64)
    t_gt = batch["translation"].to(torch.float64)
    R = rotation.detach().to(device=model_points.device, dtype=torch.float64)
    t = translation.detach().to(device=model_points.device, dtype=torch.float64)
    finite = torch.isfinite(R).flatten(1).all(1) & torch.isfinite(t).all(1)
    R = torch.where(finite[:, None, None], R, R_gt)
    t = torch.where(finite[:, None], t, t_gt)
    add_errors = add(R, t, R_gt, t_gt, model_points, model_lengths=lengths)
    adds_errors = add_s(R, t, R_gt, t_gt, model_points, model_lengths=lengths)
    inf = torch.full_like(add_errors, math.inf)
    return torch.where(finite, add_errors, inf), torch.where(finite, adds_errors, inf)


def model_predictor(
    model: torch.nn.Module, *, device: torch.device | str = "cpu", bf16: bool = False
) -> Predictor:
    """``predict(batch) -> (R (B,3,3), t (B,3), score (B,), refined, estimate)`` from a
    PRGCN-like model.

    The model is called as ``model(rgb_crop, choose, points, obj_index,
    crop_sizes=batch["crop_size"])`` (:func:`~prgcn_modules.engine.build.forward_batch`: each
    crop's valid size, so a sample's pose does not depend on its batch-mates) in eval mode under
    :func:`torch.inference_mode`; the score is the chosen hypothesis' confidence (the maximum of
    ``output.confidence`` over the points, the paper's eq. 1); ``refined`` is PRN's finest
    cloud ``output.refined.fine`` (float32), None for a model without PRN; ``estimate`` is
    ``(output.estimate_rotation, output.estimate_translation)`` (float32), the pose before a
    refiner (DenseFusion-style models), None for a model whose output has no such fields.
    """
    device = torch.device(device)

    def predict(batch: Mapping[str, torch.Tensor]):
        keys = (*INPUT_KEYS, "crop_size")
        inputs = {key: batch[key].to(device) for key in keys if key in batch}
        with (
            torch.inference_mode(),
            torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=bf16),
        ):
            output = forward_batch(model, inputs)
        score = output.confidence.float().amax(dim=1)
        prn = getattr(output, "refined", None)
        refined = None if prn is None else prn.fine.float()
        estimate_rotation = getattr(output, "estimate_rotation", None)
        estimate_translation = getattr(output, "estimate_translation", None)
        estimate = (
            None
            if estimate_rotation is None or estimate_translation is None
            else (estimate_rotation.float(), estimate_translation.float())
        )
        return output.rotation.float(), output.translation.float(), score, refined, estimate

    return predict


def _ids(batch: Mapping[str, torch.Tensor], key: str, count: int) -> list[int]:
    value = batch.get(key)
    if value is None:
        return [-1] * count
    return [int(v) for v in value.tolist()]


def sample_records(rows, add_errors, adds_errors, names) -> list[SampleRecord]:
    """One :class:`SampleRecord` per ``(obj_id, diameter, symmetric)`` row and its errors."""
    return [
        SampleRecord(
            obj_id=obj_id,
            add=float(add_errors[i]),
            add_s=float(adds_errors[i]),
            diameter=diameter,
            symmetric=symmetric,
            name=names.get(obj_id),
        )
        for i, (obj_id, diameter, symmetric) in enumerate(rows)
    ]


class EachInstanceOnce:
    """``dataset[i]`` is instance ``i``'s sample, or a :class:`~.data.BadSample` naming the
    reason it has none (never the next instance's sample in its place, as the training
    index does): every instance is scored once, every skip counted by its reason."""

    def __init__(self, dataset: Any) -> None:
        self.dataset = dataset

    @classmethod
    def wrap(cls, dataset: Any) -> Any:
        """``dataset`` wrapped when it is a skipping sample dataset, else as it is."""
        has = all(hasattr(dataset, name) for name in ("sample", "runtime_stats", "items"))
        return cls(dataset) if has else dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def set_epoch(self, epoch: int) -> None:
        self.dataset.set_epoch(epoch)

    def __getitem__(self, index: int) -> Any:
        from .data import BadSample

        counts = self.dataset.runtime_stats.skipped
        before = dict(counts)
        sample = self.dataset.sample(index)
        if sample is not None:
            return sample
        reason = next((r for r, n in counts.items() if n > before.get(r, 0)), "no_sample")
        return BadSample(index, f"{reason}: instance {index} yields no sample")


def evaluation_loader(dataset: Any, config: Any, collate_fn: Callable[..., Any]) -> Any:
    """The loader an evaluation reads ``dataset`` through (every task's): every instance once,
    in order (:class:`EachInstanceOnce`), a sample that fails skipped and counted
    (``eval.batch_size``, ``data.num_workers``, the run config ``config``'s)."""
    from .data import ResumableSampler, SafeDataset, make_loader

    safe = SafeDataset(EachInstanceOnce.wrap(dataset), seed=config.train.seed)
    sampler = ResumableSampler(len(safe), seed=config.train.seed, shuffle=False)
    return make_loader(
        safe,
        sampler,
        batch_size=config.eval.batch_size,
        collate_fn=collate_fn,
        num_workers=config.data.num_workers,
        drop_last=False,
    )


def unwrap_sample(item: Any, reasons: dict[str, int]) -> tuple[Any, int]:
    """``(batch, skipped count)`` of a collated batch or a :class:`~.data.LoadedBatch`; the
    skipped items' reasons are counted into ``reasons``."""
    if not (hasattr(item, "skipped") and hasattr(item, "batch")):
        return item, 0
    for bad in item.skipped:
        kind = bad.reason.split(":", 1)[0]
        reasons[kind] = reasons.get(kind, 0) + 1
    return item.batch, len(item.skipped)


def report_settings(config: EvalConfig) -> dict[str, float]:
    """:func:`~prgcn_modules.report.build_report`'s thresholds from the ``eval`` section."""
    return dict(
        fraction=config.threshold_fraction,
        auc_max_threshold=config.auc_max_threshold,
        below_threshold=config.adds_threshold,
    )


def evaluate_predictions(
    predict: Predictor,
    batches: Iterable[Any],
    *,
    config: EvalConfig | None = None,
    object_names: Mapping[int, str] | None = None,
    progress: Callable[[int], None] | None = None,
    baseline: Predictor | None = None,
    eval_points: Mapping[int, torch.Tensor] | None = None,
) -> EvaluationResult:
    """Score ``predict`` on every sample of ``batches``.

    Args:
        predict: ``predict(batch) -> (R (B,3,3), t (B,3) metres, score (B,))``, or with a
            fourth item, the refined cloud ``(B, M, 3)`` of a model with PRN (or None): then
            the raw and the refined clouds are also measured against ``batch["gt_points"]``
            (``result.refinement``, :mod:`prgcn_modules.engine.refinement`); with a fifth, the
            estimator's pose before refinement ``(R, t)`` (or None): it is scored too
            (``result.estimator``, the same report as ``result.report``).
        batches: collated batches (dicts as :func:`prgcn_modules.data.samples.collate` makes,
            with ``obj_id``, ``symmetric``, ``diameter``, GT pose and model points), or
            :class:`prgcn_modules.engine.data.LoadedBatch` pairs whose skipped items are counted.
        config: thresholds and ``max_samples``; default :class:`EvalConfig`.
        object_names: ``{obj_id: name}`` for the table.
        progress: called with the number of samples after each batch.
        baseline: a second predictor scored on the same samples in the same pass (the trivial
            baseline, :func:`prgcn_modules.engine.baseline.baseline_predictor`); its report is
            ``result.baseline``.
        eval_points: ``{obj_id: (P_o, 3)}`` points ADD and ADD-S are scored on instead of the
            batches' sampled model points (:func:`pose_errors`).

    Raises:
        InputError: no sample could be evaluated.
    """
    config = config or EvalConfig()
    truths: list[tuple[np.ndarray, np.ndarray]] = []
    names = dict(object_names or {})
    records: list[SampleRecord] = []
    baseline_records: list[SampleRecord] = []
    estimator_records: list[SampleRecord] = []
    estimates: list[PoseEstimate] = []
    cloud_records = []
    image_time: dict[tuple[int, int], float] = {}
    skipped = 0
    reasons: dict[str, int] = {}
    model_seconds = 0.0
    clock = time.perf_counter()
    for item in batches:
        # the loader's time for this batch: reading the frames, masks (a segmenter's, a
        # detection's) and making the samples
        loading = time.perf_counter() - clock
        batch, bad = unwrap_sample(item, reasons)
        skipped += bad
        if batch is None:
            clock = time.perf_counter()
            continue
        count = int(batch["points"].shape[0])
        if config.max_samples is not None:
            count = min(count, config.max_samples - len(records))
            if count <= 0:
                break
            batch = {key: value[:count] for key, value in batch.items()}
        start = time.perf_counter()
        rotation, translation, score, *extra = predict(batch)
        elapsed = time.perf_counter() - start
        model_seconds += elapsed
        add_errors, adds_errors = pose_errors(
            rotation, translation, batch, eval_points=eval_points
        )
        obj_ids = _ids(batch, "obj_id", count)
        scene_ids = _ids(batch, "scene_id", count)
        im_ids = _ids(batch, "im_id", count)
        symmetric = batch["symmetric"].tolist()
        diameters = batch["diameter"].tolist()
        scores = score.detach().float().cpu().tolist()
        rotations = rotation.detach().double().cpu().numpy()
        translations = translation.detach().double().cpu().numpy()

        rows = [(obj_ids[i], float(diameters[i]), bool(symmetric[i])) for i in range(count)]
        if baseline is not None:
            base_rotation, base_translation, *_ = baseline(batch)
            base_errors = pose_errors(
                base_rotation, base_translation, batch, eval_points=eval_points
            )
            baseline_records += sample_records(rows, *base_errors, names)
        records += sample_records(rows, add_errors, adds_errors, names)
        gt_rotations = batch["rotation"].detach().double().cpu().numpy()
        gt_translations = batch["translation"].detach().double().cpu().numpy()
        truths += [(gt_rotations[i], gt_translations[i]) for i in range(count)]
        estimate = extra[1] if len(extra) > 1 else None
        if estimate is not None:
            estimate_errors = pose_errors(
                estimate[0][:count], estimate[1][:count], batch, eval_points=eval_points
            )
            estimator_records += sample_records(rows, *estimate_errors, names)
        refined = extra[0] if extra else None
        if refined is not None and "gt_points" in batch:
            gt_points = batch["gt_points"]
            raw = cloud_distances(batch["points"], gt_points)
            cloud_records += refinement_records(
                obj_ids, raw, cloud_distances(refined[:count], gt_points), names
            )
        for i in range(count):
            key = (scene_ids[i], im_ids[i])
            image_time[key] = image_time.get(key, 0.0) + (loading + elapsed) / count
            estimates.append(
                PoseEstimate(
                    scene_id=scene_ids[i],
                    im_id=im_ids[i],
                    obj_id=obj_ids[i],
                    score=float(scores[i]) if math.isfinite(scores[i]) else 0.0,
                    rotation=rotations[i],
                    translation=translations[i],
                )
            )
        if progress is not None:
            progress(count)
        clock = time.perf_counter()
    if not records:
        raise InputError(
            f"no sample could be evaluated ({skipped} skipped"
            + (f": {reasons}" if reasons else "")
            + ")"
        )
    estimates = [e._replace(time_s=image_time[(e.scene_id, e.im_id)]) for e in estimates]
    settings = report_settings(config)
    report = build_report(records, **settings)
    if len(estimator_records) != len(records):  # not every batch had an estimate: no report
        estimator_records = []
    return EvaluationResult(
        baseline=build_report(baseline_records, **settings) if baseline_records else None,
        baseline_records=baseline_records,
        estimator=build_report(estimator_records, **settings) if estimator_records else None,
        estimator_records=estimator_records,
        report=report,
        records=records,
        estimates=estimates,
        truths=truths,
        refinement=build_refinement_report(cloud_records) if cloud_records else None,
        skipped=skipped,
        skip_reasons=reasons,
        seconds_per_sample=model_seconds / len(records),
    )


def evaluate_model(
    model: torch.nn.Module,
    batches: Iterable[Any],
    *,
    device: torch.device | str = "cpu",
    bf16: bool = False,
    config: EvalConfig | None = None,
    object_names: Mapping[int, str] | None = None,
    progress: Callable[[int], None] | None = None,
    baseline: Predictor | None = None,
    eval_points: Mapping[int, torch.Tensor] | None = None,
) -> EvaluationResult:
    """:func:`evaluate_predictions` with :func:`model_predictor` (the model in eval mode)."""
    was_training = model.training
    model.eval()
    try:
        return evaluate_predictions(
            model_predictor(model, device=device, bf16=bf16),
            batches,
            config=config,
            object_names=object_names,
            progress=progress,
            baseline=baseline,
            eval_points=eval_points,
        )
    finally:
        model.train(was_training)
