"""PointNet++ neighbourhoods on batched, points-last clouds: ball query, grouping, three-NN
interpolation.

Public: :func:`ball_query`, :func:`group_points`, :func:`three_nn`, :func:`three_interpolate`,
and their slow oracles :func:`ball_query_naive`, :func:`group_points_naive`,
:func:`three_nn_naive`, :func:`three_interpolate_naive`. Farthest point sampling and the plain
gathers are :func:`~prgcn_modules.ops.farthest_point_sample`,
:func:`~prgcn_modules.ops.gather_points` and :func:`~prgcn_modules.ops.knn_gather`.

Semantics follow PointNet++ (Qi et al., NeurIPS 2017) and its CUDA kernels as PVN3D ships them:

- ball query: the first ``nsample`` points **in index order** whose squared distance to the
  centre is strictly below ``radius²`` (not the nearest ones), the rest of the row padded with
  the first index found; a centre with no point in its ball gets index 0 everywhere, and
  ``count`` says so (PointNet++ returns the zeros silently).
- three-NN interpolation: each query takes its 3 nearest points, weights ``1 / (d + eps)``
  normalised to sum 1 with ``d`` the Euclidean (not squared) distance, ``eps = 1e-8``.

Memory: the ball query runs over chunks of centres, at most ``BALL_CHUNK_ELEMENTS`` (2**22)
distances at once, so a scene of 12,288 points never holds an ``N × N`` matrix; three-NN uses
:func:`~prgcn_modules.ops.knn_points` (k-d tree on CPU, chunked brute force elsewhere) and the
interpolation sums three ``(B, P, C)`` gathers (no ``(B, P, 3, C)`` tensor).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from .._validation import check_lengths, check_positive_int, check_same_device, format_shape
from ..errors import DTypeError, InputError, ShapeError
from ._common import check_cloud, check_finite_valid, check_index, check_index_range, valid_mask
from .knn import gather_unchecked, knn_points, knn_points_naive

__all__ = [
    "BallQuery",
    "ThreeNN",
    "BALL_CHUNK_ELEMENTS",
    "THREE_NN_EPS",
    "ball_query",
    "ball_query_naive",
    "group_points",
    "group_points_naive",
    "three_nn",
    "three_nn_naive",
    "three_interpolate",
    "three_interpolate_naive",
]

BALL_CHUNK_ELEMENTS = 1 << 22
"""Most centre-to-point distances the ball query holds at once (a (B, chunk, N) block)."""
THREE_NN_EPS = 1e-8
"""PointNet++'s ``eps`` in the inverse-distance weights ``1 / (d + eps)``."""


class BallQuery(NamedTuple):
    """Result of :func:`ball_query`.

    Attributes:
        idx: ``(B, P, nsample)`` int64 indices into ``points``: the first ``count`` entries
            are the in-ball points in index order, the rest repeat the first one (0 when the
            ball is empty).
        count: ``(B, P)`` int64 in-ball points found, at most ``nsample``.
    """

    idx: torch.Tensor
    count: torch.Tensor


class ThreeNN(NamedTuple):
    """Result of :func:`three_nn`.

    Attributes:
        distances: ``(B, P, 3)`` **Euclidean** (not squared) distances to the 3 nearest
            points, ascending; differentiable.
        idx: ``(B, P, 3)`` int64 indices into ``points``.
        weights: ``(B, P, 3)`` ``1 / (d + eps)`` normalised to sum 1 per row; differentiable.
    """

    distances: torch.Tensor
    idx: torch.Tensor
    weights: torch.Tensor


# --------------------------------------------------------------------------------------------
# checks


def _check_centres_points(centres, points, centre_name="centres"):
    points = check_cloud(points, "points", dim=3)
    centres = check_cloud(centres, centre_name, dim=3)
    if centres.shape[0] != points.shape[0]:
        raise ShapeError(
            f"{centre_name} and points must have the same batch size B; got "
            f"{centres.shape[0]} and {points.shape[0]}"
        )
    if centres.dtype != points.dtype:
        raise DTypeError(
            f"{centre_name} and points must have the same dtype; got {centres.dtype} and "
            f"{points.dtype}"
        )
    check_same_device(points=points, **{centre_name: centres})
    return centres, points


