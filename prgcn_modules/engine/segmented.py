"""``eval.masks``: object samples cut with a segmenter's masks or a detections file instead of
the ground-truth masks (the paper's Table 7): the datasets, the segmenter, the misses.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import DatasetError, InputError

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
    """``(segment, obj_ids)`` of a trained model that segments a frame (``eval.masks:
    segmenter:PATH``, and ``prgcn infer --segmenter``; ``what`` names the setting in the
    errors).

    ``path`` is a run folder (its ``model.pt``) or a model file of a model with a semantic
    head (``model.type`` ``pvn3d`` or ``pvn3d+mmfgcn``); ``segment(rgb, depth, K)`` is what
    the model's task gives (:meth:`~prgcn_modules.engine.task.Task.segmenter`: for the
    PVN3D-style models, :func:`~prgcn_modules.adapters.pvn3d.segment_frame` on the run's
    ``data.n_scene`` points, labels spread to every valid pixel).

    Raises:
        ConfigError: no such file, or a model without a semantic head.
    """
    from ..errors import ConfigError
    from .models import load_trained_model
    from .task import model_task

    path = Path(path)
    file = path / "model.pt" if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(
            f"{what}: segmenter {path} is neither a model file nor a run folder with "
            "model.pt; train one with `prgcn train --set model.type=pvn3d`"
        )
    model, state, config = load_trained_model(file, device=device)
    segment = model_task(model).segmenter(model, config)
    if segment is None:
        raise ConfigError(
            f"{what}: segmenter {file} holds a {config.model.get('type', 'prgcn')!r} model, "
            "which has no semantic head; give a pvn3d or pvn3d+mmfgcn run"
        )
    return segment, list(state["objects"]["obj_ids"])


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
