"""Scene samples: one example per frame, for PVN3D-style hosts that never crop an object.

A scene sample holds ``n_scene`` of the frame's valid depth points (PVN3D: 12,288; on CPU
:data:`CPU_N_SCENE`), their colours and pixel indices, a semantic label per point from the
instances' ``mask_visib`` files, and per-point offsets to the keypoints and centre of the object
each point lies on, plus the instances' poses and their object-frame keypoints for voting.

Keypoints (PVN3D's "FPS keypoints"): chosen once per mesh by farthest point sampling on its
surface, started from the object's bounding-box centre (the centre itself is then dropped), with
:func:`prgcn_modules.ops.farthest_point_sample` on a seeded, area-uniform surface sample, so the
same mesh and seed give the same keypoints. :func:`object_keypoints` computes them for every
object of a :class:`~prgcn_modules.data.bop.BopDataset` and caches them as JSON beside the
dataset's ``models_info.json`` (skipped with a warning when that folder is read-only).

Conventions: points in METRES, camera frame; ``choose`` indexes the image flattened row-major
(``row * W + col``) and pairs with ``ops.backproject`` of the same pixels; labels are ``0`` for
background and ``obj_index + 1`` for an object (``obj_index`` as in
:meth:`BopDataset.obj_index`); ``instance_ids`` are ``-1`` for background, else the instance's
position in the sample's instance arrays. Offsets point FROM the point TO the target:
``keypoint_offsets[n, k] = keypoint_k − point_n`` (so a vote is ``point + offset``; PVN3D stores
the opposite sign, ``point − keypoint``); zero for background points.

Bad frames are skipped and counted with :class:`~prgcn_modules.data.samples.SampleStats`: a
frame without depth (``no_depth``), an instance without its mask file (``no_mask``, the whole
frame: its labels would be wrong), fewer than ``min_points`` valid depth pixels
(``too_few_points``).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from ..errors import DTypeError, InputError, ShapeError
from .bop import BopDataset
from .meshes_io import sample_surface_points
from .samples import SampleStats, SkippingDataset

__all__ = [
    "PVN3D_N_SCENE",
    "CPU_N_SCENE",
    "SCENE_COLLATE_KEYS",
    "ObjectKeypoints",
    "SceneSample",
    "compute_keypoints",
    "object_keypoints",
    "make_scene_sample",
    "scene_points",
    "collate_scenes",
    "SceneSampleDataset",
]

PVN3D_N_SCENE = 12288
"""Points per scene in PVN3D (YCB-Video)."""
CPU_N_SCENE = 2048
"""The CPU default: 1/6 of PVN3D's, a forward pass of a fraction of a second on 2 cores."""

SCENE_COLLATE_KEYS = (
    "rgb",
    "image_size",
    "choose",
    "points",
    "colours",
    "labels",
    "instance_ids",
    "keypoint_offsets",
    "centre_offsets",
    "K",
    "num_instances",
    "rotation",
    "translation",
    "obj_index",
    "obj_id",
    "keypoints",
    "centres",
    "scene_id",
    "im_id",
)
"""The keys of a :func:`collate_scenes` batch, in order."""


class ObjectKeypoints(NamedTuple):
    """One object's voting targets, object frame, metres.

    Attributes:
        keypoints: (K, 3) float32 FPS keypoints on the surface.
        centre: (3,) float32 the bounding-box centre.
    """

    keypoints: np.ndarray
    centre: np.ndarray


