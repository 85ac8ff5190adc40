"""Rotations, rigid transforms, the pinhole camera, and the least-squares rigid fit.

Convention (a silent trap in this field, pinned by tests):

- Quaternions are ``(w, x, y, z)``, real part first; ``q`` and ``-q`` are the same rotation.
  :func:`matrix_to_quaternion` returns the canonical sign ``w >= 0`` (for ``w == 0``, the first
  non-zero of ``x, y, z`` is positive).
- A pose maps object to camera coordinates: ``p_cam = R @ p_obj + t``.
- The camera is OpenCV's: x right, y down, z forward; ``K = [[fx, 0, cx], [0, fy, cy],
  [0, 0, 1]]``; pixel ``(u, v)`` is (column, row) and the centre of pixel ``(u, v)`` lies at
  the integer coordinates ``(u, v)``: ``u = fx·x/z + cx``, ``v = fy·y/z + cy``.
- Units are metres; depth maps are converted to metres by ``depth_scale``.

Public: :func:`quaternion_to_matrix`, :func:`matrix_to_quaternion`, :func:`transform_points`,
:func:`backproject`, :func:`project_points`, :func:`rigid_fit`, and the slow oracles
``*_naive`` of each.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .._validation import (
    capturing_graph,
    check_cloud,
    check_finite,
    check_floating,
    check_same_device,
    check_tensor,
    checking_values,
    format_shape,
)
from ..errors import DTypeError, InputError, ShapeError

__all__ = [
    "quaternion_to_matrix",
    "quaternion_to_matrix_naive",
    "matrix_to_quaternion",
    "matrix_to_quaternion_naive",
    "transform_points",
    "transform_points_naive",
    "backproject",
    "backproject_naive",
    "project_points",
    "project_points_naive",
    "rigid_fit",
    "rigid_fit_naive",
]


# --------------------------------------------------------------------------------------------
# quaternions


def _check_quaternion(quaternion: object) -> torch.Tensor:
    quaternion = check_tensor(quaternion, "quaternion")
    if quaternion.ndim < 1 or quaternion.shape[-1] != 4:
        raise ShapeError(
            f"quaternion must have shape (..., 4) as (w, x, y, z); got "
            f"{format_shape(quaternion.shape)}"
        )
    check_floating(quaternion, "quaternion")
    check_finite(quaternion, "quaternion")
    return quaternion


def _check_rotation(rotation: object, name: str = "rotation") -> torch.Tensor:
    rotation = check_tensor(rotation, name)
    if rotation.ndim < 2 or rotation.shape[-2:] != (3, 3):
        raise ShapeError(f"{name} must have shape (..., 3, 3); got {format_shape(rotation.shape)}")
    check_floating(rotation, name)
    check_finite(rotation, name)
    return rotation


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of unit quaternions ``(w, x, y, z)``.

    Args:
        quaternion: ``(..., 4)`` floating ``(w, x, y, z)``, real part first. It is normalised
            first, so any non-zero scale is accepted; ``q`` and ``-q`` give the same matrix.

    Returns:
        ``(..., 3, 3)`` rotation matrices (orthonormal, det +1) in the input dtype,
        differentiable with respect to ``quaternion``.

    Raises:
        InputError: a zero (or non-finite) quaternion, which names no rotation.
    """
    quaternion = _check_quaternion(quaternion)
    norm = torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    tiny = torch.finfo(quaternion.dtype).tiny
    if quaternion.numel() and not capturing_graph() and bool((norm <= tiny).any()):
        bad = int((norm <= torch.finfo(quaternion.dtype).tiny).sum())
        raise InputError(
            f"quaternion contains {bad} zero quaternion(s): a rotation needs a non-zero norm"
        )
    w, x, y, z = (quaternion / norm).unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).view(*quaternion.shape[:-1], 3, 3)


