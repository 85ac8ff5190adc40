"""Pictures of poses: the silhouette of a posed model, its outline, and a contact sheet.

An *outline* is the contour of the posed model's silhouette in the image: the pixels the
object covers at that pose (occlusion ignored), drawn with :func:`cv2.findContours` /
:func:`cv2.drawContours`, holes included (a mug's handle). The silhouette comes from one of
two sources:

- a mesh, through :class:`prgcn_modules.data.render.RayCastRenderer` (exact; the evaluation's
  contact sheet, which has the dataset's meshes);
- dense model points (the checkpoint's ``objects["points"]``, 500 surface samples per object),
  projected to single pixels and morphologically closed with a disk whose radius is the
  samples' projected spacing (the median distance to the 5th nearest sample), so the gaps
  between samples fill and holes and concavities larger than that stay open (``prgcn
  infer``, whose checkpoint carries points, not meshes). Over the 298 instances in view of
  the 40 real LM-O frames (scene 2, true poses) it overlaps the rendered mesh's silhouette at
  a mean IoU of 0.935 (median 0.94; 2 below 0.8).

A pose that is not finite, or whose rotation is not one, has an empty silhouette and no
outline: a diverged estimate never stops a drawing.

Colours (RGB): :data:`CORRECT` green and :data:`WRONG` red for an estimate that passes or fails
ADD(-S) < 0.1 d, :data:`TRUTH` white for the ground truth.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from ..errors import InputError, ShapeError
from ..io import atomic_open

__all__ = [
    "CORRECT",
    "WRONG",
    "TRUTH",
    "pose_silhouette",
    "draw_outline",
    "draw_label",
    "SheetPose",
    "draw_sheet_frame",
    "pick_frames",
    "tile_images",
    "write_png",
]

CORRECT = (40, 220, 40)
WRONG = (240, 40, 40)
TRUTH = (255, 255, 255)


def _finite_rotation(rotation: np.ndarray, translation: np.ndarray) -> bool:
    if rotation.shape != (3, 3) or translation.shape != (3,):
        return False
    if not (np.isfinite(rotation).all() and np.isfinite(translation).all()):
        return False
    return bool(
        np.allclose(rotation @ rotation.T, np.eye(3), atol=2e-2) and np.linalg.det(rotation) > 0
    )


def _check_shape(shape: Any) -> tuple[int, int]:
    if (
        not isinstance(shape, Sequence)
        or len(shape) != 2
        or not all(isinstance(v, int | np.integer) and v >= 1 for v in shape)
    ):
        raise InputError(f"shape must be (H, W), two integers >= 1; got {shape!r}")
    return int(shape[0]), int(shape[1])


def _sample_spacing(points: np.ndarray) -> float:
    """The median distance from a point to its 5th nearest neighbour (object frame, metres):
    about 1.2 × the mean spacing of uniform surface samples, the gap a closing must bridge."""
    from scipy.spatial import cKDTree

    k = min(5, len(points) - 1)
    if k < 1:
        return 0.0
    distances, _ = cKDTree(points).query(points, k=k + 1)
    return float(np.median(distances[:, k]))


def pose_silhouette(
    rotation: np.ndarray,
    translation: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    *,
    points: np.ndarray | None = None,
    renderer: Any = None,
    obj_id: int | None = None,
) -> np.ndarray:
    """The ``(H, W)`` bool silhouette of a model at pose ``p_cam = rotation @ p_obj + translation``.

    Args:
        rotation: (3, 3). translation: (3,) metres. K: (3, 3) pixels. shape: (H, W).
        points: (P, 3) dense surface points of the model (object frame, metres), or
        renderer, obj_id: a :class:`~prgcn_modules.data.render.RayCastRenderer` holding the
            mesh of ``obj_id`` (exact silhouette; pixel centres as the renderer's default).

    Returns:
        the pixels the object covers; all False for a non-finite pose or one whose rotation
        is not a rotation (orthonormal to 2e-2, det > 0), or an object behind the camera.

    Raises:
        InputError: neither or both of ``points`` and ``renderer`` (with ``obj_id``), or a
            ``shape`` that is not two integers >= 1.
        ShapeError: ``points`` not (P, 3), ``K`` not (3, 3).
    """
    height, width = _check_shape(shape)
    if (points is None) == (renderer is None) or (renderer is not None and obj_id is None):
        raise InputError(
            "pose_silhouette needs either points=(P, 3) model points or renderer= with obj_id=; "
            f"got points={'None' if points is None else 'given'}, "
            f"renderer={'None' if renderer is None else 'given'}, obj_id={obj_id!r}"
        )
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ShapeError(f"K must have shape (3, 3); got {tuple(K.shape)}")
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64).reshape(-1)
    empty = np.zeros((height, width), dtype=bool)
    if not _finite_rotation(rotation, translation):
        return empty
    if renderer is not None:
        out = renderer.render(
            [(int(obj_id), rotation, translation)], K, width, height, rgb=False,
            bbox_beyond_image=False,
        )  # fmt: skip
        return np.asarray(out.masks[0], dtype=bool)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ShapeError(f"points must have shape (P, 3); got {tuple(points.shape)}")
    posed = points @ rotation.T + translation
    ahead = posed[:, 2] > 1e-6
    if not ahead.any():
        return empty
    posed = posed[ahead]
    u = K[0, 0] * posed[:, 0] / posed[:, 2] + K[0, 2]
    v = K[1, 1] * posed[:, 1] / posed[:, 2] + K[1, 2]
    spacing = _sample_spacing(points) * max(K[0, 0], K[1, 1]) / float(np.median(posed[:, 2]))
    radius = int(min(64, max(1, math.ceil(spacing))))
    # rasterise on a canvas wider than the image by the closing's reach, so a silhouette cut
    # by the border closes as it would inside the image
    margin = 2 * radius + 1
    canvas = np.zeros((height + 2 * margin, width + 2 * margin), dtype=np.uint8)
    columns = np.round(u).astype(np.int64) + margin
    rows = np.round(v).astype(np.int64) + margin
    inside = (columns >= 0) & (columns < canvas.shape[1]) & (rows >= 0) & (rows < canvas.shape[0])
    if not inside.any():
        return empty
    canvas[rows[inside], columns[inside]] = 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    canvas = cv2.morphologyEx(canvas, cv2.MORPH_CLOSE, kernel)
    return canvas[margin : margin + height, margin : margin + width].astype(bool)


def draw_outline(
    canvas: np.ndarray, mask: np.ndarray, colour: tuple[int, int, int], *, thickness: int = 2
) -> np.ndarray:
    """Draw the contour of ``mask`` (outer boundary and holes) on ``canvas`` in place.

    Args:
        canvas: (H, W, 3) uint8 image (RGB), drawn on.
        mask: (H, W) bool silhouette (:func:`pose_silhouette`).
        colour: RGB. thickness: line width in pixels.

    Returns:
        ``canvas``.

    Raises:
        ShapeError: ``mask`` is not the canvas's (H, W).
    """
    mask = np.asarray(mask)
    if mask.shape != canvas.shape[:2]:
        raise ShapeError(
            f"mask must have the canvas's shape {tuple(canvas.shape[:2])}; got {tuple(mask.shape)}"
        )
    if mask.any():
        contours, _ = cv2.findContours(
            mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE
        )
        cv2.drawContours(canvas, contours, -1, tuple(int(c) for c in colour), thickness)
    return canvas


def draw_label(
    canvas: np.ndarray,
    text: str,
    at: tuple[int, int],
    colour: tuple[int, int, int],
    *,
    scale: float = 0.45,
) -> np.ndarray:
    """Write ``text`` at pixel ``at`` (its baseline's left end, moved into the image) in
    ``colour`` on a dark box, so it reads on any background. Returns ``canvas``."""
    height, width = canvas.shape[:2]
    (w, h), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x = int(min(max(at[0], 1), max(width - w - 1, 1)))
    y = int(min(max(at[1], h + 2), height - baseline - 1))
    top, bottom = max(y - h - 2, 0), min(y + baseline, height - 1)
    box = canvas[top : bottom + 1, max(x - 2, 0) : x + w + 2]
    box[...] = (box.astype(np.uint16) * 3 // 10).astype(np.uint8)  # darkened, still seen through
    cv2.putText(canvas, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale,
                tuple(int(c) for c in colour), 1, cv2.LINE_AA)  # fmt: skip
    return canvas


class SheetPose(NamedTuple):
    """One estimate of a contact-sheet frame: its object, the estimated and the true pose
    (``p_cam = R @ p_obj + t``, metres) and whether it passes ADD(-S) < 0.1 d."""

    obj_id: int
    name: str
    rotation: np.ndarray  # (3, 3), NaN for a miss
    translation: np.ndarray  # (3,)
    gt_rotation: np.ndarray  # (3, 3)
    gt_translation: np.ndarray  # (3,)
    correct: bool


def draw_sheet_frame(
    rgb: np.ndarray,
    K: np.ndarray,
    poses: Sequence[SheetPose],
    silhouette: Callable[[int, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]], np.ndarray],
    *,
    width: int = 400,
    caption: str = "",
) -> np.ndarray:
    """One tile of a contact sheet: the frame scaled to ``width`` px, each ground truth's
    outline (:data:`TRUTH`), each estimate's (:data:`CORRECT` or :data:`WRONG`) and the
    object's name at the top of its true silhouette, and ``caption`` at the top.

    Args:
        rgb: (H, W, 3) uint8. K: (3, 3) of the full-size frame.
        poses: the frame's estimates.
        silhouette: ``silhouette(obj_id, R, t, K, (h, w)) -> (h, w) bool`` (e.g.
            :func:`pose_silhouette` with a renderer), called with the scaled K.
        width: the tile's width in pixels (the height keeps the aspect ratio).

    Returns:
        (h, width, 3) uint8 RGB.
    """
    height_full, width_full = rgb.shape[:2]
    s = width / width_full
    height = max(1, int(round(height_full * s)))
    tile = np.ascontiguousarray(cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA))
    # pixel centres: new pixel i covers the old (i + 0.5) / s - 0.5, so cx' = s·cx + (s - 1)/2
    scaled = np.asarray(K, dtype=np.float64).copy()
    scaled[:2] *= s
    scaled[0, 2] += 0.5 * (s - 1)
    scaled[1, 2] += 0.5 * (s - 1)
    labels = []
    for pose in poses:
        truth = silhouette(pose.obj_id, pose.gt_rotation, pose.gt_translation, scaled,
                           (height, width))  # fmt: skip
        draw_outline(tile, truth, TRUTH, thickness=1)
        colour = CORRECT if pose.correct else WRONG
        estimate = silhouette(pose.obj_id, pose.rotation, pose.translation, scaled,
                              (height, width))  # fmt: skip
        draw_outline(tile, estimate, colour, thickness=2)
        rows, cols = np.nonzero(truth)
        at = (int(cols.min()), int(rows.min()) - 3) if rows.size else (2, height - 4)
        labels.append((pose.name or f"obj {pose.obj_id}", at, colour))
    for text, at, colour in labels:  # names over every outline
        draw_label(tile, text, at, colour)
    if caption:
        draw_label(tile, caption, (4, 16), (255, 255, 255), scale=0.5)
    return tile


def pick_frames(keys: Sequence[Any], count: int) -> list[Any]:
    """``count`` of ``keys`` (sorted, distinct), evenly spaced from the first to the last; all
    of them when there are no more. Deterministic.

    Raises:
        InputError: ``count`` is not an integer >= 1.
    """
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise InputError(f"count must be an integer >= 1; got {count!r}")
    ordered = sorted(set(keys))
    if len(ordered) <= count:
        return ordered
    picks = np.linspace(0, len(ordered) - 1, int(count)).round().astype(int)
    return [ordered[i] for i in picks]


def tile_images(
    tiles: Sequence[np.ndarray], *, columns: int = 3, header: str = "", gap: int = 4
) -> np.ndarray:
    """The ``tiles`` (uint8 RGB, any sizes) in a grid of ``columns`` on a dark background,
    with an optional ``header`` line above. Returns (H, W, 3) uint8.

    Raises:
        InputError: no tiles, or ``columns`` < 1.
    """
    if not tiles:
        raise InputError("tile_images needs at least one tile; got none")
    if columns < 1:
        raise InputError(f"columns must be >= 1; got {columns}")
    columns = min(columns, len(tiles))
    rows = math.ceil(len(tiles) / columns)
    cell_h = max(t.shape[0] for t in tiles)
    cell_w = max(t.shape[1] for t in tiles)
    top = 26 if header else 0
    sheet = np.full(
        (top + rows * cell_h + (rows + 1) * gap, columns * cell_w + (columns + 1) * gap, 3),
        32,
        dtype=np.uint8,
    )
    for n, tile in enumerate(tiles):
        r, c = divmod(n, columns)
        y = top + gap + r * (cell_h + gap)
        x = gap + c * (cell_w + gap)
        sheet[y : y + tile.shape[0], x : x + tile.shape[1]] = tile
    if header:
        draw_label(sheet, header, (gap, 18), (255, 255, 255), scale=0.5)
    return sheet


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write ``image`` — (H, W, 3) uint8 RGB, or (H, W) bool/uint8 grey (a mask: 255 = in) —
    as a PNG, atomically (:func:`prgcn_modules.io.atomic_open`). Returns the path.

    Raises:
        ShapeError: any other shape or dtype.
    """
    path = Path(path)
    image = np.asarray(image)
    if image.ndim == 2 and image.dtype == bool:
        pixels = image.astype(np.uint8) * 255
    elif image.ndim == 2 and image.dtype == np.uint8:
        pixels = image
    elif image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        pixels = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    else:
        raise ShapeError(
            f"{path}: image must be (H, W, 3) uint8 RGB or (H, W) bool/uint8; got "
            f"{image.dtype} {tuple(image.shape)}"
        )
    ok, encoded = cv2.imencode(".png", pixels)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise InputError(f"could not encode {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as handle:
        handle.write(encoded.tobytes())
    return path