class SceneSample(NamedTuple):
    """One frame, ready for :func:`collate_scenes` (numpy arrays).

    Attributes:
        rgb: (3, H, W) float32 in [0, 1], the whole image, channels-first.
        choose: (N,) int64 pixel indices into the image flattened row-major.
        points: (N, 3) float32 metres, camera frame (the back-projected ``choose`` pixels).
        colours: (N, 3) float32 in [0, 1], RGB of those pixels.
        labels: (N,) int64, 0 background, ``obj_index + 1`` on an object.
        instance_ids: (N,) int64, -1 background, else the instance row (0..I-1).
        keypoint_offsets: (N, K, 3) float32 metres, ``keypoint − point`` of the point's instance.
        centre_offsets: (N, 3) float32 metres, ``centre − point`` of the point's instance.
        K: (3, 3) float32 intrinsics.
        rotation: (I, 3, 3) float32 and translation (I, 3) float32 metres: the instances' poses.
        obj_index: (I,) int64 class indices; obj_id: (I,) int64 BOP ids.
        keypoints: (I, K, 3) float32 object-frame keypoints; centres: (I, 3) object frame.
        scene_id, im_id: BOP ids.
        num_valid: the frame's valid depth pixels (``< N`` means wrap padding).
    """

    rgb: np.ndarray
    choose: np.ndarray
    points: np.ndarray
    colours: np.ndarray
    labels: np.ndarray
    instance_ids: np.ndarray
    keypoint_offsets: np.ndarray
    centre_offsets: np.ndarray
    K: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    obj_index: np.ndarray
    obj_id: np.ndarray
    keypoints: np.ndarray
    centres: np.ndarray
    scene_id: int
    im_id: int
    num_valid: int


# ---------------------------------------------------------------------------------------------
# Keypoints
# ---------------------------------------------------------------------------------------------


def compute_keypoints(
    mesh, *, num_keypoints: int = 8, num_surface_points: int = 5000, seed: int = 0
) -> ObjectKeypoints:
    """PVN3D's FPS keypoints of one mesh (metres): FPS over ``[centre, surface sample]`` from
    the centre, the centre dropped. Deterministic in (mesh, num_keypoints, num_surface_points,
    seed)."""
    from ..ops import farthest_point_sample

    if isinstance(num_keypoints, bool) or not isinstance(num_keypoints, int) or num_keypoints < 1:
        raise InputError(f"num_keypoints must be an integer >= 1; got {num_keypoints!r}")
    if num_surface_points < num_keypoints:
        raise InputError(
            f"num_surface_points ({num_surface_points}) must be >= num_keypoints "
            f"({num_keypoints})"
        )
    centre = np.asarray(mesh.bounds, dtype=np.float64).mean(axis=0)
    surface = sample_surface_points(mesh, num_surface_points, seed=seed).astype(np.float64)
    cloud = torch.from_numpy(np.concatenate([centre[None], surface])[None])
    picked = farthest_point_sample(cloud, num_keypoints + 1, start_index=0)[0, 1:].numpy()
    return ObjectKeypoints(
        surface[picked - 1].astype(np.float32), centre.astype(np.float32)
    )


def _keypoint_cache_path(bop: BopDataset, num_keypoints, num_surface_points, seed) -> Path:
    name = f"keypoints_fps{num_keypoints}_n{num_surface_points}_seed{seed}.json"
    return bop.models_dir / name


def _read_keypoint_cache(path: Path, obj_ids, num_keypoints) -> dict[int, ObjectKeypoints] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        out = {}
        for obj_id in obj_ids:
            entry = data[str(obj_id)]
            keypoints = np.asarray(entry["keypoints"], dtype=np.float32)
            centre = np.asarray(entry["centre"], dtype=np.float32)
            if keypoints.shape != (num_keypoints, 3) or centre.shape != (3,):
                return None
            out[obj_id] = ObjectKeypoints(keypoints, centre)
        return out
    except (OSError, ValueError, KeyError, TypeError):
        return None  # a stale or foreign file: recompute (and overwrite it)


def object_keypoints(
    bop: BopDataset,
    *,
    num_keypoints: int = 8,
    num_surface_points: int = 5000,
    seed: int = 0,
    cache: bool = True,
) -> dict[int, ObjectKeypoints]:
    """The FPS keypoints and centre of every object of ``bop`` (:func:`compute_keypoints`).

    With ``cache``, they are read from (or written to, atomically)
    ``models/keypoints_fps{K}_n{S}_seed{seed}.json`` beside ``models_info.json``, in metres;
    a read-only models folder only costs a warning (the keypoints are then recomputed per run,
    with the same result).

    Returns:
        ``{obj_id: ObjectKeypoints}`` for ``bop.obj_ids``.
    """
    path = _keypoint_cache_path(bop, num_keypoints, num_surface_points, seed)
    if cache and path.is_file():
        cached = _read_keypoint_cache(path, bop.obj_ids, num_keypoints)
        if cached is not None:
            return cached
    out = {
        obj_id: compute_keypoints(
            bop.models[obj_id].mesh,
            num_keypoints=num_keypoints,
            num_surface_points=num_surface_points,
            seed=int(np.random.default_rng([seed, obj_id]).integers(2**31)),
        )
        for obj_id in bop.obj_ids
    }
    if cache:
        from ..io import atomic_write_text

        payload = {
            str(obj_id): {"keypoints": kp.keypoints.tolist(), "centre": kp.centre.tolist()}
            for obj_id, kp in out.items()
        }
        try:
            atomic_write_text(path, json.dumps(payload, indent=1) + "\n")
        except OSError as error:
            warnings.warn(
                f"could not cache the keypoints in {path} ({error}); they are recomputed on "
                "every run (same values)",
                stacklevel=2,
            )
    return out


