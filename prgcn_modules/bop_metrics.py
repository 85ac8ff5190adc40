"""The BOP19 pose errors VSD, MSSD and MSPD, their average recalls and AR, batched in torch.

Definitions of the BOP Challenge 2019 (Hodaň et al., ECCV 2018 and ECCVW 2020; the BOP
toolkit's ``pose_error`` and ``scripts/eval_bop19_pose.py``). Distances in metres, projections
in pixels, ``p_cam = R @ p_obj + t``, OpenCV camera (docs/metrics.md has the formulas):

- **MSSD**: ``min_{S in syms} max_{x in M} ||(R_est x + t_est) - (R_gt S(x) + t_gt)||``, the
  maximum surface distance under the closest symmetry of the object (metres);
- **MSPD**: the same maximum, of the 2-D projections by K (pixels);
- **VSD**: on the visible surfaces (visibility tolerance ``delta``) of the object rendered in
  the two poses, ``(#{x in V_gt ∩ V_est : |D_gt(x) - D_est(x)| >= tau} + #(V_gt Δ V_est)) /
  #(V_gt ∪ V_est)``, one error per misalignment tolerance ``tau`` (a fraction of the
  diameter); BOP19 visibility: a pixel with no measured depth counts as visible.

The symmetries ``S(x) = R_s x + t_s`` come from ``models_info.json`` through
:func:`symmetry_transformations` (the identity, the discrete ones, continuous ones sampled at
``ceil(pi / max_sym_disc_step)`` angles, and their products), as the toolkit's
``get_symmetry_transformations``. The average recall of one error (:func:`average_recall`) is
the fraction of errors strictly below each threshold, averaged over the thresholds; AR is the
mean of AR_VSD, AR_MSSD and AR_MSPD.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import torch

from ._validation import check_same_device, check_tensor, format_shape
from .errors import DTypeError, InputError, ShapeError
from .metrics import prepare_pose_inputs

__all__ = [
    "VSD_TAUS",
    "VSD_THRESHOLDS",
    "VSD_DELTA",
    "MSSD_THRESHOLDS",
    "MSPD_THRESHOLDS",
    "MAX_SYM_DISC_STEP",
    "Symmetries",
    "symmetry_transformations",
    "mssd",
    "mspd",
    "vsd",
    "spheres_overlap",
    "sphere_projections_overlap",
    "average_recall",
    "mspd_thresholds",
    "mssd_naive",
    "mspd_naive",
    "vsd_naive",
]

_GRID = tuple(round(0.05 * i, 2) for i in range(1, 11))
VSD_TAUS: tuple[float, ...] = _GRID
"""VSD misalignment tolerances tau, fractions of the diameter (BOP19: 0.05 to 0.5, step 0.05)."""
VSD_THRESHOLDS: tuple[float, ...] = _GRID
"""VSD correctness thresholds theta on the error in [0, 1] (BOP19: 0.05 to 0.5, step 0.05)."""
VSD_DELTA = 0.015
"""VSD visibility tolerance delta, metres (BOP19: 15 mm on every dataset but ITODD's 5 mm)."""
MSSD_THRESHOLDS: tuple[float, ...] = _GRID
"""MSSD correctness thresholds, fractions of the diameter (BOP19: 0.05 to 0.5, step 0.05)."""
MSPD_THRESHOLDS: tuple[float, ...] = tuple(float(5 * i) for i in range(1, 11))
"""MSPD correctness thresholds in pixels for a 640-pixel-wide image (BOP19: 5 to 50, step 5);
:func:`mspd_thresholds` scales them by ``width / 640``."""
MAX_SYM_DISC_STEP = 0.01
"""BOP19's sampling of a continuous symmetry: the point farthest from the axis moves at most
this fraction of the diameter between two samples (``ceil(pi / 0.01) = 315`` angles)."""


class Symmetries(NamedTuple):
    """Symmetry transformations ``S(x) = rotations[s] @ x + translations[s]`` of one object.

    rotations: (S, 3, 3) float64; translations: (S, 3) float64, metres; entry 0 is the identity.
    """

    rotations: torch.Tensor
    translations: torch.Tensor


def _axis_rotation(angle: float, axis: np.ndarray) -> np.ndarray:
    """Rodrigues: the (3, 3) rotation by ``angle`` radians about the unit ``axis``."""
    cos, sin = math.cos(angle), math.sin(angle)
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return cos * np.eye(3) + sin * cross + (1.0 - cos) * np.outer(axis, axis)


def symmetry_transformations(
    symmetries_discrete: Sequence[np.ndarray] = (),
    symmetries_continuous: Sequence[Mapping[str, np.ndarray]] = (),
    *,
    max_sym_disc_step: float = MAX_SYM_DISC_STEP,
) -> Symmetries:
    """The symmetry transformations BOP19 scores MSSD and MSPD with.

    Args:
        symmetries_discrete: (4, 4) object-frame transforms, translation in metres
            (:attr:`prgcn_modules.data.bop.ObjectModel.symmetries_discrete`).
        symmetries_continuous: ``{"axis": (3,), "offset": (3,) metres}`` each
            (:attr:`~prgcn_modules.data.bop.ObjectModel.symmetries_continuous`).
        max_sym_disc_step: > 0; a continuous symmetry is sampled at
            ``n = ceil(pi / max_sym_disc_step)`` angles ``2 pi i / n``.

    Returns:
        :class:`Symmetries`: the identity and the discrete ones, each composed with every
        sampled continuous rotation when there is one (``S = (1 + D) · n``; ``1 + D`` without).
    """
    if not (isinstance(max_sym_disc_step, int | float) and max_sym_disc_step > 0):
        raise InputError(f"max_sym_disc_step must be a number > 0; got {max_sym_disc_step!r}")
    discrete = [(np.eye(3), np.zeros(3))]
    for index, matrix in enumerate(symmetries_discrete):
        matrix = np.asarray(matrix, dtype=np.float64)
        if matrix.shape != (4, 4):
            raise ShapeError(
                f"symmetries_discrete[{index}] must have shape (4, 4); got "
                f"{format_shape(matrix.shape)}"
            )
        discrete.append((matrix[:3, :3], matrix[:3, 3]))
    continuous = []
    for index, sym in enumerate(symmetries_continuous):
        axis = np.asarray(sym["axis"], dtype=np.float64).reshape(-1)
        offset = np.asarray(sym["offset"], dtype=np.float64).reshape(-1)
        norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
        if axis.shape != (3,) or offset.shape != (3,) or not norm > 0:
            raise InputError(
                f"symmetries_continuous[{index}] must hold a non-zero (3,) axis and a (3,) "
                f"offset; got axis {axis.tolist()}, offset {offset.tolist()}"
            )
        steps = int(math.ceil(math.pi / max_sym_disc_step))
        for i in range(steps):
            R = _axis_rotation(i * 2.0 * math.pi / steps, axis / norm)
            continuous.append((R, offset - R @ offset))
    if continuous:
        combined = [(Rc @ Rd, Rc @ td + tc) for Rd, td in discrete for Rc, tc in continuous]
    else:
        combined = discrete
    rotations = torch.from_numpy(np.stack([R for R, _ in combined]))
    translations = torch.from_numpy(np.stack([t for _, t in combined]))
    return Symmetries(rotations, translations)


def _check_symmetries(
    sym_rotations: object, sym_translations: object, sym_lengths: object, batch: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, S, 3, 3), (B, S, 3) and a (B, S) valid mask from shared or per-sample symmetries."""
    rotations = check_tensor(sym_rotations, "sym_rotations")
    translations = check_tensor(sym_translations, "sym_translations")
    if rotations.ndim not in (3, 4) or tuple(rotations.shape[-2:]) != (3, 3):
        raise ShapeError(
            "sym_rotations must have shape (S, 3, 3) or (B, S, 3, 3); got "
            f"{format_shape(rotations.shape)}"
        )
    if tuple(translations.shape) != tuple(rotations.shape[:-1]):
        raise ShapeError(
            f"sym_translations must have shape {format_shape(rotations.shape[:-1])} to match "
            f"sym_rotations; got {format_shape(translations.shape)}"
        )
    if rotations.ndim == 4 and rotations.shape[0] != batch:
        raise ShapeError(f"sym_rotations must have B = {batch}; got {rotations.shape[0]}")
    count = rotations.shape[-3]
    if count == 0:
        raise ShapeError("sym_rotations must hold at least the identity (S >= 1); got S = 0")
    if rotations.ndim == 3:
        rotations = rotations.expand(batch, count, 3, 3)
        translations = translations.expand(batch, count, 3)
    valid = torch.ones(batch, count, dtype=torch.bool, device=rotations.device)
    if sym_lengths is not None:
        lengths = check_tensor(sym_lengths, "sym_lengths")
        if lengths.shape != (batch,) or lengths.is_floating_point():
            raise ShapeError(
                f"sym_lengths must be a ({batch},) integer tensor; got {lengths.dtype} "
                f"{format_shape(lengths.shape)}"
            )
        if batch and (int(lengths.min()) < 1 or int(lengths.max()) > count):
            raise InputError(f"sym_lengths must lie in [1, {count}]; got {lengths.tolist()}")
        valid = torch.arange(count, device=rotations.device) < lengths.to(valid.device)[:, None]
    return rotations, translations, valid


def _symmetric_offsets(
    R_est,
    t_est,
    R_gt,
    t_gt,
    sym_rotations,
    sym_translations,
    sym_lengths,
    model_points,
    model_lengths,
):
    """Shared preparation of MSSD and MSPD: the checked inputs in one dtype."""
    R_est, t_est, R_gt, t_gt, points, valid = prepare_pose_inputs(
        R_est, t_est, R_gt, t_gt, model_points, model_lengths
    )
    rotations, translations, sym_valid = _check_symmetries(
        sym_rotations, sym_translations, sym_lengths, R_est.shape[0]
    )
    for name, tensor in (("sym_rotations", rotations), ("sym_translations", translations)):
        if not tensor.is_floating_point():
            raise DTypeError(f"{name} must be a floating-point tensor; got {tensor.dtype}")
    check_same_device(R_est=R_est, sym_rotations=rotations, sym_translations=translations)
    dtype = R_est.dtype
    return (
        R_est,
        t_est,
        R_gt,
        t_gt,
        points,
        valid,
        rotations.to(dtype),
        translations.to(dtype),
        sym_valid,
    )


def _chunks(count: int, batch: int, points: int) -> int:
    """Symmetries per chunk so that a (B, s, P, 3) block stays near 2**24 values."""
    return max(1, (1 << 24) // max(1, batch * points * 3))


def mssd(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    sym_rotations: torch.Tensor,
    sym_translations: torch.Tensor,
    *,
    model_lengths: torch.Tensor | None = None,
    sym_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """MSSD: the maximum symmetry-aware surface distance (metres).

    ``min_s max_p ||(R_est p + t_est) - (R_gt (R_s p + t_s) + t_gt)||`` (BOP19).

    Args:
        R_est, t_est, R_gt, t_gt: (B, 3, 3) and (B, 3) poses, metres.
        model_points: (B, P, 3) or shared (P, 3) object-frame points (BOP: the vertices of
            ``models_eval``), metres.
        sym_rotations: (S, 3, 3) shared or (B, S, 3, 3) per-sample symmetry rotations
            (:func:`symmetry_transformations`, the identity included).
        sym_translations: (S, 3) or (B, S, 3) symmetry translations, metres.
        model_lengths: optional (B,) valid model points per sample (padding ignored).
        sym_lengths: optional (B,) valid symmetries per sample (padding ignored).

    Returns:
        (B,) MSSD in metres, the inputs' promoted floating dtype and device.
    """
    (R_est, t_est, R_gt, t_gt, points, valid, rotations, translations, sym_valid) = (
        _symmetric_offsets(
            R_est,
            t_est,
            R_gt,
            t_gt,
            sym_rotations,
            sym_translations,
            sym_lengths,
            model_points,
            model_lengths,
        )
    )
    B, P, _ = points.shape
    S = rotations.shape[1]
    step = _chunks(S, B, P)
    worst = []
    for start in range(0, S, step):
        Rs, ts = rotations[:, start : start + step], translations[:, start : start + step]
        linear = R_est[:, None] - R_gt[:, None] @ Rs  # (B, s, 3, 3)
        shift = (t_est - t_gt)[:, None] - (R_gt[:, None] @ ts[..., None]).squeeze(-1)  # (B, s, 3)
        offsets = torch.einsum("bpk,bsjk->bspj", points, linear) + shift[:, :, None]
        distances = torch.linalg.vector_norm(offsets, dim=-1)  # (B, s, P)
        distances = torch.where(valid[:, None], distances, torch.zeros_like(distances))
        worst.append(distances.amax(-1))
    per_symmetry = torch.cat(worst, dim=1)  # (B, S)
    per_symmetry = torch.where(sym_valid, per_symmetry, torch.full_like(per_symmetry, math.inf))
    return per_symmetry.amin(-1)


def _check_K(K: object, batch: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    camera = check_tensor(K, "K")
    if camera.ndim not in (2, 3) or tuple(camera.shape[-2:]) != (3, 3):
        raise ShapeError(f"K must have shape (3, 3) or (B, 3, 3); got {format_shape(camera.shape)}")
    if camera.ndim == 3 and camera.shape[0] != batch:
        raise ShapeError(f"K must have B = {batch}; got {camera.shape[0]}")
    if not camera.is_floating_point():
        raise DTypeError(f"K must be a floating-point tensor; got {camera.dtype}")
    if camera.device != device:
        raise InputError(f"K is on {camera.device}; the poses are on {device}")
    camera = camera.to(dtype)
    return camera.expand(batch, 3, 3) if camera.ndim == 2 else camera


def _project(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(..., P, 3) camera points, (..., 3, 3) K -> (..., P, 2) pixels."""
    image = points @ K.transpose(-1, -2)
    return image[..., :2] / image[..., 2:]


def mspd(
    R_est: torch.Tensor,
    t_est: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    K: torch.Tensor,
    model_points: torch.Tensor,
    sym_rotations: torch.Tensor,
    sym_translations: torch.Tensor,
    *,
    model_lengths: torch.Tensor | None = None,
    sym_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """MSPD: the maximum symmetry-aware projection distance (pixels).

    ``min_s max_p ||proj_K(R_est p + t_est) - proj_K(R_gt (R_s p + t_s) + t_gt)||`` (BOP19).

    Args:
        K: (3, 3) shared or (B, 3, 3) intrinsics, pixels.
        everything else: as :func:`mssd`.

    Returns:
        (B,) MSPD in pixels.
    """
    (R_est, t_est, R_gt, t_gt, points, valid, rotations, translations, sym_valid) = (
        _symmetric_offsets(
            R_est,
            t_est,
            R_gt,
            t_gt,
            sym_rotations,
            sym_translations,
            sym_lengths,
            model_points,
            model_lengths,
        )
    )
    B, P, _ = points.shape
    S = rotations.shape[1]
    camera = _check_K(K, B, R_est.dtype, R_est.device)
    estimated = _project(points @ R_est.transpose(1, 2) + t_est[:, None], camera)  # (B, P, 2)
    step = _chunks(S, B, P)
    worst = []
    for start in range(0, S, step):
        Rs, ts = rotations[:, start : start + step], translations[:, start : start + step]
        rotation = R_gt[:, None] @ Rs  # (B, s, 3, 3)
        shift = (R_gt[:, None] @ ts[..., None]).squeeze(-1) + t_gt[:, None]  # (B, s, 3)
        posed = torch.einsum("bpk,bsjk->bspj", points, rotation) + shift[:, :, None]
        truth = _project(posed, camera[:, None])  # (B, s, P, 2)
        distances = torch.linalg.vector_norm(estimated[:, None] - truth, dim=-1)  # (B, s, P)
        distances = torch.where(valid[:, None], distances, torch.zeros_like(distances))
        worst.append(distances.amax(-1))
    per_symmetry = torch.cat(worst, dim=1)
    per_symmetry = torch.where(sym_valid, per_symmetry, torch.full_like(per_symmetry, math.inf))
    return per_symmetry.amin(-1)


def _distance_image(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(B, H, W) depth (z), (B, 3, 3) K -> (B, H, W) distance from the camera centre."""
    B, H, W = depth.shape
    cols = torch.arange(W, device=depth.device, dtype=torch.float64)
    rows = torch.arange(H, device=depth.device, dtype=torch.float64)
    Kd = K.to(torch.float64)
    x = (cols[None, None, :] - Kd[:, 0, 2, None, None]) / Kd[:, 0, 0, None, None]  # (B, 1, W)
    y = (rows[None, :, None] - Kd[:, 1, 2, None, None]) / Kd[:, 1, 1, None, None]  # (B, H, 1)
    z = depth.to(torch.float64)
    return torch.sqrt((x * z) ** 2 + (y * z) ** 2 + z**2)


def _check_depths(**depths: object) -> tuple[torch.Tensor, ...]:
    checked = []
    shape = None
    for name, value in depths.items():
        tensor = check_tensor(value, name)
        if tensor.ndim != 3:
            raise ShapeError(f"{name} must have shape (B, H, W); got {format_shape(tensor.shape)}")
        if not tensor.is_floating_point():
            raise DTypeError(f"{name} must be a floating-point depth in metres; got {tensor.dtype}")
        if shape is not None and tensor.shape != shape:
            first = next(iter(depths))
            raise ShapeError(
                f"{name} must have the shape of {first}, {format_shape(shape)}; got "
                f"{format_shape(tensor.shape)}"
            )
        shape = tensor.shape
        checked.append(tensor)
    check_same_device(**dict(zip(depths, checked, strict=True)))
    return tuple(checked)


def vsd(
    depth_test: torch.Tensor,
    depth_est: torch.Tensor,
    depth_gt: torch.Tensor,
    K: torch.Tensor,
    diameter: torch.Tensor | float,
    *,
    taus: Sequence[float] = VSD_TAUS,
    delta: float = VSD_DELTA,
) -> torch.Tensor:
    """VSD, the visible surface discrepancy (BOP19 visibility, ``step`` cost), per tau.

    With ``d`` the distance to the camera centre of each pixel's depth (``z``):
    ``V_gt = (d_gt > 0) & (d_gt - d_test <= delta or d_test == 0)``,
    ``V_est = (d_est > 0) & (d_est - d_test <= delta or d_test == 0) | (V_gt & d_est > 0)``,
    ``e(tau) = (#{V_gt & V_est : |d_gt - d_est| >= tau · diameter} + #(V_gt ^ V_est)) /
    #(V_gt | V_est)``, 1 when the union is empty.

    Args:
        depth_test: (B, H, W) float measured depth of the image, metres, 0 = no measurement.
        depth_est: (B, H, W) float depth of the object alone rendered in the estimated pose
            (0 off the object), metres.
        depth_gt: (B, H, W) float the same in the ground-truth pose.
        K: (3, 3) or (B, 3, 3) intrinsics the depths were made with (pixel centres at
            integer coordinates).
        diameter: a float or (B,) object diameters, metres.
        taus: misalignment tolerances, fractions of the diameter (default :data:`VSD_TAUS`).
        delta: visibility tolerance, metres (default :data:`VSD_DELTA`).

    Returns:
        (B, T) float64 errors in [0, 1], on the depths' device.
    """
    depth_test, depth_est, depth_gt = _check_depths(
        depth_test=depth_test, depth_est=depth_est, depth_gt=depth_gt
    )
    B = depth_test.shape[0]
    device = depth_test.device
    camera = _check_K(K, B, torch.float64, device) if isinstance(K, torch.Tensor) else None
    if camera is None:
        raise DTypeError(f"K must be a tensor; got {type(K).__name__}")
    sizes = torch.as_tensor(diameter, dtype=torch.float64, device=device)
    if sizes.ndim == 0:
        sizes = sizes.expand(B)
    if sizes.shape != (B,):
        raise ShapeError(f"diameter must be a float or have shape ({B},); got {sizes.shape}")
    if not bool((sizes > 0).all()) or not bool(torch.isfinite(sizes).all()):
        raise InputError(f"diameter must be finite and > 0; got {sizes.tolist()}")
    tau = torch.as_tensor(list(taus), dtype=torch.float64, device=device)
    if tau.ndim != 1 or tau.numel() == 0 or not bool((tau > 0).all()):
        raise InputError(f"taus must be a non-empty list of numbers > 0; got {list(taus)}")
    if not (isinstance(delta, int | float) and delta >= 0):
        raise InputError(f"delta must be a number >= 0 (metres); got {delta!r}")
    dist_test = _distance_image(depth_test, camera)
    dist_est = _distance_image(depth_est, camera)
    dist_gt = _distance_image(depth_gt, camera)
    # the visibility test in float32, as the toolkit compares it
    missing = dist_test == 0
    diff_gt = dist_gt.float() - dist_test.float()
    diff_est = dist_est.float() - dist_test.float()
    visib_gt = ((diff_gt <= delta) | missing) & (dist_gt > 0)
    visib_est = (((diff_est <= delta) | missing) & (dist_est > 0)) | (visib_gt & (dist_est > 0))
    inter = visib_gt & visib_est  # (B, H, W)
    union = (visib_gt | visib_est).flatten(1).sum(-1)  # (B,)
    complement = union - inter.flatten(1).sum(-1)
    gap = torch.where(inter, (dist_gt - dist_est).abs(), torch.full_like(dist_gt, -1.0))
    gap = gap.flatten(1) / sizes[:, None]  # (B, H·W), -1 outside the intersection
    costs = (gap[:, None, :] >= tau[None, :, None]).sum(-1)  # (B, T)
    errors = (costs + complement[:, None]).double() / union.clamp_min(1)[:, None].double()
    return torch.where(union[:, None] > 0, errors, torch.ones_like(errors))


def spheres_overlap(t_est: torch.Tensor, t_gt: torch.Tensor, diameter) -> torch.Tensor:
    """(B,) bool: the object's bounding spheres in the two poses overlap,
    ``||t_est - t_gt|| < diameter`` (the toolkit gives MSSD ``inf`` otherwise)."""
    sizes = torch.as_tensor(diameter, dtype=t_est.dtype, device=t_est.device)
    return torch.linalg.vector_norm(t_est - t_gt, dim=-1) < sizes


def sphere_projections_overlap(t_est: torch.Tensor, t_gt: torch.Tensor, diameter) -> torch.Tensor:
    """(B,) bool: the image projections of the two bounding spheres overlap (approximated as
    the toolkit does: the centres' normalised projections closer than ``r (1/z1 + 1/z2)``);
    the toolkit gives VSD 1 otherwise."""
    radius = 0.5 * torch.as_tensor(diameter, dtype=t_est.dtype, device=t_est.device)
    z1, z2 = t_est[:, 2], t_gt[:, 2]
    valid = (z1 != 0) & (z2 != 0)
    z1s, z2s = torch.where(valid, z1, 1.0), torch.where(valid, z2, 1.0)
    gap = torch.linalg.vector_norm(t_est[:, :2] / z1s[:, None] - t_gt[:, :2] / z2s[:, None], dim=-1)
    return valid & (gap < radius * (1.0 / z1s + 1.0 / z2s))


def mspd_thresholds(width: int) -> tuple[float, ...]:
    """BOP19's MSPD thresholds in pixels for an image ``width`` pixels wide:
    :data:`MSPD_THRESHOLDS` ``× width / 640``."""
    if not (isinstance(width, int | np.integer) and width > 0):
        raise InputError(f"width must be a positive integer (pixels); got {width!r}")
    return tuple(th * int(width) / 640.0 for th in MSPD_THRESHOLDS)


def average_recall(errors: torch.Tensor | Sequence[float], thresholds) -> float:
    """The mean over ``thresholds`` of the fraction of errors strictly below each.

    Args:
        errors: (N,) errors, or (N, T) with one column per threshold set (VSD: one per tau,
            each judged against every threshold); ``inf`` (a miss) never passes.
        thresholds: (K,) thresholds, or (N, K) per-sample thresholds (e.g. fractions of each
            sample's diameter, MSPD thresholds per image width).

    Returns:
        the average recall, a fraction in [0, 1].
    """
    values = torch.as_tensor(
        np.asarray(errors, dtype=np.float64)
        if not isinstance(errors, torch.Tensor)
        else errors.detach().cpu().double()
    )
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] == 0:
        raise ShapeError(f"errors must have shape (N,) or (N, T) with N >= 1; got {values.shape}")
    if bool(torch.isnan(values).any()):
        raise InputError("errors contains NaN; mark a miss with inf")
    limits = torch.as_tensor(np.array(thresholds, dtype=np.float64))
    if limits.ndim == 1:
        limits = limits[None].expand(values.shape[0], -1)
    if limits.ndim != 2 or limits.shape[0] != values.shape[0] or limits.shape[1] == 0:
        raise ShapeError(
            f"thresholds must have shape (K,) or ({values.shape[0]}, K); got {tuple(limits.shape)}"
        )
    passed = values[:, :, None] < limits[:, None, :]  # (N, T, K)
    return float(passed.double().mean())


# ----------------------------------------------------------------------------- slow oracles


def mssd_naive(R_est, t_est, R_gt, t_gt, model_points, sym_rotations, sym_translations):
    """Slow oracle of :func:`mssd` for one shared (P, 3) cloud and (S, ...) symmetries."""
    out = []
    for b in range(R_est.shape[0]):
        best = math.inf
        for s in range(sym_rotations.shape[0]):
            worst = 0.0
            for p in model_points.double():
                est = R_est[b].double() @ p + t_est[b].double()
                symmetric = sym_rotations[s].double() @ p + sym_translations[s].double()
                gt = R_gt[b].double() @ symmetric + t_gt[b].double()
                worst = max(worst, float(torch.linalg.vector_norm(est - gt)))
            best = min(best, worst)
        out.append(best)
    return torch.tensor(out, dtype=torch.float64)


def mspd_naive(R_est, t_est, R_gt, t_gt, K, model_points, sym_rotations, sym_translations):
    """Slow oracle of :func:`mspd` for one shared (P, 3) cloud, (3, 3) K, (S, ...) symmetries."""
    K = K.double()

    def project(point):
        image = K @ point
        return image[:2] / image[2]

    out = []
    for b in range(R_est.shape[0]):
        best = math.inf
        for s in range(sym_rotations.shape[0]):
            worst = 0.0
            for p in model_points.double():
                est = project(R_est[b].double() @ p + t_est[b].double())
                symmetric = sym_rotations[s].double() @ p + sym_translations[s].double()
                gt = project(R_gt[b].double() @ symmetric + t_gt[b].double())
                worst = max(worst, float(torch.linalg.vector_norm(est - gt)))
            best = min(best, worst)
        out.append(best)
    return torch.tensor(out, dtype=torch.float64)


def vsd_naive(depth_test, depth_est, depth_gt, K, diameter, taus=VSD_TAUS, delta=VSD_DELTA):
    """Slow oracle of :func:`vsd` for one image: (H, W) depths, (3, 3) K, a float diameter;
    python loops over the pixels. Returns a list of T errors."""
    H, W = depth_test.shape
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))

    def dist(depth, r, c):
        z = float(depth[r, c])
        return math.sqrt(((c - cx) / fx * z) ** 2 + ((r - cy) / fy * z) ** 2 + z * z)

    union, complement, gaps = 0, 0, []
    for r in range(H):
        for c in range(W):
            test, est, gt = (dist(d, r, c) for d in (depth_test, depth_est, depth_gt))
            seen_gt = gt > 0 and (np.float32(gt) - np.float32(test) <= delta or test == 0)
            seen_est = est > 0 and (np.float32(est) - np.float32(test) <= delta or test == 0)
            seen_est = seen_est or (seen_gt and est > 0)
            if seen_gt or seen_est:
                union += 1
            if seen_gt and seen_est:
                gaps.append(abs(gt - est) / diameter)
            elif seen_gt or seen_est:
                complement += 1
    if union == 0:
        return [1.0] * len(taus)
    return [(sum(g >= tau for g in gaps) + complement) / union for tau in taus]
