"""The instances ``prgcn infer`` estimates and what it returns: :class:`InstanceMask`,
:class:`PoseResult`, an object's class index in a checkpoint's object list, and an estimate's
errors against an instance's ground truth (:mod:`prgcn_modules.engine.infer`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["InstanceMask", "PoseResult", "object_index", "instance_errors"]


@dataclass(frozen=True)
class InstanceMask:
    """One object instance to estimate: its visible mask and which object it is.

    ``rotation``/``translation`` (optional) are its ground truth, for ADD in the output.
    """

    mask: np.ndarray  # (H, W) bool
    obj_id: int
    source: str = ""
    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None


@dataclass(frozen=True)
class PoseResult:
    """The estimate of one instance (``p_cam = rotation @ p_obj + translation``, metres)."""

    obj_id: int
    name: str
    rotation: np.ndarray
    translation: np.ndarray
    score: float
    source: str = ""
    add: float | None = None
    add_s: float | None = None
    #: the instance's ground-truth pose when it carries one (drawn as an outline; not in JSON)
    gt_rotation: np.ndarray | None = None
    gt_translation: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "obj_id": self.obj_id,
            "name": self.name,
            "R": np.asarray(self.rotation, dtype=float).round(8).tolist(),
            "t": np.asarray(self.translation, dtype=float).round(8).tolist(),
            "score": round(float(self.score), 6),
            "mask": self.source,
        }
        if self.add is not None:
            out["add"] = self.add
            out["add_s"] = self.add_s
        return out


def object_index(objects: Mapping[str, Any], obj: int | str) -> int:
    """The class index of object ``obj`` (an id, or a name) in the checkpoint's ``objects``."""
    ids = [int(o) for o in objects["obj_ids"]]
    names = list(objects["names"])
    if isinstance(obj, str) and not obj.isdigit():
        if obj in names:
            return names.index(obj)
        raise InputError(
            f"unknown object {obj!r}; the model knows {dict(zip(ids, names, strict=True))}"
        )
    if int(obj) in ids:
        return ids.index(int(obj))
    raise InputError(
        f"unknown object id {obj}; the model knows {dict(zip(ids, names, strict=True))}"
    )


def instance_errors(instance: InstanceMask, rotation, translation, model_points) -> dict[str, Any]:
    """``{"add", "add_s"}`` (metres) of one estimate (``rotation`` (3, 3), ``translation``
    (3,)) against ``instance``'s ground-truth pose on ``model_points`` (P, 3); both None when
    the instance carries no ground truth."""
    import torch

    from ..metrics import add, add_s

    if instance.rotation is None or instance.translation is None:
        return {"add": None, "add_s": None}
    args = (
        torch.as_tensor(rotation, dtype=torch.float64)[None],
        torch.as_tensor(translation, dtype=torch.float64)[None],
        torch.as_tensor(instance.rotation, dtype=torch.float64)[None],
        torch.as_tensor(instance.translation, dtype=torch.float64)[None],
        torch.as_tensor(model_points).double(),
    )
    return {"add": float(add(*args)[0]), "add_s": float(add_s(*args)[0])}
