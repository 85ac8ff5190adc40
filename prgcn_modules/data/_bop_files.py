"""BOP file helpers: JSON parsing with the checks and messages of the reader, image reading
and PNG encoding (:mod:`prgcn_modules.data.bop`).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import DatasetError

UINT16_MAX = 65535
SCENE_NAME = re.compile(r"^\d+$")
SPLIT_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
WRITER_MARKER = ".prgcn_bop_writer.json"
SYNC_MODES = ("scene", "file")


# ---------------------------------------------------------------------------------------------
# File helpers
# ---------------------------------------------------------------------------------------------


def _unique_keys(path: Path) -> Callable[[list[tuple[str, Any]]], dict[str, Any]]:
    """A ``json.load`` object hook that refuses a key written twice in one object (the JSON
    standard leaves it open; Python's parser would keep the last value silently)."""

    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise DatasetError(
                    f"{path}: the key {key!r} appears twice in one object (values "
                    f"{out[key]!r:.60} and {value!r:.60}); each key must appear once"
                )
            out[key] = value
        return out

    return hook


def read_json(path: Path) -> Any:
    if not path.is_file():
        raise DatasetError(f"{path} does not exist")
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle, object_pairs_hook=_unique_keys(path))
    except json.JSONDecodeError as error:
        raise DatasetError(
            f"{path} is not valid JSON: {error.msg} at line {error.lineno} column {error.colno}"
        ) from error
    except (OSError, UnicodeDecodeError) as error:
        raise DatasetError(f"{path} could not be read: {error}") from error


def get_field(entry: Any, key: str, path: Path, where: str) -> Any:
    if not isinstance(entry, Mapping) or key not in entry:
        raise DatasetError(f"{path}: {where} lacks the key {key!r}")
    return entry[key]


ROTATION_TOLERANCE = 0.025
"""Largest entry of ``|R Rᵀ − I|`` the reader accepts in a rotation (``scene_gt.json``
``cam_R_m2c``, the rotation part of ``symmetries_discrete``); its determinant must be > 0.
The real LM-O ground truth is orthonormal only to 0.0095 (object 5), so the tolerance is that
plus a margin; beyond it the matrix is refused, not re-orthonormalised."""

MESH_BOX_TOLERANCE = 0.02
"""A mesh's bounding box may differ from its ``models_info.json`` box by this fraction of the
diameter (+ 0.5 mm): decimated ``models_eval`` meshes differ by < 1 %, a mesh in the wrong
unit by a factor of 1000."""

# Plausible ranges: a value in the wrong unit (× or ÷ 1000: metres for millimetres, a depth
# scale in m per unit) lands outside them, a real dataset inside (BOP's depth scales are 0.1
# and 1 mm per unit; focal lengths 0.5–2.5 image widths; objects 1 cm–1 m across, 0.2–2 m away).
DEPTH_SCALE_RANGE = (0.01, 10.0)
"""Millimetres per stored depth unit (``depth_scale``) the reader accepts."""

FOCAL_RANGE = (0.05, 50.0)
"""Focal lengths ``fx``, ``fy`` in units of the image's larger side (a field of view between
about 1° and 170°)."""

PRINCIPAL_MARGIN = 0.1
"""The principal point must lie inside the image, at least this fraction of its width
(height) from the left and right (top and bottom) edges."""

DIAMETER_RANGE_MM = (1.0, 5000.0)
"""An object's ``models_info.json`` diameter, millimetres (1 mm to 5 m)."""

DEPTH_RANGE_MM = (50.0, 20000.0)
"""``cam_t_m2c`` z of an annotated object, millimetres (5 cm to 20 m from the camera)."""

