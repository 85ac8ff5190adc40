"""Object samples: one training/evaluation example per visible object instance.

A sample is what PR-GCN (and DenseFusion-style hosts) eat: an RGB crop around the instance,
``choose`` (the crop pixels the points come from), the back-projected raw points, model points
in the object frame, the same points posed by the ground truth (``target``), a complete
ground-truth cloud for PRN's loss (``gt_points``), and the pose.

Crop rule (as DenseFusion's, re-derived): the instance box (visible mask, or a given box) is
clipped to the image, each side is rounded UP to a multiple of 40 pixels (at most 680 and at
most the image), the crop is centred on the box centre and shifted to lie inside the image.
Crop sides are then multiples of 40, hence of 8 (the texture encoder's stride).

Pixel convention: ``choose`` indexes the crop flattened row-major, ``row * crop_w + col``;
pixel ``(row, col)`` of the crop is ``(crop_box.row_min + row, crop_box.col_min + col)`` of the
image; points are ``ops.backproject`` of those pixels (OpenCV pinhole, pixel centres at integer
coordinates), in METRES in the camera frame.

Images are the one channels-first exception: ``rgb_crop`` is (3, h, w) float32 in [0, 1].
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import DatasetError, DTypeError, InputError, ShapeError
from .bop import BopDataset, FrameInfo
from .meshes_io import sample_surface_points

__all__ = [
    "SKIP_REASONS",
    "CropBox",
    "Augmentation",
    "ObjectSample",
    "SampleStats",
    "compute_crop_box",
    "make_object_sample",
    "collate",
    "COLLATE_KEYS",
    "SkippingDataset",
    "ObjectSampleDataset",
]

CROP_MULTIPLE = 40
MAX_CROP_SIDE = 680

SKIP_REASONS = ("no_depth", "no_mask", "too_few_points", "out_of_image")
"""Why an instance yields no sample: the frame has no depth image; the instance has no mask
file; fewer than ``min_points`` pixels of the visible mask have a valid depth; its box lies
outside the image."""

COLLATE_KEYS = (
    "rgb_crop",
    "choose",
    "crop_size",
    "points",
    "model_points",
    "target",
    "gt_points",
    "rotation",
    "translation",
    "obj_index",
    "obj_id",
    "symmetric",
    "diameter",
    "scene_id",
    "im_id",
)
"""The keys of a :func:`collate` batch, in order."""


class CropBox(NamedTuple):
    """A crop in image pixels: rows ``[row_min, row_max)``, columns ``[col_min, col_max)``."""

    row_min: int
    row_max: int
    col_min: int
    col_max: int

    @property
    def height(self) -> int:
        return self.row_max - self.row_min

    @property
    def width(self) -> int:
        return self.col_max - self.col_min


@dataclass(frozen=True)
class Augmentation:
    """Training augmentation (DenseFusion's recipe); all randomness from the sample's Generator.

    Attributes:
        brightness, contrast, saturation: colour-jitter strengths: each factor is drawn from
            ``U[1 - s, 1 + s]`` (DenseFusion: ColorJitter(0.2, 0.2, 0.2, 0.05)).
        hue: hue shift drawn from ``U[-hue, hue]`` turns (fractions of the colour circle).
        depth_noise_std: std of Gaussian noise (metres) added to each raw point's depth; the
            point moves along its pixel ray (x and y scale with z).
        translation_noise: one offset per sample, each axis ``U[-a, a]`` metres (default
            3 cm), added to the raw points, ``target``, ``gt_points`` and ``translation``
            together, so the ground truth stays consistent with the cloud.
    """

    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.05
    depth_noise_std: float = 0.001
    translation_noise: float = 0.03

    def __post_init__(self) -> None:
        for name in ("brightness", "contrast", "saturation", "depth_noise_std"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise InputError(f"{name} must be a finite number >= 0; got {value!r}")
        if not 0 <= self.hue <= 0.5:
            raise InputError(f"hue must lie in [0, 0.5]; got {self.hue!r}")
        if not (self.translation_noise >= 0 and math.isfinite(self.translation_noise)):
            raise InputError(
                f"translation_noise must be a finite number >= 0; got {self.translation_noise!r}"
            )


class ObjectSample(NamedTuple):
    """One visible object instance, ready for :func:`collate` (numpy arrays; pickles cheaply).

    Attributes:
        rgb_crop: (3, h, w) float32 in [0, 1], RGB, channels-first; h and w multiples of 40.
        choose: (N,) int64 indices into the crop flattened row-major (``row * w + col``).
        points: (N, 3) float32 metres, camera frame: the back-projected ``choose`` pixels.
        model_points: (P, 3) float32 metres, object frame, random surface points.
        target: (P, 3) float32 metres, camera frame: ``model_points @ R.T + t``.
        gt_points: (G, 3) float32 metres, camera frame: a complete posed surface cloud (other
            surface points than ``model_points``), PRN's ground truth.
        rotation: (3, 3) float32, ``p_cam = R @ p_obj + t``.
        translation: (3,) float32 metres.
        obj_index: 0-based class index in the dataset's object list.
        obj_id: BOP object id.
        symmetric: ADD-S (True) or ADD (False) for this object.
        diameter: metres.
        scene_id, im_id: BOP ids of the frame.
        crop_box: the crop in image pixels.
        num_valid: how many distinct pixels were available (``< N`` means wrap padding).
    """

    rgb_crop: np.ndarray
    choose: np.ndarray
    points: np.ndarray
    model_points: np.ndarray
    target: np.ndarray
    gt_points: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    obj_index: int
    obj_id: int
    symmetric: bool
    diameter: float
    scene_id: int
    im_id: int
    crop_box: CropBox
    num_valid: int


@dataclass
class SampleStats:
    """Counts of produced samples and of skipped instances by reason (:data:`SKIP_REASONS`)."""

    produced: int = 0
    skipped: Counter = field(default_factory=Counter)

    def record_skip(self, reason: str) -> None:
        if reason not in SKIP_REASONS:
            raise InputError(f"reason must be one of {list(SKIP_REASONS)}; got {reason!r}")
        self.skipped[reason] += 1

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())

    def merge(self, other: SampleStats) -> SampleStats:
        """A new SampleStats with both counts added."""
        return SampleStats(self.produced + other.produced, self.skipped + other.skipped)

    def summary(self) -> str:
        """E.g. ``"312 samples, 9 skipped (too_few_points 7, no_depth 2)"``."""
        reasons = ", ".join(f"{r} {self.skipped[r]}" for r in SKIP_REASONS if self.skipped[r])
        text = f"{self.produced} samples, {self.total_skipped} skipped"
        return f"{text} ({reasons})" if reasons else text


# ---------------------------------------------------------------------------------------------
# One sample
# ---------------------------------------------------------------------------------------------


def _round_up_side(extent: int, limit: int, multiple: int) -> int:
    return min(max(1, math.ceil(extent / multiple)) * multiple, limit)


def compute_crop_box(
    box: Sequence[int],
    image_height: int,
    image_width: int,
    *,
    multiple: int = CROP_MULTIPLE,
    max_side: int = MAX_CROP_SIDE,
) -> CropBox | None:
    """The crop around an instance box (DenseFusion's rule, see the module docstring).

    Args:
        box: ``(row_min, row_max, col_min, col_max)``, maxima exclusive (a BOP box
            ``[x, y, w, h]`` is ``(y, y + h + 1, x, x + w + 1)``).
        image_height, image_width: the image size.
        multiple: crop sides are multiples of this (40).
        max_side: largest side (680); a side is also at most the largest multiple that fits
            in the image.

    Returns:
        the :class:`CropBox` (inside the image, sides multiples of ``multiple``), or None when
        the box does not overlap the image.

    Raises:
        InputError: the image is smaller than ``multiple`` on a side.
    """
    row_min, row_max, col_min, col_max = (int(v) for v in box)
    limit_r = min(max_side, image_height // multiple * multiple)
    limit_c = min(max_side, image_width // multiple * multiple)
    if limit_r < multiple or limit_c < multiple:
        raise InputError(
            f"the image ({image_height}x{image_width}) must be at least {multiple} pixels on "
            "each side to crop instances"
        )
    row_min, row_max = max(row_min, 0), min(row_max, image_height)
    col_min, col_max = max(col_min, 0), min(col_max, image_width)
    if row_max <= row_min or col_max <= col_min:
        return None
    side_r = _round_up_side(row_max - row_min, limit_r, multiple)
    side_c = _round_up_side(col_max - col_min, limit_c, multiple)
    top = (row_min + row_max) // 2 - side_r // 2
    left = (col_min + col_max) // 2 - side_c // 2
    top = min(max(top, 0), image_height - side_r)
    left = min(max(left, 0), image_width - side_c)
    return CropBox(top, top + side_r, left, left + side_c)


def _jitter_colour(crop: np.ndarray, aug: Augmentation, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, saturation, hue on an (h, w, 3) float32 RGB crop in [0, 1]."""
    if aug.brightness:
        crop = crop * rng.uniform(1 - aug.brightness, 1 + aug.brightness)
    gray_weights = np.array([0.299, 0.587, 0.114], dtype=np.float32)
    if aug.contrast:
        mean = float((crop @ gray_weights).mean())
        crop = (crop - mean) * rng.uniform(1 - aug.contrast, 1 + aug.contrast) + mean
    if aug.saturation:
        gray = (crop @ gray_weights)[..., None]
        crop = (crop - gray) * rng.uniform(1 - aug.saturation, 1 + aug.saturation) + gray
    crop = np.clip(crop, 0.0, 1.0).astype(np.float32)
    if aug.hue:
        hsv = cv2.cvtColor(crop, cv2.COLOR_RGB2HSV)  # float32: H in [0, 360)
        hsv[..., 0] = (hsv[..., 0] + 360.0 * rng.uniform(-aug.hue, aug.hue)) % 360.0
        crop = np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0.0, 1.0)
    return crop


def _check_image_inputs(rgb, depth, mask, K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ShapeError(f"rgb must have shape (H, W, 3); got {tuple(rgb.shape)}")
    if rgb.dtype != np.uint8:
        raise DTypeError(f"rgb must be uint8; got {rgb.dtype}")
    shape = rgb.shape[:2]
    depth = np.asarray(depth)
    if depth.shape != shape:
        raise ShapeError(f"depth must have shape (H, W) = {shape} like rgb; got {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise DTypeError(f"depth must be a float array in metres; got {depth.dtype}")
    mask = np.asarray(mask)
    if mask.shape != shape:
        raise ShapeError(f"mask must have shape (H, W) = {shape} like rgb; got {mask.shape}")
    if mask.dtype != np.bool_:
        raise DTypeError(f"mask must be a bool array; got {mask.dtype} (use mask > 0)")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ShapeError(f"K must have shape (3, 3); got {K.shape}")
    return rgb, depth, mask


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def make_object_sample(
    rgb: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    *,
    model_points: np.ndarray,
    surface_points: np.ndarray,
    rng: np.random.Generator,
    num_points: int = 100,
    min_points: int = 50,
    augmentation: Augmentation | None = None,
    box: Sequence[int] | None = None,
    obj_index: int = 0,
    obj_id: int = 0,
    symmetric: bool = False,
    diameter: float = 0.0,
    scene_id: int = 0,
    im_id: int = 0,
    stats: SampleStats | None = None,
) -> ObjectSample | None:
    """Build the :class:`ObjectSample` of one instance, or None (counted in ``stats``).

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        depth: (H, W) float depth in METRES, 0 = missing.
        mask: (H, W) bool visible mask of the instance.
        K: (3, 3) intrinsics, pixels.
        rotation, translation: (3, 3) and (3,) metres, ``p_cam = R p_obj + t``.
        model_points: (P, 3) object-frame points (metres) → ``model_points`` and ``target``.
        surface_points: (G, 3) object-frame surface points → ``gt_points`` (posed).
        rng: the Generator for point selection and augmentation (the only randomness).
        num_points: N raw points. More valid pixels: N drawn without replacement (kept in
            row-major order); fewer: all of them, wrap-padded (``np.pad(..., "wrap")``).
        min_points: fewer valid pixels than this → None, reason ``too_few_points``.
        augmentation: training augmentation, or None (evaluation).
        box: optional ``(row_min, row_max, col_min, col_max)`` (maxima exclusive) to crop
            around; default: the box of ``mask``.
        obj_index, obj_id, symmetric, diameter, scene_id, im_id: copied into the sample.
        stats: optional counter; gets ``produced`` or the skip reason.

    Valid pixels are those inside the crop where ``mask`` is set and ``depth > 0``.
    """
    rgb, depth, mask = _check_image_inputs(rgb, depth, mask, K)
    if min_points < 1 or num_points < 1:
        raise InputError(
            f"num_points and min_points must be >= 1; got {num_points} and {min_points}"
        )
    height, width = mask.shape

    def skip(reason: str) -> None:
        if stats is not None:
            stats.record_skip(reason)

    if box is None:
        box = _mask_box(mask)
        if box is None:
            skip("too_few_points")
            return None
    crop = compute_crop_box(box, height, width)
    if crop is None:
        skip("out_of_image")
        return None
    rows, cols = slice(crop.row_min, crop.row_max), slice(crop.col_min, crop.col_max)
    depth_crop = np.ascontiguousarray(depth[rows, cols], dtype=np.float32)
    valid = mask[rows, cols] & (depth_crop > 0)
    flat = np.flatnonzero(valid)  # row-major, the order of backproject's masked output
    count = int(flat.size)
    if count < min_points:
        skip("too_few_points")
        return None
    if count > num_points:
        selection = np.sort(rng.choice(count, num_points, replace=False))
    else:
        selection = np.pad(np.arange(count), (0, num_points - count), mode="wrap")
    choose = flat[selection].astype(np.int64)

    from ..ops import backproject

    K_crop = np.array(K, dtype=np.float64)
    K_crop[0, 2] -= crop.col_min
    K_crop[1, 2] -= crop.row_min
    cloud = backproject(
        torch.from_numpy(depth_crop), torch.from_numpy(K_crop), mask=torch.from_numpy(valid)
    )
    points = cloud.numpy()[selection].astype(np.float32)

    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    model_points = np.asarray(model_points, dtype=np.float64)
    surface_points = np.asarray(surface_points, dtype=np.float64)
    target = model_points @ R.T + t
    gt_points = surface_points @ R.T + t
    image = rgb[rows, cols].astype(np.float32) * np.float32(1 / 255)
    if augmentation is not None:
        image = _jitter_colour(image, augmentation, rng)
        if augmentation.depth_noise_std:
            z = points[:, 2:3].astype(np.float64)
            noisy = z + rng.normal(0.0, augmentation.depth_noise_std, size=z.shape)
            points = (points * (np.maximum(noisy, 1e-6) / z)).astype(np.float32)
        if augmentation.translation_noise:
            offset = rng.uniform(-augmentation.translation_noise, augmentation.translation_noise, 3)
            points = (points + offset).astype(np.float32)
            target, gt_points, t = target + offset, gt_points + offset, t + offset
    if stats is not None:
        stats.produced += 1
    return ObjectSample(
        rgb_crop=np.ascontiguousarray(image.transpose(2, 0, 1)),
        choose=choose,
        points=points,
        model_points=model_points.astype(np.float32),
        target=target.astype(np.float32),
        gt_points=gt_points.astype(np.float32),
        rotation=R.astype(np.float32),
        translation=t.astype(np.float32),
        obj_index=int(obj_index),
        obj_id=int(obj_id),
        symmetric=bool(symmetric),
        diameter=float(diameter),
        scene_id=int(scene_id),
        im_id=int(im_id),
        crop_box=crop,
        num_valid=count,
    )


# ---------------------------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------------------------


def collate(samples: Sequence[ObjectSample]) -> dict[str, torch.Tensor]:
    """Stack samples into a batch (a ``DataLoader`` ``collate_fn``).

    Crops are zero-padded at the bottom and right to the batch's largest h and w, and
    ``choose`` is re-indexed into the padded crop (``row * W_max + col``), so it names the same
    pixel as before. ``crop_size`` keeps each crop's valid ``(h, w)``: pass it to
    ``PRGCN.forward(..., crop_sizes=batch["crop_size"])`` so that the texture encoder sees each
    crop unpadded and a sample's prediction does not depend on its batch-mates.

    Returns:
        ``{"rgb_crop": (B, 3, H, W) float32, "choose": (B, N) int64, "crop_size": (B, 2) int64
        (valid h, w of each crop), "points": (B, N, 3),
        "model_points": (B, P, 3), "target": (B, P, 3), "gt_points": (B, G, 3),
        "rotation": (B, 3, 3), "translation": (B, 3), "obj_index": (B,) int64,
        "obj_id": (B,) int64, "symmetric": (B,) bool, "diameter": (B,) float32,
        "scene_id": (B,) int64, "im_id": (B,) int64}`` (keys :data:`COLLATE_KEYS`; every
        float tensor float32).
    """
    if len(samples) == 0:
        raise InputError("samples must hold at least one ObjectSample; got an empty sequence")
    for name in ("choose", "points", "model_points", "gt_points"):
        shapes = {s[ObjectSample._fields.index(name)].shape for s in samples}
        if len(shapes) > 1:
            raise ShapeError(
                f"every sample's {name} must have one shape to batch; got {sorted(shapes)}"
            )
    heights = [s.rgb_crop.shape[1] for s in samples]
    widths = [s.rgb_crop.shape[2] for s in samples]
    max_h, max_w = max(heights), max(widths)
    rgb = np.zeros((len(samples), 3, max_h, max_w), dtype=np.float32)
    choose = np.empty((len(samples), samples[0].choose.shape[0]), dtype=np.int64)
    for b, sample in enumerate(samples):
        h, w = heights[b], widths[b]
        rgb[b, :, :h, :w] = sample.rgb_crop
        choose[b] = (sample.choose // w) * max_w + sample.choose % w

    def stack(name: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([getattr(s, name) for s in samples]).astype(np.float32))

    def column(name: str, dtype: torch.dtype) -> torch.Tensor:
        return torch.tensor([getattr(s, name) for s in samples], dtype=dtype)

    return {
        "rgb_crop": torch.from_numpy(rgb),
        "choose": torch.from_numpy(choose),
        "crop_size": torch.tensor(list(zip(heights, widths, strict=True)), dtype=torch.int64),
        "points": stack("points"),
        "model_points": stack("model_points"),
        "target": stack("target"),
        "gt_points": stack("gt_points"),
        "rotation": stack("rotation"),
        "translation": stack("translation"),
        "obj_index": column("obj_index", torch.int64),
        "obj_id": column("obj_id", torch.int64),
        "symmetric": column("symmetric", torch.bool),
        "diameter": column("diameter", torch.float32),
        "scene_id": column("scene_id", torch.int64),
        "im_id": column("im_id", torch.int64),
    }


# ---------------------------------------------------------------------------------------------
# Dataset
# ---------------------------------------------------------------------------------------------


class _Item(NamedTuple):
    frame_index: int
    instance_index: int


class SkippingDataset(Dataset):
    """What the sample datasets share: a seed and an epoch, skip counts, and an index that
    never fails on one bad entry.

    A subclass implements :meth:`sample` (``None`` when an entry yields nothing, the reason
    counted in :attr:`runtime_stats`) and ``__len__``; ``dataset[i]`` is ``sample(i)``, or
    when that is ``None`` the next index's sample in its place. :attr:`index_stats` counts what
    the subclass left out of its index at construction.

    Args:
        bop_dataset: the frames.
        seed: base seed; a sample is a pure function of (seed, epoch, index).
        min_points: entries with fewer usable points are skipped and counted.
        counts: further integer settings that must be >= 1 (checked with ``min_points``; the
            message names the argument).
    """

    #: for the messages: what ``len`` counts (``IndexError``), and what an entry is and yields
    #: (the :class:`DatasetError` when none yields anything)
    _counted, _entry, _yields = "samples", "instance", "a sample"

    def __init__(
        self, bop_dataset: BopDataset, *, seed: int, min_points: int, **counts: int
    ) -> None:
        for name, value in {**counts, "min_points": min_points}.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name} must be an integer >= 1; got {value!r}")
        self.bop = bop_dataset
        self.seed = int(seed)
        self.min_points = min_points
        self.epoch = 0
        self.index_stats = SampleStats()
        self.runtime_stats = SampleStats()

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch (part of every sample's seed)."""
        self.epoch = int(epoch)

    def sample(self, index: int):
        """The sample of ``index`` (``0 <= index < len(self)``), or None (counted) if none."""
        raise NotImplementedError

    def __getitem__(self, index: int):
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} {self._counted}")
        index %= len(self)
        for step in range(len(self)):
            sample = self.sample((index + step) % len(self))
            if sample is not None:
                return sample
        raise DatasetError(
            f"no {self._entry} of {self.bop.root} yields {self._yields} "
            f"({self.runtime_stats.summary()})"
        )


class ObjectSampleDataset(SkippingDataset):
    """A torch Dataset of the usable visible instances of a :class:`BopDataset`.

    Args:
        bop_dataset: the frames (they need depth and ``mask_visib``; real LM-O subsets get
            them from ``prgcn render-depth``).
        num_points: N raw points per sample (PR-GCN: 100 on Linemod).
        num_model_points: P model points (500).
        num_gt_points: G points of the complete ground-truth cloud (512).
        augment: training augmentation on (False: evaluation, no augmentation).
        augmentation: its parameters (DenseFusion's by default).
        seed: base seed; a sample is a pure function of (seed, epoch, index).
        min_points: instances with fewer valid pixels are skipped and counted.
        surface_pool_size: surface points sampled once per object (seeded by ``seed`` and
            the obj_id); every sample draws its model and ground-truth points from this pool
            without replacement (area-uniform, like sampling the mesh each time, but fast).

    Index: at construction, every instance of every frame is checked: a frame without depth
    (``no_depth``), an instance without a ``mask_visib`` file (``no_mask``), or with fewer than
    ``min_points`` visible pixels (``too_few_points``: from ``scene_gt_info.json``
    ``px_count_visib`` when present, else counted from the mask and depth) is left out and
    counted in :attr:`index_stats`. Should an indexed instance still fail (its visible pixels
    lack depth), the next index is used in its place and the skip is counted in
    :attr:`runtime_stats` (per process: each DataLoader worker keeps its own).

    Determinism: call :meth:`set_epoch` before each epoch; with the same seed, epoch and
    index, a sample is identical in the main process and in any DataLoader worker.
    """

    def __init__(
        self,
        bop_dataset: BopDataset,
        *,
        num_points: int = 100,
        num_model_points: int = 500,
        num_gt_points: int = 512,
        augment: bool = False,
        augmentation: Augmentation | None = None,
        seed: int = 0,
        min_points: int = 50,
        surface_pool_size: int = 20000,
    ) -> None:
        super().__init__(
            bop_dataset,
            seed=seed,
            min_points=min_points,
            num_points=num_points,
            num_model_points=num_model_points,
            num_gt_points=num_gt_points,
        )
        if surface_pool_size < max(num_model_points, num_gt_points):
            raise InputError(
                f"surface_pool_size ({surface_pool_size}) must be >= num_model_points and "
                f"num_gt_points ({max(num_model_points, num_gt_points)})"
            )
        self.num_points = num_points
        self.num_model_points = num_model_points
        self.num_gt_points = num_gt_points
        self.augmentation = (augmentation or Augmentation()) if augment else None
        self.items: list[_Item] = self._build_index()
        self.index_stats.produced = len(self.items)
        used = sorted(
            {self.bop.frames[i.frame_index].instances[i.instance_index].obj_id for i in self.items}
        )
        self._pools = {
            obj_id: sample_surface_points(
                self.bop.models[obj_id].mesh,
                surface_pool_size,
                seed=np.random.default_rng([self.seed, obj_id]),
            )
            for obj_id in used
        }

    def _build_index(self) -> list[_Item]:
        items = []
        for frame_index, frame in enumerate(self.bop.frames):
            if frame.depth_path is None:
                for _ in frame.instances:
                    self.index_stats.record_skip("no_depth")
                continue
            depth = None
            for instance_index, instance in enumerate(frame.instances):
                if not self.bop.mask_path(frame, instance).is_file():
                    self.index_stats.record_skip("no_mask")
                    continue
                if frame.gt_info is not None:
                    visible = frame.gt_info[instance_index].px_count_visib
                else:
                    if depth is None:
                        depth = self.bop.load_depth(frame)
                    mask = self.bop.load_mask(frame, instance)
                    visible = int(np.count_nonzero(mask & (depth > 0)))
                if visible < self.min_points:
                    self.index_stats.record_skip("too_few_points")
                    continue
                items.append(_Item(frame_index, instance_index))
        return items

    def __len__(self) -> int:
        return len(self.items)

    def __repr__(self) -> str:
        return (
            f"ObjectSampleDataset({len(self)} instances, num_points={self.num_points}, "
            f"augment={self.augmentation is not None}, seed={self.seed}; "
            f"index: {self.index_stats.summary()})"
        )

    def _load_images(
        self, frame: FrameInfo, instance, mask: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """rgb, depth (metres) and visible mask (``mask`` when given) of one instance, all of
        one size.

        Raises:
            DatasetError: an image is missing, does not decode, has the wrong dtype or
                channels (from the reader), or its size differs from the colour image's;
                the message names the file.
        """
        rgb = self.bop.load_rgb(frame)
        depth = self.bop.load_depth(frame)
        given = mask is not None
        if mask is None:
            mask = self.bop.load_mask(frame, instance)
        height, width = rgb.shape[:2]
        for path, image in (
            (frame.depth_path, depth),
            ("the given mask" if given else self.bop.mask_path(frame, instance), mask),
        ):
            if image.shape[:2] != (height, width):
                raise DatasetError(
                    f"{path} is {image.shape[1]}x{image.shape[0]} pixels but the colour image "
                    f"{frame.rgb_path} is {width}x{height}: every image of a frame has one size"
                )
        return rgb, depth, mask

    def sample(self, index: int, *, mask: np.ndarray | None = None) -> ObjectSample | None:
        """The sample of instance ``index`` (``0 <= index < len(self)``), or None when it yields
        none (the reason counted in :attr:`runtime_stats`).

        ``mask``: an (H, W) bool mask used in place of the instance's ``mask_visib`` file (a
        segmenter's prediction, ``eval.masks``); the randomness is the same either way.
        """
        frame_index, instance_index = self.items[index]
        frame: FrameInfo = self.bop.frames[frame_index]
        instance = frame.instances[instance_index]
        model = self.bop.models[instance.obj_id]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        pool = self._pools[instance.obj_id]
        picks = rng.choice(pool.shape[0], self.num_model_points + self.num_gt_points, replace=False)
        rgb, depth, mask = self._load_images(frame, instance, mask)
        return make_object_sample(
            rgb,
            depth,
            mask,
            frame.K,
            instance.R,
            instance.t,
            model_points=pool[picks[: self.num_model_points]],
            surface_points=pool[picks[self.num_model_points :]],
            rng=rng,
            num_points=self.num_points,
            min_points=self.min_points,
            augmentation=self.augmentation,
            obj_index=self.bop.obj_index(instance.obj_id),
            obj_id=instance.obj_id,
            symmetric=model.symmetric,
            diameter=model.diameter,
            scene_id=frame.scene_id,
            im_id=frame.im_id,
            stats=self.runtime_stats,
        )
