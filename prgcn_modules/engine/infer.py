"""Inference on one RGB-D frame: poses (JSON) and an overlay image out.

``prgcn infer`` takes an RGB image, a depth image, the intrinsics and a trained model
(``model.pt`` or a checkpoint: they carry the object list), and the instances to estimate
from one of:

- one mask per object instance (``--mask FILE=OBJ``, the object given by BOP id or name), or a
  frame of a BOP dataset (``--bop ROOT --scene S --image I``, masks and object ids from its
  ``mask_visib``, ground truth for the errors);
- no mask, for a scene model (``pvn3d``): it looks for every object of its checkpoint;
- a segmenter, for an object model (``--segmenter SEG``, a trained ``pvn3d`` run, as
  ``eval.masks=segmenter:PATH``): one instance per object whose predicted mask is big enough
  (:func:`segmenter_instances`); the masks are written as ``masks/obj_<id>.png``.

For every instance it makes the object sample exactly as training does
(:func:`prgcn_modules.data.samples.make_object_sample`, no augmentation), runs the model on
all instances in one batch — with each crop's valid size (``crop_sizes``), so an instance gets
the pose it gets alone whatever the other instances' crops are — and keeps the most confident
pose. Outputs:

- ``poses.json`` — per instance: ``obj_id``, ``name``, ``R`` (3×3 row-major lists),
  ``t`` (metres), ``score`` (confidence), ``mask`` (where its mask came from), and, for a BOP
  frame, the ground truth's ADD and ADD-S errors (metres); instances that yield no sample,
  and objects looked for and not found, are listed under ``skipped`` with the reason;
- ``overlay.png`` — the image with each estimate's outline (the contour of its posed model's
  silhouette, :mod:`prgcn_modules.engine.pictures`) in the instance's colour, the ground
  truth's in white when the instance carries one, and the posed model points and/or 3D box
  (OpenCV).

Depth images: a 16-bit PNG or a ``.npy`` array whose values times ``depth_scale`` are
millimetres (the BOP convention). The scale comes from ``--depth-scale``, else from the camera
file (``camera.json``'s ``depth_scale``, or the image's entry of a ``scene_camera.json``);
with none stated, a PNG is read at the BOP default 1.0 (millimetres), a float ``.npy`` as
metres, and an integer ``.npy`` is refused (its unit cannot be told).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from ..data.images import read_depth, read_mask, read_rgb
from ..errors import DatasetError, InputError, ShapeError
from ..io import atomic_write_text, check_writable_folder
from .instances import InstanceMask, PoseResult
from .overlay import box_corners, draw_overlay

__all__ = [
    "InstanceMask",
    "PoseResult",
    "read_rgb",
    "read_depth",
    "read_mask",
    "read_intrinsics",
    "CameraFile",
    "read_camera",
    "estimate_poses",
    "draw_overlay",
    "box_corners",
    "segmenter_instances",
    "run_inference",
    "bop_frame_instances",
]


# --------------------------------------------------------------------------------------------
# reading inputs (the image readers are in prgcn_modules.data.images)


class CameraFile(NamedTuple):
    """What ``--camera`` gives: K (3, 3) pixels and the depth scale it states (mm per depth
    unit, BOP), or None when it states none (an ``"fx,fy,cx,cy"`` string)."""

    K: np.ndarray
    depth_scale: float | None


def _camera_number(value: Any, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DatasetError(f"{where}: {key} must be a number; got {value!r}")
    return float(value)


def _scene_camera_entry(data: Mapping[str, Any], path: Path, im_id: int | None) -> Mapping:
    """The entry of image ``im_id`` of a ``scene_camera.json`` (the only one when None)."""
    if im_id is None:
        if len(data) != 1:
            raise InputError(
                f"camera file {path} is a scene_camera.json with {len(data)} images; name the "
                "image with --image IM_ID"
            )
        return next(iter(data.values()))
    entry = data.get(str(int(im_id)))
    if entry is None:
        raise DatasetError(
            f"camera file {path} has no entry for image {im_id}; it holds images "
            f"{sorted(int(k) for k in data)[:10]}"
        )
    return entry


def read_camera(value: str, *, im_id: int | None = None) -> CameraFile:
    """K and the stated depth scale from ``"fx,fy,cx,cy"``, a BOP ``camera.json`` (``fx``,
    ``fy``, ``cx``, ``cy``, optional ``depth_scale``) or a BOP ``scene_camera.json`` (per
    image ``cam_K`` row-major and ``depth_scale``; ``im_id`` picks the image, needed when it
    holds more than one).

    Raises:
        InputError: the string is not four comma-separated finite numbers, fx/fy <= 0, or a
            scene_camera.json of several images without ``im_id``.
        DatasetError: the camera file is missing, not JSON, lacks a usable fx/fy/cx/cy (or
            cam_K), has a depth_scale that is not a number > 0, or no entry for ``im_id``
            (the message names the file and the key).
    """
    path = Path(value)
    depth_scale = None
    if path.suffix.lower() == ".json":
        if not path.is_file():
            raise DatasetError(f"camera file {path} does not exist")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise DatasetError(f"camera file {path} is not valid JSON: {error}") from error
        if not isinstance(data, Mapping):
            raise DatasetError(f"camera file {path} must hold an object with fx, fy, cx, cy")
        where = f"camera file {path}"
        if data and "fx" not in data and all(str(k).isdigit() for k in data):
            entry = _scene_camera_entry(data, path, im_id)
            where = f"camera file {path} image {im_id if im_id is not None else next(iter(data))}"
            cam_K = entry.get("cam_K") if isinstance(entry, Mapping) else None
            if not isinstance(cam_K, list) or len(cam_K) != 9:
                raise DatasetError(f"{where}: cam_K must be 9 numbers (3x3 row-major)")
            K = [_camera_number(v, where, "cam_K") for v in cam_K]
            values = [K[0], K[4], K[2], K[5]]
            data = entry
        else:
            values = [_camera_number(data.get(key), where, key) for key in ("fx", "fy", "cx", "cy")]
        if "depth_scale" in data:
            depth_scale = _camera_number(data["depth_scale"], where, "depth_scale")
            if not (math.isfinite(depth_scale) and depth_scale > 0):
                raise DatasetError(
                    f"{where}: depth_scale must be > 0 (mm per unit); got {depth_scale}"
                )
        error_type: type[Exception] = DatasetError
    else:
        try:
            values = [float(v) for v in value.split(",")]
        except ValueError:
            values = []
        if len(values) != 4:
            raise InputError(
                f"intrinsics must be 'fx,fy,cx,cy' or a camera.json path; got {value!r}"
            )
        where = f"intrinsics {value!r}"
        error_type = InputError
    fx, fy, cx, cy = values
    if not all(math.isfinite(v) for v in values):
        raise error_type(f"{where}: fx, fy, cx, cy must be finite numbers; got {values}")
    if not (fx > 0 and fy > 0):
        raise error_type(f"{where}: the focal lengths fx, fy must be > 0; got {fx}, {fy}")
    return CameraFile(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), depth_scale)


def read_intrinsics(value: str) -> np.ndarray:
    """K (3, 3) of :func:`read_camera` (its depth scale left out)."""
    return read_camera(value).K


# --------------------------------------------------------------------------------------------
# estimation and drawing


def estimate_poses(
    model: torch.nn.Module,
    objects: Mapping[str, Any],
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    instances: Sequence[InstanceMask] | None,
    *,
    num_points: int,
    device: torch.device | str = "cpu",
    bf16: bool = False,
    seed: int = 0,
    n_scene: int = 2048,
) -> tuple[list[PoseResult], list[dict[str, Any]]]:
    """Estimate the pose of every instance; return (results, skipped instances with reasons).

    What the model's task does (:meth:`~prgcn_modules.engine.task.Task.estimate`). An object
    model gets one object sample per instance mask, made exactly as training makes them, in
    one batch. A model that finds the objects itself (a frame model, e.g. ``pvn3d``) ignores
    the masks: it runs once on the frame's scene cloud (``n_scene`` points, the run's
    ``data.n_scene``) and votes a pose for each instance's object — for every object of the
    checkpoint when ``instances`` is None; an object it does not find is skipped
    (``not_found``).

    Args:
        model: a trained PRGCN (eval mode is set here).
        objects: the checkpoint's object list (:func:`prgcn_modules.engine.build.object_metadata`).
        rgb: (H, W, 3) uint8 RGB. depth: (H, W) float metres. K: (3, 3) pixels.
        instances: the masks and object ids; None (a model that finds objects only): look for
            every object.
        num_points: N of the model.
        seed: the point selection's generator seed (a pure function of it).
        n_scene: points of a frame model's cloud.
    """
    from .task import model_task

    return model_task(model).estimate(
        model,
        objects,
        rgb,
        depth,
        K,
        instances,
        num_points=num_points,
        device=device,
        bf16=bf16,
        seed=seed,
        n_scene=n_scene,
    )


def segmenter_instances(
    segmenter: str | os.PathLike[str],
    objects: Mapping[str, Any],
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    min_mask_pixels: int = 50,
    device: torch.device | str = "cpu",
) -> tuple[list[InstanceMask], list[dict[str, Any]]]:
    """One instance per object whose mask, predicted by a segmenter, is big enough.

    ``segmenter`` is what ``eval.masks=segmenter:PATH`` takes — a trained ``pvn3d`` /
    ``pvn3d+mmfgcn`` run folder or its ``model.pt``, loaded by
    :func:`prgcn_modules.engine.evaluate.load_segmenter` — and must know exactly the objects
    of the pose model (``objects["obj_ids"]``). Its semantic head labels the frame (one mask
    per class, as PVN3D); an object whose mask has at least ``min_mask_pixels`` pixels becomes
    an instance (``source`` ``"segmenter PATH"``), in the pose model's object order.

    Returns:
        (instances, not found: ``{"obj_id", "mask", "reason": "not_found", "pixels"}``).

    Raises:
        InputError: the segmenter's objects differ from the pose model's (both lists named),
            or ``min_mask_pixels`` is not an integer >= 1.
        ConfigError: ``segmenter`` holds no model, or one without a semantic head.
    """
    from .evaluate import load_segmenter

    if (
        isinstance(min_mask_pixels, bool)
        or not isinstance(min_mask_pixels, int)
        or min_mask_pixels < 1
    ):
        raise InputError(f"min_mask_pixels must be an integer >= 1; got {min_mask_pixels!r}")
    segment, segmenter_ids = load_segmenter(segmenter, device=device, what="--segmenter")
    pose_ids = [int(o) for o in objects["obj_ids"]]
    lookup = {int(o): c for c, o in enumerate(segmenter_ids)}
    if set(lookup) != set(pose_ids) or len(lookup) != len(segmenter_ids):
        raise InputError(
            f"--segmenter {segmenter} knows objects {sorted(int(o) for o in segmenter_ids)} but "
            f"the pose model knows {sorted(pose_ids)}; give a segmenter trained on the pose "
            "model's objects"
        )
    masks = segment(rgb, depth, K)
    if tuple(masks.shape) != (len(segmenter_ids), *depth.shape):
        raise ShapeError(
            f"--segmenter {segmenter} gave masks of shape {tuple(masks.shape)}; expected "
            f"{(len(segmenter_ids), *depth.shape)} (one per object, the frame's size)"
        )
    label = f"segmenter {segmenter}"
    instances, not_found = [], []
    for obj_id in pose_ids:
        mask = masks[lookup[obj_id]].detach().cpu().numpy().astype(bool)
        pixels = int(mask.sum())
        if pixels >= min_mask_pixels:
            instances.append(InstanceMask(mask, obj_id, label))
        else:
            not_found.append(
                {"obj_id": obj_id, "mask": label, "reason": "not_found", "pixels": pixels}
            )
    return instances, not_found


def run_inference(
    checkpoint: str | os.PathLike[str],
    *,
    output_dir: str | os.PathLike[str],
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    instances: Sequence[InstanceMask] | None = None,
    segmenter: str | os.PathLike[str] | None = None,
    min_mask_pixels: int = 50,
    device: str = "cpu",
    draw: str = "both",
    seed: int = 0,
    source: Mapping[str, Any] | None = None,
    skipped: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """Load the model, estimate every instance, write ``poses.json`` and ``overlay.png``.

    The instances come from ``instances`` (a mask each), or, with ``instances=None``: for a
    scene model, from the model itself (it looks for every object of its checkpoint); for an
    object model, from ``segmenter`` (:func:`segmenter_instances`), whose masks are also
    written, atomically, as ``masks/obj_<id>.png`` beside ``poses.json`` (each instance's
    ``mask`` names its file). Objects looked for and not found are listed under ``skipped``
    with the reason ``not_found``.

    Args:
        instances: the instance masks, or None (see above).
        segmenter: a trained ``pvn3d`` run folder or its ``model.pt`` (object models only).
        min_mask_pixels: a segmenter's mask with fewer pixels is an object not found.
        skipped: instances already found unusable (``{"obj_id", "mask", "reason"}``, e.g.
            from :func:`bop_frame_instances`); listed under ``skipped`` with the others.

    Returns:
        the JSON content (with ``"files"``: the paths written).

    Raises:
        InputError: ``output_dir`` cannot be written (checked before the model is loaded);
            both ``instances`` and ``segmenter``; an object model with neither; a scene
            model with a segmenter; a segmenter whose objects differ from the model's.
        ShapeError: rgb, depth and the masks differ in size.
    """
    from .models import load_trained_model
    from .pictures import write_png
    from .task import model_task

    check_writable_folder(output_dir, what="output folder")
    if instances is not None and segmenter is not None:
        raise InputError(
            "give instance masks (--mask FILE=OBJ) or a segmenter (--segmenter SEG), not both"
        )
    if rgb.shape[:2] != depth.shape[:2]:
        raise ShapeError(
            f"rgb {rgb.shape[:2]} and depth {depth.shape[:2]} must have the same height and width"
        )
    for instance in instances or ():
        if instance.mask.shape != depth.shape:
            raise ShapeError(
                f"mask {instance.source or instance.obj_id} has shape {instance.mask.shape}; "
                f"the depth image has {depth.shape}"
            )
    model, state, config = load_trained_model(checkpoint, device=device)
    objects = state["objects"]
    task = model_task(model)
    model_type = config.model.get("type", "prgcn")
    not_found: list[dict[str, Any]] = []
    if task.finds_objects and segmenter is not None:
        raise InputError(
            f"--segmenter applies to object models; {checkpoint} holds a {task.label} "
            f"({model_type!r}), which segments the frame itself: leave --segmenter out"
        )
    if not task.finds_objects and instances is None:
        if segmenter is None:
            raise InputError(
                f"{checkpoint} holds an {task.label} ({model_type!r}), which needs the "
                "objects' masks: give one per instance with --mask FILE=OBJ, or a segmenter "
                "that predicts them with --segmenter SEG (a trained pvn3d run folder or its "
                "model.pt, as eval.masks=segmenter:PATH)"
            )
        instances, not_found = segmenter_instances(
            segmenter, objects, rgb, depth, K, min_mask_pixels=min_mask_pixels, device=device
        )
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    mask_files: dict[int, Path] = {}
    if segmenter is not None:
        folder = out / "masks"
        mask_files = {i.obj_id: folder / f"obj_{int(i.obj_id):06d}.png" for i in instances}
        instances = [
            InstanceMask(i.mask, i.obj_id, f"{i.source}: {mask_files[i.obj_id]}") for i in instances
        ]
    results, unusable = estimate_poses(
        model,
        objects,
        rgb,
        depth,
        K,
        instances,
        num_points=config.data.num_points,
        device=device,
        bf16=config.train.bf16,
        seed=seed,
        n_scene=config.data.n_scene,
    )
    files = {"poses": out / "poses.json", "overlay": out / "overlay.png"}
    if segmenter is not None:
        files["masks"] = out / "masks"
        for stale in sorted(files["masks"].glob("obj_*.png")):
            if stale not in mask_files.values():  # another frame's masks: not this one's
                stale.unlink()
        for instance in instances:
            write_png(mask_files[instance.obj_id], instance.mask)
    content = {
        "checkpoint": str(checkpoint),
        "source": dict(source or {}),
        "K": np.asarray(K, dtype=float).tolist(),
        "convention": "p_cam = R @ p_obj + t; R row-major; t in metres; OpenCV camera frame",
        "instances": [r.to_dict() for r in results],
        "skipped": [dict(item) for item in skipped] + unusable + not_found,
        "files": {k: str(v) for k, v in files.items()},
    }
    atomic_write_text(files["poses"], json.dumps(content, indent=2, default=_json_default) + "\n")
    write_png(files["overlay"], draw_overlay(rgb, K, results, objects, mode=draw))
    return content


def _json_default(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return str(value)


def bop_frame_instances(
    root: str | os.PathLike[str],
    split: str,
    scene_id: int,
    im_id: int,
    *,
    preset: str | None = None,
    skipped: list[dict[str, Any]] | None = None,
):
    """rgb, depth, K and the visible-mask instances (with GT poses) of one BOP frame.

    An instance without a ``mask_visib`` file is left out; when ``skipped`` is a list, it
    gets ``{"obj_id", "mask", "reason": "no_mask"}`` for each such instance.
    """
    from ..data.bop import BopDataset

    bop = BopDataset(root, split, preset=preset, scene_ids=[scene_id])
    frames = [f for f in bop.frames if f.im_id == im_id]
    if not frames:
        raise DatasetError(f"image {im_id} not found in scene {scene_id} of {Path(root) / split}")
    frame = frames[0]
    if skipped is not None:
        skipped.extend(
            {"obj_id": int(i.obj_id), "mask": str(bop.mask_path(frame, i)), "reason": "no_mask"}
            for i in frame.instances
            if not bop.mask_path(frame, i).is_file()
        )
    instances = [
        InstanceMask(
            mask=bop.load_mask(frame, instance),
            obj_id=instance.obj_id,
            source=str(bop.mask_path(frame, instance)),
            rotation=instance.R,
            translation=instance.t,
        )
        for instance in frame.instances
        if bop.mask_path(frame, instance).is_file()
    ]
    return bop.load_rgb(frame), bop.load_depth(frame), frame.K, instances
