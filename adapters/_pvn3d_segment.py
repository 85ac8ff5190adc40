"""The PVN3D-style host's segmentation head as a segmenter: instance masks for the object-sample
path (:mod:`prgcn_modules.adapters.pvn3d`).
"""

from __future__ import annotations

import numpy as np
import torch

from .._validation import (
    check_choice,
    check_tensor,
    format_shape,
)
from ..errors import InputError, ShapeError
from ..ops import (
    knn_points,
)
from ._pvn3d_host import FILLS, PVN3DBody
from ._pvn3d_model import PVN3DPoseModel

# ---------------------------------------------------------------------------------------------
# The segmenter
# ---------------------------------------------------------------------------------------------


def labels_to_masks(
    labels: torch.Tensor,
    choose: torch.Tensor,
    image_size: tuple[int, int],
    *,
    num_objects: int,
    valid: torch.Tensor | None = None,
    fill: str = "none",
) -> torch.Tensor:
    """Per-class image masks from per-point labels (PVN3D's semantic head as a segmenter).

    Args:
        labels: ``(N,)`` int labels (0 background, ``c + 1`` object class ``c``).
        choose: ``(N,)`` the points' pixels in the flattened ``H × W`` image.
        image_size: ``(H, W)``.
        num_objects: O.
        valid: optional ``(H, W)`` bool pixels that may be labelled (e.g. ``depth > 0``);
            required by ``fill="nearest"``.
        fill: ``"none"``: only the chosen pixels are labelled; ``"nearest"``: every valid pixel
            takes the label of the nearest chosen pixel (the scene cloud is a subsample).

    Returns:
        ``(O, H, W)`` bool: mask ``c`` is the pixels labelled ``c + 1`` (at most one class per
        pixel), usable as ``make_object_sample``'s ``mask``.
    """
    check_choice(fill, "fill", FILLS)
    height, width = (int(v) for v in image_size)
    labels = check_tensor(labels, "labels").reshape(-1).long().cpu()
    choose = check_tensor(choose, "choose").reshape(-1).long().cpu()
    if labels.shape != choose.shape:
        raise ShapeError(
            f"labels and choose must have one shape (N,); got {format_shape(labels.shape)} and "
            f"{format_shape(choose.shape)}"
        )
    if choose.numel() and (int(choose.min()) < 0 or int(choose.max()) >= height * width):
        raise InputError(f"choose must index the flattened {height}×{width} image")
    label_map = torch.zeros(height * width, dtype=torch.int64)
    label_map[choose] = labels
    if fill == "nearest":
        if valid is None:
            raise InputError('fill="nearest" needs valid= (the (H, W) pixels to label)')
        valid = check_tensor(valid, "valid").cpu().reshape(-1).bool()
        targets = torch.nonzero(valid).flatten()
        if targets.numel() and choose.numel():
            coords = lambda flat: torch.stack([flat // width, flat % width], -1).double()  # noqa: E731
            nearest = knn_points(coords(targets)[None], coords(choose)[None], 1).idx[0, :, 0]
            label_map[targets] = labels[nearest]
    if valid is not None:
        label_map[~check_tensor(valid, "valid").cpu().reshape(-1).bool()] = 0
    classes = torch.arange(1, num_objects + 1)[:, None]
    return (label_map[None] == classes).view(num_objects, height, width)


def segment_frame(
    model: PVN3DBody,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    n_scene: int | None = None,
    seed: int = 0,
    fill: str = "nearest",
) -> torch.Tensor:
    """Instance masks of one frame from the host's semantic head (no ground truth used).

    The frame's scene cloud (:func:`prgcn_modules.data.scene.scene_points`, ``n_scene``
    points, default every valid pixel) goes through ``model`` in eval mode; the argmax labels
    become masks with :func:`labels_to_masks` (``valid = depth > 0``).

    Returns:
        ``(O, H, W)`` bool, mask ``c`` for class index ``c`` (one instance per class).
    """
    from ..data.scene import scene_points

    if isinstance(model, PVN3DPoseModel):
        model = model.net
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    count = int(valid.sum())
    n_scene = max(count, model.pointnet2.npoints[0]) if n_scene is None else n_scene
    found = scene_points(rgb, depth, K, rng=np.random.default_rng(seed), n_scene=n_scene)
    height, width = depth.shape
    if found is None:
        return torch.zeros(model.num_objects, height, width, dtype=torch.bool)
    choose, points, colours, _ = found
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            device = next(model.parameters()).device
            image = torch.from_numpy(np.asarray(rgb, dtype=np.float32) / 255).permute(2, 0, 1)
            output = model(
                image[None].to(device),
                torch.from_numpy(points)[None].to(device),
                torch.from_numpy(choose)[None].to(device),
                torch.from_numpy(colours)[None].to(device),
            )
    finally:
        model.train(was_training)
    labels = output.segmentation[0].argmax(-1)
    return labels_to_masks(
        labels,
        torch.from_numpy(choose),
        (height, width),
        num_objects=model.num_objects,
        valid=torch.from_numpy(valid),
        fill=fill,
    )
