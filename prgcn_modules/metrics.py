"""6D pose metrics: ADD, ADD-S, ADD(-S), accuracy at a threshold, the YCB-Video AUC, < 2 cm.

All distances are in metres. A pose maps object points to the camera frame,
``p_cam = R @ p_obj + t``. The formulas (docs/metrics.md has the derivations):

- **ADD** (Hinterstoisser et al., ACCV 2012): the mean distance between corresponding model
  points under the two poses, ``mean_p ||(R_est p + t_est) - (R_gt p + t_gt)||``.
- **ADD-S** (also "ADI"; Hinterstoisser 2012, YCB-Video / PoseCNN, Xiang et al. RSS 2018): the
  mean distance to the *closest* point instead of the corresponding one. Default direction
  ``"gt_to_est"`` as the BOP toolkit (``pose_error.adi``) and the YCB-Video toolbox: for every
  GT-posed model point, the nearest estimated-posed model point,
  ``mean_{p} min_{q} ||(R_gt p + t_gt) - (R_est q + t_est)||``. ``"est_to_gt"`` swaps the two
  clouds; it is the direction DenseFusion matches in its training loss.
- **ADD(-S)**: ADD-S for symmetric objects, ADD for the others (LineMOD convention).
- **accuracy**: the fraction of errors strictly below a threshold (``error < threshold``, as
  the BOP toolkit and the YCB-Video toolbox count it); ADD(-S) passes at ``< 0.1 × diameter``.
- **AUC** of the accuracy-threshold curve up to 0.1 m, YCB-Video style (``method="voc"``,
  exactly the toolbox's ``VOCap``) or the exact area (``method="exact"``); see
  :func:`adds_auc`.
- **ADD-S < 2 cm**: the fraction of ADD-S errors strictly below 0.02 m (YCB-Video tables).

The per-sample error functions are batched torch code (differentiable where the distance is
non-zero, any device, float32 or float64); the aggregate functions return Python floats: a
fraction in ``[0, 1]`` (reports print percent).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np
import torch

from ._validation import (
    check_choice,
    check_finite,
    check_lengths,
    check_same_device,
    check_tensor,
    format_shape,
)
from .errors import DTypeError, InputError, ShapeError
from .ops import knn_points, transform_points

__all__ = [
    "SYMMETRIC_OBJECTS",
    "ADD_S_DIRECTIONS",
    "AUC_METHODS",
    "get_symmetric_objects",
    "symmetric_mask",
    "add",
    "add_s",
    "add_or_add_s",
    "accuracy",
    "accuracy_curve",
    "add_accuracy",
    "adds_auc",
    "adds_below",
    "add_naive",
    "add_s_naive",
    "adds_auc_naive",
]

# Symmetric objects by BOP object id (1-based, as in models_info.json).
SYMMETRIC_OBJECTS: Mapping[str, frozenset[int]] = MappingProxyType(
    {
        # LineMOD 13-object benchmark (DenseFusion, PVN3D, PR-GCN): eggbox, glue.
        "lm": frozenset({10, 11}),
        # BOP toolkit's list for the 15-object LM: adds 3 bowl and 7 cup, which the 13-object
        # benchmark leaves out.
        "lm_bop": frozenset({3, 7, 10, 11}),
        # LineMOD-Occluded (the same in the literature and in the BOP toolkit): eggbox, glue.
        "lmo": frozenset({10, 11}),
        # YCB-Video as PoseCNN / DenseFusion / PVN3D / PR-GCN evaluate it: 024_bowl,
        # 036_wood_block, 051_large_clamp, 052_extra_large_clamp, 061_foam_brick.
        "ycbv": frozenset({13, 16, 19, 20, 21}),
        # YCB-Video in the BOP toolkit: also 002_master_chef_can, 025_mug, 040_large_marker.
        "ycbv_bop": frozenset({1, 13, 14, 16, 18, 19, 20, 21}),
        # The built-in procedural objects (prgcn_modules.data.meshes): 6 vase. Their textures
        # break every other shape symmetry.
        "builtin": frozenset({6}),
    }
)
"""Symmetric objects by BOP object id, per benchmark (literature and BOP toolkit lists)."""

ADD_S_DIRECTIONS = ("gt_to_est", "est_to_gt")
"""The values of :func:`add_s`'s ``direction`` (module docstring, ADD-S)."""
AUC_METHODS = ("voc", "exact")
"""The values of :func:`adds_auc`'s ``method``: the YCB-Video VOC area or the exact one."""