MASK_COUNT_TOLERANCE = (0.02, 10)
"""A ``mask_visib`` file's object pixels must lie between ``scene_gt_info.json``
``px_count_visib`` and ``px_count_all``, give or take this fraction plus this many pixels
(BOP computes ``px_count_visib`` from the same mask: it differs by 0). In a copy completed by
``prgcn render-depth`` (its marker file :data:`RENDERED_MARKER` at the root) the masks are
rendered but the counts are the real ones, measured against the real depth and occluders: there
only the upper bound applies (measured on LM-O: rendered visible pixels are 0.18–8.6 × the real
``px_count_visib``, at most 1.005 × ``px_count_all``)."""

RENDERED_MARKER = ".prgcn_render_depth.json"
"""The file ``prgcn render-depth`` leaves at the root of a completed copy."""


SAME_PLACE = 0.1
"""Two instances of one object whose translations differ by less than this fraction of its
diameter are one instance written twice (two solid copies cannot overlap that much)."""


def _leaves(value: Any) -> list[Any] | None:
    """The numbers of a (nested) JSON list, or None when a leaf is not a number."""
    if isinstance(value, list | tuple):
        out: list[Any] = []
        for item in value:
            leaves = _leaves(item)
            if leaves is None:
                return None
            out.extend(leaves)
        return out
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return [value]


def parse_floats(value: Any, count: int, path: Path, where: str) -> np.ndarray:
    leaves = _leaves(value)
    if leaves is None:
        raise DatasetError(f"{path}: {where} must be {count} numbers; got {value!r:.80}")
    array = np.asarray(leaves, dtype=np.float64)
    if array.size != count:
        raise DatasetError(f"{path}: {where} must have {count} numbers; got {array.size}")
    if not np.isfinite(array).all():
        raise DatasetError(f"{path}: {where} contains non-finite numbers: {value!r:.80}")
    return array


