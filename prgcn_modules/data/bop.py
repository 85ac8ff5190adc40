"""The BOP dataset layout: a reader (:class:`BopDataset`), a writer (:class:`BopWriter`),
dataset presets (lm, lmo, ycbv) and the BOP ``scene_gt_info`` computation.

One code path: the synthetic generator writes BOP through :class:`BopWriter`, and training,
evaluation and tests read every dataset (real or generated) through :class:`BopDataset`.

Layout (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md)::

    ROOT/camera.json                      fx, fy, cx, cy, width, height, depth_scale
    ROOT/models/models_info.json          per obj_id: diameter, min_x.., size_x.. (mm),
                                          symmetries_discrete (4x4, mm), symmetries_continuous
    ROOT/models/obj_{obj_id:06d}.ply      meshes in mm
    ROOT/test_targets_bop19.json          [{scene_id, im_id, obj_id, inst_count}, ...]
    ROOT/<split>/<scene_id:06d>/
        scene_camera.json                 per im_id: cam_K (3x3 row-major), depth_scale
        scene_gt.json                     per im_id: [{cam_R_m2c, cam_t_m2c (mm), obj_id}, ...]
        scene_gt_info.json                per im_id: [{bbox_obj, bbox_visib, px_count_*, ...}]
        rgb/{im_id:06d}.png|jpg           uint8 colour image
        depth/{im_id:06d}.png             uint16; value × depth_scale = millimetres; 0 = missing
        mask/{im_id:06d}_{gt:06d}.png     full silhouette of gt instance ``gt`` (0/255)
        mask_visib/{im_id:06d}_{gt:06d}.png visible part of it

Convention: everything that leaves this module is in METRES (poses, depth, diameters,
extents, symmetry offsets, meshes); millimetres exist only inside the files. Poses follow
``p_cam = R @ p_obj + t`` (BOP's ``cam_R_m2c``, ``cam_t_m2c``). Bounding boxes are BOP's
``[x, y, w, h]`` in pixels with ``w = x_max − x_min`` and ``h = y_max − y_min`` (BOP toolkit
``calc_2d_bbox``: the last pixel column is ``x + w``, inclusive).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import trimesh

from ..errors import DatasetError, DTypeError, InputError, ShapeError
from ..io import LOCK_FILE, atomic_write_bytes, atomic_write_text, sync_files
from .meshes import BUILTIN_MODEL_NAMES
from .meshes_io import MM_PER_M, compute_diameter, encode_ply_mm, load_mesh

__all__ = [
    "DatasetPreset",
    "PRESETS",
    "get_preset",
    "LM_OBJECT_NAMES",
    "YCBV_OBJECT_NAMES",
    "CameraInfo",
    "GTInstance",
    "GTInfo",
    "FrameInfo",
    "ObjectModel",
    "TestTarget",
    "BopDataset",
    "BopWriter",
    "compute_gt_info",
    "load_models",
    "depth_to_uint16",
    "PNG_PARAMS",
    "UINT16_MAX",
]

UINT16_MAX = 65535
_SCENE_NAME = re.compile(r"^\d+$")
_SPLIT_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
_WRITER_MARKER = ".prgcn_bop_writer.json"
_SYNC_MODES = ("scene", "file")

# ---------------------------------------------------------------------------------------------
# Presets
# ---------------------------------------------------------------------------------------------

LM_OBJECT_NAMES: dict[int, str] = {
    1: "ape",
    2: "benchvise",
    3: "bowl",
    4: "camera",
    5: "can",
    6: "cat",
    7: "cup",
    8: "driller",
    9: "duck",
    10: "eggbox",
    11: "glue",
    12: "holepuncher",
    13: "iron",
    14: "lamp",
    15: "phone",
}
"""Linemod / Linemod-Occluded object names by BOP object id (all 15 meshes)."""

YCBV_OBJECT_NAMES: dict[int, str] = {
    1: "002_master_chef_can",
    2: "003_cracker_box",
    3: "004_sugar_box",
    4: "005_tomato_soup_can",
    5: "006_mustard_bottle",
    6: "007_tuna_fish_can",
    7: "008_pudding_box",
    8: "009_gelatin_box",
    9: "010_potted_meat_can",
    10: "011_banana",
    11: "019_pitcher_base",
    12: "021_bleach_cleanser",
    13: "024_bowl",
    14: "025_mug",
    15: "035_power_drill",
    16: "036_wood_block",
    17: "037_scissors",
    18: "040_large_marker",
    19: "051_large_clamp",
    20: "052_extra_large_clamp",
    21: "061_foam_brick",
}
"""YCB-Video object names by BOP object id."""


@dataclass(frozen=True)
class DatasetPreset:
    """The objects a benchmark evaluates, their names, and which ones count as symmetric.

    Attributes:
        name: preset name (``"lm"``, ``"lmo"``, ``"ycbv"``, ``"builtin"``); also the key of
            :data:`prgcn_modules.metrics.SYMMETRIC_OBJECTS` that gives the symmetric ids.
        obj_ids: BOP object ids in class-index order (``obj_index`` = position here).
        names: object name per id.
    """

    name: str
    obj_ids: tuple[int, ...]
    names: Mapping[int, str] = field(repr=False)

    @property
    def symmetric_obj_ids(self) -> frozenset[int]:
        """Symmetric object ids of this benchmark (from ``prgcn_modules.metrics``)."""
        from ..metrics import SYMMETRIC_OBJECTS

        return frozenset(SYMMETRIC_OBJECTS[self.name])


PRESETS: dict[str, DatasetPreset] = {
    # Linemod: 13 of the 15 objects, as in the literature (3 bowl and 7 cup are dropped).
    "lm": DatasetPreset("lm", (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15), LM_OBJECT_NAMES),
    "lmo": DatasetPreset("lmo", (1, 5, 6, 8, 9, 10, 11, 12), LM_OBJECT_NAMES),
    "ycbv": DatasetPreset("ycbv", tuple(range(1, 22)), YCBV_OBJECT_NAMES),
    # the six built-in procedural objects of prgcn_modules.data.meshes (the demo's dataset)
    "builtin": DatasetPreset("builtin", tuple(BUILTIN_MODEL_NAMES), BUILTIN_MODEL_NAMES),
}
"""The dataset presets by name."""


def get_preset(name: str) -> DatasetPreset:
    """The :class:`DatasetPreset` called ``name``; :class:`InputError` lists the known ones."""
    if name not in PRESETS:
        raise InputError(f"preset must be one of {sorted(PRESETS)} or None; got {name!r}")
    return PRESETS[name]


# ---------------------------------------------------------------------------------------------
# Records returned by the reader
# ---------------------------------------------------------------------------------------------


class CameraInfo(NamedTuple):
    """``camera.json``: K (3, 3) float64 pixels, image ``width``/``height`` in pixels, and
    ``depth_scale`` (BOP: a depth PNG value × depth_scale = millimetres)."""

    K: np.ndarray
    width: int
    height: int
    depth_scale: float


class GTInstance(NamedTuple):
    """One annotated object instance of a frame.

    ``R`` (3, 3) float64 and ``t`` (3,) float64 METRES map object to camera coordinates
    (``p_cam = R @ p_obj + t``). ``gt_index`` is the instance's position in the frame's
    ``scene_gt.json`` list (it names the mask files ``{im_id:06d}_{gt_index:06d}.png``).
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    gt_index: int


class GTInfo(NamedTuple):
    """``scene_gt_info.json`` for one instance (BOP definitions, see :func:`compute_gt_info`).

    Boxes are ``(x, y, w, h)`` pixels, ``(-1, -1, -1, -1)`` when nothing is visible.
    """

    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float


class FrameInfo(NamedTuple):
    """One image of a scene and its annotations.

    Attributes:
        scene_id, im_id: BOP ids.
        K: (3, 3) float64 intrinsics of this image (``scene_camera.json`` ``cam_K``).
        depth_scale: BOP depth scale of this image (value × depth_scale = mm).
        rgb_path: the colour image.
        depth_path: the depth PNG, or None when the dataset has none for this image.
        instances: the annotated instances of the dataset's objects (instances of objects
            outside the preset are left out; ``gt_index`` keeps the file numbering).
        gt_info: one :class:`GTInfo` per entry of ``instances``, or None when the scene has
            no ``scene_gt_info.json`` entry for this image.
        scene_dir: the scene folder (``ROOT/<split>/<scene_id:06d>``).
    """

    scene_id: int
    im_id: int
    K: np.ndarray
    depth_scale: float
    rgb_path: Path
    depth_path: Path | None
    instances: tuple[GTInstance, ...]
    gt_info: tuple[GTInfo, ...] | None
    scene_dir: Path