def matrix_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(w, x, y, z)`` of rotation matrices, canonical sign ``w >= 0``.

    Shepperd's method: of the four equivalent formulas, each row uses the one whose pivot
    (``4w²``, ``4x²``, ``4y²`` or ``4z²`` read off the diagonal) is largest, so no division by a
    small number happens for any rotation (180° turns included). The pivot of the chosen branch
    is at least 1; the others are clamped before the square root, so gradients stay finite.

    Args:
        rotation: ``(..., 3, 3)`` rotation matrices (orthonormal, det +1). A slightly
            non-orthonormal input gives the normalised quaternion of the formulas.

    Returns:
        ``(..., 4)`` unit quaternions ``(w, x, y, z)`` with ``w >= 0`` (for ``w == 0`` the
        first non-zero of ``x, y, z`` is positive), in the input dtype.
    """
    rotation = _check_rotation(rotation)
    r = rotation
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    pivots = torch.stack(
        (1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22),
        dim=-1,
    )  # (..., 4): 4w², 4x², 4y², 4z²
    half = 0.5 * pivots.clamp(min=0.1).sqrt()  # |w|, |x|, |y|, |z| where the pivot is chosen
    quarter = 0.25 / half
    candidates = torch.stack(
        (
            torch.stack((half[..., 0], (r21 - r12) * quarter[..., 0],
                         (r02 - r20) * quarter[..., 0], (r10 - r01) * quarter[..., 0]), -1),
            torch.stack(((r21 - r12) * quarter[..., 1], half[..., 1],
                         (r01 + r10) * quarter[..., 1], (r02 + r20) * quarter[..., 1]), -1),
            torch.stack(((r02 - r20) * quarter[..., 2], (r01 + r10) * quarter[..., 2],
                         half[..., 2], (r12 + r21) * quarter[..., 2]), -1),
            torch.stack(((r10 - r01) * quarter[..., 3], (r02 + r20) * quarter[..., 3],
                         (r12 + r21) * quarter[..., 3], half[..., 3]), -1),
        ),
        dim=-2,
    )  # (..., 4 branches, 4 components)  # fmt: skip
    branch = pivots.argmax(dim=-1)  # (...)
    index = branch[..., None, None].expand(*branch.shape, 1, 4)
    quaternion = candidates.gather(-2, index).squeeze(-2)
    quaternion = quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    return _canonical_sign(quaternion)


def _canonical_sign(quaternion: torch.Tensor) -> torch.Tensor:
    """Flip ``q`` to ``-q`` where the first non-zero component is negative."""
    sign = torch.zeros_like(quaternion[..., 0])
    for component in quaternion.detach().unbind(-1):
        sign = torch.where(sign == 0, torch.sign(component), sign)
    return quaternion * torch.where(sign < 0, -1.0, 1.0).to(quaternion.dtype)[..., None]


def quaternion_to_matrix_naive(quaternion: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`quaternion_to_matrix`: the Hamilton product ``q v q*`` applied to
    each basis vector, one quaternion at a time."""

    def hamilton(a, b):
        aw, ax, ay, az = a
        bw, bx, by, bz = b
        return (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        )

    flat = quaternion.reshape(-1, 4)
    out = []
    for q in flat.tolist():
        n = math.sqrt(sum(c * c for c in q))
        q = [c / n for c in q]
        conj = (q[0], -q[1], -q[2], -q[3])
        columns = []
        for axis in range(3):
            v = [0.0, 0.0, 0.0, 0.0]
            v[axis + 1] = 1.0
            columns.append(hamilton(hamilton(q, v), conj)[1:])
        out.append([[columns[c][r] for c in range(3)] for r in range(3)])
    return torch.tensor(out, dtype=quaternion.dtype).view(*quaternion.shape[:-1], 3, 3)