def get_symmetric_objects(preset: str) -> frozenset[int]:
    """The BOP ids of the symmetric objects of a dataset preset.

    Args:
        preset: one of ``SYMMETRIC_OBJECTS``' keys: ``"lm"``, ``"lm_bop"``, ``"lmo"``,
            ``"ycbv"`` (PoseCNN/PVN3D/PR-GCN convention), ``"ycbv_bop"`` (BOP toolkit),
            ``"builtin"`` (the procedural objects of :mod:`prgcn_modules.data.meshes`).

    Returns:
        a frozenset of 1-based BOP object ids.

    Raises:
        InputError: an unknown preset name (the message lists the known ones and a close match).
    """
    if isinstance(preset, str) and preset in SYMMETRIC_OBJECTS:
        return SYMMETRIC_OBJECTS[preset]
    known = sorted(SYMMETRIC_OBJECTS)
    hint = ""
    if isinstance(preset, str):
        close = difflib.get_close_matches(preset.lower(), known, n=1)
        if close:
            hint = f"; did you mean {close[0]!r}?"
    raise InputError(f"preset must be one of {known}; got {preset!r}{hint}")


def symmetric_mask(obj_ids: torch.Tensor | Sequence[int], preset: str) -> torch.Tensor:
    """Which of ``obj_ids`` are symmetric in ``preset``.

    Args:
        obj_ids: integer tensor of any shape (or a sequence of ints) of 1-based BOP object ids.
        preset: a key of ``SYMMETRIC_OBJECTS``.

    Returns:
        a bool tensor of ``obj_ids``' shape and device (CPU for a sequence).
    """
    ids = obj_ids if isinstance(obj_ids, torch.Tensor) else torch.as_tensor(obj_ids)
    if ids.is_floating_point() or ids.is_complex() or ids.dtype == torch.bool:
        raise DTypeError(f"obj_ids must be an integer tensor; got {ids.dtype}")
    members = torch.tensor(
        sorted(get_symmetric_objects(preset)), dtype=ids.dtype, device=ids.device
    )
    return torch.isin(ids, members)


# ----------------------------------------------------------------------------- per-sample errors


def _check_rotation(value: object, name: str) -> torch.Tensor:
    tensor = check_tensor(value, name)
    if tensor.ndim != 3 or tuple(tensor.shape[1:]) != (3, 3):
        hint = ": missing the batch dimension (use R[None])" if tensor.shape == (3, 3) else ""
        raise ShapeError(
            f"{name} must have shape (B, 3, 3); got {format_shape(tensor.shape)}{hint}"
        )
    return tensor


def _check_translation(value: object, name: str) -> torch.Tensor:
    tensor = check_tensor(value, name)
    if tensor.ndim != 2 or tensor.shape[1] != 3:
        hint = ""
        if tensor.ndim == 3 and tuple(tensor.shape[1:]) == (3, 1):
            hint = ": a column vector per sample (use t.squeeze(-1))"
        elif tensor.ndim == 1 and tensor.shape[0] == 3:
            hint = ": missing the batch dimension (use t[None])"
        raise ShapeError(f"{name} must have shape (B, 3); got {format_shape(tensor.shape)}{hint}")
    return tensor


