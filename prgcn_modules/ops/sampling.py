"""Exact farthest point sampling (FPS) on batched, points-last clouds.

Public: :func:`farthest_point_sample` and its oracle :func:`farthest_point_sample_naive`.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .._validation import (
    capturing_graph,
    check_cloud,
    check_finite_valid,
    check_lengths,
    check_positive_int,
    valid_mask,
)
from ..errors import InputError

__all__ = ["farthest_point_sample", "farthest_point_sample_naive"]


def _check_sampling(points, n, lengths, start_index):
    points = check_cloud(points, "points")
    batch, count, _ = points.shape
    lengths = check_lengths(lengths, "lengths", batch=batch, max_len=count, device=points.device)
    n = check_positive_int(n, "n")
    smallest = (
        count if lengths is None or batch == 0 or capturing_graph() else int(lengths.min())
    )
    if n > smallest:
        raise InputError(
            f"n={n} is larger than the valid points available: the smallest valid cloud has "
            f"{smallest} point(s)"
        )
    start_index = check_positive_int(start_index, "start_index", minimum=0)
    if start_index >= smallest:
        raise InputError(
            f"start_index must index a valid point of every cloud, in [0, {smallest - 1}]; got "
            f"{start_index}"
        )
    return points, n, lengths, start_index


def farthest_point_sample(
    points: torch.Tensor,
    n: int,
    *,
    lengths: torch.Tensor | None = None,
    start_index: int = 0,
) -> torch.Tensor:
    """Exact farthest point sampling: ``n`` indices, each the point farthest from those taken.

    The first sample is ``start_index``; each next one maximises the squared Euclidean
    distance to its nearest already-selected point, among the points not yet selected; ties
    go to the lowest index. The result is exactly that of the textbook O(n·N) loop
    (:func:`farthest_point_sample_naive`), computed as one vectorised loop over the ``n``
    steps, batched over B, that keeps a running (B, N) minimum distance: O(B·N) memory.
    On GPU (any non-CPU device) the loop runs in torch without a host synchronisation; on CPU
    the same loop runs in numpy, whose per-operation cost is several times lower than torch's
    for these small steps (measured: 1,024 -> 100 points ~3x, 20,000 -> 1,024 ~2x faster,
    benchmarks/ops.py). Not differentiable (indices); gather the points with
    :func:`~prgcn_modules.ops.gather_points`.

    Args:
        points: ``(B, N, D)`` float32/float64 cloud (coordinates in metres, or features).
        n: samples per cloud, ``1 <= n <= min(lengths)`` (``N`` without lengths).
        lengths: optional ``(B,)`` integer valid counts; padded points are never sampled and
            may hold anything.
        start_index: index of the first sample in every cloud, ``< min(lengths)``.

    Returns:
        ``(B, n)`` int64 distinct indices into ``points``, in selection order.
    """
    points, n, lengths, start_index = _check_sampling(points, n, lengths, start_index)
    batch, count, _ = points.shape
    valid = valid_mask(lengths, batch, count, points.device)
    check_finite_valid(points, valid, "points")
    with torch.no_grad():
        coords = points.detach().transpose(1, 2)  # (B, D, N): each coordinate contiguous
        if valid is not None:
            coords = coords.masked_fill(~valid[:, None, :], 0)
        if points.device.type == "cpu" and not capturing_graph():
            if coords.dtype not in (torch.float32, torch.float64):
                coords = coords.float()
            valid_np = None if valid is None else valid.numpy()
            return torch.from_numpy(
                _fps_numpy(coords.contiguous().numpy(), n, start_index, valid_np)
            )
        return _fps_torch(coords.contiguous(), n, start_index, valid)


def _fps_torch(
    coords: torch.Tensor, n: int, start_index: int, valid: torch.Tensor | None
) -> torch.Tensor:
    """The FPS loop in torch: ``coords (B, D, N)`` -> ``(B, n)`` int64."""
    batch, dim, count = coords.shape
    # Selected and padded points sit at -1 so argmax never takes them again.
    nearest = torch.full((batch, count), math.inf, dtype=coords.dtype, device=coords.device)
    if valid is not None:
        nearest.masked_fill_(~valid, -1.0)
    current = torch.full((batch, 1), start_index, dtype=torch.int64, device=coords.device)
    taken = [current]
    diff = torch.empty_like(coords)
    dist = torch.empty(batch, count, dtype=coords.dtype, device=coords.device)
    for _ in range(n - 1):
        centre = coords.gather(2, current[:, None, :].expand(batch, dim, 1))  # (B, D, 1)
        torch.sub(coords, centre, out=diff)
        diff.square_()
        torch.sum(diff, dim=1, out=dist)
        torch.minimum(nearest, dist, out=nearest)
        nearest.scatter_(1, current, -1.0)
        current = nearest.argmax(dim=1, keepdim=True)
        taken.append(current)
    return torch.cat(taken, dim=1)


def _fps_numpy(
    coords: np.ndarray, n: int, start_index: int, valid: np.ndarray | None
) -> np.ndarray:
    """The same loop in numpy: ``coords (B, D, N)`` -> ``(B, n)`` int64."""
    batch, dim, count = coords.shape
    nearest = np.full((batch, count), np.inf, dtype=coords.dtype)
    if valid is not None:
        nearest[~valid] = -1.0
    rows = np.arange(batch)
    out = np.empty((batch, n), dtype=np.int64)
    current = np.full(batch, start_index, dtype=np.int64)
    diff = np.empty_like(coords)
    dist = np.empty((batch, count), dtype=coords.dtype)
    for step in range(n):
        out[:, step] = current
        if step == n - 1:
            break
        centre = coords[rows, :, current]  # (B, D)
        np.subtract(coords, centre[:, :, None], out=diff)
        np.square(diff, out=diff)
        np.sum(diff, axis=1, out=dist)
        np.minimum(nearest, dist, out=nearest)
        nearest[rows, current] = -1.0
        current = nearest.argmax(axis=1)
    return out


def farthest_point_sample_naive(
    points: torch.Tensor,
    n: int,
    *,
    lengths: torch.Tensor | None = None,
    start_index: int = 0,
) -> torch.Tensor:
    """Slow oracle of :func:`farthest_point_sample`: the textbook loop in pure python."""
    points, n, lengths, start_index = _check_sampling(points, n, lengths, start_index)
    batch, count, _ = points.shape
    result = []
    for b in range(batch):
        size = count if lengths is None else int(lengths[b])
        cloud = points[b, :size].tolist()
        chosen = [start_index]
        nearest = [math.inf] * size
        for _ in range(n - 1):
            last = cloud[chosen[-1]]
            best, best_dist = -1, -1.0
            for i, p in enumerate(cloud):
                d = sum((a - c) ** 2 for a, c in zip(p, last, strict=True))
                nearest[i] = min(nearest[i], d)
                if i not in chosen and nearest[i] > best_dist:
                    best, best_dist = i, nearest[i]
            chosen.append(best)
        result.append(chosen)
    return torch.tensor(result, dtype=torch.int64, device=points.device).view(batch, n)
