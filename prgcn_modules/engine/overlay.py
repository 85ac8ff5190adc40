"""Drawing estimated poses over an image: each object's posed model points and box, named
(:func:`draw_overlay`, what ``prgcn infer`` writes; :mod:`prgcn_modules.engine.infer`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from ..errors import InputError
from .instances import PoseResult, object_index

__all__ = ["draw_overlay", "box_corners"]

_COLOURS = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
]
# The 12 edges of a box whose 8 corners are indexed by the bits (x, y, z).
_BOX_EDGES = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
]


def box_corners(min_corner: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of an object-frame box; corner ``i`` has bits (x, y, z) of i."""
    low = np.asarray(min_corner, dtype=np.float64)
    size = np.asarray(extents, dtype=np.float64)
    bits = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
    return low + bits * size


def _project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = points[:, 2]
    visible = z > 1e-6
    safe = np.where(visible, z, 1.0)
    u = K[0, 0] * points[:, 0] / safe + K[0, 2]
    v = K[1, 1] * points[:, 1] / safe + K[1, 2]
    return np.stack([u, v], axis=1), visible


def draw_overlay(
    rgb: np.ndarray,
    K: np.ndarray,
    results: Sequence[PoseResult],
    objects: Mapping[str, Any],
    *,
    mode: str = "both",
) -> np.ndarray:
    """The image with each estimate's outline, and its posed model points and/or 3D box.

    Every estimate's outline (the contour of its posed model's silhouette,
    :func:`prgcn_modules.engine.pictures.pose_silhouette` from ``objects["points"]``) is drawn
    in the instance's colour, and the ground truth's in white (:data:`~.pictures.TRUTH`) when
    the result carries one (``gt_rotation``/``gt_translation``, a BOP frame's instance);
    ``mode`` adds ``"points"`` (the posed model points), ``"box"`` (the posed 3D box),
    ``"both"`` or ``"outline"`` (nothing more). A non-finite estimate is not drawn.
    Returns (H, W, 3) uint8 RGB.
    """
    from .pictures import TRUTH, draw_outline, pose_silhouette

    if mode not in ("points", "box", "both", "outline"):
        raise InputError(f"mode must be 'outline', 'points', 'box' or 'both'; got {mode!r}")
    canvas = np.ascontiguousarray(rgb.copy())
    height, width = canvas.shape[:2]
    K = np.asarray(K, dtype=np.float64)
    for result in results:  # the ground truths first: the estimates are drawn over them
        if result.gt_rotation is None or result.gt_translation is None:
            continue
        index = object_index(objects, result.obj_id)
        truth = pose_silhouette(result.gt_rotation, result.gt_translation, K, (height, width),
                                points=objects["points"][index].double().numpy())  # fmt: skip
        draw_outline(canvas, truth, TRUTH, thickness=1)
    for number, result in enumerate(results):
        colour = _COLOURS[number % len(_COLOURS)]
        index = object_index(objects, result.obj_id)
        R, t = np.asarray(result.rotation), np.asarray(result.translation)
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            continue
        silhouette = pose_silhouette(R, t, K, (height, width),
                                     points=objects["points"][index].double().numpy())  # fmt: skip
        draw_outline(canvas, silhouette, colour, thickness=2)
        if mode in ("points", "both"):
            posed = objects["points"][index].double().numpy() @ R.T + t
            pixels, visible = _project(posed, K)
            for u, v in pixels[visible]:
                if 0 <= u < width and 0 <= v < height:
                    cv2.circle(canvas, (int(round(u)), int(round(v))), 1, colour, -1)
        if mode in ("box", "both"):
            corners = (
                box_corners(objects["min_corner"][index].numpy(), objects["extents"][index].numpy())
                @ R.T
                + t
            )
            pixels, visible = _project(corners, K)
            for a, b in _BOX_EDGES:
                if visible[a] and visible[b]:
                    pa = tuple(int(round(c)) for c in np.clip(pixels[a], -1e4, 1e4))
                    pb = tuple(int(round(c)) for c in np.clip(pixels[b], -1e4, 1e4))
                    cv2.line(canvas, pa, pb, colour, 2, cv2.LINE_AA)
        anchor, visible = _project(t[None], K)
        if visible[0]:
            u, v = (int(round(c)) for c in np.clip(anchor[0], 0, [width - 1, height - 1]))
            cv2.putText(
                canvas,
                f"{result.name} {result.score:.2f}",
                (u + 4, max(v - 4, 10)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                colour,
                1,
                cv2.LINE_AA,
            )
    return canvas