def prepare_pose_inputs(
    R_est: object,
    t_est: object,
    R_gt: object,
    t_gt: object,
    model_points: object,
    model_lengths: object,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Check the pose-metric inputs; return them in one floating dtype plus a (B, P) valid mask.

    model_points comes back as (B, P, 3) (an expanded view when it was shared (P, 3)).
    """
    rotations = {"R_est": _check_rotation(R_est, "R_est"), "R_gt": _check_rotation(R_gt, "R_gt")}
    translations = {
        "t_est": _check_translation(t_est, "t_est"),
        "t_gt": _check_translation(t_gt, "t_gt"),
    }
    points = check_tensor(model_points, "model_points")
    if points.ndim not in (2, 3) or points.shape[-1] != 3:
        hint = ""
        if points.ndim in (2, 3) and points.shape[-2] == 3:
            hint = ": looks channels-first (transpose the last two dimensions)"
        raise ShapeError(
            "model_points must have shape (B, P, 3) or (P, 3); got "
            f"{format_shape(points.shape)}{hint}"
        )
    tensors = {
        "R_est": rotations["R_est"],
        "t_est": translations["t_est"],
        "R_gt": rotations["R_gt"],
        "t_gt": translations["t_gt"],
        "model_points": points,
    }
    for name, tensor in tensors.items():
        if not tensor.is_floating_point():
            raise DTypeError(
                f"{name} must be a floating-point tensor (float32 or float64); got {tensor.dtype}"
            )
    check_same_device(**tensors)

    batch = rotations["R_est"].shape[0]
    sizes = {name: tensor.shape[0] for name, tensor in tensors.items()}
    if points.ndim == 2:
        del sizes["model_points"]
    if any(size != batch for size in sizes.values()):
        listed = ", ".join(f"{name} {size}" for name, size in sizes.items())
        raise ShapeError(f"R_est, t_est, R_gt, t_gt and model_points must share B; got {listed}")
    count = points.shape[-2]
    if count == 0:
        raise ShapeError("model_points must hold at least one point (P >= 1); got P = 0")

    dtype = rotations["R_est"].dtype
    for tensor in tensors.values():
        dtype = torch.promote_types(dtype, tensor.dtype)
    R_est_, R_gt_ = (rotations[n].to(dtype) for n in ("R_est", "R_gt"))
    t_est_, t_gt_ = (translations[n].to(dtype) for n in ("t_est", "t_gt"))
    points = points.to(dtype)
    if points.ndim == 2:
        points = points.expand(batch, count, 3)

    lengths = check_lengths(
        model_lengths, "model_lengths", batch=batch, max_len=count, device=points.device
    )
    arange = torch.arange(count, device=points.device)
    if lengths is None:
        valid = torch.ones(batch, count, dtype=torch.bool, device=points.device)
    else:
        if batch and int(lengths.min()) < 1:
            raise InputError(
                "model_lengths must be >= 1 (a pose error needs one model point); got "
                f"{lengths.tolist()}"
            )
        valid = arange[None, :] < lengths[:, None]  # (B, P)
    for name, tensor in (("R_est", R_est_), ("t_est", t_est_), ("R_gt", R_gt_), ("t_gt", t_gt_)):
        check_finite(tensor, name)
    check_finite(torch.where(valid[..., None], points, 0), "model_points")
    return R_est_, t_est_, R_gt_, t_gt_, points, valid


def _masked_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean over the last dimension of (B, P) values at the valid entries -> (B,)."""
    total = torch.where(valid, values, torch.zeros((), dtype=values.dtype, device=values.device))
    return total.sum(-1) / valid.sum(-1).to(values.dtype)


def add(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    *,
    model_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """ADD: mean distance between corresponding model points under two poses (metres).

    ``ADD = mean_{p in M} ||(R_est p + t_est) - (R_gt p + t_gt)||`` (Hinterstoisser et al.,
    ACCV 2012; the BOP toolkit's ``add``). Convention ``p_cam = R @ p_obj + t``.

    Args:
        R_est: (B, 3, 3) float estimated rotations (object to camera).
        t_est: (B, 3) float estimated translations, metres.
        R_gt: (B, 3, 3) float ground-truth rotations.
        t_gt: (B, 3) float ground-truth translations, metres.
        model_points: (B, P, 3) per-sample or (P, 3) shared float model points in the object
            frame, metres.
        model_lengths: optional (B,) int64 number of valid model points per sample (each
            >= 1) when ``model_points`` is padded; padding never changes the result.

    Returns:
        (B,) ADD errors in metres, in the promoted floating dtype of the inputs, on their
        device. Differentiable (where the error is non-zero).

    Raises:
        ShapeError, DTypeError, DeviceError: malformed inputs (the message names the argument).
        InputError: a non-finite pose or model point, or a ``model_lengths`` entry < 1.

    The rotations are used as given (no orthonormality check): ADD is defined for any linear
    map. A failed estimate has no pose; give it an error of ``inf`` in the aggregate functions.
    """
    R_est, t_est, R_gt, t_gt, points, valid = prepare_pose_inputs(
        R_est, t_est, R_gt, t_gt, model_points, model_lengths
    )
    # (R_est - R_gt) p + (t_est - t_gt): exactly 0 for equal poses, no cancellation of large t.
    offsets = points @ (R_est - R_gt).transpose(1, 2) + (t_est - t_gt)[:, None, :]  # (B, P, 3)
    return _masked_mean(torch.linalg.vector_norm(offsets, dim=-1), valid)


def add_s(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    *,
    direction: str = "gt_to_est",
    model_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """ADD-S: mean distance to the closest model point under the other pose (metres).

    ``direction="gt_to_est"`` (default; the BOP toolkit's ``adi`` and the YCB-Video toolbox):
    ``mean_{p in M} min_{q in M} ||(R_gt p + t_gt) - (R_est q + t_est)||`` — for each
    GT-posed model point, the nearest estimated-posed point.
    ``direction="est_to_gt"`` (DenseFusion's training loss): for each estimated-posed point,
    the nearest GT-posed point. The two differ when the estimated cloud covers only part of the
    GT cloud (see docs/metrics.md for a worked example); both are 0 for a pose that differs
    from the GT by a symmetry of the model points.

    Args:
        R_est, t_est, R_gt, t_gt, model_points, model_lengths: as in :func:`add`.
        direction: ``"gt_to_est"`` or ``"est_to_gt"``.

    Returns:
        (B,) ADD-S errors in metres; ``add_s <= add`` always. Differentiable in the poses and
        points (the nearest-neighbour choice itself is not).

    Raises:
        as :func:`add`; InputError for an unknown ``direction``.
    """
    check_choice(direction, "direction", ADD_S_DIRECTIONS)
    R_est, t_est, R_gt, t_gt, points, valid = prepare_pose_inputs(
        R_est, t_est, R_gt, t_gt, model_points, model_lengths
    )
    lengths = None if model_lengths is None else valid.sum(-1)
    posed_est = transform_points(points, R_est, t_est)  # (B, P, 3)
    posed_gt = transform_points(points, R_gt, t_gt)  # (B, P, 3)
    query, cloud = (posed_gt, posed_est) if direction == "gt_to_est" else (posed_est, posed_gt)
    nearest = knn_points(query, cloud, 1, query_lengths=lengths, point_lengths=lengths)
    distances = nearest.dists[..., 0].clamp_min(0).sqrt()  # (B, P)
    return _masked_mean(distances, valid)


def add_or_add_s(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    symmetric: bool | torch.Tensor,
    *,
    direction: str = "gt_to_est",
    model_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """ADD(-S): :func:`add_s` for symmetric objects, :func:`add` for the others (metres).

    Args:
        R_est, t_est, R_gt, t_gt, model_points, model_lengths: as in :func:`add`.
        symmetric: a bool for the whole batch, or a (B,) bool tensor per sample (e.g. from
            :func:`symmetric_mask`).
        direction: the ADD-S direction, as in :func:`add_s`.

    Returns:
        (B,) errors in metres.
    """
    check_choice(direction, "direction", ADD_S_DIRECTIONS)
    if isinstance(symmetric, bool | np.bool_):
        metric = add_s if symmetric else add
        kwargs = {"direction": direction} if symmetric else {}
        return metric(R_est, t_est, R_gt, t_gt, model_points, model_lengths=model_lengths, **kwargs)
    if not isinstance(symmetric, torch.Tensor):
        raise DTypeError(
            f"symmetric must be a bool or a (B,) bool tensor; got {type(symmetric).__name__}"
        )
    errors = add(R_est, t_est, R_gt, t_gt, model_points, model_lengths=model_lengths)
    batch = errors.shape[0]
    if symmetric.dtype != torch.bool:
        raise DTypeError(f"symmetric must be a bool tensor; got {symmetric.dtype}")
    if symmetric.shape != (batch,):
        raise ShapeError(
            f"symmetric must have shape ({batch},) to match R_est; got "
            f"{format_shape(symmetric.shape)}"
        )
    rows = symmetric.to(errors.device).nonzero().squeeze(-1)
    if rows.numel() == 0:
        return errors
    shared = model_points.ndim == 2
    symmetric_errors = add_s(
        R_est[rows],
        t_est[rows],
        R_gt[rows],
        t_gt[rows],
        model_points if shared else model_points[rows],
        direction=direction,
        model_lengths=None if model_lengths is None else model_lengths[rows],
    )
    return errors.index_put((rows,), symmetric_errors.to(errors.dtype))


# ----------------------------------------------------------------------------- aggregates


def _as_errors(errors: object, name: str = "errors") -> torch.Tensor:
    """A 1-D float64 CPU tensor of non-negative errors; ``inf`` (a failure) allowed, NaN not."""
    if isinstance(errors, torch.Tensor):
        tensor = errors.detach()
    else:
        try:
            tensor = torch.as_tensor(np.asarray(errors, dtype=np.float64))
        except (TypeError, ValueError) as error:
            raise DTypeError(
                f"{name} must be a tensor or a sequence of numbers; got {type(errors).__name__}"
            ) from error
    if tensor.dtype == torch.bool or tensor.is_complex():
        raise DTypeError(f"{name} must hold real numbers; got {tensor.dtype}")
    if tensor.ndim != 1:
        raise ShapeError(f"{name} must have shape (B,); got {format_shape(tensor.shape)}")
    if tensor.numel() == 0:
        raise InputError(f"{name} is empty: an accuracy or AUC needs at least one error")
    tensor = tensor.to("cpu", torch.float64)
    if bool(torch.isnan(tensor).any()):
        raise InputError(
            f"{name} contains {int(torch.isnan(tensor).sum())} NaN value(s); "
            "mark a failed estimate with inf"
        )
    if bool((tensor < 0).any()):
        raise InputError(f"{name} must be >= 0; got a minimum of {float(tensor.min())}")
    return tensor


def _as_threshold(threshold: object, name: str, *, count: int, positive: bool) -> torch.Tensor:
    """A float threshold (0-dim) or a (count,) tensor, finite and >= 0 (> 0 if ``positive``)."""
    if isinstance(threshold, np.ndarray | list | tuple):
        try:
            threshold = torch.as_tensor(np.asarray(threshold, dtype=np.float64))
        except (TypeError, ValueError) as error:
            raise DTypeError(f"{name} must hold real numbers") from error
    if isinstance(threshold, torch.Tensor):
        value = threshold.detach()
        if value.dtype == torch.bool or value.is_complex():
            raise DTypeError(f"{name} must hold real numbers; got {value.dtype}")
        if value.ndim not in (0, 1) or (value.ndim == 1 and value.shape[0] != count):
            raise ShapeError(
                f"{name} must be a float or have shape ({count},) to match errors; got "
                f"{format_shape(value.shape)}"
            )
        value = value.to("cpu", torch.float64)
    elif isinstance(threshold, int | float | np.integer | np.floating) and not isinstance(
        threshold, bool
    ):
        value = torch.tensor(float(threshold), dtype=torch.float64)
    else:
        raise DTypeError(f"{name} must be a float or a tensor; got {type(threshold).__name__}")
    if not bool(torch.isfinite(value).all()):
        raise InputError(f"{name} must be finite; got {value.tolist()}")
    low = float(value.min()) if value.numel() else 0.0
    if low < 0 or (positive and low == 0):
        bound = "> 0" if positive else ">= 0"
        raise InputError(f"{name} must be {bound} (metres); got {low}")
    return value


def accuracy(errors: torch.Tensor | Sequence[float], threshold: float | torch.Tensor) -> float:
    """Fraction of errors strictly below a threshold: ``mean(errors < threshold)``.

    The comparison is strict, as in the BOP toolkit and the YCB-Video toolbox: an error equal
    to the threshold fails.

    Args:
        errors: (B,) non-negative errors in metres (a tensor or a sequence); ``inf`` marks a
            failed estimate, which counts as a miss.
        threshold: a float, or a (B,) tensor (or sequence) of per-sample thresholds
            (e.g. 0.1 × diameter), metres, finite, >= 0.

    Returns:
        the fraction in ``[0, 1]``.

    Raises:
        InputError: empty ``errors``, NaN or negative errors, a negative or non-finite threshold.
        ShapeError: ``errors`` not 1-D, or ``threshold`` a tensor of another length.
    """
    values = _as_errors(errors)
    limits = _as_threshold(threshold, "threshold", count=values.shape[0], positive=False)
    # Compare at the precision the errors were computed in: a float32 error of 0.02 must fail
    # a 0.02 threshold, which it would pass against the float64 0.02 (0.0199999995 < 0.02).
    precision = _error_precision(errors)
    return float((values.to(precision) < limits.to(precision)).double().mean())


def _error_precision(errors: object) -> torch.dtype:
    if isinstance(errors, torch.Tensor) and errors.is_floating_point():
        return torch.promote_types(errors.dtype, torch.float32)
    return torch.float64


def accuracy_curve(
    errors: torch.Tensor | Sequence[float], thresholds: torch.Tensor | Sequence[float]
) -> torch.Tensor:
    """Accuracy at each of several thresholds: ``curve[j] = mean(errors < thresholds[j])``.

    Args:
        errors: (B,) non-negative errors in metres; ``inf`` counts as a miss.
        thresholds: (T,) finite thresholds >= 0, metres (e.g. ``torch.linspace(0, 0.1, 101)``).

    Returns:
        (T,) float64 CPU tensor of fractions in ``[0, 1]``, non-decreasing in the threshold.
    """
    values = _as_errors(errors)
    limits = _as_errors(thresholds, "thresholds")
    if not bool(torch.isfinite(limits).all()):
        raise InputError("thresholds must be finite")
    ordered = torch.sort(values).values
    below = torch.searchsorted(ordered, limits, side="left")  # count of errors < threshold
    return below.double() / values.shape[0]


def add_accuracy(
    errors: torch.Tensor | Sequence[float],
    diameters: float | torch.Tensor | Sequence[float],
    fraction: float = 0.1,
) -> float:
    """ADD(-S) accuracy: fraction of errors below ``fraction × diameter`` (strict ``<``).

    The LineMOD criterion (Hinterstoisser et al. 2012) with the paper's ``fraction = 0.1``.

    Args:
        errors: (B,) ADD, ADD-S or ADD(-S) errors in metres; ``inf`` counts as a miss.
        diameters: the object diameter in metres, a float for all samples or (B,) per sample,
            each > 0.
        fraction: the share of the diameter, > 0.

    Returns:
        the fraction of passing samples, in ``[0, 1]``.
    """
    values = _as_errors(errors)
    sizes = _as_threshold(diameters, "diameters", count=values.shape[0], positive=True)
    share = _as_threshold(fraction, "fraction", count=1, positive=True)
    return accuracy(errors, share * sizes)


def _voc_auc(errors: torch.Tensor, max_threshold: float) -> float:
    """The YCB-Video toolbox's VOCap on errors sorted as in its evaluation scripts.

    Errors above ``max_threshold`` become ``inf`` (failures that still count in n); the
    accuracy after the i-th sorted error is i / n; the curve is prefixed with (0, 0) and closed
    with (max_threshold, last accuracy); the accuracy is made non-decreasing; the area sums
    width × accuracy at the right end of each step; dividing by ``max_threshold`` (the
    toolbox's ``* 10`` for 0.1 m) gives a fraction.
    """
    distances = torch.where(errors > max_threshold, torch.inf, errors)
    distances = torch.sort(distances).values
    count = distances.shape[0]
    accuracies = torch.arange(1, count + 1, dtype=torch.float64) / count
    finite = torch.isfinite(distances)
    recall, precision = distances[finite], accuracies[finite]
    if recall.numel() == 0:
        return 0.0
    zero = torch.zeros(1, dtype=torch.float64)
    mrec = torch.cat([zero, recall, torch.tensor([max_threshold], dtype=torch.float64)])
    mpre = torch.cat([zero, precision, precision[-1:]])
    mpre = torch.cummax(mpre, dim=0).values
    steps = torch.nonzero(mrec[1:] != mrec[:-1]).squeeze(-1) + 1
    area = ((mrec[steps] - mrec[steps - 1]) * mpre[steps]).sum()
    return float(area / max_threshold)


def _exact_auc(errors: torch.Tensor, max_threshold: float) -> float:
    """Exact normalised area under acc(τ) = mean(errors < τ) on [0, max_threshold].

    Each error e covers the interval (e, max_threshold], so the area is
    ``mean(clip(1 - e / max_threshold, 0, 1))``.
    """
    return float(((max_threshold - errors) / max_threshold).clamp(0, 1).mean())


def adds_auc(
    errors: torch.Tensor | Sequence[float], max_threshold: float = 0.1, method: str = "voc"
) -> float:
    """Area under the accuracy-threshold curve for thresholds in ``[0, max_threshold]``.

    The YCB-Video metric (PoseCNN, DenseFusion, PVN3D, PR-GCN), applied to ADD-S errors for
    "ADD-S AUC" and to ADD(-S) errors for "ADD(-S) AUC".

    - ``method="voc"`` (default): exactly the YCB-Video toolbox's ``VOCap`` (as copied into
      the DenseFusion and PVN3D evaluation scripts). Errors above ``max_threshold`` are failures
      but still count in n; the i-th smallest error e_(i) gets accuracy i / n; the area is the
      right-endpoint sum ``Σ_i (e_(i) - e_(i-1)) · i/n + (max - e_(m)) · m/n`` (e_(0) = 0,
      m errors ≤ max), divided by ``max_threshold``.
    - ``method="exact"``: the exact area under the empirical curve acc(τ) = mean(errors < τ),
      divided by ``max_threshold``; equal to ``mean(clip(1 - e / max_threshold, 0, 1))``.

    They differ by exactly ``VOC - exact = e_(m) / (n · max_threshold)``, with e_(m) the
    largest error not above the maximum (0 when there is none): on ``(e_(i-1), e_(i)]`` the
    curve is (i-1)/n but the VOC sum credits i/n. So VOC ≥ exact, by at most 1/n (errors
    [0.05, inf]: VOC 0.5, exact 0.25; errors [0.1]: VOC 1.0, exact 0.0). With a few hundred
    samples per object the gap is below a percentage point.

    Args:
        errors: (B,) non-negative errors in metres; ``inf`` marks a failure.
        max_threshold: the upper end of the threshold range in metres (0.1 in the YCB-Video
            tables), > 0.
        method: ``"voc"`` or ``"exact"``.

    Returns:
        the AUC as a fraction in ``[0, 1]`` (the toolbox's percentage divided by 100).

    Raises:
        InputError: empty or NaN/negative errors, a non-positive ``max_threshold``, an unknown
            ``method``.
    """
    check_choice(method, "method", AUC_METHODS)
    values = _as_errors(errors)
    limit = float(_as_threshold(max_threshold, "max_threshold", count=1, positive=True))
    if method == "voc":
        return _voc_auc(values, limit)
    return _exact_auc(values, limit)


def adds_below(errors: torch.Tensor | Sequence[float], threshold: float = 0.02) -> float:
    """ADD-S < 2 cm: the fraction of errors strictly below ``threshold`` metres.

    The YCB-Video tables' second column (the toolbox counts ``d < 0.02`` over all n samples,
    failures included).

    Args:
        errors: (B,) ADD-S errors in metres; ``inf`` counts as a miss.
        threshold: metres, finite, >= 0 (0.02 in the tables).

    Returns:
        the fraction in ``[0, 1]``.
    """
    return accuracy(errors, threshold)


# ----------------------------------------------------------------------------- slow oracles


def _pose_naive(rotation: torch.Tensor, translation: torch.Tensor, point: torch.Tensor) -> list:
    return [
        sum(float(rotation[r, c]) * float(point[c]) for c in range(3)) + float(translation[r])
        for r in range(3)
    ]


def _distance_naive(a: Sequence[float], b: Sequence[float]) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b, strict=True)) ** 0.5


def add_naive(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    *,
    model_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """Slow oracle of :func:`add` (python loops over samples and points; no input checks)."""
    batch = R_est.shape[0]
    out = []
    for b in range(batch):
        points = model_points if model_points.ndim == 2 else model_points[b]
        count = points.shape[0] if model_lengths is None else int(model_lengths[b])
        total = 0.0
        for i in range(count):
            est = _pose_naive(R_est[b], t_est[b], points[i])
            gt = _pose_naive(R_gt[b], t_gt[b], points[i])
            total += _distance_naive(est, gt)
        out.append(total / count)
    return torch.tensor(out, dtype=torch.float64)


def add_s_naive(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    *,
    direction: str = "gt_to_est",
    model_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """Slow oracle of :func:`add_s` (python loops, O(P²) per sample; no input checks)."""
    batch = R_est.shape[0]
    out = []
    for b in range(batch):
        points = model_points if model_points.ndim == 2 else model_points[b]
        count = points.shape[0] if model_lengths is None else int(model_lengths[b])
        est = [_pose_naive(R_est[b], t_est[b], points[i]) for i in range(count)]
        gt = [_pose_naive(R_gt[b], t_gt[b], points[i]) for i in range(count)]
        query, cloud = (gt, est) if direction == "gt_to_est" else (est, gt)
        total = sum(min(_distance_naive(q, p) for p in cloud) for q in query)
        out.append(total / count)
    return torch.tensor(out, dtype=torch.float64)


def adds_auc_naive(
    errors: Sequence[float], max_threshold: float = 0.1, method: str = "voc"
) -> float:
    """Slow oracle of :func:`adds_auc`: walks the sorted errors step by step (no checks).

    ``"voc"`` sums, for the i-th smallest error e_(i) <= max (1-based), the step
    ``(e_(i) - e_(i-1)) · i/n`` and closes with ``(max - e_(m)) · m/n``; ``"exact"`` sums the
    accuracy i/n over each interval ``[e_(i), e_(i+1)]`` clipped to ``[0, max]``.
    """
    ordered = sorted(float(e) for e in errors)
    count = len(ordered)
    kept = [e for e in ordered if e <= max_threshold]
    area = 0.0
    if method == "voc":
        previous = 0.0
        for i, error in enumerate(kept, start=1):
            area += (error - previous) * i / count
            previous = error
        area += (max_threshold - previous) * len(kept) / count
    else:
        bounds = [*kept, max_threshold]
        for i in range(len(kept)):
            area += (bounds[i + 1] - bounds[i]) * (i + 1) / count
    return area / max_threshold
