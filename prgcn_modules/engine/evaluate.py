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

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import DatasetError
from ..io import write_folder
from ..report import (
    annotate_skips,
    check_bad_fraction,
)
from .baseline import baseline_predictor
from .bop19 import score_bop19
from .bop_results import BOP_CSV_HEADER, PoseEstimate, read_bop_results, write_bop_results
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
    EvaluationResult,
    evaluate_model,
    evaluate_predictions,
    model_predictor,
    pose_errors,
)
from .segmented import (
    DetectedObjectSamples,
    SegmentedObjectSamples,
    SegmenterMiss,
    keep_targets,
    load_segmenter,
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
    from .datasets import ensure_dataset, open_bop
    from .task import model_task

    split = split or config.data.eval_split
    root = Path(dataset_root) if dataset_root is not None else ensure_dataset(config.data)
    if not (root / split).is_dir():
        if missing_ok:
            print_fn(f"no {split!r} split in {root}: evaluation skipped")
            return None
        raise DatasetError(f"split folder {root / split} does not exist")
    bop = open_bop(root, split, config.data)
    task = model_task(model)
    dataset = task.dataset(bop, config.data, train=False, seed=config.train.seed)
    index_stats = getattr(dataset, "index_stats", None)
    names = dict(zip(objects["obj_ids"], objects["names"], strict=True))
    mean_rotations = objects.get("mean_rotations")
    baseline = None if mean_rotations is None else baseline_predictor(mean_rotations)
    evaluation = task.evaluate(
        model,
        bop,
        dataset,
        objects=objects,
        config=config,
        baseline=baseline,
        device=device,
        print_fn=print_fn,
    )
    result, unserved = evaluation.result, evaluation.unserved
    detector_time, masks_label = evaluation.detector_time, evaluation.masks
    ground_truth = evaluation.ground_truth
    if index_stats is not None:
        for reason, count in index_stats.skipped.items():
            result.skip_reasons[reason] = result.skip_reasons.get(reason, 0) + int(count)
            result.skipped += int(count)
    if detector_time:
        result.estimates = [
            e._replace(time_s=e.time_s + max(0.0, detector_time.get((e.scene_id, e.im_id), 0.0)))
            for e in result.estimates
        ]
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
    if evaluation.finder is not None:
        source = evaluation.finder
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
