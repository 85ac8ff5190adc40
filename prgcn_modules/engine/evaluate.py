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

import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import DatasetError, InputError
from ..io import write_folder
from ..report import (
    annotate_skips,
    build_report,
    check_bad_fraction,
)
from .baseline import baseline_predictor
from .bop19 import eval_model_points, score_bop19
from .bop_results import BOP_CSV_HEADER, PoseEstimate, read_bop_results, write_bop_results
from .config import EvalConfig, detections_path, segmenter_path
from .eval_report import (
    PUBLISHED_MEAN_AUC,
    compare_estimator,
    compare_to_baseline,
    plot_accuracy_curves,
    sheet_poses,
    write_contact_sheet,
    write_evaluation,
)
from .scene_scoring import evaluate_scene_model, instance_ious
from .scoring import (
    EachInstanceOnce,
    EvaluationResult,
    evaluate_model,
    evaluate_predictions,
    model_predictor,
    pose_errors,
    report_settings,
    sample_records,
)
from .segmented import (
    DetectedObjectSamples,
    SegmentedObjectSamples,
    SegmenterMiss,
    keep_targets,
    load_segmenter,
    remap_obj_index,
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
    result.records += sample_records(failures, inf, inf, names)
    result.missed += len(failures)
    settings = report_settings(config)
    result.report = build_report(result.records, **settings)
    if baseline:
        result.baseline_records += sample_records(failures, inf, inf, names)
        result.baseline = build_report(result.baseline_records, **settings)
    if result.estimator is not None:
        result.estimator_records += sample_records(failures, inf, inf, names)
        result.estimator = build_report(result.estimator_records, **settings)


def _bop_dataset_name(bop, config) -> str:
    name = config.data.preset or Path(bop.root).name
    return "".join(ch for ch in name if ch.isalnum()) or "dataset"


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
    safe = SafeDataset(EachInstanceOnce.wrap(dataset), seed=config.train.seed)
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
