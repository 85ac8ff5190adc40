"""The ``object`` task, the default kind of model: one cropped object per sample.

Its models (PR-GCN, the DenseFusion-style host and its variants, a plugin's object model) are
called as ``model(rgb_crop, choose, points, obj_index, crop_sizes=...)`` on
:func:`~prgcn_modules.data.samples.collate` batches of
:class:`~prgcn_modules.data.samples.ObjectSampleDataset` samples, are scored per object
sample (:func:`~prgcn_modules.engine.scoring.evaluate_model`, with ground-truth masks, a
segmenter's or detections'), and estimate one pose per given mask on a frame.
:class:`ObjectTask` is registered as ``object`` by the built-in plugin.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np
import torch

from ..errors import InputError
from ..report import build_report
from .bop_results import PoseEstimate
from .config import EvalConfig, detections_path, segmenter_path
from .instances import PoseResult, instance_errors, object_index
from .models import INPUT_KEYS
from .scoring import (
    EvaluationResult,
    evaluate_model,
    evaluation_loader,
    model_predictor,
    report_settings,
    sample_records,
)
from .segmented import (
    DetectedObjectSamples,
    SegmentedObjectSamples,
    SegmenterMiss,
    keep_targets,
    remap_obj_index,
)
from .task import Task, TaskEvaluation

__all__ = ["ObjectTask", "TrainableModel", "object_contract_problems"]


class TrainableModel(Protocol):
    """What :class:`~prgcn_modules.engine.trainer.Trainer` needs from an object model
    (:class:`prgcn_modules.nn.prgcn.PRGCN` has it).

    - ``model(rgb_crop, choose, points, obj_index, crop_sizes=batch["crop_size"])`` (the
      keyword None when the batch has no ``crop_size``;
      :func:`~prgcn_modules.engine.models.forward_batch`) → an output with ``.refined`` (a
      :class:`~prgcn_modules.nn.prn.PRNOutput`, or None without PRN);
    - ``model.loss(output, batch)`` → a NamedTuple with ``total`` (L = L_pose + mu L_prn) and
      ``pose`` (L_pose) and further scalar parts (logged);
    - ``model.prn``: the PRN submodule, or None — the PRN phase calls ``model.prn(points)``
      and ``model.prn_loss(prn_output, batch)`` → a NamedTuple with ``loss`` (L_prn, the same
      as inside ``model.loss``) and further scalar parts;
    - ``model.discriminator`` (None without PRN) and ``model.discriminator_loss(refined,
      batch)``, ``refined`` the (detached) PRNOutput of the generator step.

    With ``train.bf16`` the forward passes run under autocast and the three losses get their
    outputs as they come (bf16): they are the model's to compute in float32 (PRGCN's do).

    A model of another batch kind is fed its task's batches instead and run as its task says
    (:mod:`prgcn_modules.engine.task`): a *scene model* (e.g. ``pvn3d``) gets
    :func:`~prgcn_modules.data.scene.collate_scenes` batches, ``model.forward_batch(batch)`` →
    its output, ``model.loss(output, batch)`` as above, ``model.estimate_poses(output,
    batch)`` → one pose per instance row (evaluation, inference), and ``prn`` /
    ``discriminator`` None (:func:`~prgcn_modules.engine.models.check_trainable_model`,
    docs/plugins.md).
    """


def object_contract_problems(model: Any) -> list[str]:
    """What an object model lacks of the object-model contract (docs/plugins.md, "The model
    contract"): the forward signature, ``loss``, and ``prn_loss`` / ``discriminator_loss``
    beside a ``prn`` / ``discriminator`` module."""
    problems = []
    try:
        inspect.signature(model.forward).bind(*INPUT_KEYS, crop_sizes=None)
    except TypeError as error:
        problems.append(
            "its forward cannot be called as forward(rgb_crop, choose, points, obj_index, "
            f"crop_sizes=...): {error}"
        )
    except ValueError:  # a builtin without a signature: let the call decide
        pass
    if not callable(getattr(model, "loss", None)):
        problems.append("it has no method loss(output, batch)")
    prn = getattr(model, "prn", None)
    if prn is not None:
        if not callable(prn):
            problems.append(f"its prn is a {type(prn).__name__}, neither a module nor None")
        if not callable(getattr(model, "prn_loss", None)):
            problems.append("it has a prn but no method prn_loss(prn_output, batch)")
    discriminator = getattr(model, "discriminator", None)
    if discriminator is not None:
        if not isinstance(discriminator, torch.nn.Module):
            problems.append(
                f"its discriminator is a {type(discriminator).__name__}, neither a "
                "module nor None"
            )
        if not callable(getattr(model, "discriminator_loss", None)):
            problems.append(
                "it has a discriminator but no method discriminator_loss(refined, batch)"
            )
    return problems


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


class ObjectTask(Task):
    """One cropped object per sample (PR-GCN, the DenseFusion-style host, ...): the default
    task of a model without a ``batch_kind``."""

    name = "object"
    label = "object model"
    finds_objects = False

    def dataset(self, bop: Any, data: Any, *, train: bool, seed: int) -> Any:
        """Object samples (:class:`~prgcn_modules.data.samples.ObjectSampleDataset`),
        augmented for training (``data.augment``), plain for evaluation."""
        from ..data.samples import ObjectSampleDataset

        return ObjectSampleDataset(
            bop,
            num_points=data.num_points,
            num_model_points=data.num_model_points,
            num_gt_points=data.num_gt_points,
            augment=train and data.augment,
            seed=seed,
            **data.sample_options,
        )

    def collate_fn(self) -> Callable[[list[Any]], dict[str, Any]]:
        """:func:`prgcn_modules.data.samples.collate`."""
        from ..data.samples import collate

        return collate

    def contract_problems(self, model: Any) -> list[str]:
        return object_contract_problems(model)

    def forward(self, model: Any, batch: Mapping[str, Any]) -> Any:
        """``model(rgb_crop, choose, points, obj_index, crop_sizes=batch.get("crop_size"))``."""
        return model(*(batch[key] for key in INPUT_KEYS), crop_sizes=batch.get("crop_size"))

    def validation(self, batches, objects, *, config, bf16, samples, log_baseline):
        """The baseline scored (and logged) at once; then ``evaluate_model`` per call."""
        from .baseline import baseline_predictor
        from .scoring import evaluate_predictions

        batches = list(remap_obj_index(batches, objects["obj_ids"]))
        baseline = evaluate_predictions(
            baseline_predictor(objects["mean_rotations"]), batches, config=config
        )
        log_baseline(baseline.report, samples)

        def score(model: torch.nn.Module):
            device = next(model.parameters()).device
            return evaluate_model(model, batches, device=device, bf16=bf16, config=config).report

        return score

    def evaluate(self, model, bop, dataset, *, objects, config, baseline, device, print_fn):
        """Every object sample (the BOP19 targets' only, when the split has
        ``test_targets_bop19.json``) from ground-truth masks, a segmenter's
        (``eval.masks=segmenter:PATH``) or detections' (``eval.masks=detections:FILE``); an
        instance whose predicted mask yields no sample is a failure."""
        segmenter = segmenter_path(config.eval.masks)
        detected = detections_path(config.eval.masks)
        unserved: list[tuple[Any, Any]] = []
        targets = bop.targets
        if targets is not None:
            before = len(dataset)
            unserved = keep_targets(dataset, targets)
            untargeted = before - len(dataset)
            print_fn(
                f"test_targets_bop19.json: {len(dataset)} target instances evaluated"
                + (f", {untargeted} other instances left out" if untargeted else "")
                + (
                    f", {len(unserved)} targets without a usable sample (failures in the "
                    "BOP19 scores)"
                    if unserved
                    else ""
                )
            )
        if segmenter is not None:
            from . import evaluate  # its load_segmenter: where a host (or a test) replaces it

            segment, segmenter_ids = evaluate.load_segmenter(segmenter, device=device)
            dataset = SegmentedObjectSamples(dataset, segment, segmenter_ids)
        detector_time: dict[tuple[int, int], float] = {}
        if detected is not None:
            from ..data.detections import detections_by_image, read_detections

            grouped = detections_by_image(read_detections(detected))
            detector_time = {key: max(d.time for d in items) for key, items in grouped.items()}
            dataset = DetectedObjectSamples(dataset, grouped)
        loader = evaluation_loader(dataset, config, self.collate_fn())
        names = dict(zip(objects["obj_ids"], objects["names"], strict=True))
        eval_points = None
        if config.eval.add_points == "models_eval":
            from .bop19 import eval_model_points

            eval_points, points_source = eval_model_points(bop, objects["obj_ids"])
            print_fn(f"ADD and ADD-S on the vertices of {points_source}/")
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
        if segmenter is not None:
            masks, finder = f"a segmenter's ({segmenter})", f"segmenter masks ({segmenter})"
        elif detected is not None:
            masks, finder = f"detections ({detected})", f"detections ({detected})"
        else:
            masks, finder = "ground truth (mask_visib): not a BOP challenge result", None
        return TaskEvaluation(
            result,
            masks,
            ground_truth=not predicted_masks,
            finder=finder,
            unserved=unserved,
            detector_time=detector_time,
        )

    def estimate(
        self,
        model,
        objects,
        rgb,
        depth,
        K,
        instances,
        *,
        num_points,
        device="cpu",
        bf16=False,
        seed=0,
        n_scene=2048,
    ) -> tuple[list[PoseResult], list[dict[str, Any]]]:
        """One object sample per instance mask, made exactly as training makes it, all in one
        batch; the most confident pose of each."""
        from ..data.samples import SampleStats, make_object_sample

        if instances is None:
            raise InputError(
                f"instances is None, but a {type(model).__name__} is an object model: it needs "
                "one mask per instance (--mask FILE=OBJ) or a segmenter that predicts them "
                "(--segmenter SEG, run_inference(segmenter=...))"
            )
        points_by_object = objects["points"]
        samples, kept, skipped = [], [], []
        for number, instance in enumerate(instances):
            index = object_index(objects, instance.obj_id)
            obj_points = points_by_object[index].numpy()
            stats = SampleStats()
            rotation = np.eye(3) if instance.rotation is None else instance.rotation
            translation = np.zeros(3) if instance.translation is None else instance.translation
            sample = make_object_sample(
                rgb,
                depth,
                instance.mask,
                K,
                rotation,
                translation,
                model_points=obj_points,
                surface_points=obj_points,
                rng=np.random.default_rng([seed, number]),
                num_points=num_points,
                obj_index=index,
                obj_id=int(objects["obj_ids"][index]),
                symmetric=bool(objects["symmetric"][index]),
                diameter=float(objects["diameters"][index]),
                stats=stats,
            )
            if sample is None:
                reason = ", ".join(stats.skipped) or "unusable"
                skipped.append(
                    {
                        "obj_id": int(objects["obj_ids"][index]),
                        "mask": instance.source,
                        "reason": reason,
                    }
                )
                continue
            samples.append(sample)
            kept.append((index, instance))
        if not samples:
            return [], skipped
        batch = self.collate_fn()(samples)
        model.eval()
        rotation, translation, score, *_ = model_predictor(model, device=device, bf16=bf16)(batch)
        rotation, translation = rotation.double().cpu(), translation.double().cpu()
        results = []
        for row, (index, instance) in enumerate(kept):
            results.append(
                PoseResult(
                    obj_id=int(objects["obj_ids"][index]),
                    name=str(objects["names"][index]),
                    rotation=rotation[row].numpy(),
                    translation=translation[row].numpy(),
                    score=float(score[row]),
                    source=instance.source,
                    **instance_errors(
                        instance, rotation[row], translation[row], points_by_object[index]
                    ),
                    gt_rotation=instance.rotation,
                    gt_translation=instance.translation,
                )
            )
        return results, skipped
