"""BOP object models: ``models_info.json`` and the meshes, in metres (:func:`load_models`;
:mod:`prgcn_modules.data.bop`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from ._bop_files import (
    DIAMETER_RANGE_MM,
    get_field,
    list_field,
    parse_floats,
    parse_number,
    parse_rotation,
    read_json,
)
from ._bop_presets import DatasetPreset, get_preset
from ._bop_records import ObjectModel
from .meshes_io import MM_PER_M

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
    models, _ = read_models(Path(models_dir), resolved)
    return models


def read_models(
    models_dir: Path, preset: DatasetPreset | None
) -> tuple[dict[int, ObjectModel], frozenset[int]]:
    """The models of ``models_dir`` (preset objects, or all) and every id models_info lists."""
    info_path = models_dir / "models_info.json"
    if not models_dir.is_dir():
        raise DatasetError(f"models folder {models_dir} does not exist")
    info = read_json(info_path)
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
    diameter = parse_number(
        get_field(entry, "diameter", path, where), path, f"{where} diameter", positive=True
    )
    low, high = DIAMETER_RANGE_MM
    if not low <= diameter <= high:
        raise DatasetError(
            f"{path}: {where} diameter {diameter!r} mm lies outside {low}–{high} mm: "
            "models_info.json is in millimetres (a diameter in metres is a unit error)"
        )
    mins = np.array(
        [
            parse_number(get_field(entry, f"min_{a}", path, where), path, f"{where} min_{a}")
            for a in "xyz"
        ]
    )
    sizes = np.array(
        [
            parse_number(
                get_field(entry, f"size_{a}", path, where), path, f"{where} size_{a}", minimum=0
            )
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
    for index, matrix in enumerate(list_field(entry, "symmetries_discrete", path, where)):
        label = f"{where} symmetries_discrete[{index}]"
        transform = parse_floats(matrix, 16, path, label).reshape(4, 4)
        if not np.allclose(transform[3], [0.0, 0.0, 0.0, 1.0], rtol=0, atol=1e-6):
            raise DatasetError(
                f"{path}: {label} must be a 4x4 rigid transform with last row (0, 0, 0, 1); "
                f"got {transform[3].tolist()}"
            )
        parse_rotation(transform[:3, :3].reshape(-1), path, f"{label} rotation part")
        transform[:3, 3] /= MM_PER_M
        discrete.append(transform)
    continuous = []
    for index, sym in enumerate(list_field(entry, "symmetries_continuous", path, where)):
        label = f"{where} symmetries_continuous[{index}]"
        axis = parse_floats(get_field(sym, "axis", path, label), 3, path, label + " axis")
        norm = float(np.linalg.norm(axis))
        if abs(norm - 1.0) > 1e-2:
            raise DatasetError(f"{path}: {label} axis must be a unit vector; got norm {norm:.6g}")
        offset = parse_floats(get_field(sym, "offset", path, label), 3, path, label + " offset")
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