class TestTarget(NamedTuple):
    """One entry of ``test_targets_bop19.json``: evaluate ``inst_count`` instances of
    ``obj_id`` in image ``im_id`` of scene ``scene_id``."""

    __test__ = False  # not a pytest test class

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """An object of the dataset: its mesh and ``models_info.json`` entry, in METRES.

    Attributes:
        obj_id: BOP object id.
        name: object name (from the preset, else ``obj_{obj_id:06d}``).
        diameter: largest distance between two model points, metres.
        extents: (3,) float64 bounding-box size along x, y, z (``size_x``..), metres.
        min_corner: (3,) float64 bounding-box minimum (``min_x``..), metres.
        symmetries_discrete: (4, 4) float64 object-frame transforms that leave the object's
            appearance unchanged, translation in metres.
        symmetries_continuous: ``{"axis": (3,) unit vector, "offset": (3,) metres}`` each.
        symmetric: whether ADD-S (not ADD) scores this object: the preset's list when the
            dataset has a preset, else "models_info.json declares a symmetry".
        mesh_path: the PLY file; :attr:`mesh` loads it on first use (cached).
    """

    obj_id: int
    name: str
    diameter: float
    extents: np.ndarray
    min_corner: np.ndarray
    symmetries_discrete: tuple[np.ndarray, ...]
    symmetries_continuous: tuple[dict[str, np.ndarray], ...]
    symmetric: bool
    mesh_path: Path

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """The mesh in metres (loaded once, then cached).

        Raises:
            DatasetError: the file is missing, unreadable or holds no triangles (naming it);
                a vertex is not finite, a face names a vertex that does not exist, the
                surface has no area, or the bounding box differs from the
                ``models_info.json`` box by more than 2 % of the diameter (a mesh in another
                unit, or another object's mesh).
        """
        mesh = load_mesh(self.mesh_path)
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces)
        where = f"mesh file {self.mesh_path}"
        if not np.isfinite(vertices).all():
            raise DatasetError(f"{where} has non-finite vertex coordinates")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise DatasetError(
                f"{where} has faces that name vertices outside [0, {len(vertices)})"
            )
        if not float(mesh.area) > 0:
            raise DatasetError(f"{where} has no surface area (every face is degenerate)")
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        deviation = max(
            float(np.abs(low - self.min_corner).max()),
            float(np.abs(high - low - self.extents).max()),
        )
        tolerance = _MESH_BOX_TOLERANCE * self.diameter + 0.5 / MM_PER_M
        if deviation > tolerance:
            raise DatasetError(
                f"{where} does not fit models_info.json object {self.obj_id}: its bounding box "
                f"(min {np.round(low * MM_PER_M, 3).tolist()} mm, size "
                f"{np.round((high - low) * MM_PER_M, 3).tolist()} mm) differs from min_x, "
                f"min_y, min_z, size_x, size_y, size_z by {deviation * MM_PER_M:.3g} mm (tolerance "
                f"{tolerance * MM_PER_M:.3g} mm); is the mesh in millimetres?"
            )
        return mesh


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


def _read_json(path: Path) -> Any:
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


def _get(entry: Any, key: str, path: Path, where: str) -> Any:
    if not isinstance(entry, Mapping) or key not in entry:
        raise DatasetError(f"{path}: {where} lacks the key {key!r}")
    return entry[key]


ROTATION_TOLERANCE = 0.025
"""Largest entry of ``|R Rᵀ − I|`` the reader accepts in a rotation (``scene_gt.json``
``cam_R_m2c``, the rotation part of ``symmetries_discrete``); its determinant must be > 0.
The real LM-O ground truth is orthonormal only to 0.0095 (object 5), so the tolerance is that
plus a margin; beyond it the matrix is refused, not re-orthonormalised."""

_MESH_BOX_TOLERANCE = 0.02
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

MAX_IMAGE_PIXELS = 1 << 26
"""Images larger than this (64 Mi pixels, 8192 × 8192) are refused before decoding."""

_SAME_PLACE = 0.1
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


def _floats(value: Any, count: int, path: Path, where: str) -> np.ndarray:
    leaves = _leaves(value)
    if leaves is None:
        raise DatasetError(f"{path}: {where} must be {count} numbers; got {value!r:.80}")
    array = np.asarray(leaves, dtype=np.float64)
    if array.size != count:
        raise DatasetError(f"{path}: {where} must have {count} numbers; got {array.size}")
    if not np.isfinite(array).all():
        raise DatasetError(f"{path}: {where} contains non-finite numbers: {value!r:.80}")
    return array


