"""The trivial baseline every evaluation reports beside the model.

A model "works" only when it beats the simplest estimate that uses no learning at all:

- **translation** = the centroid of the sample's own observed points (``batch["points"]``:
  the back-projected depth pixels of the object's mask — it lies on the visible surface, so it
  misses the true centre by about the object's radius along the viewing ray);
- **rotation** = the mean ground-truth rotation of that object over the *training* split
  (:func:`mean_rotation`, the chordal L2 mean: the rotation closest in Frobenius norm to the
  average matrix).

On a dataset where objects rest on a table and are seen from above, the mean rotation is not a
random guess: the baseline's ADD-S AUC is high (translation right to a few centimetres and
rotation in the right family), while its ADD < 0.1 d of non-symmetric objects is near 0. A
model whose numbers sit at the baseline's has learnt nothing beyond "where the points are".

:func:`training_mean_rotations` computes the per-object means from a BOP split's
``scene_gt.json`` files (no images are read); :func:`baseline_predictor` turns them into a
``predict(batch) -> (R, t, score)`` for
:func:`~prgcn_modules.engine.evaluate.evaluate_predictions`. Training runs store the means in
the checkpoint's object list (``objects["mean_rotations"]``), so ``prgcn eval`` shows the
baseline row without the training data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from .._validation import check_tensor, format_shape
from ..errors import InputError, ShapeError

__all__ = ["mean_rotation", "training_mean_rotations", "baseline_predictor"]


def mean_rotation(rotations: torch.Tensor | np.ndarray) -> torch.Tensor:
    """The chordal L2 mean of rotation matrices: ``argmin_R Σ_k ||R − R_k||_F²`` over SO(3).

    It is the projection of the average matrix onto SO(3): ``U diag(1, 1, det(U Vᵀ)) Vᵀ``
    from the SVD ``mean_k R_k = U S Vᵀ`` (reflection-safe).

    Args:
        rotations: ``(K, 3, 3)`` rotation matrices, K ≥ 1 (float; computed in float64).

    Returns:
        ``(3, 3)`` float64 rotation.
    """
    rotations = check_tensor(torch.as_tensor(rotations), "rotations")
    if rotations.ndim != 3 or rotations.shape[1:] != (3, 3) or rotations.shape[0] == 0:
        raise ShapeError(
            f"rotations must have shape (K, 3, 3) with K >= 1; got {format_shape(rotations.shape)}"
        )
    if not bool(torch.isfinite(rotations).all()):
        raise InputError("rotations must be finite; got NaN or inf entries")
    average = rotations.to(torch.float64).mean(dim=0)
    U, _, Vh = torch.linalg.svd(average)
    sign = torch.sign(torch.linalg.det(U @ Vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    fix = torch.diag(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign]))
    return U @ fix @ Vh


def training_mean_rotations(bop: Any, obj_ids: Sequence[int] | None = None) -> torch.Tensor:
    """Per-object :func:`mean_rotation` of a BOP split's ground-truth poses.

    Args:
        bop: a :class:`prgcn_modules.data.bop.BopDataset` (its ``frames``' instances).
        obj_ids: the class order (default ``bop.obj_ids``).

    Returns:
        ``(O, 3, 3)`` float32; an object with no instance in the split gets the identity.
    """
    obj_ids = list(bop.obj_ids if obj_ids is None else obj_ids)
    collected: dict[int, list[np.ndarray]] = {int(o): [] for o in obj_ids}
    for frame in bop.frames:
        for instance in frame.instances:
            if int(instance.obj_id) in collected:
                collected[int(instance.obj_id)].append(np.asarray(instance.R))
    means = [
        mean_rotation(np.stack(collected[int(o)])) if collected[int(o)] else torch.eye(3)
        for o in obj_ids
    ]
    return torch.stack([m.to(torch.float32) for m in means])


def baseline_predictor(mean_rotations: torch.Tensor | np.ndarray):
    """``predict(batch) -> (R (B,3,3), t (B,3), score (B,))`` of the trivial baseline.

    ``R = mean_rotations[batch["obj_index"]]``, ``t`` = mean of ``batch["points"]`` over its
    valid rows (``batch["lengths"]`` when present), score 1.

    Args:
        mean_rotations: ``(O, 3, 3)`` per-class rotations (:func:`training_mean_rotations`).
    """
    table = torch.as_tensor(mean_rotations, dtype=torch.float32)
    if table.ndim != 3 or table.shape[1:] != (3, 3):
        raise ShapeError(
            f"mean_rotations must have shape (O, 3, 3); got {format_shape(table.shape)}"
        )

    def predict(batch: Mapping[str, torch.Tensor]):
        points = batch["points"].float()
        obj_index = batch["obj_index"].long()
        if int(obj_index.max()) >= table.shape[0] or int(obj_index.min()) < 0:
            raise InputError(
                f"obj_index must lie in [0, {table.shape[0]}) for the baseline's rotation "
                f"table; got values in [{int(obj_index.min())}, {int(obj_index.max())}]"
            )
        lengths = batch.get("lengths")
        if lengths is None:
            centroid = points.mean(dim=1)
        else:
            mask = torch.arange(points.shape[1])[None, :] < lengths[:, None]
            centroid = (points * mask[..., None]).sum(1) / lengths.clamp_min(1)[:, None]
        rotation = table.to(points.device)[obj_index]
        return rotation, centroid, torch.ones(points.shape[0], device=points.device)

    return predict