# ---------------------------------------------------------------------------------------------
# One sample
# ---------------------------------------------------------------------------------------------


def _check_frame(rgb, depth, K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ShapeError(f"rgb must have shape (H, W, 3); got {tuple(rgb.shape)}")
    if rgb.dtype != np.uint8:
        raise DTypeError(f"rgb must be uint8; got {rgb.dtype}")
    depth = np.asarray(depth)
    if depth.shape != rgb.shape[:2]:
        raise ShapeError(
            f"depth must have shape (H, W) = {rgb.shape[:2]} like rgb; got {depth.shape}"
        )
    if not np.issubdtype(depth.dtype, np.floating):
        raise DTypeError(f"depth must be a float array in metres; got {depth.dtype}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ShapeError(f"K must have shape (3, 3); got {K.shape}")
    return rgb, depth, K


def scene_points(
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    rng: np.random.Generator,
    n_scene: int = CPU_N_SCENE,
    min_points: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """The scene cloud of a frame, without any annotation (inference, segmentation).

    Valid pixels have ``depth > 0`` (finite). More than ``n_scene``: ``n_scene`` drawn without
    replacement (kept in row-major order); fewer: all of them, wrap-padded.

    Returns:
        ``(choose (N,) int64, points (N, 3) float32, colours (N, 3) float32, num_valid)``,
        or None when fewer than ``min_points`` pixels are valid.
    """
    from ..ops import backproject

    rgb, depth, K = _check_frame(rgb, depth, K)
    if isinstance(n_scene, bool) or not isinstance(n_scene, int) or n_scene < 1:
        raise InputError(f"n_scene must be an integer >= 1; got {n_scene!r}")
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    flat = np.flatnonzero(valid)  # row-major: the order of backproject's masked output
    count = int(flat.size)
    if count < max(1, min_points):
        return None
    if count > n_scene:
        selection = np.sort(rng.choice(count, n_scene, replace=False))
    else:
        selection = np.pad(np.arange(count), (0, n_scene - count), mode="wrap")
    choose = flat[selection].astype(np.int64)
    cloud = backproject(torch.from_numpy(depth), torch.from_numpy(K), mask=torch.from_numpy(valid))
    points = cloud.numpy()[selection].astype(np.float32)
    colours = rgb.reshape(-1, 3)[choose].astype(np.float32) * np.float32(1 / 255)
    return choose, points, colours, count


def make_scene_sample(
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    masks: Sequence[np.ndarray],
    rotations: np.ndarray,
    translations: np.ndarray,
    *,
    obj_indices: Sequence[int],
    obj_ids: Sequence[int],
    keypoints: np.ndarray,
    centres: np.ndarray,
    rng: np.random.Generator,
    n_scene: int = CPU_N_SCENE,
    min_points: int = 50,
    scene_id: int = 0,
    im_id: int = 0,
    stats: SampleStats | None = None,
) -> SceneSample | None:
    """Build the :class:`SceneSample` of one frame, or None (counted in ``stats``).

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        depth: (H, W) float depth in METRES, 0 = missing.
        K: (3, 3) intrinsics, pixels.
        masks: I visible masks, (H, W) bool each (a later mask wins where two overlap).
        rotations, translations: (I, 3, 3) and (I, 3) metres, ``p_cam = R p_obj + t``.
        obj_indices, obj_ids: I class indices and BOP ids.
        keypoints: (I, K, 3) object-frame keypoints; centres: (I, 3) object frame.
        rng: the Generator of the point selection (the only randomness).
        n_scene: N points (see :func:`scene_points`).
        min_points: fewer valid depth pixels → None, reason ``too_few_points``.
        scene_id, im_id: copied into the sample.
        stats: optional counter; gets ``produced`` or the skip reason.
    """
    instances = len(masks)
    rotations = np.asarray(rotations, dtype=np.float64).reshape(instances, 3, 3)
    translations = np.asarray(translations, dtype=np.float64).reshape(instances, 3)
    keypoints = np.asarray(keypoints, dtype=np.float64)
    centres = np.asarray(centres, dtype=np.float64).reshape(instances, 3)
    if keypoints.ndim != 3 or keypoints.shape[0] != instances or keypoints.shape[2] != 3:
        raise ShapeError(
            f"keypoints must have shape ({instances}, K, 3), one row per mask; got "
            f"{keypoints.shape}"
        )
    if len(obj_indices) != instances or len(obj_ids) != instances:
        raise ShapeError(
            f"obj_indices and obj_ids must hold one entry per mask ({instances}); got "
            f"{len(obj_indices)} and {len(obj_ids)}"
        )
    found = scene_points(rgb, depth, K, rng=rng, n_scene=n_scene, min_points=min_points)
    if found is None:
        if stats is not None:
            stats.record_skip("too_few_points")
        return None
    choose, points, colours, count = found
    height, width = np.asarray(depth).shape
    instance_ids = np.full(choose.shape, -1, dtype=np.int64)
    for i, mask in enumerate(masks):
        mask = np.asarray(mask)
        if mask.shape != (height, width) or mask.dtype != np.bool_:
            raise ShapeError(
                f"masks[{i}] must be an (H, W) = {(height, width)} bool array; got "
                f"{mask.shape} {mask.dtype}"
            )
        instance_ids[mask.reshape(-1)[choose]] = i
    on_object = instance_ids >= 0
    labels = np.zeros(choose.shape, dtype=np.int64)
    labels[on_object] = np.asarray(obj_indices, dtype=np.int64)[instance_ids[on_object]] + 1
    # targets in the camera frame, per instance: (I, K, 3) and (I, 3)
    keypoints_cam = keypoints @ rotations.transpose(0, 2, 1) + translations[:, None]
    centres_cam = (rotations @ centres[..., None])[..., 0] + translations
    num_kp = keypoints.shape[1]
    keypoint_offsets = np.zeros((choose.size, num_kp, 3), dtype=np.float64)
    centre_offsets = np.zeros((choose.size, 3), dtype=np.float64)
    owner = instance_ids[on_object]
    keypoint_offsets[on_object] = keypoints_cam[owner] - points[on_object, None, :]
    centre_offsets[on_object] = centres_cam[owner] - points[on_object]
    if stats is not None:
        stats.produced += 1
    image = np.ascontiguousarray(
        (np.asarray(rgb).astype(np.float32) * np.float32(1 / 255)).transpose(2, 0, 1)
    )
    return SceneSample(
        rgb=image,
        choose=choose,
        points=points,
        colours=colours,
        labels=labels,
        instance_ids=instance_ids,
        keypoint_offsets=keypoint_offsets.astype(np.float32),
        centre_offsets=centre_offsets.astype(np.float32),
        K=np.asarray(K, dtype=np.float32),
        rotation=rotations.astype(np.float32),
        translation=translations.astype(np.float32),
        obj_index=np.asarray(obj_indices, dtype=np.int64).reshape(instances),
        obj_id=np.asarray(obj_ids, dtype=np.int64).reshape(instances),
        keypoints=keypoints.astype(np.float32),
        centres=centres.astype(np.float32),
        scene_id=int(scene_id),
        im_id=int(im_id),
        num_valid=count,
    )


# ---------------------------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------------------------


def collate_scenes(samples: Sequence[SceneSample]) -> dict[str, torch.Tensor]:
    """Stack scene samples into a batch (a ``DataLoader`` ``collate_fn``).

    Images are zero-padded at the bottom and right to the batch's largest ``H × W`` and
    ``choose`` is re-indexed into the padded image (``row * W_max + col``); ``image_size``
    keeps each image's ``(H, W)``. Instances are padded to the batch's largest count ``I``:
    ``num_instances`` says how many rows are real; padded rows have ``obj_index = -1``,
    ``obj_id = 0``, identity rotations and zeros elsewhere.

    Returns:
        ``{"rgb": (B, 3, H, W), "image_size": (B, 2) int64, "choose": (B, N) int64,
        "points": (B, N, 3), "colours": (B, N, 3), "labels": (B, N) int64,
        "instance_ids": (B, N) int64, "keypoint_offsets": (B, N, K, 3),
        "centre_offsets": (B, N, 3), "K": (B, 3, 3), "num_instances": (B,) int64,
        "rotation": (B, I, 3, 3), "translation": (B, I, 3), "obj_index": (B, I) int64,
        "obj_id": (B, I) int64, "keypoints": (B, I, K, 3), "centres": (B, I, 3),
        "scene_id": (B,) int64, "im_id": (B,) int64}`` (keys :data:`SCENE_COLLATE_KEYS`;
        float tensors float32).
    """
    if len(samples) == 0:
        raise InputError("samples must hold at least one SceneSample; got an empty sequence")
    for name in ("choose", "keypoint_offsets"):
        shapes = {getattr(s, name).shape for s in samples}
        if len(shapes) > 1:
            raise ShapeError(
                f"every sample's {name} must have one shape to batch; got {sorted(shapes)}"
            )
    batch = len(samples)
    heights = [s.rgb.shape[1] for s in samples]
    widths = [s.rgb.shape[2] for s in samples]
    max_h, max_w = max(heights), max(widths)
    rgb = np.zeros((batch, 3, max_h, max_w), dtype=np.float32)
    choose = np.empty((batch, samples[0].choose.shape[0]), dtype=np.int64)
    for b, sample in enumerate(samples):
        h, w = heights[b], widths[b]
        rgb[b, :, :h, :w] = sample.rgb
        choose[b] = (sample.choose // w) * max_w + sample.choose % w
    counts = [s.obj_index.shape[0] for s in samples]
    most = max(counts)
    num_kp = samples[0].keypoint_offsets.shape[1]
    rotation = np.tile(np.eye(3, dtype=np.float32), (batch, most, 1, 1))
    translation = np.zeros((batch, most, 3), dtype=np.float32)
    obj_index = np.full((batch, most), -1, dtype=np.int64)
    obj_id = np.zeros((batch, most), dtype=np.int64)
    keypoints = np.zeros((batch, most, num_kp, 3), dtype=np.float32)
    centres = np.zeros((batch, most, 3), dtype=np.float32)
    for b, sample in enumerate(samples):
        i = counts[b]
        rotation[b, :i] = sample.rotation
        translation[b, :i] = sample.translation
        obj_index[b, :i] = sample.obj_index
        obj_id[b, :i] = sample.obj_id
        keypoints[b, :i] = sample.keypoints
        centres[b, :i] = sample.centres

    def stack(name: str, dtype=np.float32) -> torch.Tensor:
        return torch.from_numpy(np.stack([getattr(s, name) for s in samples]).astype(dtype))

    return {
        "rgb": torch.from_numpy(rgb),
        "image_size": torch.tensor(list(zip(heights, widths, strict=True)), dtype=torch.int64),
        "choose": torch.from_numpy(choose),
        "points": stack("points"),
        "colours": stack("colours"),
        "labels": stack("labels", np.int64),
        "instance_ids": stack("instance_ids", np.int64),
        "keypoint_offsets": stack("keypoint_offsets"),
        "centre_offsets": stack("centre_offsets"),
        "K": stack("K"),
        "num_instances": torch.tensor(counts, dtype=torch.int64),
        "rotation": torch.from_numpy(rotation),
        "translation": torch.from_numpy(translation),
        "obj_index": torch.from_numpy(obj_index),
        "obj_id": torch.from_numpy(obj_id),
        "keypoints": torch.from_numpy(keypoints),
        "centres": torch.from_numpy(centres),
        "scene_id": torch.tensor([s.scene_id for s in samples], dtype=torch.int64),
        "im_id": torch.tensor([s.im_id for s in samples], dtype=torch.int64),
    }


# ---------------------------------------------------------------------------------------------
# Dataset
# ---------------------------------------------------------------------------------------------


class SceneSampleDataset(SkippingDataset):
    """A torch Dataset of the usable frames of a :class:`BopDataset`, one scene sample each.

    Args:
        bop_dataset: the frames (they need depth and ``mask_visib``).
        n_scene: N points per frame (PVN3D: :data:`PVN3D_N_SCENE`; default :data:`CPU_N_SCENE`).
        keypoints: ``{obj_id: ObjectKeypoints}``; default :func:`object_keypoints` with
            ``num_keypoints`` (cached beside ``models_info.json``).
        num_keypoints: K keypoints per object (PVN3D: 8) when ``keypoints`` is not given.
        seed: a sample is a pure function of (seed, epoch, index).
        min_points: frames with fewer valid depth pixels are skipped and counted.

    Index: at construction, frames without depth (``no_depth``) or with an instance whose
    ``mask_visib`` file is missing (``no_mask``) are left out and counted in
    :attr:`index_stats` (one per frame). A frame that still fails (``too_few_points``) is
    replaced by the next one and counted in :attr:`runtime_stats`.
    """

    _counted, _entry, _yields = "frames", "frame", "a scene sample"

    def __init__(
        self,
        bop_dataset: BopDataset,
        *,
        n_scene: int = CPU_N_SCENE,
        keypoints: Mapping[int, ObjectKeypoints] | None = None,
        num_keypoints: int = 8,
        seed: int = 0,
        min_points: int = 50,
    ) -> None:
        super().__init__(bop_dataset, seed=seed, min_points=min_points, n_scene=n_scene)
        self.n_scene = n_scene
        if keypoints is None:
            keypoints = object_keypoints(bop_dataset, num_keypoints=num_keypoints)
        missing = [o for o in bop_dataset.obj_ids if o not in keypoints]
        if missing:
            raise InputError(f"keypoints has no entry for obj_id(s) {missing} of the dataset")
        self.keypoints = dict(keypoints)
        sizes = {len(kp.keypoints) for kp in self.keypoints.values()}
        if len(sizes) != 1:
            raise InputError(f"every object needs the same number of keypoints; got {sizes}")
        self.num_keypoints = sizes.pop()
        self.frames: list[int] = []
        for index, frame in enumerate(bop_dataset.frames):
            if frame.depth_path is None:
                self.index_stats.record_skip("no_depth")
            elif not all(bop_dataset.mask_path(frame, inst).is_file() for inst in frame.instances):
                self.index_stats.record_skip("no_mask")
            else:
                self.frames.append(index)
        self.index_stats.produced = len(self.frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        return (
            f"SceneSampleDataset({len(self)} frames, n_scene={self.n_scene}, seed={self.seed}; "
            f"index: {self.index_stats.summary()})"
        )

    def sample(self, index: int) -> SceneSample | None:
        """The scene sample of frame ``index`` (``0 <= index < len(self)``), or None when it
        yields none (counted in :attr:`runtime_stats`)."""
        frame = self.bop.frames[self.frames[index]]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        instances = frame.instances
        targets = [self.keypoints[inst.obj_id] for inst in instances]
        return make_scene_sample(
            self.bop.load_rgb(frame),
            self.bop.load_depth(frame),
            frame.K,
            self.bop.load_masks(frame),
            np.array([inst.R for inst in instances]).reshape(-1, 3, 3),
            np.array([inst.t for inst in instances]).reshape(-1, 3),
            obj_indices=[self.bop.obj_index(inst.obj_id) for inst in instances],
            obj_ids=[inst.obj_id for inst in instances],
            keypoints=np.array([t.keypoints for t in targets]).reshape(
                len(instances), self.num_keypoints, 3
            ),
            centres=np.array([t.centre for t in targets]).reshape(-1, 3),
            rng=rng,
            n_scene=self.n_scene,
            min_points=self.min_points,
            scene_id=frame.scene_id,
            im_id=frame.im_id,
            stats=self.runtime_stats,
        )
