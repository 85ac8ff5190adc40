"""What an evaluation writes: the reports, the accuracy plots, the contact sheet, the BOP19 CSV
(:func:`write_evaluation`), and the comparison with the trivial baseline.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import torch

from ..errors import InputError
from ..io import atomic_open, atomic_write_text
from ..metrics import accuracy_curve
from ..report import (
    PoseReport,
    SampleRecord,
    write_csv,
    write_json,
    write_markdown,
)
from .bop19 import Bop19Report
from .bop_results import PoseEstimate, write_bop_results
from .refinement import (
    write_refinement,
)
from .scoring import EvaluationResult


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
