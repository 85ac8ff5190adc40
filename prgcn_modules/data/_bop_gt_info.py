"""BOP's ``scene_gt_info``: boxes and pixel counts from the masks (:func:`compute_gt_info`;
:mod:`prgcn_modules.data.bop`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from ..errors import DTypeError, InputError, ShapeError

# ---------------------------------------------------------------------------------------------
# gt_info
# ---------------------------------------------------------------------------------------------


def _bbox_of(mask: np.ndarray) -> list[int]:
    """BOP ``calc_2d_bbox`` of a non-empty (H, W) bool mask: [x, y, x_max − x, y_max − y]."""
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))
    return [int(x), int(y), int(w - 1), int(h - 1)]


def compute_gt_info(
    mask_full: np.ndarray,
    mask_visib: np.ndarray,
    depth: np.ndarray | None,
    bbox_obj: Sequence[int] | None = None,
    px_count_all: int | None = None,
) -> dict[str, Any]:
    """One instance's ``scene_gt_info.json`` entry, with the BOP toolkit's definitions.

    Args:
        mask_full: (H, W) bool, the full silhouette of the instance (rendered alone, so
            occluded parts count).
        mask_visib: (H, W) bool, its visible part.
        depth: (H, W) depth image (any unit; only ``> 0`` = "measured" matters), or None
            when the frame has no depth (then ``px_count_valid`` is 0).
        bbox_obj: optional precomputed ``[x, y, w, h]`` of the full silhouette. BOP renders
            the silhouette on an enlarged canvas, so its ``bbox_obj`` may extend outside the
            image (negative x, or x + w beyond the width); a renderer that projects the
            full silhouette can pass that box here. Default: the box of ``mask_full``,
            which is clipped to the image.
        px_count_all: optional precomputed pixel count of the full silhouette on that
            enlarged canvas (BOP counts the part beyond the image edge too, so its
            ``visib_fract`` counts truncation as invisible;
            :attr:`~prgcn_modules.data.render.RenderOutput.px_count_all` is this count). It
            must be at least ``|mask_full|`` (the part inside the image). Default:
            ``|mask_full|``.

    Returns:
        ``{"bbox_obj": [x, y, w, h], "bbox_visib": [x, y, w, h], "px_count_all": int,
        "px_count_valid": int, "px_count_visib": int, "visib_fract": float}`` where
        px_count_all = |mask_full| (or the given count), px_count_valid = |mask_full ∧
        depth > 0|, px_count_visib = |mask_visib|, visib_fract = px_count_visib /
        px_count_all (0 when px_count_all is 0); boxes have ``w = x_max − x_min`` (BOP
        ``calc_2d_bbox``) and are ``[-1, -1, -1, -1]`` when no pixel is visible (as BOP's
        ``calc_gt_info.py``).

    Raises:
        ShapeError / DTypeError: a mask or the depth has the wrong shape or dtype, or
            ``bbox_obj`` is not 4 values.
        InputError: ``px_count_all`` is not an integer or is smaller than ``|mask_full|``.
    """
    mask_full = np.asarray(mask_full)
    mask_visib = np.asarray(mask_visib)
    for name, mask in (("mask_full", mask_full), ("mask_visib", mask_visib)):
        if mask.ndim != 2:
            raise ShapeError(f"{name} must have shape (H, W); got {tuple(mask.shape)}")
        if mask.dtype != np.bool_:
            raise DTypeError(f"{name} must be a bool array; got {mask.dtype} (use mask > 0)")
    if mask_visib.shape != mask_full.shape:
        raise ShapeError(
            f"mask_visib must have the shape of mask_full {tuple(mask_full.shape)}; "
            f"got {tuple(mask_visib.shape)}"
        )
    if depth is not None:
        depth = np.asarray(depth)
        if depth.shape != mask_full.shape:
            raise ShapeError(
                f"depth must have the shape of the masks {tuple(mask_full.shape)}; "
                f"got {tuple(depth.shape)}"
            )
    if bbox_obj is not None and len(bbox_obj) != 4:
        raise ShapeError(f"bbox_obj must be [x, y, w, h]; got {list(bbox_obj)}")
    in_image = int(np.count_nonzero(mask_full))
    if px_count_all is None:
        count_all = in_image
    else:
        if isinstance(px_count_all, bool) or not isinstance(px_count_all, int | np.integer):
            raise InputError(f"px_count_all must be an integer; got {px_count_all!r}")
        count_all = int(px_count_all)
        if count_all < in_image:
            raise InputError(
                f"px_count_all must be >= the {in_image} pixels of mask_full (it counts the "
                f"silhouette inside and beyond the image); got {count_all}"
            )
    px_count_visib = int(np.count_nonzero(mask_visib))
    px_count_valid = 0
    box_full = _bbox_of(mask_full) if in_image else None
    if depth is not None and box_full is not None:
        # count inside the silhouette's box only: the rest of the image has no mask pixel
        x, y, w, h = box_full
        window = (slice(y, y + h + 1), slice(x, x + w + 1))
        px_count_valid = int(np.count_nonzero(mask_full[window] & (depth[window] > 0)))
    visib_fract = px_count_visib / count_all if count_all > 0 else 0.0
    no_box = [-1, -1, -1, -1]
    if px_count_visib > 0:
        if bbox_obj is not None:
            box_obj = [int(v) for v in bbox_obj]
        else:
            box_obj = box_full if box_full is not None else list(no_box)
        box_visib = _bbox_of(mask_visib)
    else:
        box_obj, box_visib = no_box, list(no_box)
    return {
        "bbox_obj": box_obj,
        "bbox_visib": box_visib,
        "px_count_all": count_all,
        "px_count_valid": px_count_valid,
        "px_count_visib": px_count_visib,
        "visib_fract": float(visib_fract),
    }
