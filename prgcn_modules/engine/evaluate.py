"""Evaluation: pose errors per object sample, the paper's tables, plots and BOP19 results.

:func:`evaluate_model` runs a model over an object-sample dataset; :func:`evaluate_predictions`
does the same for any ``predict(batch) -> (R, t, score)`` (a baseline, hand-made estimates).
For every sample it computes ADD and ADD-S (:mod:`prgcn_modules.metrics`, metres, ADD-S in the
BOP toolkit's direction) against the batch's GT pose and model points, and keeps the estimate.
:func:`write_evaluation` then writes into one folder:

- ``report.md``, ``report.csv``, ``report.json`` — per object and overall (mean, all): ADD,
  ADD-S and ADD(-S) accuracy at 10 % of the diameter, ADD-S AUC (VOC, 0.1 m), ADD-S < 2 cm
  (:mod:`prgcn_modules.report`); with ``eval.bop19`` (default) also the BOP19 average
  recalls AR_VSD, AR_MSSD, AR_MSPD and AR (:mod:`prgcn_modules.engine.bop19`, a "BOP19"
  section in report.md and the ``"bop19"`` key of report.json); ``eval.add_points=models_eval``
  scores ADD and ADD-S on the vertices of ``models_eval/`` as the BOP toolkit does;
- ``plots/accuracy_obj_<id>.png`` — ADD(-S) and ADD-S accuracy against the threshold, per object
  (matplotlib, Agg backend);
- ``contact_sheet.png`` — a few frames (6, evenly spaced over the evaluated frames), each with
  every ground truth's outline (white) and every estimate's (green: ADD(-S) < 0.1 d; red:
  not), the object named (:func:`write_contact_sheet`, :mod:`prgcn_modules.engine.pictures`);
  report.md links it;
- ``<method>_<dataset>-<split>.csv`` — the estimates in the BOP19 results format
  (``scene_id,im_id,obj_id,score,R,t,time``; R row-major, 9 values, t in millimetres, both
  space-separated; time in seconds per image, the same for every estimate of an image: the
  whole pipeline — loading the frame, its masks (a segmenter's, the detections' decoding plus
  the detector's own ``time`` when the file gives one), making the samples and the model),
  which the
  official BOP toolkit scores (``bop_toolkit/scripts/eval_bop19_pose.py``);
- ``samples.jsonl`` — one line per sample (ids, errors, score) for custom analyses.
- ``prn.md``, ``prn.json`` — for a model with PRN, the raw and refined clouds' Chamfer
  distances to the complete ground-truth cloud (:mod:`prgcn_modules.engine.refinement`).
- ``estimator.md``, ``estimator.json`` — for a model with a pose estimate before refinement
  (its output's ``estimate_rotation`` / ``estimate_translation``, DenseFusion-style), the same
  report of that estimate; ``report.*`` is the final pose.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import statistics
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
import torch

from ..errors import DatasetError, InputError
from ..io import atomic_open, atomic_write_text, write_folder
from ..metrics import accuracy_curve, add, add_s
from ..report import (
    PoseReport,
    SampleRecord,
    annotate_skips,
    build_report,
    check_bad_fraction,
    write_csv,
    write_json,
    write_markdown,
)
from .baseline import baseline_predictor
from .bop19 import Bop19Report, eval_model_points, score_bop19
from .config import EvalConfig, detections_path, segmenter_path
from .models import INPUT_KEYS, forward_batch
from .refinement import (
    RefinementReport,
    build_refinement_report,
    cloud_distances,
    refinement_records,
    write_refinement,
)

__all__ = [
    "PoseEstimate",
    "EvaluationResult",
    "pose_errors",
    "evaluate_predictions",
    "evaluate_model",
    "evaluate_scene_model",
    "instance_ious",
    "SegmenterMiss",
    "SegmentedObjectSamples",
    "DetectedObjectSamples",
    "keep_targets",
    "load_segmenter",
    "model_predictor",
    "write_evaluation",
    "write_bop_results",
    "read_bop_results",
    "plot_accuracy_curves",
    "sheet_poses",
    "write_contact_sheet",
    "compare_to_baseline",
    "compare_estimator",
    "PUBLISHED_MEAN_AUC",
    "BOP_CSV_HEADER",
]

BOP_CSV_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
#: ``predict(batch) -> (R (B,3,3), t (B,3), score (B,))``, or a 4-tuple whose last item is
#: the refined cloud ``(B, M, 3)`` (or None) of a model with PRN (its report: refinement.py),
#: or a 5-tuple whose last item is the estimator's pose before refinement ``(R, t)`` (or None).
Predictor = Callable[[Mapping[str, torch.Tensor]], tuple[torch.Tensor, ...]]


class PoseEstimate(NamedTuple):
    """One estimated pose: ``p_cam = rotation @ p_obj + translation`` (metres).

    ``time_s`` is the image's estimation time in seconds (BOP19: the same for every estimate of
    an image; -1 when unknown).
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,) metres
    time_s: float = -1.0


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


def _records(rows, add_errors, adds_errors, names) -> list[SampleRecord]:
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


class _EachInstanceOnce:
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


def _unwrap(item: Any, reasons: dict[str, int]) -> tuple[Any, int]:
    """``(batch, skipped count)`` of a collated batch or a :class:`~.data.LoadedBatch`; the
    skipped items' reasons are counted into ``reasons``."""
    if not (hasattr(item, "skipped") and hasattr(item, "batch")):
        return item, 0
    for bad in item.skipped:
        kind = bad.reason.split(":", 1)[0]
        reasons[kind] = reasons.get(kind, 0) + 1
    return item.batch, len(item.skipped)