def matrix_to_quaternion_naive(rotation: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`matrix_to_quaternion`, by another route (Bar-Itzhack): the unit
    eigenvector of the largest eigenvalue of a symmetric 4×4 matrix built from ``R``, one
    matrix at a time in float64, then the canonical sign."""
    flat = rotation.detach().reshape(-1, 3, 3).to(torch.float64).cpu().numpy()
    out = []
    for r in flat:
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
        k = (
            np.array(
                [
                    [r00 - r11 - r22, r10 + r01, r20 + r02, r21 - r12],
                    [r10 + r01, r11 - r00 - r22, r21 + r12, r02 - r20],
                    [r20 + r02, r21 + r12, r22 - r00 - r11, r10 - r01],
                    [r21 - r12, r02 - r20, r10 - r01, r00 + r11 + r22],
                ]
            )
            / 3.0
        )
        _, vectors = np.linalg.eigh(k)
        x, y, z, w = vectors[:, -1]
        q = [w, x, y, z]
        for c in q:
            if c != 0:
                if c < 0:
                    q = [-v for v in q]
                break
        out.append(q)
    result = torch.tensor(np.array(out).reshape(-1, 4), dtype=rotation.dtype)
    return result.view(*rotation.shape[:-2], 4)


# --------------------------------------------------------------------------------------------
# rigid transforms


def _check_pose(points: object, rotation: object, translation: object):
    points = check_tensor(points, "points")
    batched = points.ndim == 3
    points = check_cloud(points, "points", dim=3) if batched else _check_points_2d(points)
    rotation = check_tensor(rotation, "R")
    translation = check_tensor(translation, "t")
    want_r, want_t = ((points.shape[0], 3, 3), (points.shape[0], 3)) if batched else ((3, 3), (3,))
    if tuple(rotation.shape) != want_r:
        raise ShapeError(
            f"R must have shape {format_shape(want_r)} for points of shape "
            f"{format_shape(points.shape)}; got {format_shape(rotation.shape)}"
        )
    if tuple(translation.shape) != want_t:
        hint = ": a (B, 3, 1) column? use t[..., 0]" if translation.shape[-1:] == (1,) else ""
        raise ShapeError(
            f"t must have shape {format_shape(want_t)} for points of shape "
            f"{format_shape(points.shape)}; got {format_shape(translation.shape)}{hint}"
        )
    for name, tensor in (("R", rotation), ("t", translation)):
        check_floating(tensor, name)
        if tensor.dtype != points.dtype:
            raise DTypeError(
                f"{name} must have the dtype of points ({points.dtype}); got {tensor.dtype}"
            )
    check_same_device(points=points, R=rotation, t=translation)
    return points, rotation, translation


def _check_points_2d(points: torch.Tensor) -> torch.Tensor:
    if points.ndim != 2 or points.shape[-1] != 3:
        hint = ": looks channels-first" if points.ndim == 2 and points.shape[0] == 3 else ""
        raise ShapeError(
            f"points must have shape (B, N, 3) or (N, 3); got {format_shape(points.shape)}{hint}"
        )
    check_floating(points, "points")
    return points


def transform_points(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Apply a rigid pose: ``p_cam = R @ p_obj + t`` for every point.

    Args:
        points: ``(B, N, 3)`` (or unbatched ``(N, 3)``) points in metres, object frame.
        R: ``(B, 3, 3)`` (or ``(3, 3)``) rotations, same dtype and device.
        t: ``(B, 3)`` (or ``(3,)``) translations in metres.

    Returns:
        ``(B, N, 3)`` (or ``(N, 3)``) transformed points, differentiable in all inputs.
    """
    points, R, t = _check_pose(points, R, t)
    return points @ R.transpose(-1, -2) + t.unsqueeze(-2)


def transform_points_naive(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`transform_points`: ``R @ p + t`` one point at a time."""
    if points.ndim == 2:
        return transform_points_naive(points[None], R[None], t[None])[0]
    rows = [
        R[b] @ points[b, i] + t[b] for b in range(points.shape[0]) for i in range(points.shape[1])
    ]
    if not rows:
        return points.clone()
    return torch.stack(rows).view(points.shape)


# --------------------------------------------------------------------------------------------
# pinhole camera


def _check_intrinsics(K: object, batch: int | None, dtype: torch.dtype | None = None):
    K = check_tensor(K, "K")
    ok = K.shape == (3, 3) or (batch is not None and K.shape == (batch, 3, 3))
    if not ok:
        want = "(3, 3)" if batch is None else f"(3, 3) or ({batch}, 3, 3)"
        raise ShapeError(f"K must have shape {want}; got {format_shape(K.shape)}")
    check_floating(K, "K")
    if dtype is not None and K.dtype != dtype:
        raise DTypeError(f"K must have the dtype of points ({dtype}); got {K.dtype}")
    check_finite(K, "K")
    pattern = torch.tensor(
        [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.0]], dtype=K.dtype, device=K.device
    )  # 1 where K may hold anything
    expected = torch.tensor(
        [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=K.dtype, device=K.device
    )
    wrong = (K * (1 - pattern) != expected).flatten(-2).any(-1)  # () or (B,)
    if bool(wrong.any()):
        bad = K if K.ndim == 2 else K[int(torch.nonzero(wrong)[0, 0])]
        raise InputError(
            "K must be a pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew); got "
            f"{bad.tolist()}: is it transposed, or a 3×4 projection?"
        )
    if not bool(((K[..., 0, 0] > 0) & (K[..., 1, 1] > 0)).all()):
        raise InputError(
            f"K must have positive focal lengths fx = K[0, 0], fy = K[1, 1]; got "
            f"fx={K[..., 0, 0].tolist()}, fy={K[..., 1, 1].tolist()}"
        )
    return K


def backproject(
    depth: torch.Tensor,
    K: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    depth_scale: float = 1.0,
) -> torch.Tensor:
    """Camera-frame 3-D points of a depth map (OpenCV pinhole).

    ``z = depth · depth_scale``, ``x = (u − cx)·z/fx``, ``y = (v − cy)·z/fy`` with ``u`` the
    column and ``v`` the row, pixel centres at integer ``(u, v)``. A pixel is *valid* when its
    depth is finite and > 0 (zero depth is missing).

    Args:
        depth: ``(H, W)`` or ``(B, H, W)`` raw depth values, any integer or floating dtype
            (e.g. uint16 as stored by BOP).
        K: ``(3, 3)`` or ``(B, 3, 3)`` float32/float64 intrinsics; the result has K's dtype.
        mask: optional ``(H, W)`` bool, unbatched depth only: select pixels instead of
            returning the map.
        depth_scale: positive factor from raw values to **metres** (BOP: its
            ``depth_scale / 1000``).

    Returns:
        Without ``mask``: the xyz map ``(..., H, W, 3)`` in metres, zeros at invalid pixels.
        With ``mask``: ``(M, 3)`` points of the pixels where ``mask`` is True and the depth is
        valid, in row-major order (the order of ``torch.nonzero``), so they pair with the
        flattened pixel indices ``v * W + u`` of the same selection.
    """
    depth = check_tensor(depth, "depth")
    if depth.ndim not in (2, 3):
        raise ShapeError(
            f"depth must have shape (H, W) or (B, H, W); got {format_shape(depth.shape)}"
        )
    if depth.dtype == torch.bool or depth.is_complex():
        raise DTypeError(f"depth must be an integer or floating tensor; got {depth.dtype}")
    batch = depth.shape[0] if depth.ndim == 3 else None
    K = _check_intrinsics(K, batch)
    if depth.ndim == 2 and K.ndim == 3:
        raise ShapeError(
            f"K must have shape (3, 3) for an unbatched depth; got {format_shape(K.shape)}"
        )
    if (
        isinstance(depth_scale, bool)
        or not isinstance(depth_scale, (int, float))
        or not (math.isfinite(depth_scale) and depth_scale > 0)
    ):
        raise InputError(f"depth_scale must be a positive finite number; got {depth_scale!r}")
    check_same_device(depth=depth, K=K, mask=mask)
    height, width = depth.shape[-2:]
    if mask is not None:
        mask = check_tensor(mask, "mask")
        if depth.ndim != 2:
            raise InputError(
                "mask needs an unbatched (H, W) depth (the selected counts differ per image); "
                f"got depth of shape {format_shape(depth.shape)}: loop over the batch"
            )
        if mask.dtype != torch.bool:
            raise DTypeError(f"mask must be a bool tensor; got {mask.dtype}")
        if mask.shape != depth.shape:
            raise ShapeError(
                f"mask must have the shape of depth {format_shape(depth.shape)}; "
                f"got {format_shape(mask.shape)}"
            )

    z = depth.to(K.dtype) * depth_scale
    valid = torch.isfinite(z) & (z > 0)
    z = torch.where(valid, z, z.new_zeros(()))
    fx, fy = K[..., 0, 0], K[..., 1, 1]
    cx, cy = K[..., 0, 2], K[..., 1, 2]
    if depth.ndim == 3:  # (B,) -> (B, 1, 1) to broadcast over the image
        fx, fy, cx, cy = (
            c.reshape(-1, 1, 1).expand(depth.shape[0], 1, 1) for c in (fx, fy, cx, cy)
        )
    if mask is not None:
        rows, cols = torch.nonzero(mask & valid, as_tuple=True)
        z_sel = z[rows, cols]
        x = (cols.to(K.dtype) - cx) * z_sel / fx
        y = (rows.to(K.dtype) - cy) * z_sel / fy
        return torch.stack((x, y, z_sel), dim=-1)
    u = torch.arange(width, dtype=K.dtype, device=K.device)
    v = torch.arange(height, dtype=K.dtype, device=K.device)[:, None]
    x = (u - cx) * z / fx
    y = (v - cy) * z / fy
    return torch.stack((x, y, z), dim=-1)


def backproject_naive(
    depth: torch.Tensor,
    K: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    depth_scale: float = 1.0,
) -> torch.Tensor:
    """Slow oracle of :func:`backproject`: a python loop over every pixel."""
    if depth.ndim == 3:
        Ks = K if K.ndim == 3 else K.expand(depth.shape[0], 3, 3)
        maps = [
            backproject_naive(d, k, depth_scale=depth_scale) for d, k in zip(depth, Ks, strict=True)
        ]
        return torch.stack(maps) if maps else torch.zeros(*depth.shape, 3, dtype=K.dtype)
    height, width = depth.shape
    (fx, _, cx), (_, fy, cy), _ = K.tolist()
    values = depth.tolist()
    grid, picked = [], []
    for v in range(height):
        row = []
        for u in range(width):
            z = float(values[v][u]) * depth_scale
            point = (
                [(u - cx) * z / fx, (v - cy) * z / fy, z]
                if z > 0 and math.isfinite(z)
                else [0.0, 0.0, 0.0]
            )
            row.append(point)
            if mask is not None and bool(mask[v, u]) and point[2] > 0:
                picked.append(point)
        grid.append(row)
    if mask is not None:
        return torch.tensor(picked, dtype=K.dtype).reshape(-1, 3)
    return torch.tensor(grid, dtype=K.dtype).reshape(height, width, 3)


def project_points(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates of camera-frame points (OpenCV pinhole), the inverse of
    :func:`backproject`: ``u = fx·x/z + cx``, ``v = fy·y/z + cy``.

    Args:
        points: ``(B, N, 3)`` or ``(N, 3)`` camera-frame points in metres, float32/float64.
        K: ``(3, 3)`` or (batched points only) ``(B, 3, 3)`` intrinsics of the same dtype.

    Returns:
        ``(..., N, 2)`` pixel coordinates ``(u, v)`` (column, row), differentiable.

    Raises:
        InputError: a point with ``z <= 0`` (behind or on the camera plane) or a non-finite
            coordinate. Such a point has no pixel; the error names how many and the first.
    """
    points = check_tensor(points, "points")
    if points.ndim == 3:
        points = check_cloud(points, "points", dim=3)
        batch = points.shape[0]
    else:
        points = _check_points_2d(points)
        batch = None
    K = _check_intrinsics(K, batch, points.dtype)
    check_same_device(points=points, K=K)
    check_finite(points, "points")
    z = points[..., 2]
    behind = z <= 0
    if bool(behind.any()):
        first = tuple(int(i) for i in torch.nonzero(behind)[0])
        raise InputError(
            f"points must lie in front of the camera (z > 0); {int(behind.sum())} point(s) have "
            f"z <= 0, the first at index {first} with z = {float(z[first])}"
        )
    if K.ndim == 3:
        fx, fy, cx, cy = (c[:, None] for c in (K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]))
    else:
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u = fx * points[..., 0] / z + cx
    v = fy * points[..., 1] / z + cy
    return torch.stack((u, v), dim=-1)


def project_points_naive(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`project_points`: ``K @ p`` divided by its last entry, per point."""
    if points.ndim == 2:
        return project_points_naive(points[None], K if K.ndim == 3 else K[None])[0]
    Ks = K if K.ndim == 3 else K.expand(points.shape[0], 3, 3)
    rows = []
    for b in range(points.shape[0]):
        for i in range(points.shape[1]):
            h = Ks[b] @ points[b, i]
            rows.append(h[:2] / h[2])
    if not rows:
        return points.new_zeros(*points.shape[:-1], 2)
    return torch.stack(rows).view(*points.shape[:-1], 2)


# --------------------------------------------------------------------------------------------
# least-squares rigid fit


def _check_fit(src: object, dst: object, weights: object):
    src = check_cloud(src, "src", dim=3)
    dst = check_cloud(dst, "dst", dim=3)
    if src.shape != dst.shape:
        raise ShapeError(
            f"src and dst must have the same shape (B, N, 3) (corresponding points); got "
            f"{format_shape(src.shape)} and {format_shape(dst.shape)}"
        )
    if src.dtype != dst.dtype:
        raise DTypeError(f"src and dst must have the same dtype; got {src.dtype} and {dst.dtype}")
    if src.shape[1] == 0:
        raise InputError("src and dst must hold at least one point; got N = 0")
    check_same_device(src=src, dst=dst, weights=weights)
    check_finite(src, "src")
    check_finite(dst, "dst")
    if weights is not None:
        weights = check_tensor(weights, "weights")
        if weights.shape != src.shape[:2]:
            raise ShapeError(
                f"weights must have shape {format_shape(src.shape[:2])} (B, N); "
                f"got {format_shape(weights.shape)}"
            )
        check_floating(weights, "weights")
        check_finite(weights, "weights")
        if not checking_values():  # a value check: steps aside while a graph is captured
            return src, dst, weights
        if weights.numel() and bool((weights < 0).any()):
            raise InputError(f"weights must be >= 0; got a minimum of {float(weights.min())}")
        total = weights.sum(dim=1)
        if total.numel() and bool((total <= 0).any()):
            empty = torch.nonzero(total <= 0)[:, 0].tolist()
            raise InputError(
                f"weights must have a positive sum in every batch element; batch element(s) "
                f"{empty} sum to 0"
            )
    return src, dst, weights


def rigid_fit(
    src: torch.Tensor, dst: torch.Tensor, *, weights: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares rigid transform: ``argmin_{R, t} sum_i w_i ||R src_i + t − dst_i||²``.

    Weighted Kabsch/Umeyama (no scale): centre both clouds on their weighted centroids, take
    the SVD ``U S Vᵀ`` of the weighted cross-covariance ``Σ w_i (dst_i − d̄)(src_i − s̄)ᵀ``,
    and ``R = U diag(1, 1, det(U Vᵀ)) Vᵀ``: the sign fix keeps ``det R = +1`` even when the
    best orthogonal fit is a reflection (e.g. noisy or planar correspondences);
    ``t = d̄ − R s̄``. Computed in float64, returned in the input dtype.

    Args:
        src: ``(B, N, 3)`` points (object frame, metres).
        dst: ``(B, N, 3)`` the corresponding points (camera frame, metres).
        weights: optional ``(B, N)`` non-negative weights, a positive sum per batch element;
            zero weights remove outliers.

    Returns:
        ``(R (B, 3, 3), t (B, 3))`` with ``dst ≈ R @ src + t``. Unique when the weighted
        points span a plane or more (3+ non-collinear points); otherwise a valid rotation
        that fits equally well.
    """
    src, dst, weights = _check_fit(src, dst, weights)
    dtype = src.dtype
    src64, dst64 = src.to(torch.float64), dst.to(torch.float64)
    if weights is None:
        w = torch.full(src.shape[:2], 1.0 / src.shape[1], dtype=torch.float64, device=src.device)
    else:
        w = weights.to(torch.float64)
        w = w / w.sum(dim=1, keepdim=True)
    src_mean = (w[..., None] * src64).sum(1)  # (B, 3)
    dst_mean = (w[..., None] * dst64).sum(1)
    cov = (dst64 - dst_mean[:, None]).transpose(1, 2) @ (w[..., None] * (src64 - src_mean[:, None]))
    u, _, vh = torch.linalg.svd(cov)  # cov = U S Vᵀ, (B, 3, 3)
    det = torch.linalg.det(u @ vh)
    fix = torch.ones(src.shape[0], 3, dtype=torch.float64, device=src.device)
    fix[:, 2] = torch.where(det < 0, -1.0, 1.0)
    rotation = u @ (fix[..., None] * vh)
    translation = dst_mean - (rotation @ src_mean[..., None])[..., 0]
    return rotation.to(dtype), translation.to(dtype)


def rigid_fit_naive(
    src: torch.Tensor, dst: torch.Tensor, *, weights: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Slow oracle of :func:`rigid_fit`, by another route: Horn's closed-form quaternion
    method (the rotation is the top eigenvector of a symmetric 4×4 matrix, so it is a proper
    rotation by construction), one batch element at a time in float64 numpy."""
    rotations, translations = [], []
    for b in range(src.shape[0]):
        s = src[b].detach().to(torch.float64).cpu().numpy()
        d = dst[b].detach().to(torch.float64).cpu().numpy()
        w = (
            np.ones(len(s))
            if weights is None
            else weights[b].detach().to(torch.float64).cpu().numpy()
        )
        w = w / w.sum()
        s_mean, d_mean = w @ s, w @ d
        m = ((s - s_mean) * w[:, None]).T @ (d - d_mean)  # M[a, b] = Σ w s_a d_b
        (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = m
        n = np.array(
            [
                [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
            ]
        )
        _, vectors = np.linalg.eigh(n)
        q = torch.tensor(vectors[:, -1], dtype=torch.float64)
        r = quaternion_to_matrix_naive(q[None])[0].numpy()
        rotations.append(r)
        translations.append(d_mean - r @ s_mean)
    rotation = torch.tensor(np.array(rotations).reshape(-1, 3, 3), dtype=src.dtype)
    translation = torch.tensor(np.array(translations).reshape(-1, 3), dtype=src.dtype)
    return rotation, translation
