"""Reading images: the BOP reader's (sizes checked against the camera before decoding) and
``prgcn infer``'s (an RGB, a depth and a mask file as given on the command line).

Every image the library reads is decoded here: :func:`read_image` for the files of a BOP
dataset (:class:`~prgcn_modules.data.bop.BopDataset`), :func:`read_rgb`, :func:`read_depth`
and :func:`read_mask` for single frames (:mod:`prgcn_modules.engine.infer`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import DatasetError, InputError

__all__ = ["MAX_IMAGE_PIXELS", "header_size", "read_image", "read_rgb", "read_depth", "read_mask"]

MAX_IMAGE_PIXELS = 1 << 26
"""Images larger than this (64 Mi pixels, 8192 × 8192) are refused before decoding."""


def header_size(path: Path) -> tuple[int, int] | None:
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


def read_image(
    path: Path, flags: int, size: tuple[int, int] | None = None, *, source: str = "camera.json"
) -> np.ndarray:
    """Decode ``path``; with ``size`` = (width, height) the image must have that size, which
    a PNG or JPEG header shows before anything is decoded. An image over
    :data:`MAX_IMAGE_PIXELS` is refused before decoding."""
    if not path.is_file():
        raise DatasetError(f"{path} does not exist")
    header = header_size(path)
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


def read_rgb(path: str | os.PathLike[str]) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB (grey is expanded, alpha dropped, 16 bit scaled).

    Raises:
        DatasetError: the file is missing or does not decode as an image (naming it).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"rgb image {path} cannot be read: it does not exist")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"rgb image {path} cannot be decoded as an image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


_SCALE_HINT = (
    "state the scale: --depth-scale MM_PER_UNIT (1.0 for millimetres, 0.1 for YCB-Video's "
    "0.1 mm), or a --camera camera.json / scene_camera.json with depth_scale"
)


def read_depth(path: str | os.PathLike[str], *, depth_scale: float | None = None) -> np.ndarray:
    """A depth image as (H, W) float32 metres (0 = missing).

    ``value × depth_scale`` is millimetres (BOP), for a single-channel 16-bit image and for a
    ``.npy`` array (finite: mark a missing measurement with 0, never NaN) alike. With
    ``depth_scale=None`` (no scale stated): an image is read at the BOP default 1.0, a float
    ``.npy`` holds metres, and an integer ``.npy`` is refused (millimetres? 0.1 mm?).

    Raises:
        InputError: ``depth_scale`` is not None nor a finite number > 0.
        DatasetError: the file is missing, does not decode, is not single-channel 16-bit,
            is not a numeric 2-D ``.npy`` array, holds NaN, infinite or negative depths, or
            is an integer ``.npy`` with no stated scale (the message names the file and says
            how to state the scale).
    """
    if depth_scale is not None and (
        isinstance(depth_scale, bool)
        or not isinstance(depth_scale, int | float)
        or not (math.isfinite(depth_scale) and depth_scale > 0)
    ):
        raise InputError(
            f"depth_scale must be a finite number > 0 (mm per unit); got {depth_scale!r}"
        )
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"depth image {path} does not exist")
    if path.suffix.lower() == ".npy":
        try:
            array = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise DatasetError(f"depth array {path} cannot be read as .npy: {error}") from error
        if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
            raise DatasetError(
                f"depth array {path} must hold numbers (float metres); got dtype "
                f"{getattr(array, 'dtype', type(array).__name__)}"
            )
        if array.dtype.kind in "iu" and depth_scale is None:
            raise DatasetError(
                f"depth array {path} holds integers ({array.dtype}) and no depth scale is "
                f"stated, so its unit is ambiguous; {_SCALE_HINT}"
            )
        depth = array.astype(np.float32)
        if depth_scale is not None:
            depth = (array.astype(np.float64) * (depth_scale / 1000.0)).astype(np.float32)
        if depth.ndim != 2 or depth.size == 0:
            raise DatasetError(
                f"depth array {path} must be (H, W) with H, W > 0; got shape {tuple(depth.shape)}"
            )
        if not np.isfinite(depth).all():
            raise DatasetError(
                f"depth array {path} holds NaN or infinite values; mark missing depth with 0"
            )
        if (depth < 0).any():
            raise DatasetError(f"depth array {path} holds negative depths (metres must be >= 0)")
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DatasetError(f"depth image {path} cannot be decoded as an image")
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise DatasetError(
                f"depth image {path} must be a single-channel 16-bit PNG (value × depth_scale = "
                f"mm); got {raw.dtype} with shape {tuple(raw.shape)}"
            )
        scale = 1.0 if depth_scale is None else depth_scale
        depth = raw.astype(np.float32) * np.float32(scale / 1000.0)
    return depth


def read_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """A mask image as (H, W) bool (non-zero = object; the first channel of a colour image).

    Raises:
        DatasetError: the file is missing or does not decode as an image (naming it).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"mask {path} cannot be read: it does not exist")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetError(f"mask {path} cannot be decoded as an image")
    if image.ndim == 3:
        image = image[..., 0]
    return image > 0