def _report_settings(config: EvalConfig) -> dict[str, float]:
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
        batch, bad = _unwrap(item, reasons)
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
            baseline_records += _records(rows, *base_errors, names)
        records += _records(rows, add_errors, adds_errors, names)
        gt_rotations = batch["rotation"].detach().double().cpu().numpy()
        gt_translations = batch["translation"].detach().double().cpu().numpy()
        truths += [(gt_rotations[i], gt_translations[i]) for i in range(count)]
        estimate = extra[1] if len(extra) > 1 else None
        if estimate is not None:
            estimate_errors = pose_errors(
                estimate[0][:count], estimate[1][:count], batch, eval_points=eval_points
            )
            estimator_records += _records(rows, *estimate_errors, names)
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
    settings = _report_settings(config)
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


# --------------------------------------------------------------------------------------------
# files


def _format_floats(values: Iterable[float]) -> str:
    return " ".join(f"{float(v):.6f}" for v in values)


def write_bop_results(path: str | os.PathLike[str], estimates: Sequence[PoseEstimate]) -> Path:
    """Write estimates as a BOP19 results CSV (atomically).

    Format (BOP toolkit ``docs/bop_challenge_2019.md``): header
    ``scene_id,im_id,obj_id,score,R,t,time``; ``R`` the 9 values of the rotation row-major and
    ``t`` the translation in millimetres, space-separated; ``time`` seconds per image.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(BOP_CSV_HEADER)
        for estimate in estimates:
            writer.writerow(
                [
                    int(estimate.scene_id),
                    int(estimate.im_id),
                    int(estimate.obj_id),
                    f"{float(estimate.score):.6f}",
                    _format_floats(np.asarray(estimate.rotation, dtype=np.float64).reshape(9)),
                    _format_floats(np.asarray(estimate.translation, dtype=np.float64) * 1000.0),
                    f"{float(estimate.time_s):.6f}",
                ]
            )
    return path


def read_bop_results(path: str | os.PathLike[str]) -> list[PoseEstimate]:
    """Read a BOP19 results CSV back (translation converted to metres)."""
    path = Path(path)
    estimates = []
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(header) != BOP_CSV_HEADER:
            raise InputError(f"{path} must start with the header {','.join(BOP_CSV_HEADER)}")
        for number, row in enumerate(reader, start=2):
            if len(row) != len(BOP_CSV_HEADER):
                raise InputError(f"{path} line {number}: expected 7 fields; got {len(row)}")
            rotation = np.array([float(v) for v in row[4].split()]).reshape(3, 3)
            translation = np.array([float(v) for v in row[5].split()]) / 1000.0
            estimates.append(
                PoseEstimate(
                    int(row[0]),
                    int(row[1]),
                    int(row[2]),
                    float(row[3]),
                    rotation,
                    translation,
                    float(row[6]),
                )
            )
    return estimates


def plot_accuracy_curves(
    records: Sequence[SampleRecord],
    folder: str | os.PathLike[str],
    *,
    max_threshold: float = 0.1,
    fraction: float = 0.1,
) -> list[Path]:
    """One PNG per object: ADD(-S) and ADD-S accuracy (%) against the threshold (cm).

    The x range is ``[0, max_threshold]`` (the AUC's range); a dotted vertical line marks the
    object's ``fraction × diameter`` pass threshold. Written atomically with the Agg backend.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    thresholds = torch.linspace(0.0, max_threshold, 201, dtype=torch.float64)
    groups: dict[int, list[SampleRecord]] = {}
    for record in records:
        groups.setdefault(record.obj_id, []).append(record)
    written = []
    for obj_id, group in sorted(groups.items()):
        adds = torch.tensor([r.add_s for r in group], dtype=torch.float64)
        main = torch.tensor([r.add_s if r.symmetric else r.add for r in group], dtype=torch.float64)
        figure, axes = plt.subplots(figsize=(4.5, 3.2), dpi=100)
        x = thresholds.numpy() * 100.0
        axes.plot(x, accuracy_curve(main, thresholds).numpy() * 100.0, label="ADD(-S)")
        axes.plot(x, accuracy_curve(adds, thresholds).numpy() * 100.0, "--", label="ADD-S")
        axes.axvline(
            fraction * group[0].diameter * 100.0,
            color="grey",
            linestyle=":",
            label=f"{fraction:g} x diameter",
        )
        name = group[0].name or f"obj {obj_id}"
        axes.set_title(f"{name} (id {obj_id}, n={len(group)})")
        axes.set_xlabel("threshold (cm)")
        axes.set_ylabel("accuracy (%)")
        axes.set_xlim(0, max_threshold * 100.0)
        axes.set_ylim(0, 100)
        axes.grid(alpha=0.3)
        axes.legend(loc="lower right", fontsize=8)
        figure.tight_layout()
        path = folder / f"accuracy_obj_{obj_id:06d}.png"
        with atomic_open(path, "wb") as handle:
            figure.savefig(handle, format="png")
        plt.close(figure)
        written.append(path)
    return written


def sheet_poses(
    result: EvaluationResult, *, fraction: float | None = None
) -> dict[tuple[int, int], list[Any]]:
    """The estimates of ``result`` by frame, as :class:`~.pictures.SheetPose` (object, estimate,
    ground truth, and whether ADD(-S) < ``fraction`` × diameter; default the report's
    fraction). ``{(scene_id, im_id): [SheetPose, ...]}`` in the records' order.

    Raises:
        InputError: the result's records, estimates and ground truths differ in number.
    """
    from .pictures import SheetPose

    if not len(result.records) == len(result.estimates) == len(result.truths):
        raise InputError(
            f"result has {len(result.records)} records, {len(result.estimates)} estimates and "
            f"{len(result.truths)} ground truths; a contact sheet needs one of each per sample"
        )
    if fraction is None:
        fraction = result.report.settings.fraction
    frames: dict[tuple[int, int], list[Any]] = {}
    for record, estimate, (gt_r, gt_t) in zip(
        result.records, result.estimates, result.truths, strict=True
    ):
        error = record.add_s if record.symmetric else record.add
        frames.setdefault((int(estimate.scene_id), int(estimate.im_id)), []).append(
            SheetPose(
                obj_id=int(record.obj_id),
                name=record.name or f"obj {record.obj_id}",
                rotation=np.asarray(estimate.rotation, dtype=np.float64),
                translation=np.asarray(estimate.translation, dtype=np.float64),
                gt_rotation=np.asarray(gt_r, dtype=np.float64),
                gt_translation=np.asarray(gt_t, dtype=np.float64),
                correct=bool(math.isfinite(error) and error < fraction * record.diameter),
            )
        )
    return frames


def write_contact_sheet(
    result: EvaluationResult,
    bop: Any,
    path: str | os.PathLike[str],
    *,
    frames: int = 6,
    columns: int = 3,
    tile_width: int = 400,
) -> Path:
    """Draw ``frames`` of the evaluated frames (evenly spaced over them in (scene, image)
    order, so the same evaluation always shows the same frames) into one PNG, atomically.

    Each tile is a frame scaled to ``tile_width`` px with the outline of every ground truth
    (white) and of every estimate (green: ADD(-S) < the report's fraction × diameter, red:
    not), from the silhouettes of the dataset's meshes rendered at those poses
    (:class:`~prgcn_modules.data.render.RayCastRenderer`), each object named; a miss (NaN
    pose) has no estimate outline. Costs about one render of each object twice per tile.

    Args:
        result: an evaluation of ``bop``'s frames (:func:`evaluate_predictions`,
            :func:`evaluate_scene_model`).
        bop: the :class:`~prgcn_modules.data.bop.BopDataset` it ran on (frames, meshes).
        path: the PNG to write.

    Returns:
        ``path``.

    Raises:
        InputError: ``frames`` < 1, or a result frame that ``bop`` does not hold.
    """
    from ..data.render import RayCastRenderer
    from .pictures import draw_sheet_frame, pick_frames, pose_silhouette, tile_images, write_png

    by_frame = sheet_poses(result)
    chosen = pick_frames(list(by_frame), frames)
    lookup = {(int(f.scene_id), int(f.im_id)): f for f in bop.frames}
    missing = [key for key in chosen if key not in lookup]
    if missing:
        raise InputError(f"the dataset {bop.root} holds no frame (scene, image) {missing[0]}")
    obj_ids = sorted({p.obj_id for key in chosen for p in by_frame[key]})
    renderer = RayCastRenderer({o: bop.models[o].mesh for o in obj_ids})

    def silhouette(obj_id, rotation, translation, K, shape):
        return pose_silhouette(rotation, translation, K, shape, renderer=renderer, obj_id=obj_id)

    tiles = []
    for key in chosen:
        frame, poses = lookup[key], by_frame[key]
        correct = sum(p.correct for p in poses)
        caption = f"scene {key[0]} image {key[1]}: {correct}/{len(poses)} correct"
        tiles.append(draw_sheet_frame(bop.load_rgb(frame), frame.K, poses, silhouette,
                                      width=tile_width, caption=caption))  # fmt: skip
    fraction = result.report.settings.fraction
    header = (
        f"{len(chosen)} of {len(by_frame)} frames. white: ground truth; green: ADD(-S) < "
        f"{fraction:g} d; red: not"
    )
    return write_png(path, tile_images(tiles, columns=columns, header=header))


def write_evaluation(
    result: EvaluationResult,
    folder: str | os.PathLike[str],
    *,
    bop_name: str = "prgcn_dataset-test",
    plots: bool = True,
    bop_csv: bool = True,
    preset: str | None = None,
    masks: str | None = None,
    dataset: Any = None,
    contact_sheet: bool = True,
) -> dict[str, Path]:
    """Write the report (md/csv/json), the plots, the BOP19 CSV and samples.jsonl (and, for a
    model with PRN, ``prn.md``/``prn.json``: :mod:`prgcn_modules.engine.refinement`; for a
    model with a separate estimate before refinement, ``estimator.md``/``estimator.json``).

    Args:
        result: from :func:`evaluate_predictions`.
        folder: the output folder (created).
        bop_name: BOP results file stem, ``<method>_<dataset>-<split>`` as the BOP toolkit
            expects it.
        preset: the data's preset; one with published results (:data:`PUBLISHED_MEAN_AUC`)
            adds them to ``comparison.md`` as a reference from another setting.
        masks: where the object masks came from (a line in report.md, ``"masks"`` in
            report.json), e.g. ground truth, which the BOP19 CSV's name also says.
        dataset: the :class:`~prgcn_modules.data.bop.BopDataset` the result was measured on;
            with it, ``plots`` and ``contact_sheet``, ``contact_sheet.png``
            (:func:`write_contact_sheet`) is written and linked from report.md
            (``"contact_sheet"`` in report.json). A sheet that cannot be drawn is a warning,
            never a lost evaluation.

    Returns:
        ``{"markdown", "csv", "json", "samples", "bop" (optional), "plots" (folder),
        "contact_sheet" (optional)}`` paths; also stored in ``result.files``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {
        "markdown": folder / "report.md",
        "csv": folder / "report.csv",
        "json": folder / "report.json",
        "samples": folder / "samples.jsonl",
    }
    write_markdown(result.report, files["markdown"])
    write_csv(result.report, files["csv"])
    write_json(result.report, files["json"])
    if result.bop19 is not None or masks is not None:
        _annotate_report(files["markdown"], files["json"], bop19=result.bop19, masks=masks)
    if result.baseline is not None:
        files["baseline_markdown"] = folder / "baseline.md"
        files["baseline_json"] = folder / "baseline.json"
        write_markdown(result.baseline, files["baseline_markdown"])
        write_json(result.baseline, files["baseline_json"])
        files["comparison"] = folder / "comparison.md"
        atomic_write_text(
            files["comparison"], compare_to_baseline(result.report, result.baseline, preset=preset)
        )
    if result.estimator is not None:
        files["estimator_markdown"] = folder / "estimator.md"
        files["estimator_json"] = folder / "estimator.json"
        write_markdown(result.estimator, files["estimator_markdown"])
        write_json(result.estimator, files["estimator_json"])
    if result.refinement is not None:
        files.update(write_refinement(result.refinement, folder))
    lines = [
        json.dumps(
            {
                "scene_id": e.scene_id,
                "im_id": e.im_id,
                "obj_id": r.obj_id,
                "add": r.add if math.isfinite(r.add) else None,
                "add_s": r.add_s if math.isfinite(r.add_s) else None,
                "diameter": r.diameter,
                "symmetric": r.symmetric,
                "score": e.score,
                **({} if result.bop19 is None else result.bop19.errors[i]),
            }
        )
        for i, (r, e) in enumerate(zip(result.records, result.estimates, strict=True))
    ]
    atomic_write_text(files["samples"], "\n".join(lines) + "\n")
    if bop_csv:  # an object without an estimate (a miss, a diverged model) has no BOP row
        found = [e for e in result.estimates if _finite_estimate(e)]
        files["bop"] = write_bop_results(folder / f"{bop_name}.csv", found)
    if plots and importlib.util.find_spec("matplotlib") is None:
        warnings.warn(
            "matplotlib is not installed (pip install 'prgcn-modules[viz]'): no accuracy plots",
            stacklevel=2,
        )
    elif plots:
        files["plots"] = folder / "plots"
        plot_accuracy_curves(
            result.records,
            files["plots"],
            max_threshold=result.report.settings.auc_max_threshold,
            fraction=result.report.settings.fraction,
        )
    if plots and contact_sheet and dataset is not None:
        sheet = folder / "contact_sheet.png"
        try:
            write_contact_sheet(result, dataset, sheet)
        except Exception as error:  # a picture never costs the evaluation it illustrates
            warnings.warn(f"no contact sheet: {type(error).__name__}: {error}", stacklevel=2)
        else:
            files["contact_sheet"] = sheet
            _link_contact_sheet(files["markdown"], files["json"], sheet.name)
    result.files = files
    return files


def _link_contact_sheet(markdown: Path, report_json: Path, name: str) -> None:
    """Link the contact sheet from ``report.md`` and name it in ``report.json``
    (``"contact_sheet"``), each rewritten atomically."""
    text = markdown.read_text(encoding="utf-8").rstrip("\n")
    text += (
        f"\n\nContact sheet: [{name}]({name}) (white: ground truth; green: ADD(-S) correct; "
        "red: not)."
    )
    atomic_write_text(markdown, text + "\n")
    data = json.loads(report_json.read_text(encoding="utf-8"))
    data["contact_sheet"] = name
    atomic_write_text(report_json, json.dumps(data, indent=2) + "\n")


def _annotate_report(
    markdown: Path, report_json: Path, *, bop19: Bop19Report | None, masks: str | None
) -> None:
    """Add the mask source and the BOP19 table to ``report.md``, and the same to
    ``report.json`` (keys ``"masks"``, ``"bop19"`` in percent), each rewritten atomically."""
    text = markdown.read_text(encoding="utf-8").rstrip("\n")
    if masks is not None:
        text += f"\n\nObject masks: {masks}."
    if bop19 is not None:
        text += "\n\n## BOP19\n\n" + bop19.to_markdown()
    atomic_write_text(markdown, text.rstrip("\n") + "\n")
    data = json.loads(report_json.read_text(encoding="utf-8"))
    if masks is not None:
        data["masks"] = masks
    if bop19 is not None:
        data["bop19"] = bop19.to_dict()
    atomic_write_text(report_json, json.dumps(data, indent=2) + "\n")


def _finite_estimate(estimate: PoseEstimate) -> bool:
    return bool(
        np.isfinite(np.asarray(estimate.rotation, dtype=np.float64)).all()
        and np.isfinite(np.asarray(estimate.translation, dtype=np.float64)).all()
    )


PUBLISHED_MEAN_AUC: Mapping[str, tuple[tuple[str, float], ...]] = MappingProxyType(
    {"lmo": (("PR-GCN (Zhou et al., ICCV 2021, Table 3)", 65.0), ("PVN3D (same table)", 63.2))}
)
"""Published mean ADD(-S) AUC (%) on a preset's objects: ``{preset: ((method, value), ...)}``.
They come from another setting (real training images, days on a GPU) and are printed as a
reference beside an evaluation, never as this run's result."""


def compare_to_baseline(
    report: PoseReport, baseline: PoseReport, *, preset: str | None = None
) -> str:
    """A markdown table: the model's and the trivial baseline's ADD(-S) < 0.1 d and ADD(-S)
    AUC per object and for the mean, with the difference in points, and one verdict line.

    The verdict says "has not learnt" when the model's mean ADD(-S) < 0.1 d is within 5 points
    of the baseline's (an untrained model scores at or below the baseline). With a ``preset``
    of :data:`PUBLISHED_MEAN_AUC`, a last paragraph sets this run's mean ADD(-S) AUC beside the
    published ones, labelled as a different setting.
    """
    base = {row.label: row for row in baseline.rows}
    titles = report.column_titles()
    acc, auc = titles["add_or_adds_accuracy"], titles["add_or_adds_auc"]
    lines = [
        f"| id | object | model {acc} (%) | baseline (%) | Δ | model {auc} (%) | baseline (%) "
        "| Δ |",
        "|---|---|--:|--:|--:|--:|--:|--:|",
    ]
    for row in (*report.objects, report.mean):
        other = base.get(row.label)
        if other is None:
            continue
        a, b = row.add_or_adds_accuracy * 100, other.add_or_adds_accuracy * 100
        c, d = row.add_or_adds_auc * 100, other.add_or_adds_auc * 100
        lines.append(
            f"| {row.label} | {row.name or ''} | {a:.1f} | {b:.1f} | {a - b:+.1f} | "
            f"{c:.1f} | {d:.1f} | {c - d:+.1f} |"
        )
    margin = (report.mean.add_or_adds_accuracy - baseline.mean.add_or_adds_accuracy) * 100
    verdict = (
        f"The model beats the trivial baseline by {margin:.1f} points of mean {acc}."
        if margin > 5
        else f"The model has NOT learnt beyond the trivial baseline (mean {acc} differs by "
        f"{margin:+.1f} points)."
    )
    text = (
        "Trivial baseline: translation = centroid of the object's observed points, rotation = "
        "the training split's mean rotation of the object.\n\n" + "\n".join(lines) + "\n\n"
        + verdict + "\n"
    )
    published = PUBLISHED_MEAN_AUC.get(preset or "")
    if published:
        others = ", ".join(f"{method} {value:.1f}" for method, value in published)
        text += (
            f"\nPublished mean {auc} on these objects, a different setting (real training "
            f"images, days on a GPU), for reference only: {others}. This run: "
            f"{report.mean.add_or_adds_auc * 100:.1f}.\n"
        )
    return text


def compare_estimator(report: PoseReport, estimator: PoseReport) -> str:
    """One line: the mean ADD(-S) < 0.1 d and ADD(-S) AUC of the estimator's pose (before
    refinement) against the final pose's, in percent, with the difference in points."""
    titles = report.column_titles()
    parts = []
    for key in ("add_or_adds_accuracy", "add_or_adds_auc"):
        before = getattr(estimator.mean, key) * 100
        after = getattr(report.mean, key) * 100
        parts.append(f"mean {titles[key]} {before:.1f} % -> {after:.1f} % ({after - before:+.1f})")
    return "estimator -> final pose: " + ", ".join(parts)


# --------------------------------------------------------------------------------------------
# scene models (batch_kind "scene", e.g. PVN3D-style): one record per object instance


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
    """Score a scene model (``batch_kind = "scene"``) per object instance, as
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
            batch, bad = _unwrap(item, reasons)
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
                baseline_records += _records(table, *pose_errors(base_r, base_t, truth), names)
            records += _records(table, add_errors, adds_errors, names)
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
    settings = _report_settings(config)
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


# --------------------------------------------------------------------------------------------
# eval.masks: object crops from a segmenter's masks (the paper's Table 7)


class SegmenterMiss(DatasetError):
    """An object instance whose predicted mask yields no usable sample (a failure)."""


class SegmentedObjectSamples(torch.utils.data.Dataset):
    """The object samples of ``dataset`` with each instance's mask predicted by a segmenter.

    The instances are ``dataset``'s (its index uses the ground truth, so both mask sources
    score the same objects); each sample is made as ``dataset`` makes it, with the same
    randomness, but from the predicted mask of the instance's class. A predicted mask that
    yields no sample (too few points with depth, empty) raises :class:`SegmenterMiss`, which
    the evaluation turns into a failure (infinite error), never a dropped sample.

    Args:
        dataset: an :class:`~prgcn_modules.data.samples.ObjectSampleDataset` (not augmented).
        segment: ``segment(rgb, depth, K) -> (O_s, H, W)`` bool masks, one per class of the
            segmenter (:func:`load_segmenter`).
        obj_ids: the segmenter's classes' BOP ids (mask ``c`` is ``obj_ids[c]``).

    Raises:
        ConfigError: an object of the dataset that the segmenter does not know.
    """

    def __init__(self, dataset: Any, segment: Callable[..., torch.Tensor], obj_ids) -> None:
        from ..errors import ConfigError

        self.dataset = dataset
        self.segment = segment
        self.lookup = {int(o): c for c, o in enumerate(obj_ids)}
        unknown = sorted({int(o) for o in dataset.bop.obj_ids} - set(self.lookup))
        if unknown:
            raise ConfigError(
                f"eval.masks: the segmenter knows objects {sorted(self.lookup)} but the data "
                f"holds {unknown} too; use a segmenter trained on this dataset's objects"
            )
        self._cached: tuple[int, torch.Tensor] | None = None

    def __len__(self) -> int:
        return len(self.dataset)

    def set_epoch(self, epoch: int) -> None:
        self.dataset.set_epoch(epoch)

    def instance(self, index: int):
        """``(frame, instance)`` of sample ``index``."""
        frame_index, instance_index = self.dataset.items[index]
        frame = self.dataset.bop.frames[frame_index]
        return frame, frame.instances[instance_index]

    def masks(self, frame_index: int) -> torch.Tensor:
        """The segmenter's ``(O_s, H, W)`` masks of a frame (the last frame's are kept)."""
        if self._cached is None or self._cached[0] != frame_index:
            bop = self.dataset.bop
            frame = bop.frames[frame_index]
            masks = self.segment(bop.load_rgb(frame), bop.load_depth(frame), frame.K)
            self._cached = (frame_index, masks.cpu())
        return self._cached[1]

    def __getitem__(self, index: int):
        frame, instance = self.instance(index)
        frame_index = self.dataset.items[index][0]
        mask = self.masks(frame_index)[self.lookup[int(instance.obj_id)]].numpy()
        sample = self.dataset.sample(index, mask=mask)
        if sample is None:
            raise SegmenterMiss(
                f"obj_id {int(instance.obj_id)} of scene {frame.scene_id} image {frame.im_id}: "
                f"its predicted mask has {int(mask.sum())} pixels, no usable sample"
            )
        return sample


class DetectedObjectSamples(SegmentedObjectSamples):
    """The object samples of ``dataset`` made from the masks of BOP default detections
    (``eval.masks=detections:FILE``, :mod:`prgcn_modules.data.detections`).

    Each GT instance gets a detection of its object in its image: with one instance of the
    object in the image, the detection with the highest score; with several, the top
    ``count`` detections by score, each given (in score order) to the not yet served instance
    whose visible GT mask it overlaps most (the association BOP's matching makes afterwards).
    An instance with no detection, or whose detected mask yields no sample, raises
    :class:`SegmenterMiss`: a failure (infinite error), never a dropped sample.

    Args:
        dataset: an :class:`~prgcn_modules.data.samples.ObjectSampleDataset` (not augmented).
        detections: ``{(scene_id, im_id): [Detection, ...]}`` highest score first
            (:func:`~prgcn_modules.data.detections.detections_by_image`).
    """

    def __init__(self, dataset: Any, detections: Mapping[tuple[int, int], Sequence]) -> None:
        self.dataset = dataset
        self.detections = detections
        self._cached = None

    def masks(self, frame_index: int):  # type: ignore[override]
        """``{instance index: (H, W) bool mask}`` of a frame's detected instances (cached)."""
        if self._cached is not None and self._cached[0] == frame_index:
            return self._cached[1]
        bop = self.dataset.bop
        frame = bop.frames[frame_index]
        found = self.detections.get((int(frame.scene_id), int(frame.im_id)), [])
        assigned: dict[int, np.ndarray] = {}
        for obj_id in {int(i.obj_id) for i in frame.instances}:
            members = [k for k, i in enumerate(frame.instances) if int(i.obj_id) == obj_id]
            candidates = [d for d in found if d.obj_id == obj_id][: len(members)]
            if len(members) == 1:
                if candidates:
                    assigned[members[0]] = candidates[0].mask()
                continue
            truth = {k: bop.load_mask(frame, frame.instances[k]) for k in members}
            for detection in candidates:
                mask = detection.mask()
                free = [k for k in members if k not in assigned]
                overlap = [int((mask & truth[k]).sum()) / max(1, int((mask | truth[k]).sum()))
                           for k in free]  # fmt: skip
                assigned[free[int(np.argmax(overlap))]] = mask
        self._cached = (frame_index, assigned)
        return assigned

    def __getitem__(self, index: int):
        frame, instance = self.instance(index)
        frame_index, instance_index = self.dataset.items[index]
        mask = self.masks(frame_index).get(instance_index)
        if mask is None:
            raise SegmenterMiss(
                f"obj_id {int(instance.obj_id)} of scene {frame.scene_id} image {frame.im_id}: "
                "no detection of the object in the image"
            )
        sample = self.dataset.sample(index, mask=mask)
        if sample is None:
            raise SegmenterMiss(
                f"obj_id {int(instance.obj_id)} of scene {frame.scene_id} image {frame.im_id}: "
                f"its detected mask has {int(mask.sum())} pixels, no usable sample"
            )
        return sample


def keep_targets(dataset: Any, targets: Sequence[Any]) -> list[tuple[Any, Any]]:
    """Keep only the samples of ``dataset`` that ``test_targets_bop19.json`` names (up to
    each target's ``inst_count`` instances of its object in its image); returns the
    ``(frame, instance)`` of the target instances left without a sample (too few valid
    points, no mask), which the BOP19 scores count as failures."""
    wanted: dict[tuple[int, int, int], int] = {}
    for target in targets:
        key = (int(target.scene_id), int(target.im_id), int(target.obj_id))
        wanted[key] = wanted.get(key, 0) + int(target.inst_count)
    used: dict[tuple[int, int, int], int] = {}
    kept = []
    for item in dataset.items:
        frame = dataset.bop.frames[item[0]]
        key = (int(frame.scene_id), int(frame.im_id), int(frame.instances[item[1]].obj_id))
        if used.get(key, 0) < wanted.get(key, 0):
            used[key] = used.get(key, 0) + 1
            kept.append(item)
    dataset.items = kept
    unserved = []
    for frame in dataset.bop.frames:
        taken: dict[int, int] = {}
        for instance in frame.instances:
            key = (int(frame.scene_id), int(frame.im_id), int(instance.obj_id))
            taken[key[2]] = taken.get(key[2], 0) + 1
            if used.get(key, 0) < taken[key[2]] <= wanted.get(key, 0):
                unserved.append((frame, instance))
    return unserved


def load_segmenter(
    path: str | os.PathLike[str], *, device: torch.device | str = "cpu", what: str = "eval.masks"
):
    """``(segment, obj_ids)`` of a trained scene model (``eval.masks: segmenter:PATH``, and
    ``prgcn infer --segmenter``; ``what`` names the setting in the errors).

    ``path`` is a run folder (its ``model.pt``) or a model file of a model with a semantic
    head (``model.type`` ``pvn3d`` or ``pvn3d+mmfgcn``); ``segment(rgb, depth, K)`` runs
    :func:`~prgcn_modules.adapters.pvn3d.segment_frame` on the run's ``data.n_scene`` points
    (labels spread to every valid pixel, ``fill="nearest"``).

    Raises:
        ConfigError: no such file, or a model without a semantic head.
    """
    from ..adapters.pvn3d import PVN3DPoseModel, segment_frame
    from ..errors import ConfigError
    from .models import load_trained_model

    path = Path(path)
    file = path / "model.pt" if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(
            f"{what}: segmenter {path} is neither a model file nor a run folder with "
            "model.pt; train one with `prgcn train --set model.type=pvn3d`"
        )
    model, state, config = load_trained_model(file, device=device)
    if not isinstance(model, PVN3DPoseModel):
        raise ConfigError(
            f"{what}: segmenter {file} holds a {config.model.get('type', 'prgcn')!r} model, "
            "which has no semantic head; give a pvn3d or pvn3d+mmfgcn run"
        )
    n_scene = config.data.n_scene

    def segment(rgb, depth, K) -> torch.Tensor:
        return segment_frame(model, rgb, depth, K, n_scene=n_scene, seed=config.train.seed)

    return segment, list(state["objects"]["obj_ids"])


def _take_misses(batches: Iterable[Any], samples: SegmentedObjectSamples, misses: list) -> Any:
    """The batches without their :class:`SegmenterMiss` items, which go into ``misses`` as
    ``(frame, instance)``."""
    for item in batches:
        kept = []
        for bad in item.skipped:
            if bad.reason.startswith(f"{SegmenterMiss.__name__}:"):
                misses.append(samples.instance(bad.index))
            else:
                kept.append(bad)
        yield type(item)(item.batch, kept)


def _add_misses(
    result: EvaluationResult, misses: Sequence, objects, config: EvalConfig, *, baseline: bool
) -> None:
    """Count every missed instance as a failure (infinite ADD and ADD-S, no estimate), for
    the model and for the baseline (which has no mask either); rebuild the reports."""
    if not misses:
        return
    index = {int(o): c for c, o in enumerate(objects["obj_ids"])}
    names = dict(zip(objects["obj_ids"], objects["names"], strict=True))
    failures = []
    for frame, instance in misses:
        c = index[int(instance.obj_id)]
        failures.append((int(instance.obj_id), float(objects["diameters"][c]),
                         bool(objects["symmetric"][c])))  # fmt: skip
        result.estimates.append(
            PoseEstimate(int(frame.scene_id), int(frame.im_id), int(instance.obj_id), 0.0,
                         np.full((3, 3), np.nan), np.full(3, np.nan))  # fmt: skip
        )
        result.truths.append((np.asarray(instance.R), np.asarray(instance.t)))
    inf = [math.inf] * len(failures)
    result.records += _records(failures, inf, inf, names)
    result.missed += len(failures)
    settings = _report_settings(config)
    result.report = build_report(result.records, **settings)
    if baseline:
        result.baseline_records += _records(failures, inf, inf, names)
        result.baseline = build_report(result.baseline_records, **settings)
    if result.estimator is not None:
        result.estimator_records += _records(failures, inf, inf, names)
        result.estimator = build_report(result.estimator_records, **settings)


def _bop_dataset_name(bop, config) -> str:
    name = config.data.preset or Path(bop.root).name
    return "".join(ch for ch in name if ch.isalnum()) or "dataset"


def remap_obj_index(batches: Iterable[Any], obj_ids: Sequence[int]) -> Iterable[Any]:
    """Give every batch the model's class index of its ``obj_id`` (the training order)."""
    lookup = {int(o): i for i, o in enumerate(obj_ids)}
    for item in batches:
        batch = item.batch if hasattr(item, "batch") else item
        if batch is not None:
            ids = batch["obj_id"].tolist()
            unknown = sorted({i for i in ids if i not in lookup})
            if unknown:
                raise InputError(
                    f"the evaluation data holds object id(s) {unknown} the model was not "
                    f"trained on (it knows {sorted(lookup)})"
                )
            batch["obj_index"] = torch.tensor([lookup[i] for i in ids], dtype=torch.int64)
        yield item


def run_evaluation(
    *,
    model: torch.nn.Module,
    objects: Mapping[str, Any],
    config: Any,
    dataset_root: str | os.PathLike[str] | None = None,
    split: str | None = None,
    output_dir: str | os.PathLike[str],
    device: torch.device | str = "cpu",
    missing_ok: bool = True,
    print_fn: Callable[[str], None] = print,
) -> EvaluationResult | None:
    """``prgcn eval`` (and the end of ``prgcn train``): score a model on a BOP split and write
    the report, plots and BOP19 CSV into ``output_dir``.

    Args:
        model: the trained model.
        objects: the checkpoint's object list (:func:`prgcn_modules.engine.build.object_metadata`).
        config: the run config (its ``data`` and ``eval`` sections).
        dataset_root: the BOP folder (default: :func:`~prgcn_modules.engine.build.ensure_dataset`).
        split: the split (default ``config.data.eval_split``).
        missing_ok: a missing split prints a note and returns None instead of raising.
    """
    from ..errors import ConfigError
    from .data import ResumableSampler, SafeDataset, make_loader
    from .datasets import batch_kind, ensure_dataset, open_bop, open_sample_dataset, sample_collate

    split = split or config.data.eval_split
    root = Path(dataset_root) if dataset_root is not None else ensure_dataset(config.data)
    if not (root / split).is_dir():
        if missing_ok:
            print_fn(f"no {split!r} split in {root}: evaluation skipped")
            return None
        raise DatasetError(f"split folder {root / split} does not exist")
    bop = open_bop(root, split, config.data)
    kind = batch_kind(model)
    dataset = open_sample_dataset(
        bop, config.data, train=False, seed=config.train.seed, kind=kind
    )
    index_stats = getattr(dataset, "index_stats", None)
    segmenter = segmenter_path(config.eval.masks)
    detected = detections_path(config.eval.masks)
    if (segmenter is not None or detected is not None) and kind == "scene":
        raise ConfigError(
            f"eval.masks={config.eval.masks!r} applies to object models (it replaces the "
            "masks their crops come from); a scene model segments the frame itself: use "
            "eval.masks=gt"
        )
    targets = bop.targets
    untargeted = 0
    unserved: list[tuple[Any, Any]] = []
    scene_targets = None
    if targets is not None and kind == "scene":
        scene_targets = {}
        for t in targets:
            key = (int(t.scene_id), int(t.im_id), int(t.obj_id))
            scene_targets[key] = scene_targets.get(key, 0) + int(t.inst_count)
        print_fn(f"test_targets_bop19.json: only its {len(targets)} targets are scored")
    elif targets is not None:
        before = len(dataset)
        unserved = keep_targets(dataset, targets)
        untargeted = before - len(dataset)
        print_fn(
            f"test_targets_bop19.json: {len(dataset)} target instances evaluated"
            + (f", {untargeted} other instances left out" if untargeted else "")
            + (
                f", {len(unserved)} targets without a usable sample (failures in the BOP19 "
                "scores)"
                if unserved
                else ""
            )
        )
    if segmenter is not None:
        segment, segmenter_ids = load_segmenter(segmenter, device=device)
        dataset = SegmentedObjectSamples(dataset, segment, segmenter_ids)
    detector_time: dict[tuple[int, int], float] = {}
    if detected is not None:
        from ..data.detections import detections_by_image, read_detections

        grouped = detections_by_image(read_detections(detected))
        detector_time = {key: max(d.time for d in items) for key, items in grouped.items()}
        dataset = DetectedObjectSamples(dataset, grouped)
    safe = SafeDataset(_EachInstanceOnce.wrap(dataset), seed=config.train.seed)
    sampler = ResumableSampler(len(safe), seed=config.train.seed, shuffle=False)
    loader = make_loader(
        safe,
        sampler,
        batch_size=config.eval.batch_size,
        collate_fn=sample_collate(kind),
        num_workers=config.data.num_workers,
        drop_last=False,
    )
    names = dict(zip(objects["obj_ids"], objects["names"], strict=True))
    eval_points = None
    if config.eval.add_points == "models_eval":
        if kind == "scene":
            raise ConfigError(
                "eval.add_points=models_eval applies to object models; a scene model is "
                "scored on its checkpoint's model points"
            )
        eval_points, points_source = eval_model_points(bop, objects["obj_ids"])
        print_fn(f"ADD and ADD-S on the vertices of {points_source}/")
    mean_rotations = objects.get("mean_rotations")
    baseline = None if mean_rotations is None else baseline_predictor(mean_rotations)
    if kind == "scene":
        result = evaluate_scene_model(
            model,
            loader,
            objects=objects,
            device=device,
            bf16=config.train.bf16,
            config=config.eval,
            object_names=names,
            baseline=baseline,
            targets=scene_targets,
        )
    else:
        misses: list = []
        predicted_masks = segmenter is not None or detected is not None
        batches = _take_misses(loader, dataset, misses) if predicted_masks else loader
        try:
            result = evaluate_model(
                model,
                remap_obj_index(batches, objects["obj_ids"]),
                device=device,
                bf16=config.train.bf16,
                config=config.eval,
                object_names=names,
                baseline=baseline,
                eval_points=eval_points,
            )
        except InputError:
            if not misses:  # no sample at all, not one whose predicted mask failed
                raise
            result = EvaluationResult(report=None, records=[], estimates=[])  # type: ignore[arg-type]
        _add_misses(result, misses, objects, config.eval, baseline=baseline is not None)
    if index_stats is not None:
        for reason, count in index_stats.skipped.items():
            result.skip_reasons[reason] = result.skip_reasons.get(reason, 0) + int(count)
            result.skipped += int(count)
    if detector_time:
        result.estimates = [
            e._replace(time_s=e.time_s + max(0.0, detector_time.get((e.scene_id, e.im_id), 0.0)))
            for e in result.estimates
        ]
    if kind == "scene":
        masks_label = "the scene model's own segmentation"
    elif segmenter is not None:
        masks_label = f"a segmenter's ({segmenter})"
    elif detected is not None:
        masks_label = f"detections ({detected})"
    else:
        masks_label = "ground truth (mask_visib): not a BOP challenge result"
    ground_truth = kind != "scene" and segmenter is None and detected is None
    if config.eval.bop19 and len(result.truths) == len(result.estimates) and result.estimates:
        # a target without a sample has no estimate: a failure, as the toolkit counts it
        nan = np.full(3, np.nan)
        result.bop19 = score_bop19(
            [*result.estimates]
            + [PoseEstimate(int(f.scene_id), int(f.im_id), int(i.obj_id), 0.0,
                            np.full((3, 3), np.nan), nan) for f, i in unserved],  # fmt: skip
            [*result.truths] + [(np.asarray(i.R), np.asarray(i.t)) for _, i in unserved],
            bop,
            object_names=names,
            vsd_delta=config.eval.vsd_delta,
            device=device,
        )
    check_bad_fraction(
        result.skip_reasons,
        len(result.records),
        config.eval.max_bad_fraction,
        where=f"evaluation of {root} [{split}]",
    )
    def write_all(folder: Path) -> dict[str, Path]:
        written = write_evaluation(
            result,
            folder,
            bop_name=f"{'prgcn-gtmasks' if ground_truth else 'prgcn'}_"
            f"{_bop_dataset_name(bop, config)}-{split}",
            plots=config.eval.plots,
            bop_csv=config.eval.bop_csv,
            preset=config.data.preset,
            masks=masks_label,
            dataset=bop,
            contact_sheet=config.eval.contact_sheet,
        )
        annotate_skips(  # every skip, with its reason, in report.md and report.json
            written["markdown"],
            written["json"],
            skipped=result.skipped,
            reasons=result.skip_reasons,
            evaluated=len(result.records),
        )
        return written

    # written into a temporary folder, moved into place when complete: never a mix of two
    files = write_folder(output_dir, write_all)
    result.files = files
    print_fn(
        f"evaluation on {root} [{split}]: {len(result.records)} object samples, "
        f"{result.skipped} skipped {result.skip_reasons or ''}".rstrip()
    )
    print_fn(f"object masks: {masks_label}")
    if kind == "scene" or segmenter is not None or detected is not None:
        source = (
            "scene model"
            if kind == "scene"
            else f"segmenter masks ({segmenter})"
            if segmenter is not None
            else f"detections ({detected})"
        )
        print_fn(
            f"{source}: {result.missed} of {len(result.records)} objects not found "
            "(counted as failures)"
            + (
                ""
                if result.mask_iou is None
                else f"; segmentation mean IoU {100 * result.mask_iou:.1f} %"
            )
        )
    print_fn(result.report.to_markdown())
    if result.bop19 is not None:
        print_fn(result.bop19.to_markdown())
    if result.estimator is not None:
        print_fn(compare_estimator(result.report, result.estimator))
    if result.refinement is not None:
        print_fn(result.refinement.to_markdown())
    if result.baseline is not None:
        print_fn(compare_to_baseline(result.report, result.baseline, preset=config.data.preset))
    else:
        print_fn(
            "no trivial baseline: this checkpoint has no objects['mean_rotations'] (written by "
            "training runs of this version)"
        )
    print_fn(
        f"{result.seconds_per_sample * 1000:.1f} ms per object sample (model only); files: "
        + ", ".join(f"{key} {path}" for key, path in files.items())
    )
    return result