def _number(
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


def _int(value: Any, path: Path, where: str, *, minimum: int | None = None) -> int:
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


def _rotation(values: np.ndarray, path: Path, where: str) -> np.ndarray:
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


def _intrinsics(value: Any, path: Path, where: str) -> np.ndarray:
    """K (3, 3) from 9 numbers: focal lengths > 0, last row (0, 0, 1), K[1, 0] = 0."""
    K = _floats(value, 9, path, where).reshape(3, 3)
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


def _check_depth_scale(value: float, path: Path, where: str) -> float:
    low, high = DEPTH_SCALE_RANGE
    if not low <= value <= high:
        raise DatasetError(
            f"{path}: {where} is {value!r} mm per depth unit; expected {low}–{high} (BOP uses "
            "1 or 0.1): a value in metres per unit, or × 1000, is a unit error"
        )
    return value


def _check_intrinsics(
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


def _list_of(entry: Mapping[str, Any], key: str, path: Path, where: str) -> list[Any]:
    """``entry[key]`` when it is a list, ``[]`` when absent."""
    value = entry.get(key, [])
    if not isinstance(value, list):
        raise DatasetError(f"{path}: {where} {key} must be a list; got {value!r:.80}")
    return value


def _im_key(key: str, path: Path) -> int:
    try:
        return int(key)
    except ValueError as error:
        raise DatasetError(f"{path}: image key {key!r} is not an integer image id") from error


def _header_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG or JPEG header (read without decoding), else None."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(64 * 1024)
    except OSError:
        return None
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 24:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] == b"\xff\xd8":
        position = 2
        while position + 9 <= len(head):
            if head[position] != 0xFF:
                return None
            marker = head[position + 1]
            length = int.from_bytes(head[position + 2 : position + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                height = int.from_bytes(head[position + 5 : position + 7], "big")
                width = int.from_bytes(head[position + 7 : position + 9], "big")
                return width, height
            position += 2 + length
    return None


def _read_image(
    path: Path, flags: int, size: tuple[int, int] | None = None, *, source: str = "camera.json"
) -> np.ndarray:
    """Decode ``path``; with ``size`` = (width, height) the image must have that size, which
    a PNG or JPEG header shows before anything is decoded. An image over
    :data:`MAX_IMAGE_PIXELS` is refused before decoding."""
    if not path.is_file():
        raise DatasetError(f"{path} does not exist")
    header = _header_size(path)
    if header is not None:
        if header[0] * header[1] > MAX_IMAGE_PIXELS:
            raise DatasetError(
                f"{path} is {header[0]}x{header[1]} pixels, more than {MAX_IMAGE_PIXELS}; "
                "it is not decoded"
            )
        if size is not None and header != size:
            raise DatasetError(
                f"{path} is {header[0]}x{header[1]} pixels but {source} says "
                f"{size[0]}x{size[1]} (width x height)"
            )
    image = cv2.imread(str(path), flags)
    if image is None:
        raise DatasetError(f"{path} could not be decoded as an image")
    if size is not None and (image.shape[1], image.shape[0]) != size:
        raise DatasetError(
            f"{path} is {image.shape[1]}x{image.shape[0]} pixels but {source} says "
            f"{size[0]}x{size[1]} (width x height)"
        )
    return image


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


def _dump_json(data: Any) -> str:
    return json.dumps(data, indent=2) + "\n"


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


# ---------------------------------------------------------------------------------------------
# Models
# ---------------------------------------------------------------------------------------------


def load_models(
    models_dir: str | os.PathLike[str], *, preset: str | None = None
) -> dict[int, ObjectModel]:
    """Read a bare BOP ``models/`` folder (``models_info.json`` and ``obj_{id:06d}.ply``).

    The same parsing as :attr:`BopDataset.models`, for a folder with no dataset around it
    (e.g. the meshes the generator renders, ``prgcn synth --models DIR``).

    Args:
        models_dir: the folder holding ``models_info.json`` and the PLY files (mm).
        preset: ``"lm"``, ``"lmo"``, ``"ycbv"`` or None, as for :class:`BopDataset`: a
            preset fixes the objects (class order), names and symmetric flags; None takes
            every object of ``models_info.json`` in id order, symmetric when it declares a
            symmetry.

    Returns:
        ``{obj_id: ObjectModel}`` in class-index order; everything in METRES; meshes load on
        first use of :attr:`ObjectModel.mesh` (cached).

    Raises:
        DatasetError: the folder or ``models_info.json`` is missing or malformed, an entry
            lacks a key, or a preset object has no entry (the message names the path).
        InputError: an unknown preset.
    """
    resolved = get_preset(preset) if preset is not None else None
    models, _ = _read_models(Path(models_dir), resolved)
    return models


def _read_models(
    models_dir: Path, preset: DatasetPreset | None
) -> tuple[dict[int, ObjectModel], frozenset[int]]:
    """The models of ``models_dir`` (preset objects, or all) and every id models_info lists."""
    info_path = models_dir / "models_info.json"
    if not models_dir.is_dir():
        raise DatasetError(f"models folder {models_dir} does not exist")
    info = _read_json(info_path)
    if not isinstance(info, Mapping):
        raise DatasetError(f"{info_path} must hold an object keyed by obj_id")
    entries = {}
    for key, entry in info.items():
        try:
            entries[int(key)] = entry
        except ValueError as error:
            raise DatasetError(f"{info_path}: key {key!r} is not an obj_id") from error
    if preset is not None:
        obj_ids = list(preset.obj_ids)
        missing = [o for o in obj_ids if o not in entries]
        if missing:
            raise DatasetError(
                f"{info_path} has no entry for object(s) {missing} of preset {preset.name!r}"
            )
        symmetric_ids = preset.symmetric_obj_ids
    else:
        obj_ids = sorted(entries)
        symmetric_ids = None
    models = {
        obj_id: _parse_model(info_path, obj_id, entries[obj_id], symmetric_ids, preset)
        for obj_id in obj_ids
    }
    return models, frozenset(entries)


def _parse_model(
    path: Path,
    obj_id: int,
    entry: Any,
    symmetric_ids: frozenset[int] | None,
    preset: DatasetPreset | None,
) -> ObjectModel:
    where = f"object {obj_id}"
    if not isinstance(entry, Mapping):
        raise DatasetError(f"{path}: {where} must map to an object with diameter, min_x, ...")
    diameter = _number(
        _get(entry, "diameter", path, where), path, f"{where} diameter", positive=True
    )
    low, high = DIAMETER_RANGE_MM
    if not low <= diameter <= high:
        raise DatasetError(
            f"{path}: {where} diameter {diameter!r} mm lies outside {low}–{high} mm: "
            "models_info.json is in millimetres (a diameter in metres is a unit error)"
        )
    mins = np.array(
        [_number(_get(entry, f"min_{a}", path, where), path, f"{where} min_{a}") for a in "xyz"]
    )
    sizes = np.array(
        [
            _number(_get(entry, f"size_{a}", path, where), path, f"{where} size_{a}", minimum=0)
            for a in "xyz"
        ]
    )
    # the farthest two points lie at least the box's longest side and at most its diagonal
    # apart: a diameter outside that is in another unit or belongs to another object
    longest, diagonal = float(sizes.max()), float(np.linalg.norm(sizes))
    if not longest * (1 - 1e-3) - 1e-6 <= diameter <= diagonal * (1 + 1e-3) + 1e-6:
        raise DatasetError(
            f"{path}: {where} diameter {diameter} mm does not fit its box (size_x, size_y, "
            f"size_z) = {sizes.tolist()} mm: it must lie between the longest side "
            f"{longest:.6g} and the diagonal {diagonal:.6g}"
        )
    discrete = []
    for index, matrix in enumerate(_list_of(entry, "symmetries_discrete", path, where)):
        label = f"{where} symmetries_discrete[{index}]"
        transform = _floats(matrix, 16, path, label).reshape(4, 4)
        if not np.allclose(transform[3], [0.0, 0.0, 0.0, 1.0], rtol=0, atol=1e-6):
            raise DatasetError(
                f"{path}: {label} must be a 4x4 rigid transform with last row (0, 0, 0, 1); "
                f"got {transform[3].tolist()}"
            )
        _rotation(transform[:3, :3].reshape(-1), path, f"{label} rotation part")
        transform[:3, 3] /= MM_PER_M
        discrete.append(transform)
    continuous = []
    for index, sym in enumerate(_list_of(entry, "symmetries_continuous", path, where)):
        label = f"{where} symmetries_continuous[{index}]"
        axis = _floats(_get(sym, "axis", path, label), 3, path, label + " axis")
        norm = float(np.linalg.norm(axis))
        if abs(norm - 1.0) > 1e-2:
            raise DatasetError(f"{path}: {label} axis must be a unit vector; got norm {norm:.6g}")
        offset = _floats(_get(sym, "offset", path, label), 3, path, label + " offset")
        continuous.append({"axis": axis, "offset": offset / MM_PER_M})
    if symmetric_ids is None:
        symmetric = bool(discrete or continuous)
    else:
        symmetric = obj_id in symmetric_ids
    if preset is not None:
        name = preset.names.get(obj_id, f"obj_{obj_id:06d}")
    else:
        name = f"obj_{obj_id:06d}"
    return ObjectModel(
        obj_id=obj_id,
        name=name,
        diameter=diameter / MM_PER_M,
        extents=sizes / MM_PER_M,
        min_corner=mins / MM_PER_M,
        symmetries_discrete=tuple(discrete),
        symmetries_continuous=tuple(continuous),
        symmetric=symmetric,
        mesh_path=path.parent / f"obj_{obj_id:06d}.ply",
    )


# ---------------------------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------------------------


class BopDataset:
    """Read one split of a BOP dataset (Linemod, LM-O, YCB-Video, or a generated one).

    Args:
        root: the dataset folder (holds ``camera.json``, ``models/``, the split folders).
        split: the split folder name (``"test"``, ``"train_pbr"``, ``"train"``, ...).
        preset: ``"lm"``, ``"lmo"``, ``"ycbv"`` or None. A preset fixes the object list
            (class order, e.g. Linemod's 13 objects), the names and the symmetric objects
            (:data:`prgcn_modules.metrics.SYMMETRIC_OBJECTS`). Without one, every object of
            ``models_info.json`` is used in id order, named ``obj_{id:06d}``, and an object
            is symmetric when ``models_info.json`` declares a symmetry.
        scene_ids: read only these scenes (default: every scene folder of the split).
        models_dir: the models folder under ``root`` (``"models"``; BOP also ships
            ``models_eval``, decimated meshes).
        camera_file: the camera file under ``root`` (YCB-V has ``camera_uw.json``, ...).
        targets_file: the BOP19 targets file under ``root`` (may be absent).
        keep_empty_frames: keep images with no instance of the dataset's objects (default
            False: e.g. the bowl and cup scenes of Linemod vanish with the ``lm`` preset).

    Everything cheap is parsed at construction (JSON files, so every error about them
    surfaces at once); meshes and images load on demand (meshes once, cached).

    Attributes:
        obj_ids: tuple of BOP object ids in class-index order.
        models: ``{obj_id: ObjectModel}`` of those objects.
        camera: :class:`CameraInfo` of ``camera_file``.
        frames: list of :class:`FrameInfo`, sorted by (scene_id, im_id).

    Raises:
        DatasetError: a missing folder or file, malformed JSON, a missing key, an instance
            whose obj_id has no model, a preset object without a model; the message names
            the path.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str = "test",
        *,
        preset: str | None = None,
        scene_ids: Iterable[int] | None = None,
        models_dir: str = "models",
        camera_file: str = "camera.json",
        targets_file: str = "test_targets_bop19.json",
        keep_empty_frames: bool = False,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"dataset folder {self.root} does not exist")
        self.split = split
        self.preset = get_preset(preset) if preset is not None else None
        self.models_dir = self.root / models_dir
        self._targets_path = self.root / targets_file
        self._camera_path = self.root / camera_file
        self._rendered_masks = (self.root / RENDERED_MARKER).is_file()
        self.camera = self._read_camera(self._camera_path)
        self.models = self._read_models()
        self.obj_ids: tuple[int, ...] = tuple(self.models)
        self._obj_index = {obj_id: index for index, obj_id in enumerate(self.obj_ids)}
        split_dir = self.root / split
        if not split_dir.is_dir():
            raise DatasetError(f"split folder {split_dir} does not exist")
        scene_dirs = {
            int(p.name): p for p in split_dir.iterdir() if p.is_dir() and _SCENE_NAME.match(p.name)
        }
        available = sorted(scene_dirs)
        if scene_ids is None:
            wanted = available
        else:
            wanted = sorted({int(s) for s in scene_ids})
            missing = [s for s in wanted if s not in available]
            if missing:
                raise DatasetError(
                    f"scene(s) {missing} not found in {split_dir}; available: {available}"
                )
        if not wanted:
            raise DatasetError(f"split folder {split_dir} holds no scene folders")
        self.scene_ids: tuple[int, ...] = tuple(wanted)
        self.frames: list[FrameInfo] = []
        for scene_id in wanted:
            self.frames.extend(self._read_scene(scene_dirs[scene_id], scene_id, keep_empty_frames))

    # -- construction helpers ------------------------------------------------------------------

    @staticmethod
    def _read_camera(path: Path) -> CameraInfo:
        data = _read_json(path)
        if not isinstance(data, Mapping):
            raise DatasetError(f"{path} must hold an object with fx, fy, cx, cy, width, height")
        fx, fy = (
            _number(_get(data, k, path, "the camera"), path, k, positive=True) for k in ("fx", "fy")
        )
        cx, cy = (_number(_get(data, k, path, "the camera"), path, k) for k in ("cx", "cy"))
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)
        width, height = (
            _int(_get(data, k, path, "the camera"), path, k, minimum=1) for k in ("width", "height")
        )
        if width * height > MAX_IMAGE_PIXELS:
            raise DatasetError(
                f"{path}: width x height = {width}x{height} exceeds {MAX_IMAGE_PIXELS} pixels"
            )
        _check_intrinsics(K, width, height, path, {k: k for k in ("fx", "fy", "cx", "cy")})
        depth_scale = 1.0
        if "depth_scale" in data:
            depth_scale = _number(data["depth_scale"], path, "depth_scale", positive=True)
            _check_depth_scale(depth_scale, path, "depth_scale")
        return CameraInfo(K, width, height, depth_scale)

    def _read_models(self) -> dict[int, ObjectModel]:
        models, self._model_info_ids = _read_models(self.models_dir, self.preset)
        return models

    def _read_scene(self, scene_dir: Path, scene_id: int, keep_empty: bool) -> list[FrameInfo]:
        gt_path = scene_dir / "scene_gt.json"
        camera_path = scene_dir / "scene_camera.json"
        info_path = scene_dir / "scene_gt_info.json"
        scene_gt = _read_json(gt_path)
        scene_camera = _read_json(camera_path)
        scene_info = _read_json(info_path) if info_path.is_file() else None
        for path, data in (
            (gt_path, scene_gt),
            (camera_path, scene_camera),
            (info_path, scene_info),
        ):
            if data is not None and not isinstance(data, Mapping):
                raise DatasetError(f"{path} must hold an object keyed by image id")
        rgb_files = self._list_images(scene_dir / "rgb")
        if not rgb_files:
            rgb_files = self._list_images(scene_dir / "gray")
        depth_files = self._list_images(scene_dir / "depth")
        if rgb_files:  # one header per scene: a camera.json of another size fails at once
            first = rgb_files[min(rgb_files)]
            size = _header_size(first)
            if size is not None and size != self._image_size():
                raise DatasetError(
                    f"{self._camera_path}: width x height = {self.camera.width}x"
                    f"{self.camera.height} but the image {first} is {size[0]}x{size[1]}"
                )
        frames = []
        for key in sorted(scene_gt, key=lambda k: _im_key(k, gt_path)):
            im_id = _im_key(key, gt_path)
            if key not in scene_camera:
                raise DatasetError(f"{camera_path} has no entry for image {im_id}")
            cam = scene_camera[key]
            if not isinstance(cam, Mapping):
                raise DatasetError(
                    f"{camera_path}: image {im_id} must map to an object with cam_K and "
                    f"depth_scale; got {cam!r:.80}"
                )
            if "cam_K" in cam:
                K = _intrinsics(cam["cam_K"], camera_path, f"image {im_id} cam_K")
                labels = {
                    "fx": f"image {im_id} cam_K fx",
                    "fy": f"image {im_id} cam_K fy",
                    "cx": f"image {im_id} cam_K cx",
                    "cy": f"image {im_id} cam_K cy",
                }
                _check_intrinsics(K, self.camera.width, self.camera.height, camera_path, labels)
            else:
                K = self.camera.K.copy()
            depth_scale = self.camera.depth_scale
            if "depth_scale" in cam:
                depth_scale = _number(
                    cam["depth_scale"], camera_path, f"image {im_id} depth_scale", positive=True
                )
                _check_depth_scale(depth_scale, camera_path, f"image {im_id} depth_scale")
            rgb_path = rgb_files.get(im_id)
            if rgb_path is None:
                raise DatasetError(
                    f"{scene_dir / 'rgb'} has no image {im_id:06d}.png or {im_id:06d}.jpg"
                )
            annotations = scene_gt[key]
            if not isinstance(annotations, list):
                raise DatasetError(f"{gt_path}: image {im_id} must map to a list of instances")
            infos_raw = None
            if scene_info is not None and key in scene_info:
                infos_raw = scene_info[key]
                if not isinstance(infos_raw, list) or len(infos_raw) != len(annotations):
                    raise DatasetError(
                        f"{info_path}: image {im_id} must list {len(annotations)} entries "
                        f"(one per scene_gt.json instance); got "
                        f"{len(infos_raw) if isinstance(infos_raw, list) else infos_raw!r}"
                    )
            instances, infos = [], []
            for gt_index, annotation in enumerate(annotations):
                where = f"image {im_id} instance {gt_index}"
                obj_id = _int(
                    _get(annotation, "obj_id", gt_path, where), gt_path, f"{where} obj_id"
                )
                if obj_id not in self.models:
                    if obj_id in self._model_info_ids:
                        continue  # an object the preset leaves out (Linemod's bowl, cup)
                    raise DatasetError(
                        f"{gt_path}: {where} has obj_id {obj_id}, which has no model in "
                        f"{self.models_dir / 'models_info.json'}"
                    )
                R = _rotation(
                    _floats(
                        _get(annotation, "cam_R_m2c", gt_path, where),
                        9,
                        gt_path,
                        f"{where} cam_R_m2c",
                    ),
                    gt_path,
                    f"{where} cam_R_m2c",
                )
                t = _floats(
                    _get(annotation, "cam_t_m2c", gt_path, where), 3, gt_path, f"{where} cam_t_m2c"
                )
                if not t[2] > 0:
                    raise DatasetError(
                        f"{gt_path}: {where} cam_t_m2c has z = {t[2]} mm; an annotated object "
                        "lies in front of the camera (z > 0)"
                    )
                self._check_translation(t, K, obj_id, gt_path, where)
                instances.append(GTInstance(obj_id, R, t / MM_PER_M, gt_index))
                if infos_raw is not None:
                    infos.append(self._parse_info(infos_raw[gt_index], info_path, where))
            self._check_duplicates(instances, gt_path, im_id)
            if infos_raw is not None:
                for info, instance in zip(infos, instances, strict=True):
                    self._check_info(info, info_path, f"image {im_id} instance {instance.gt_index}")
            if not instances and not keep_empty:
                continue
            frames.append(
                FrameInfo(
                    scene_id=scene_id,
                    im_id=im_id,
                    K=K,
                    depth_scale=depth_scale,
                    rgb_path=rgb_path,
                    depth_path=depth_files.get(im_id),
                    instances=tuple(instances),
                    gt_info=tuple(infos) if infos_raw is not None else None,
                    scene_dir=scene_dir,
                )
            )
        return frames

    def _check_translation(
        self, t: np.ndarray, K: np.ndarray, obj_id: int, path: Path, where: str
    ) -> None:
        """Refuse a ``cam_t_m2c`` (mm) no camera sees: z outside :data:`DEPTH_RANGE_MM`
        (a translation in metres), or a centre projecting farther than one image size
        outside the image."""
        low, high = DEPTH_RANGE_MM
        if not low <= t[2] <= high:
            raise DatasetError(
                f"{path}: {where} cam_t_m2c has z = {t[2]!r} mm; expected {low}–{high} mm "
                "(cam_t_m2c is in millimetres: a translation in metres is a unit error)"
            )
        width, height = self.camera.width, self.camera.height
        u = K[0, 0] * t[0] / t[2] + K[0, 2]
        v = K[1, 1] * t[1] / t[2] + K[1, 2]
        if not (-width <= u <= 2 * width and -height <= v <= 2 * height):
            raise DatasetError(
                f"{path}: {where} (obj_id {obj_id}) cam_t_m2c {t.tolist()} mm projects to pixel "
                f"({u:.6g}, {v:.6g}), more than one image size outside the {width}x{height} "
                "image: an annotated object is in view"
            )

    def _check_duplicates(self, instances: list[GTInstance], path: Path, im_id: int) -> None:
        """Refuse two instances of one object at one place (:data:`_SAME_PLACE`)."""
        for index, first in enumerate(instances):
            for second in instances[index + 1 :]:
                if first.obj_id != second.obj_id:
                    continue
                diameter = self.models[first.obj_id].diameter
                gap = float(np.linalg.norm(first.t - second.t))
                if gap < _SAME_PLACE * diameter:
                    raise DatasetError(
                        f"{path}: image {im_id} instances {first.gt_index} and "
                        f"{second.gt_index} are both obj_id {first.obj_id} with cam_t_m2c "
                        f"{gap * MM_PER_M:.3g} mm apart (under {_SAME_PLACE:.0%} of its diameter "
                        f"{diameter * MM_PER_M:.4g} mm): one instance listed twice"
                    )

    def _check_info(self, info: GTInfo, path: Path, where: str) -> None:
        """``bbox_visib`` inside the image; ``visib_fract`` = px_count_visib / px_count_all."""
        x, y, w, h = info.bbox_visib
        width, height = self.camera.width, self.camera.height
        if info.bbox_visib != (-1, -1, -1, -1) and not (
            0 <= x and 0 <= y and x + w <= width and y + h <= height
        ):
            raise DatasetError(
                f"{path}: {where} bbox_visib {list(info.bbox_visib)} does not lie inside the "
                f"{width}x{height} image (camera.json)"
            )
        if info.px_count_all > 0:
            expected = info.px_count_visib / info.px_count_all
            if abs(info.visib_fract - expected) > 1e-3:
                raise DatasetError(
                    f"{path}: {where} visib_fract {info.visib_fract!r} differs from "
                    f"px_count_visib / px_count_all = {info.px_count_visib} / "
                    f"{info.px_count_all} = {expected:.6g}"
                )

    @staticmethod
    def _list_images(folder: Path) -> dict[int, Path]:
        """``{im_id: file}``; two files of one image (``000000.png`` and ``000000.jpg``)
        are refused: which one is meant cannot be told."""
        if not folder.is_dir():
            return {}
        images: dict[int, Path] = {}
        for path in sorted(folder.iterdir()):
            stem, suffix = path.stem, path.suffix.lower()
            if suffix in (".png", ".jpg", ".jpeg", ".tif", ".tiff") and stem.isdigit():
                other = images.setdefault(int(stem), path)
                if other != path:
                    raise DatasetError(
                        f"{folder} holds two files of image {int(stem)}: {other.name} and "
                        f"{path.name}; keep one"
                    )
        return images

    @staticmethod
    def _parse_info(entry: Any, path: Path, where: str) -> GTInfo:
        def box(key: str) -> tuple[int, int, int, int]:
            label = f"{where} {key}"
            values = _floats(_get(entry, key, path, where), 4, path, label)
            out = tuple(_int(v, path, label) for v in values)
            if out != (-1, -1, -1, -1) and (out[2] < 0 or out[3] < 0):
                raise DatasetError(
                    f"{path}: {label} must be [x, y, w, h] with w, h >= 0 (or [-1, -1, -1, -1] "
                    f"when nothing is visible); got {list(out)}"
                )
            return out  # type: ignore[return-value]

        def count(key: str) -> int:
            return _int(_get(entry, key, path, where), path, f"{where} {key}", minimum=0)

        counts = {key: count(key) for key in ("px_count_all", "px_count_valid", "px_count_visib")}
        for part in ("px_count_valid", "px_count_visib"):
            if counts[part] > counts["px_count_all"]:
                raise DatasetError(
                    f"{path}: {where} {part} ({counts[part]}) exceeds px_count_all "
                    f"({counts['px_count_all']}): both count pixels of the full silhouette"
                )
        fraction = _number(_get(entry, "visib_fract", path, where), path, f"{where} visib_fract")
        if not 0.0 <= fraction <= 1.0:
            raise DatasetError(f"{path}: {where} visib_fract must lie in [0, 1]; got {fraction}")
        return GTInfo(
            bbox_obj=box("bbox_obj"),
            bbox_visib=box("bbox_visib"),
            px_count_all=counts["px_count_all"],
            px_count_valid=counts["px_count_valid"],
            px_count_visib=counts["px_count_visib"],
            visib_fract=fraction,
        )

    # -- queries ------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        preset = self.preset.name if self.preset else None
        return (
            f"BopDataset(root={str(self.root)!r}, split={self.split!r}, preset={preset!r}, "
            f"frames={len(self.frames)}, objects={len(self.obj_ids)})"
        )

    def obj_index(self, obj_id: int) -> int:
        """0-based class index of ``obj_id`` in :attr:`obj_ids`."""
        if obj_id not in self._obj_index:
            raise InputError(f"obj_id {obj_id} is not one of this dataset's objects {self.obj_ids}")
        return self._obj_index[obj_id]

    @property
    def object_names(self) -> tuple[str, ...]:
        """Object names in class-index order."""
        return tuple(self.models[o].name for o in self.obj_ids)

    @cached_property
    def targets(self) -> tuple[TestTarget, ...] | None:
        """``test_targets_bop19.json`` entries of this dataset's scenes and objects, or None
        when the file is absent."""
        if not self._targets_path.is_file():
            return None
        data = _read_json(self._targets_path)
        if not isinstance(data, list):
            raise DatasetError(f"{self._targets_path} must hold a list of targets")
        scenes = set(self.scene_ids)
        targets = []
        for index, entry in enumerate(data):
            where = f"target {index}"
            values = [
                _int(_get(entry, key, self._targets_path, where), self._targets_path, where)
                for key in ("scene_id", "im_id", "obj_id", "inst_count")
            ]
            target = TestTarget(*values)
            if target.scene_id in scenes and target.obj_id in self.models:
                targets.append(target)
        return tuple(targets)

    # -- images -------------------------------------------------------------------------------

    def _image_size(self) -> tuple[int, int]:
        return (self.camera.width, self.camera.height)

    def load_rgb(self, frame: FrameInfo) -> np.ndarray:
        """The colour image, (H, W, 3) uint8 RGB (a grey image is expanded to 3 channels).

        Raises:
            DatasetError: the file is missing, does not decode, or its size is not
                camera.json's ``width`` x ``height`` (checked from the header, before
                decoding).
        """
        image = _read_image(frame.rgb_path, cv2.IMREAD_COLOR, self._image_size())
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def load_depth(self, frame: FrameInfo) -> np.ndarray:
        """The depth image in METRES, (H, W) float32, 0 where the sensor measured nothing.

        The last depth read is kept (until its file changes), so that :meth:`load_mask`
        checks a visible mask against it without decoding the file again.

        Raises:
            DatasetError: the image has no depth file (real LM-O subsets ship none: render
                them with ``prgcn render-depth``), the PNG is not single-channel uint16, or
                its size is not camera.json's.
        """
        if frame.depth_path is None:
            raise DatasetError(
                f"image {frame.im_id} of scene {frame.scene_id} has no depth file in "
                f"{frame.scene_dir / 'depth'}; complete the dataset with `prgcn render-depth`"
            )
        try:
            stat = frame.depth_path.stat()
        except OSError:
            stat = None
        key = (frame.depth_path, frame.depth_scale, stat and (stat.st_mtime_ns, stat.st_size))
        cached = self.__dict__.get("_last_depth")
        if cached is not None and stat is not None and cached[0] == key:
            return cached[1].copy()
        raw = _read_image(frame.depth_path, cv2.IMREAD_UNCHANGED, self._image_size())
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise DatasetError(
                f"{frame.depth_path} must be a single-channel uint16 PNG; got {raw.dtype} "
                f"with shape {tuple(raw.shape)}"
            )
        scale = np.float32(frame.depth_scale / MM_PER_M)
        depth = raw.astype(np.float32) * scale
        self.__dict__["_last_depth"] = (key, depth)
        return depth.copy()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_last_depth", None)  # DataLoader workers start without it
        return state

    def mask_path(self, frame: FrameInfo, instance: GTInstance, *, visible: bool = True) -> Path:
        """Path of the (visible or full) mask of ``instance`` in ``frame``."""
        folder = "mask_visib" if visible else "mask"
        return frame.scene_dir / folder / f"{frame.im_id:06d}_{instance.gt_index:06d}.png"

    def load_mask(
        self, frame: FrameInfo, instance: GTInstance, *, visible: bool = True
    ) -> np.ndarray:
        """One instance's mask, (H, W) bool: ``mask_visib/`` when ``visible`` else ``mask/``.

        A mask file holds 0 (background) and the largest value of its dtype (255 for 8 bit)
        only; the first channel of a multi-channel file is read. A visible mask is checked
        against the frame: its object pixels against ``scene_gt_info.json``
        ``px_count_visib`` and ``px_count_all`` (:data:`MASK_COUNT_TOLERANCE`; an inverted
        or an empty mask fails it), and the
        median depth inside it against the instance's ``cam_t_m2c`` z (within the object's
        diameter; a depth or a translation in the wrong unit fails it).

        Raises:
            DatasetError: the file is missing, does not decode, is not camera.json's size,
                is not binary (0/1 or anti-aliased), or fails a check above; the message
                names the file, the frame, the instance and the values that disagree.
        """
        path = self.mask_path(frame, instance, visible=visible)
        image = _read_image(path, cv2.IMREAD_UNCHANGED, self._image_size())
        if image.ndim == 3:
            image = image[..., 0]
        full = np.iinfo(image.dtype).max if image.dtype.kind in "ui" else 1.0
        mask = image == full
        stray = (image != 0) & ~mask
        if stray.any():
            values = np.unique(image[stray])
            hint = (
                "a 0/1 mask: store object pixels as 255"
                if values.size == 1 and values[0] == 1 and not mask.any()
                else "an anti-aliased or grey mask: threshold it"
            )
            raise DatasetError(
                f"{path} (image {frame.im_id}, instance {instance.gt_index}) must be binary, "
                f"0 and {full}; {int(stray.sum())} pixels hold other values "
                f"({values[:5].tolist()}{'…' if values.size > 5 else ''}): {hint}"
            )
        if visible:
            self._check_visible_mask(frame, instance, mask, path)
        return mask

    def _check_visible_mask(
        self, frame: FrameInfo, instance: GTInstance, mask: np.ndarray, path: Path
    ) -> None:
        where = f"image {frame.im_id} instance {instance.gt_index} (obj_id {instance.obj_id})"
        count = int(np.count_nonzero(mask))
        if frame.gt_info is not None:
            position = next(
                i for i, other in enumerate(frame.instances) if other.gt_index == instance.gt_index
            )
            info = frame.gt_info[position]
            fraction, pixels = MASK_COUNT_TOLERANCE
            low = 0.0 if self._rendered_masks else info.px_count_visib * (1 - fraction) - pixels
            high = max(info.px_count_visib, info.px_count_all) * (1 + fraction) + pixels
            if not low <= count <= high:
                raise DatasetError(
                    f"{path} has {count} object pixels but "
                    f"{frame.scene_dir / 'scene_gt_info.json'} gives {where} "
                    f"px_count_visib = {info.px_count_visib}, px_count_all = "
                    f"{info.px_count_all} (a visible mask has px_count_visib to px_count_all "
                    f"pixels, tolerance {fraction:.0%} + {pixels} px): an inverted mask, or "
                    "another instance's"
                )
        if frame.depth_path is None or count == 0:
            return
        depth = self.load_depth(frame)
        inside = depth[mask]
        inside = inside[inside > 0]
        if inside.size == 0:
            return
        median = float(np.median(inside))
        t_z = float(instance.t[2])
        diameter = self.models[instance.obj_id].diameter
        if abs(median - t_z) > diameter:
            raise DatasetError(
                f"{frame.depth_path}: the median depth inside {path.name} is "
                f"{median * MM_PER_M:.5g} mm but {where} has cam_t_m2c "
                f"z = {t_z * MM_PER_M:.5g} mm; they must agree within "
                f"the object's diameter {diameter * MM_PER_M:.4g} mm (depth_scale "
                f"{frame.depth_scale} mm per unit): a depth or a translation in another unit?"
            )

    def load_masks(self, frame: FrameInfo, *, visible: bool = True) -> list[np.ndarray]:
        """The masks of every entry of ``frame.instances``, in that order, (H, W) bool each."""
        return [self.load_mask(frame, inst, visible=visible) for inst in frame.instances]


# ---------------------------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------------------------


def _as_matrix(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}; got {tuple(array.shape)}")
    if not np.isfinite(array).all():
        raise InputError(f"{name} contains non-finite values (NaN or inf)")
    return array


def _check_id(value: Any, name: str, *, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}; got {value!r}")
    return int(value)


def _round_floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]


def depth_to_uint16(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth in METRES → BOP uint16 PNG values.

    ``floor(depth_mm / depth_scale + 0.5)`` (round half up, in float64), clipped to
    ``[0, 65535]`` before the cast; non-finite and negative depths become 0 (missing).
    Reading back multiplies by ``depth_scale`` mm, so a depth inside the range comes back
    within ``depth_scale / 2`` mm.
    """
    depth = np.asarray(depth)
    if not np.issubdtype(depth.dtype, np.floating):
        depth = depth.astype(np.float64)
    values = np.multiply(depth, MM_PER_M / depth_scale, dtype=np.float64)
    values += 0.5
    np.floor(values, out=values)
    finite = np.isfinite(depth)
    if not finite.all():
        values[~finite] = 0.0
    np.clip(values, 0, UINT16_MAX, out=values)
    return values.astype(np.uint16)


class BopWriter:
    """Write a dataset in the BOP layout (the generator and ``prgcn render-depth`` use it).

    Args:
        root: the output folder. Created when missing. A folder that already holds files is
            accepted only when an earlier BopWriter created it (it carries the marker file
            ``.prgcn_bop_writer.json``): that is how a generator resumes. Any other
            non-empty folder is refused, so an input dataset is never overwritten.
        rgb_format: ``"png"`` (lossless, default) or ``"jpg"``.
        sync: when files become durable (``fsync``). ``"scene"`` (default): the images of a
            scene are written atomically without an ``fsync`` each, and :meth:`finish_scene`
            syncs them all (concurrently, :func:`prgcn_modules.io.sync_files`) before it
            writes the scene's JSON files, each with an ``fsync``. ``"file"``: every file
            is synced as it is written (2 ``fsync`` calls per file: 3–7 ms each on a disk).

    Every file is written atomically (:func:`prgcn_modules.io.atomic_write_bytes`): a reader
    never sees a partial file. Frames are written image by image; a scene's JSON files are
    written by :meth:`finish_scene`, ``scene_gt.json`` last, and a scene whose
    ``scene_camera.json`` and ``scene_gt.json`` exist is finished (:meth:`scene_finished`):
    a finished scene is never written again, so a resumed generator skips it.

    Durability: with either ``sync``, everything a finished scene holds is on disk before
    the files that mark it finished are, so after a crash or power cut a finished scene is
    whole and an unfinished one is regenerated. With ``"scene"``, an image of an unfinished
    scene may be lost or empty after a power cut (never a part of a file while the system
    runs); the dataset-level files (``camera.json``, models, targets) are always synced as
    they are written. Inputs are in METRES; the files get BOP's millimetres.

    Example::

        writer = BopWriter(out)
        writer.write_camera(K, 640, 480)
        writer.write_models({1: mesh_in_metres})
        writer.write_frame("test", 1, 0, rgb=rgb, depth=depth, K=K, depth_scale=1.0,
                           instances=[(1, R, t)], masks=[full], masks_visib=[visible])
        writer.finish_scene("test", 1)
    """

    def __init__(
        self, root: str | os.PathLike[str], *, rgb_format: str = "png", sync: str = "scene"
    ) -> None:
        self.root = Path(root)
        if rgb_format not in ("png", "jpg"):
            raise InputError(f"rgb_format must be one of ['png', 'jpg']; got {rgb_format!r}")
        if sync not in _SYNC_MODES:
            raise InputError(f"sync must be one of {list(_SYNC_MODES)}; got {sync!r}")
        self.rgb_format = rgb_format
        self.sync = sync
        marker = self.root / _WRITER_MARKER
        if self.root.exists():
            if not self.root.is_dir():
                raise DatasetError(f"cannot write a dataset to {self.root}: it is a file")
            if any(p.name != LOCK_FILE for p in self.root.iterdir()) and not marker.is_file():
                raise DatasetError(
                    f"{self.root} already holds files that BopWriter did not write; refusing "
                    "to write into an existing dataset (choose an empty or new folder)"
                )
        self.root.mkdir(parents=True, exist_ok=True)
        if not marker.is_file():
            atomic_write_text(marker, _dump_json({"writer": "prgcn_modules.data.bop", "v": 1}))
        # (split, scene_id) -> {im_id: (camera entry, gt entries, gt_info entries | None)}
        self._scenes: dict[tuple[str, int], dict[int, tuple[dict, list, list | None]]] = {}
        # (split, scene_id) -> files written without an fsync, synced by finish_scene
        self._unsynced: dict[tuple[str, int], list[Path]] = {}

    # -- dataset-level files --------------------------------------------------------------------

    def _write_checked(self, path: Path, data: bytes) -> None:
        """Write ``data``; an existing different file of a finished dataset part is an error."""
        if path.is_file() and path.read_bytes() == data:
            return
        if path.is_file() and self._any_scene_finished():
            raise DatasetError(
                f"{path} already exists with different content and scenes are already "
                "finished; a resumed run must write the same camera and models"
            )
        atomic_write_bytes(path, data)

    def _any_scene_finished(self) -> bool:
        for split_dir in self.root.iterdir():
            if split_dir.is_dir():
                for scene_dir in split_dir.iterdir():
                    if (scene_dir / "scene_gt.json").is_file():
                        return True
        return False

    def write_camera(self, K: Any, width: int, height: int, *, depth_scale: float = 1.0) -> Path:
        """Write ``camera.json``: K (3, 3) pixels, image size, BOP depth_scale (mm per unit)."""
        K = _as_matrix(K, (3, 3), "K")
        width = _check_id(width, "width", minimum=1)
        height = _check_id(height, "height", minimum=1)
        if not (depth_scale > 0 and math.isfinite(depth_scale)):
            raise InputError(f"depth_scale must be a positive number; got {depth_scale!r}")
        data = {
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "depth_scale": float(depth_scale),
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "height": height,
            "width": width,
        }
        path = self.root / "camera.json"
        self._write_checked(path, _dump_json(data).encode())
        return path

    def write_models(
        self,
        models: Mapping[int, trimesh.Trimesh],
        symmetries: Mapping[int, Mapping[str, Any]] | None = None,
        *,
        models_dir: str = "models",
    ) -> Path:
        """Write ``models/obj_{id:06d}.ply`` (mm) and ``models/models_info.json``.

        Args:
            models: ``{obj_id: trimesh.Trimesh in METRES}``; all objects in one call.
            symmetries: optional ``{obj_id: {"symmetries_discrete": [(4, 4) METRES],
                "symmetries_continuous": [{"axis": (3,), "offset": (3,) METRES}]}}``.
            models_dir: folder name under the root.

        The info holds ``diameter`` (exact largest vertex distance, :func:`compute_diameter`),
        ``min_x/y/z`` and ``size_x/y/z`` of the vertices, and the symmetries, all in mm.
        Returns the models folder.
        """
        if not models:
            raise InputError("models must hold at least one {obj_id: mesh} entry")
        symmetries = dict(symmetries or {})
        unknown = sorted(set(symmetries) - set(models))
        if unknown:
            raise InputError(f"symmetries names object(s) {unknown} that are not in models")
        folder = self.root / models_dir
        folder.mkdir(parents=True, exist_ok=True)
        info: dict[str, Any] = {}
        for obj_id in sorted(models):
            obj_id_int = _check_id(obj_id, "obj_id", minimum=1)
            mesh = models[obj_id]
            if not isinstance(mesh, trimesh.Trimesh):
                raise DTypeError(
                    f"models[{obj_id}] must be a trimesh.Trimesh; got {type(mesh).__name__}"
                )
            vertices_mm = np.asarray(mesh.vertices, dtype=np.float64) * MM_PER_M
            lo, hi = vertices_mm.min(axis=0), vertices_mm.max(axis=0)
            entry: dict[str, Any] = {"diameter": compute_diameter(vertices_mm)}
            for axis, low, size in zip("xyz", lo, hi - lo, strict=True):
                entry[f"min_{axis}"] = float(low)
                entry[f"size_{axis}"] = float(size)
            entry.update(self._symmetries_mm(obj_id_int, symmetries.get(obj_id)))
            info[str(obj_id_int)] = entry
            self._write_checked(folder / f"obj_{obj_id_int:06d}.ply", encode_ply_mm(mesh))
        self._write_checked(folder / "models_info.json", _dump_json(info).encode())
        return folder

    @staticmethod
    def _symmetries_mm(obj_id: int, spec: Mapping[str, Any] | None) -> dict[str, Any]:
        if not spec:
            return {}
        allowed = {"symmetries_discrete", "symmetries_continuous"}
        extra = sorted(set(spec) - allowed)
        if extra:
            raise InputError(
                f"symmetries[{obj_id}] has unknown key(s) {extra}; expected {sorted(allowed)}"
            )
        out: dict[str, Any] = {}
        discrete = []
        for index, matrix in enumerate(spec.get("symmetries_discrete", [])):
            transform = _as_matrix(matrix, (4, 4), f"symmetries[{obj_id}] discrete[{index}]")
            transform = transform.copy()
            transform[:3, 3] *= MM_PER_M
            discrete.append(_round_floats(transform))
        continuous = []
        for index, sym in enumerate(spec.get("symmetries_continuous", [])):
            label = f"symmetries[{obj_id}] continuous[{index}]"
            axis = _as_matrix(sym.get("axis"), (3,), label + " axis")
            offset = _as_matrix(sym.get("offset", (0.0, 0.0, 0.0)), (3,), label + " offset")
            continuous.append(
                {"axis": _round_floats(axis), "offset": _round_floats(offset * MM_PER_M)}
            )
        if discrete:
            out["symmetries_discrete"] = discrete
        if continuous:
            out["symmetries_continuous"] = continuous
        return out

    # -- scenes -------------------------------------------------------------------------------

    def scene_dir(self, split: str, scene_id: int) -> Path:
        """``ROOT/<split>/<scene_id:06d>``."""
        if not isinstance(split, str) or not _SPLIT_NAME.match(split):
            raise InputError(f"split must be a plain folder name like 'test'; got {split!r}")
        return self.root / split / f"{_check_id(scene_id, 'scene_id'):06d}"

    def scene_finished(self, split: str, scene_id: int) -> bool:
        """Whether ``finish_scene`` completed for this scene (here or in an earlier run)."""
        folder = self.scene_dir(split, scene_id)
        return (folder / "scene_gt.json").is_file() and (folder / "scene_camera.json").is_file()

    def write_frame(
        self,
        split: str,
        scene_id: int,
        im_id: int,
        *,
        rgb: np.ndarray,
        depth: np.ndarray | None,
        K: Any,
        depth_scale: float = 1.0,
        instances: Sequence[tuple[int, Any, Any]],
        masks: Sequence[np.ndarray] | None = None,
        masks_visib: Sequence[np.ndarray] | None = None,
        gt_info: Sequence[Mapping[str, Any]] | None = None,
    ) -> list[dict[str, Any]] | None:
        """Write one image: ``rgb/``, ``depth/``, ``mask/``, ``mask_visib/`` files now, its
        JSON entries when the scene is finished.

        Args:
            split, scene_id, im_id: where it goes (``ROOT/<split>/<scene_id:06d>``).
            rgb: (H, W, 3) uint8 RGB.
            depth: (H, W) float depth in METRES (0 = missing), or None for no depth file.
                Stored as ``round(depth_mm / depth_scale)`` clipped to ``[0, 65535]`` uint16;
                NaN/inf/negative become 0.
            K: (3, 3) intrinsics of this image, pixels.
            depth_scale: BOP depth scale (stored value × depth_scale = mm).
            instances: ``[(obj_id, R (3, 3), t (3,) METRES), ...]``, ``p_cam = R p_obj + t``.
            masks: per instance the (H, W) bool full silhouette, or None.
            masks_visib: per instance the (H, W) bool visible part, or None.
            gt_info: per instance a :func:`compute_gt_info` dict, or None to compute it from
                ``masks`` and ``masks_visib`` (both needed then; no gt_info without them).

        Returns:
            the gt_info entries stored for the image (None when there are none).

        Raises:
            DatasetError: the scene is already finished.
            ShapeError / DTypeError / InputError: an argument has the wrong shape, type or
                value (the message names it).
        """
        folder = self.scene_dir(split, scene_id)
        im_id = _check_id(im_id, "im_id")
        if self.scene_finished(split, scene_id):
            raise DatasetError(f"scene {folder} is already finished; it is never rewritten")
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ShapeError(f"rgb must have shape (H, W, 3); got {tuple(rgb.shape)}")
        if rgb.dtype != np.uint8:
            raise DTypeError(f"rgb must be uint8; got {rgb.dtype}")
        height, width = rgb.shape[:2]
        K = _as_matrix(K, (3, 3), "K")
        if not (depth_scale > 0 and math.isfinite(depth_scale)):
            raise InputError(f"depth_scale must be a positive number; got {depth_scale!r}")
        if depth is not None:
            depth = np.asarray(depth)
            if depth.shape != (height, width):
                raise ShapeError(
                    f"depth must have shape (H, W) = ({height}, {width}) like rgb; "
                    f"got {tuple(depth.shape)}"
                )
            if not np.issubdtype(depth.dtype, np.floating):
                raise DTypeError(f"depth must be a float array in metres; got {depth.dtype}")
        gt_entries = []
        for index, instance in enumerate(instances):
            if len(instance) != 3:
                raise InputError(f"instances[{index}] must be (obj_id, R, t); got {instance!r}")
            obj_id, R, t = instance
            obj_id = _check_id(obj_id, f"instances[{index}] obj_id", minimum=1)
            R = _as_matrix(R, (3, 3), f"instances[{index}] R")
            t = _as_matrix(t, (3,), f"instances[{index}] t")
            gt_entries.append(
                {
                    "cam_R_m2c": _round_floats(R),
                    "cam_t_m2c": _round_floats(t * MM_PER_M),
                    "obj_id": obj_id,
                }
            )
        count = len(gt_entries)
        masks = self._check_masks(masks, "masks", count, (height, width))
        masks_visib = self._check_masks(masks_visib, "masks_visib", count, (height, width))
        if gt_info is not None:
            if len(gt_info) != count:
                raise InputError(f"gt_info must have {count} entries (one per instance)")
            info_entries: list[dict[str, Any]] | None = [dict(entry) for entry in gt_info]
        elif masks is not None and masks_visib is not None:
            info_entries = [
                compute_gt_info(full, visib, depth)
                for full, visib in zip(masks, masks_visib, strict=True)
            ]
        else:
            info_entries = None
        scene = self._scenes.setdefault((split, int(scene_id)), {})
        if im_id in scene:
            raise InputError(f"image {im_id} of scene {folder} was already written")

        per_file = self.sync == "file"
        unsynced = self._unsynced.setdefault((split, int(scene_id)), [])

        def write(path: Path, data: bytes) -> None:
            atomic_write_bytes(path, data, fsync=per_file)
            if not per_file:
                unsynced.append(path)

        rgb_path = folder / "rgb" / f"{im_id:06d}.{self.rgb_format}"
        rgb_path.parent.mkdir(parents=True, exist_ok=True)
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        if self.rgb_format == "png":
            write(rgb_path, encode_png(bgr, rgb_path, "rgb"))
        else:
            ok, buffer = cv2.imencode(".jpg", bgr)
            if not ok:  # pragma: no cover
                raise DatasetError(f"could not encode {rgb_path}")
            write(rgb_path, buffer.tobytes())
        if depth is not None:
            depth_path = folder / "depth" / f"{im_id:06d}.png"
            depth_path.parent.mkdir(exist_ok=True)
            write(depth_path, encode_png(depth_to_uint16(depth, depth_scale), depth_path))
        for kind, mask_list in (("mask", masks), ("mask_visib", masks_visib)):
            if mask_list is None:
                continue
            (folder / kind).mkdir(exist_ok=True)
            for gt_index, mask in enumerate(mask_list):
                path = folder / kind / f"{im_id:06d}_{gt_index:06d}.png"
                write(path, encode_mask_png(mask, path))
        camera_entry = {"cam_K": _round_floats(K), "depth_scale": float(depth_scale)}
        scene[im_id] = (camera_entry, gt_entries, info_entries)
        return info_entries

    @staticmethod
    def _check_masks(
        masks: Sequence[np.ndarray] | None, name: str, count: int, shape: tuple[int, int]
    ) -> list[np.ndarray] | None:
        if masks is None:
            return None
        masks = [np.asarray(m) for m in masks]
        if len(masks) != count:
            raise InputError(f"{name} must hold {count} masks (one per instance); got {len(masks)}")
        for index, mask in enumerate(masks):
            if mask.shape != shape:
                raise ShapeError(
                    f"{name}[{index}] must have shape (H, W) = {shape}; got {tuple(mask.shape)}"
                )
            if mask.dtype != np.bool_:
                raise DTypeError(f"{name}[{index}] must be bool; got {mask.dtype} (use mask > 0)")
        return masks

    def finish_scene(self, split: str, scene_id: int) -> Path:
        """Make the scene's images durable (``sync="scene"``: :func:`~prgcn_modules.io.
        sync_files` of every image and of the scene's folders), then write its
        ``scene_gt_info.json`` (when any image has gt_info), ``scene_camera.json`` and, last,
        ``scene_gt.json``, each synced. Returns the scene folder."""
        folder = self.scene_dir(split, scene_id)
        if self.scene_finished(split, scene_id):
            raise DatasetError(f"scene {folder} is already finished; it is never rewritten")
        scene = self._scenes.get((split, int(scene_id)))
        if not scene:
            raise InputError(f"scene {folder} has no frames written by this writer")
        unsynced = self._unsynced.pop((split, int(scene_id)), [])
        if unsynced:
            # the scene folder holds the image folders' entries, the split folder the scene's
            sync_files(unsynced, folders=(folder, folder.parent, self.root))
        im_ids = sorted(scene)
        infos = {str(i): scene[i][2] for i in im_ids if scene[i][2] is not None}
        if infos:
            atomic_write_text(folder / "scene_gt_info.json", _dump_json(infos))
        cameras = {str(i): scene[i][0] for i in im_ids}
        atomic_write_text(folder / "scene_camera.json", _dump_json(cameras))
        gts = {str(i): scene[i][1] for i in im_ids}
        atomic_write_text(folder / "scene_gt.json", _dump_json(gts))
        del self._scenes[(split, int(scene_id))]
        return folder

    def write_test_targets(
        self, split: str = "test", *, filename: str = "test_targets_bop19.json"
    ) -> Path:
        """Write the BOP19 targets of every finished scene of ``split`` (read back from the
        scenes' ``scene_gt.json``): one entry per (scene, image, object) with its count."""
        split_dir = self.root / split
        if not split_dir.is_dir():
            raise DatasetError(f"split folder {split_dir} does not exist")
        targets = []
        for scene_dir in sorted(p for p in split_dir.iterdir() if _SCENE_NAME.match(p.name)):
            gt_path = scene_dir / "scene_gt.json"
            if not gt_path.is_file():
                continue
            scene_gt = _read_json(gt_path)
            for key in sorted(scene_gt, key=int):
                counts: dict[int, int] = {}
                for entry in scene_gt[key]:
                    counts[int(entry["obj_id"])] = counts.get(int(entry["obj_id"]), 0) + 1
                for obj_id in sorted(counts):
                    targets.append(
                        {
                            "im_id": int(key),
                            "inst_count": counts[obj_id],
                            "obj_id": obj_id,
                            "scene_id": int(scene_dir.name),
                        }
                    )
        path = self.root / filename
        atomic_write_text(path, _dump_json(targets))
        return path