def _check_radius(radius: object) -> float:
    if (
        isinstance(radius, bool)
        or not isinstance(radius, (int, float))
        or not (math.isfinite(radius) and radius > 0)
    ):
        raise InputError(f"radius must be a positive finite length in metres; got {radius!r}")
    return float(radius)


def _check_ball_args(centres, points, radius, nsample, centre_lengths, point_lengths):
    centres, points = _check_centres_points(centres, points)
    radius = _check_radius(radius)
    nsample = check_positive_int(nsample, "nsample")
    batch, num_centres, _ = centres.shape
    count = points.shape[1]
    centre_lengths = check_lengths(
        centre_lengths, "centre_lengths", batch=batch, max_len=num_centres, device=centres.device
    )
    point_lengths = check_lengths(
        point_lengths, "point_lengths", batch=batch, max_len=count, device=points.device
    )
    smallest = count if point_lengths is None or batch == 0 else int(point_lengths.min())
    if smallest < 1:
        raise InputError(
            "points must hold at least one valid point per cloud (index 0 pads empty balls); "
            f"the smallest valid cloud has {smallest}"
        )
    check_finite_valid(points, valid_mask(point_lengths, batch, count, points.device), "points")
    check_finite_valid(
        centres, valid_mask(centre_lengths, batch, num_centres, centres.device), "centres"
    )
    return centres, points, radius, nsample, centre_lengths, point_lengths


# --------------------------------------------------------------------------------------------
# ball query


