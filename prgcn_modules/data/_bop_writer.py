"""The BOP writer (:class:`BopWriter`): frames, ground truth and models written atomically in
the BOP layout (:mod:`prgcn_modules.data.bop`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from ..errors import DatasetError, DTypeError, InputError, ShapeError
from ..io import LOCK_FILE, atomic_write_bytes, atomic_write_text, sync_files
from ._bop_files import (
    SCENE_NAME,
    SPLIT_NAME,
    SYNC_MODES,
    UINT16_MAX,
    WRITER_MARKER,
    dump_json,
    encode_mask_png,
    encode_png,
    read_json,
)
from ._bop_gt_info import compute_gt_info
from .meshes_io import MM_PER_M, compute_diameter, encode_ply_mm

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
        if sync not in SYNC_MODES:
            raise InputError(f"sync must be one of {list(SYNC_MODES)}; got {sync!r}")
        self.rgb_format = rgb_format
        self.sync = sync
        marker = self.root / WRITER_MARKER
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
            atomic_write_text(marker, dump_json({"writer": "prgcn_modules.data.bop", "v": 1}))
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
        self._write_checked(path, dump_json(data).encode())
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
        self._write_checked(folder / "models_info.json", dump_json(info).encode())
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
        if not isinstance(split, str) or not SPLIT_NAME.match(split):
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
            atomic_write_text(folder / "scene_gt_info.json", dump_json(infos))
        cameras = {str(i): scene[i][0] for i in im_ids}
        atomic_write_text(folder / "scene_camera.json", dump_json(cameras))
        gts = {str(i): scene[i][1] for i in im_ids}
        atomic_write_text(folder / "scene_gt.json", dump_json(gts))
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
        for scene_dir in sorted(p for p in split_dir.iterdir() if SCENE_NAME.match(p.name)):
            gt_path = scene_dir / "scene_gt.json"
            if not gt_path.is_file():
                continue
            scene_gt = read_json(gt_path)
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
        atomic_write_text(path, dump_json(targets))
