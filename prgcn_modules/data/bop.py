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

import os
from collections.abc import Iterable, Mapping
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import DatasetError, InputError
from ._bop_files import (
    DEPTH_RANGE_MM,
    MASK_COUNT_TOLERANCE,
    PNG_PARAMS,
    RENDERED_MARKER,
    SAME_PLACE,
    SCENE_NAME,
    UINT16_MAX,
    check_depth_scale,
    check_intrinsics,
    get_field,
    image_key,
    parse_floats,
    parse_int,
    parse_intrinsics,
    parse_number,
    parse_rotation,
    read_json,
)

# re-exported: their home is the file helpers' module
from ._bop_files import ROTATION_TOLERANCE as ROTATION_TOLERANCE
from ._bop_files import encode_mask_png as encode_mask_png
from ._bop_files import encode_png as encode_png
from ._bop_gt_info import compute_gt_info
from ._bop_models import load_models, read_models
from ._bop_presets import LM_OBJECT_NAMES, PRESETS, YCBV_OBJECT_NAMES, DatasetPreset, get_preset
from ._bop_records import CameraInfo, FrameInfo, GTInfo, GTInstance, ObjectModel, TestTarget
from ._bop_writer import BopWriter, depth_to_uint16
from .images import MAX_IMAGE_PIXELS, header_size, read_image
from .meshes_io import MM_PER_M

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
            int(p.name): p for p in split_dir.iterdir() if p.is_dir() and SCENE_NAME.match(p.name)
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
        data = read_json(path)
        if not isinstance(data, Mapping):
            raise DatasetError(f"{path} must hold an object with fx, fy, cx, cy, width, height")
        fx, fy = (
            parse_number(get_field(data, k, path, "the camera"), path, k, positive=True)
            for k in ("fx", "fy")
        )
        cx, cy = (
            parse_number(get_field(data, k, path, "the camera"), path, k) for k in ("cx", "cy")
        )
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)
        width, height = (
            parse_int(get_field(data, k, path, "the camera"), path, k, minimum=1)
            for k in ("width", "height")
        )
        if width * height > MAX_IMAGE_PIXELS:
            raise DatasetError(
                f"{path}: width x height = {width}x{height} exceeds {MAX_IMAGE_PIXELS} pixels"
            )
        check_intrinsics(K, width, height, path, {k: k for k in ("fx", "fy", "cx", "cy")})
        depth_scale = 1.0
        if "depth_scale" in data:
            depth_scale = parse_number(data["depth_scale"], path, "depth_scale", positive=True)
            check_depth_scale(depth_scale, path, "depth_scale")
        return CameraInfo(K, width, height, depth_scale)

    def _read_models(self) -> dict[int, ObjectModel]:
        models, self._model_info_ids = read_models(self.models_dir, self.preset)
        return models

    def _read_scene(self, scene_dir: Path, scene_id: int, keep_empty: bool) -> list[FrameInfo]:
        gt_path = scene_dir / "scene_gt.json"
        camera_path = scene_dir / "scene_camera.json"
        info_path = scene_dir / "scene_gt_info.json"
        scene_gt = read_json(gt_path)
        scene_camera = read_json(camera_path)
        scene_info = read_json(info_path) if info_path.is_file() else None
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
            size = header_size(first)
            if size is not None and size != self._image_size():
                raise DatasetError(
                    f"{self._camera_path}: width x height = {self.camera.width}x"
                    f"{self.camera.height} but the image {first} is {size[0]}x{size[1]}"
                )
        frames = []
        for key in sorted(scene_gt, key=lambda k: image_key(k, gt_path)):
            im_id = image_key(key, gt_path)
            if key not in scene_camera:
                raise DatasetError(f"{camera_path} has no entry for image {im_id}")
            cam = scene_camera[key]
            if not isinstance(cam, Mapping):
                raise DatasetError(
                    f"{camera_path}: image {im_id} must map to an object with cam_K and "
                    f"depth_scale; got {cam!r:.80}"
                )
            if "cam_K" in cam:
                K = parse_intrinsics(cam["cam_K"], camera_path, f"image {im_id} cam_K")
                labels = {
                    "fx": f"image {im_id} cam_K fx",
                    "fy": f"image {im_id} cam_K fy",
                    "cx": f"image {im_id} cam_K cx",
                    "cy": f"image {im_id} cam_K cy",
                }
                check_intrinsics(K, self.camera.width, self.camera.height, camera_path, labels)
            else:
                K = self.camera.K.copy()
            depth_scale = self.camera.depth_scale
            if "depth_scale" in cam:
                depth_scale = parse_number(
                    cam["depth_scale"], camera_path, f"image {im_id} depth_scale", positive=True
                )
                check_depth_scale(depth_scale, camera_path, f"image {im_id} depth_scale")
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
                obj_id = parse_int(
                    get_field(annotation, "obj_id", gt_path, where), gt_path, f"{where} obj_id"
                )
                if obj_id not in self.models:
                    if obj_id in self._model_info_ids:
                        continue  # an object the preset leaves out (Linemod's bowl, cup)
                    raise DatasetError(
                        f"{gt_path}: {where} has obj_id {obj_id}, which has no model in "
                        f"{self.models_dir / 'models_info.json'}"
                    )
                R = parse_rotation(
                    parse_floats(
                        get_field(annotation, "cam_R_m2c", gt_path, where),
                        9,
                        gt_path,
                        f"{where} cam_R_m2c",
                    ),
                    gt_path,
                    f"{where} cam_R_m2c",
                )
                t = parse_floats(
                    get_field(annotation, "cam_t_m2c", gt_path, where),
                    3,
                    gt_path,
                    f"{where} cam_t_m2c",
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
        """Refuse two instances of one object at one place (:data:`SAME_PLACE`)."""
        for index, first in enumerate(instances):
            for second in instances[index + 1 :]:
                if first.obj_id != second.obj_id:
                    continue
                diameter = self.models[first.obj_id].diameter
                gap = float(np.linalg.norm(first.t - second.t))
                if gap < SAME_PLACE * diameter:
                    raise DatasetError(
                        f"{path}: image {im_id} instances {first.gt_index} and "
                        f"{second.gt_index} are both obj_id {first.obj_id} with cam_t_m2c "
                        f"{gap * MM_PER_M:.3g} mm apart (under {SAME_PLACE:.0%} of its diameter "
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
            values = parse_floats(get_field(entry, key, path, where), 4, path, label)
            out = tuple(parse_int(v, path, label) for v in values)
            if out != (-1, -1, -1, -1) and (out[2] < 0 or out[3] < 0):
                raise DatasetError(
                    f"{path}: {label} must be [x, y, w, h] with w, h >= 0 (or [-1, -1, -1, -1] "
                    f"when nothing is visible); got {list(out)}"
                )
            return out  # type: ignore[return-value]

        def count(key: str) -> int:
            return parse_int(get_field(entry, key, path, where), path, f"{where} {key}", minimum=0)

        counts = {key: count(key) for key in ("px_count_all", "px_count_valid", "px_count_visib")}
        for part in ("px_count_valid", "px_count_visib"):
            if counts[part] > counts["px_count_all"]:
                raise DatasetError(
                    f"{path}: {where} {part} ({counts[part]}) exceeds px_count_all "
                    f"({counts['px_count_all']}): both count pixels of the full silhouette"
                )
        fraction = parse_number(
            get_field(entry, "visib_fract", path, where), path, f"{where} visib_fract"
        )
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
        data = read_json(self._targets_path)
        if not isinstance(data, list):
            raise DatasetError(f"{self._targets_path} must hold a list of targets")
        scenes = set(self.scene_ids)
        targets = []
        for index, entry in enumerate(data):
            where = f"target {index}"
            values = [
                parse_int(
                    get_field(entry, key, self._targets_path, where), self._targets_path, where
                )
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
        image = read_image(frame.rgb_path, cv2.IMREAD_COLOR, self._image_size())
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
        raw = read_image(frame.depth_path, cv2.IMREAD_UNCHANGED, self._image_size())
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
        image = read_image(path, cv2.IMREAD_UNCHANGED, self._image_size())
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
