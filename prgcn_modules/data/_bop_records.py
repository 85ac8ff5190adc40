"""The records the BOP reader returns: cameras, ground-truth instances and their gt_info,
frames, test targets, object models (:mod:`prgcn_modules.data.bop`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np
import trimesh

from ..errors import DatasetError
from ._bop_files import MESH_BOX_TOLERANCE
from .meshes_io import MM_PER_M, load_mesh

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
        tolerance = MESH_BOX_TOLERANCE * self.diameter + 0.5 / MM_PER_M
        if deviation > tolerance:
            raise DatasetError(
                f"{where} does not fit models_info.json object {self.obj_id}: its bounding box "
                f"(min {np.round(low * MM_PER_M, 3).tolist()} mm, size "
                f"{np.round((high - low) * MM_PER_M, 3).tolist()} mm) differs from min_x, "
                f"min_y, min_z, size_x, size_y, size_z by {deviation * MM_PER_M:.3g} mm (tolerance "
                f"{tolerance * MM_PER_M:.3g} mm); is the mesh in millimetres?"
            )
        return mesh