def ball_query(
    centres: torch.Tensor,
    points: torch.Tensor,
    radius: float,
    nsample: int,
    *,
    centre_lengths: torch.Tensor | None = None,
    point_lengths: torch.Tensor | None = None,
) -> BallQuery:
    """PointNet++ ball query: for each centre, up to ``nsample`` points within ``radius``.

    A point belongs to the ball when ``Σ_d (point_d − centre_d)² < radius²`` (strict, computed
    in the input dtype in that order). The ball keeps the first ``nsample`` such points in
    index order (PointNet++'s rule: not the nearest), and pads the row with the first one.

    Args:
        centres: ``(B, P, 3)`` float32/float64 ball centres (e.g. FPS samples), metres.
        points: ``(B, N, 3)`` the cloud searched, same dtype and device.
        radius: ball radius, metres, > 0.
        nsample: entries per row.
        centre_lengths: optional ``(B,)`` valid centres; padded rows get ``idx = 0``,
            ``count = 0``.
        point_lengths: optional ``(B,)`` valid points (at least 1); padded points are never
            in a ball and may hold anything.

    Returns:
        :class:`BallQuery` ``(idx (B, P, nsample) int64, count (B, P) int64)``. Not
        differentiable (indices); gather with :func:`group_points`.

    Raises:
        ShapeError, DTypeError, DeviceError: malformed arguments.
        InputError: a non-positive radius or nsample, an empty valid cloud, a non-finite
            valid point or centre.
    """
    centres, points, radius, nsample, centre_lengths, point_lengths = _check_ball_args(
        centres, points, radius, nsample, centre_lengths, point_lengths
    )
    batch, num_centres, _ = centres.shape
    count = points.shape[1]
    device = centres.device
    idx = torch.zeros(batch, num_centres, nsample, dtype=torch.int64, device=device)
    found = torch.zeros(batch, num_centres, dtype=torch.int64, device=device)
    if batch == 0 or num_centres == 0:
        return BallQuery(idx, found)
    limit = radius * radius
    columns = torch.arange(count, device=device)
    with torch.no_grad():
        coords = [points[..., d].detach()[:, None, :] for d in range(3)]  # each (B, 1, N)
        point_valid = valid_mask(point_lengths, batch, count, device)
        chunk = max(1, BALL_CHUNK_ELEMENTS // max(1, batch * count))
        take = min(nsample, count)
        for start in range(0, num_centres, chunk):
            stop = min(num_centres, start + chunk)
            part = centres[:, start:stop].detach()
            dist = (coords[0] - part[..., 0:1]) ** 2
            dist = dist + (coords[1] - part[..., 1:2]) ** 2
            dist = dist + (coords[2] - part[..., 2:3]) ** 2  # (B, c, N)
            inside = dist < limit
            del dist
            if point_valid is not None:
                inside &= point_valid[:, None, :]
            # The in-ball columns keep their index as key, the others sort after them (N).
            key = torch.where(inside, columns, count)
            first = key.topk(take, dim=-1, largest=False, sorted=True).values  # (B, c, take)
            hits = inside.sum(-1).clamp_max(nsample)  # (B, c)
            head = torch.where(first[..., :1] < count, first[..., :1], 0)  # (B, c, 1)
            row = torch.where(first < count, first, head)
            if take < nsample:
                row = torch.cat([row, head.expand(-1, -1, nsample - take)], dim=-1)
            idx[:, start:stop] = row
            found[:, start:stop] = hits
    if centre_lengths is not None:
        centre_valid = valid_mask(centre_lengths, batch, num_centres, device)
        idx = idx.masked_fill(~centre_valid[..., None], 0)
        found = found.masked_fill(~centre_valid, 0)
    return BallQuery(idx, found)


def ball_query_naive(
    centres: torch.Tensor,
    points: torch.Tensor,
    radius: float,
    nsample: int,
    *,
    centre_lengths: torch.Tensor | None = None,
    point_lengths: torch.Tensor | None = None,
) -> BallQuery:
    """Slow oracle of :func:`ball_query`: PointNet++'s kernel as a python loop per centre."""
    centres, points, radius, nsample, centre_lengths, point_lengths = _check_ball_args(
        centres, points, radius, nsample, centre_lengths, point_lengths
    )
    batch, num_centres, _ = centres.shape
    limit = radius * radius
    idx = torch.zeros(batch, num_centres, nsample, dtype=torch.int64)
    found = torch.zeros(batch, num_centres, dtype=torch.int64)
    for b in range(batch):
        n_centres = num_centres if centre_lengths is None else int(centre_lengths[b])
        n_points = points.shape[1] if point_lengths is None else int(point_lengths[b])
        for i in range(n_centres):
            c = centres[b, i].detach()
            hits = 0
            for j in range(n_points):
                p = points[b, j].detach()
                d = (p[0] - c[0]) ** 2
                d = d + (p[1] - c[1]) ** 2
                d = d + (p[2] - c[2]) ** 2
                if bool(d < limit):
                    if hits == 0:
                        idx[b, i, :] = j
                    idx[b, i, hits] = j
                    hits += 1
                    if hits >= nsample:
                        break
            found[b, i] = hits
    return BallQuery(idx.to(centres.device), found.to(centres.device))


# --------------------------------------------------------------------------------------------
# grouping


def _check_grouping(points, idx, centres, features):
    points = check_cloud(points, "points", dim=3)
    idx = check_index(idx, "idx", ndim=3)
    batch, count, _ = points.shape
    if idx.shape[0] != batch:
        raise ShapeError(
            f"idx and points must have the same batch size B; got {idx.shape[0]} and {batch}"
        )
    check_same_device(points=points, idx=idx)
    check_index_range(idx, "idx", count, "the N points")
    if centres is not None:
        centres = check_cloud(centres, "centres", dim=3)
        if centres.shape[:2] != idx.shape[:2]:
            raise ShapeError(
                f"centres must have shape ({idx.shape[0]}, {idx.shape[1]}, 3) like idx's first "
                f"two dimensions; got {format_shape(centres.shape)}"
            )
        check_same_device(points=points, centres=centres)
    if features is not None:
        features = check_cloud(features, "features")
        if features.shape[:2] != points.shape[:2]:
            raise ShapeError(
                f"features must have shape ({batch}, {count}, C) like points; got "
                f"{format_shape(features.shape)}"
            )
        check_same_device(points=points, features=features)
    return points, idx, centres, features


def group_points(
    points: torch.Tensor,
    idx: torch.Tensor,
    *,
    centres: torch.Tensor | None = None,
    features: torch.Tensor | None = None,
    use_xyz: bool = True,
) -> torch.Tensor:
    """Group neighbourhoods as PointNet++'s ``QueryAndGroup`` does, points-last.

    ``out[b, p, j] = [points[b, idx[b, p, j]] − centres[b, p], features[b, idx[b, p, j]]]``:
    relative coordinates first (absolute without ``centres``), then the features
    (:func:`~prgcn_modules.ops.knn_gather` does the gathers).

    Args:
        points: ``(B, N, 3)`` float coordinates, metres.
        idx: ``(B, P, k)`` integer indices in ``[0, N)`` (e.g. :func:`ball_query`'s ``idx``).
        centres: optional ``(B, P, 3)`` the centre of each group, subtracted.
        features: optional ``(B, N, C)`` per-point features to append.
        use_xyz: keep the coordinates (``False`` needs ``features``).

    Returns:
        ``(B, P, k, 3 + C)`` (``3``, ``C`` without features / coordinates), differentiable
        with respect to ``points``, ``centres`` and ``features``.
    """
    points, idx, centres, features = _check_grouping(points, idx, centres, features)
    if not use_xyz and features is None:
        raise InputError("use_xyz=False needs features (there would be nothing to group)")
    parts = []
    if use_xyz:
        grouped = gather_unchecked(points, idx)  # (B, P, k, 3)
        if centres is not None:
            grouped = grouped - centres[:, :, None, :]
        parts.append(grouped)
    if features is not None:
        parts.append(gather_unchecked(features, idx))  # (B, P, k, C)
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def group_points_naive(
    points: torch.Tensor,
    idx: torch.Tensor,
    *,
    centres: torch.Tensor | None = None,
    features: torch.Tensor | None = None,
    use_xyz: bool = True,
) -> torch.Tensor:
    """Slow oracle of :func:`group_points`: one python loop per entry."""
    points, idx, centres, features = _check_grouping(points, idx, centres, features)
    if not use_xyz and features is None:
        raise InputError("use_xyz=False needs features (there would be nothing to group)")
    batch, num_centres, k = idx.shape
    rows = []
    for b in range(batch):
        for p in range(num_centres):
            for j in range(k):
                n = int(idx[b, p, j])
                entry = []
                if use_xyz:
                    xyz = points[b, n]
                    entry.append(xyz - centres[b, p] if centres is not None else xyz)
                if features is not None:
                    entry.append(features[b, n])
                rows.append(torch.cat(entry))
    width = (3 if use_xyz else 0) + (0 if features is None else features.shape[-1])
    if not rows:
        return points.new_zeros(batch, num_centres, k, width)
    return torch.stack(rows).view(batch, num_centres, k, width)


# --------------------------------------------------------------------------------------------
# three nearest neighbours and interpolation


def _check_three_nn(query, points, query_lengths, point_lengths):
    query, points = _check_centres_points(query, points, "query")
    batch = query.shape[0]
    query_lengths = check_lengths(
        query_lengths, "query_lengths", batch=batch, max_len=query.shape[1], device=query.device
    )
    point_lengths = check_lengths(
        point_lengths, "point_lengths", batch=batch, max_len=points.shape[1], device=points.device
    )
    smallest = points.shape[1] if point_lengths is None or batch == 0 else int(point_lengths.min())
    if smallest < 3:
        raise InputError(
            "three_nn needs at least 3 valid points per cloud; the smallest valid cloud has "
            f"{smallest}"
        )
    return query, points, query_lengths, point_lengths


def _weights(squared: torch.Tensor, eps: float, query_valid: torch.Tensor | None):
    """Euclidean distances (zero-safe gradient) and normalised inverse-distance weights."""
    # sqrt has an infinite slope at 0 (a query on a point, as after FPS): clamp inside.
    distances = squared.clamp_min(torch.finfo(squared.dtype).tiny).sqrt()
    distances = torch.where(squared > 0, distances, torch.zeros_like(distances))
    reciprocal = 1.0 / (distances + eps)
    weights = reciprocal / reciprocal.sum(-1, keepdim=True)
    if query_valid is not None:
        weights = weights * query_valid[..., None].to(weights.dtype)
    return distances, weights


def three_nn(
    query: torch.Tensor,
    points: torch.Tensor,
    *,
    query_lengths: torch.Tensor | None = None,
    point_lengths: torch.Tensor | None = None,
    eps: float = THREE_NN_EPS,
) -> ThreeNN:
    """The 3 nearest points of every query and PointNet++'s inverse-distance weights.

    Args:
        query: ``(B, P, 3)`` float points to interpolate at (the denser level), metres.
        points: ``(B, N, 3)`` the points that carry values (the sparser level), ``N >= 3``.
        query_lengths: optional ``(B,)`` valid queries; padded rows get ``idx = 0``,
            ``distances = 0`` and ``weights = 0`` (so :func:`three_interpolate` gives 0).
        point_lengths: optional ``(B,)`` valid points (at least 3); padded ones are never
            neighbours.
        eps: the ``eps`` of ``w = 1 / (d + eps)`` (PointNet++: 1e-8).

    Returns:
        :class:`ThreeNN` ``(distances, idx, weights)``, each ``(B, P, 3)``; neighbours
        ascending by distance, ties by lower index. ``distances`` and ``weights`` are
        differentiable with respect to ``query`` and ``points`` (a zero distance has zero
        gradient instead of sqrt's infinite one).
    """
    query, points, query_lengths, point_lengths = _check_three_nn(
        query, points, query_lengths, point_lengths
    )
    result = knn_points(query, points, 3, query_lengths=query_lengths, point_lengths=point_lengths)
    query_valid = valid_mask(query_lengths, query.shape[0], query.shape[1], query.device)
    distances, weights = _weights(result.dists, float(eps), query_valid)
    return ThreeNN(distances, result.idx, weights)


def three_nn_naive(
    query: torch.Tensor,
    points: torch.Tensor,
    *,
    query_lengths: torch.Tensor | None = None,
    point_lengths: torch.Tensor | None = None,
    eps: float = THREE_NN_EPS,
) -> ThreeNN:
    """Slow oracle of :func:`three_nn` (on :func:`~prgcn_modules.ops.knn_points_naive`)."""
    query, points, query_lengths, point_lengths = _check_three_nn(
        query, points, query_lengths, point_lengths
    )
    result = knn_points_naive(
        query, points, 3, query_lengths=query_lengths, point_lengths=point_lengths
    )
    query_valid = valid_mask(query_lengths, query.shape[0], query.shape[1], query.device)
    distances, weights = _weights(result.dists, float(eps), query_valid)
    return ThreeNN(distances, result.idx, weights)


def _check_interpolate(values, idx, weights):
    values = check_cloud(values, "values")
    idx = check_index(idx, "idx", ndim=3)
    weights = check_cloud(weights, "weights")
    if idx.shape[0] != values.shape[0] or weights.shape != idx.shape:
        raise ShapeError(
            f"idx and weights must have one shape (B, P, k) with B = {values.shape[0]} like "
            f"values; got idx {format_shape(idx.shape)} and weights {format_shape(weights.shape)}"
        )
    if weights.dtype != values.dtype:
        raise DTypeError(
            f"weights and values must have the same dtype; got {weights.dtype} and {values.dtype}"
        )
    check_same_device(values=values, idx=idx, weights=weights)
    check_index_range(idx, "idx", values.shape[1], "the N points of values")
    return values, idx, weights


def three_interpolate(
    values: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
    """Weighted sum of neighbour values, ``out[b, p] = Σ_j w[b, p, j] · values[b, idx[b, p, j]]``.

    Args:
        values: ``(B, N, C)`` float per-point values (the sparser level's features).
        idx: ``(B, P, k)`` integer indices in ``[0, N)`` (:func:`three_nn`'s, ``k = 3``).
        weights: ``(B, P, k)`` weights, same dtype as ``values``.

    Returns:
        ``(B, P, C)``, differentiable with respect to ``values`` and ``weights``. Computed as
        ``k`` gathers of ``(B, P, C)`` each (no ``(B, P, k, C)`` tensor).
    """
    values, idx, weights = _check_interpolate(values, idx, weights)
    out = None
    for j in range(idx.shape[-1]):
        term = weights[..., j : j + 1] * gather_unchecked(values, idx[..., j])
        out = term if out is None else out + term
    if out is None:
        return values.new_zeros(idx.shape[0], idx.shape[1], values.shape[-1])
    return out


def three_interpolate_naive(
    values: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
    """Slow oracle of :func:`three_interpolate`: one python loop per query."""
    values, idx, weights = _check_interpolate(values, idx, weights)
    batch, num_query, k = idx.shape
    rows = []
    for b in range(batch):
        for p in range(num_query):
            total = values.new_zeros(values.shape[-1])
            for j in range(k):
                total = total + weights[b, p, j] * values[b, int(idx[b, p, j])]
            rows.append(total)
    if not rows:
        return values.new_zeros(batch, num_query, values.shape[-1])
    return torch.stack(rows).view(batch, num_query, values.shape[-1])