def parse_number(
    value: Any, path: Path, where: str, *, minimum: float | None = None, positive: bool = False
) -> float:
    """A finite JSON number (not a bool or a string), > 0 with ``positive``, >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DatasetError(f"{path}: {where} must be a number; got {value!r:.80}")
    number = float(value)
    if not math.isfinite(number):
        raise DatasetError(f"{path}: {where} must be a finite number; got {value!r}")
    if positive and not number > 0:
        raise DatasetError(f"{path}: {where} must be > 0; got {value!r}")
    if minimum is not None and number < minimum:
        raise DatasetError(f"{path}: {where} must be >= {minimum}; got {value!r}")
    return number


def parse_int(value: Any, path: Path, where: str, *, minimum: int | None = None) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or int(value) != value
    ):
        raise DatasetError(f"{path}: {where} must be an integer; got {value!r:.80}")
    if minimum is not None and value < minimum:
        raise DatasetError(f"{path}: {where} must be an integer >= {minimum}; got {value!r}")
    return int(value)


def parse_rotation(values: np.ndarray, path: Path, where: str) -> np.ndarray:
    """(3, 3) from 9 numbers; refused unless orthonormal within :data:`ROTATION_TOLERANCE`."""
    R = values.reshape(3, 3)
    error = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if error > ROTATION_TOLERANCE or det <= 0:
        raise DatasetError(
            f"{path}: {where} is not a rotation: max |R Rᵀ − I| = {error:.3g} (tolerance "
            f"{ROTATION_TOLERANCE}), det = {det:.3g} (must be > 0)"
        )
    return R


def parse_intrinsics(value: Any, path: Path, where: str) -> np.ndarray:
    """K (3, 3) from 9 numbers: focal lengths > 0, last row (0, 0, 1), K[1, 0] = 0."""
    K = parse_floats(value, 9, path, where).reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise DatasetError(
            f"{path}: {where} must have focal lengths fx = K[0][0] and fy = K[1][1] > 0; "
            f"got fx = {K[0, 0]}, fy = {K[1, 1]}"
        )
    if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise DatasetError(
            f"{path}: {where} must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; "
            f"got {K.tolist()}"
        )
    return K


def check_depth_scale(value: float, path: Path, where: str) -> float:
    low, high = DEPTH_SCALE_RANGE
    if not low <= value <= high:
        raise DatasetError(
            f"{path}: {where} is {value!r} mm per depth unit; expected {low}–{high} (BOP uses "
            "1 or 0.1): a value in metres per unit, or × 1000, is a unit error"
        )
    return value


def check_intrinsics(
    K: np.ndarray, width: int, height: int, path: Path, labels: Mapping[str, str]
) -> np.ndarray:
    """Refuse focal lengths or a principal point that no camera of a ``width × height`` image
    has (:data:`FOCAL_RANGE`, :data:`PRINCIPAL_MARGIN`); ``labels`` name fx, fy, cx, cy."""
    side = max(width, height)
    low, high = FOCAL_RANGE
    for key, value in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not low * side <= value <= high * side:
            raise DatasetError(
                f"{path}: {labels[key]} = {value:.6g} px is implausible for an image of "
                f"width {width}, height {height} (camera.json): a focal length lies between "
                f"{low * side:.6g} and {high * side:.6g} px ({low}–{high} × the larger side); "
                "× 1000 or ÷ 1000 is a unit error"
            )
    for key, value, size in (("cx", K[0, 2], width), ("cy", K[1, 2], height)):
        if not PRINCIPAL_MARGIN * size <= value <= (1 - PRINCIPAL_MARGIN) * size:
            raise DatasetError(
                f"{path}: {labels[key]} = {value:.6g} px lies outside the image's middle "
                f"{PRINCIPAL_MARGIN * size:.6g}–{(1 - PRINCIPAL_MARGIN) * size:.6g} px "
                f"(camera.json width {width}, height {height}): the principal point lies "
                "near the image centre"
            )
    return K


def list_field(entry: Mapping[str, Any], key: str, path: Path, where: str) -> list[Any]:
    """``entry[key]`` when it is a list, ``[]`` when absent."""
    value = entry.get(key, [])
    if not isinstance(value, list):
        raise DatasetError(f"{path}: {where} {key} must be a list; got {value!r:.80}")
    return value


def image_key(key: str, path: Path) -> int:
    try:
        return int(key)
    except ValueError as error:
        raise DatasetError(f"{path}: image key {key!r} is not an integer image id") from error


PNG_PARAMS: dict[str, tuple[int, ...]] = {
    # zlib level 1 with the "up" filter: as fast as OpenCV's default (level 1, RLE, "sub")
    # on the noisy synthetic images, and 20 % smaller
    "rgb": (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP),
    # OpenCV's default (level 1, RLE strategy, "sub" filter): the fastest and smallest here
    "depth": (),
    # RLE without a filter: masks are long runs of 0 and 255
    "mask": (
        cv2.IMWRITE_PNG_STRATEGY,
        cv2.IMWRITE_PNG_STRATEGY_RLE,
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_NONE,
    ),
}
"""``cv2.imencode`` parameters of the PNG files :class:`BopWriter` writes, by kind (measured
trade-offs in docs/data.md; every choice is lossless)."""


def encode_png(image: np.ndarray, path: Path, kind: str = "depth") -> bytes:
    """``image`` as PNG bytes, with the PNG_PARAMS of ``kind`` (``path`` names it in errors)."""
    ok, buffer = cv2.imencode(".png", image, list(PNG_PARAMS[kind]))
    if not ok:  # pragma: no cover - cv2 encodes every uint8/uint16 array
        raise DatasetError(f"could not encode {path} as PNG")
    return buffer.tobytes()


def encode_mask_png(mask: np.ndarray, path: Path) -> bytes:
    """A (H, W) bool mask as BOP's 8-bit 0/255 PNG."""
    return encode_png(np.ascontiguousarray(mask).view(np.uint8) * np.uint8(255), path, "mask")


def dump_json(data: Any) -> str:
    return json.dumps(data, indent=2) + "\n"
