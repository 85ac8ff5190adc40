"""k-nearest neighbours on batched, points-last clouds, and the gathers that go with them.

Public: :class:`KNN`, :func:`knn_points`, :func:`knn_graph`, :func:`knn_gather`,
:func:`knn_max` (the max over the neighbours, with a backward that never builds the gathered
tensor), :func:`gather_points`, and their slow oracles :func:`knn_points_naive`,
:func:`knn_graph_naive`, :func:`knn_gather_naive`, :func:`knn_max_naive`,
:func:`gather_points_naive`.

How the search runs (``backend="auto"``), chosen by measurement on a 2-core CPU
(benchmarks/ops.py, docs/benchmarks.md):

- ``"kdtree"``: pykdtree, one tree per batch element over its valid points. Used on CPU when
  ``D <= KDTREE_MAX_DIM`` (3) and ``N >= KDTREE_MIN_POINTS`` (32). It builds in O(N log N),
  queries in O(P log N) and won at every measured size from 32 points (k = 16..30, B = 1..32;
  one thread, knn_graph k = 30: 2.4x faster than the brute force at N = 100, 7x at 1,000, 35x
  at 20,000); only tiny clouds pay more for its per-call cost than for one small matmul.
  pykdtree computes distances in float32 or float64 (the input's precision); rows come in
  (distance, index) order.
- ``"brute"``: exact brute force in torch, in chunks of queries: approximate distances
  ``||p||² − 2 q·p`` from one batched matmul (clouds centred on their valid points, where
  this form is most accurate), ``topk`` of ``k + BRUTE_EXTRA_CANDIDATES`` (8) candidates,
  then their exact distances ``Σ (q − p)²`` pick the ``k`` nearest, so the matmul's rounding
  never decides. A chunk holds at most ``BRUTE_CHUNK_ELEMENTS`` (2**22) values, so memory is
  O(chunk × N), never N × N. Used on GPU, for tiny clouds, and for features with D > 3
  (dynamic graphs over learned features).

Both paths only *select* neighbours; the search is not differentiable. The returned ``dists``
are recomputed exactly, in the input dtype, from the gathered coordinates
(``Σ_d (query_d − point_d)²``), so they are differentiable with respect to ``query`` and
``points``, identical between the two paths, and free of the cancellation of the matmul form.
Neighbours are ordered by (squared distance, index): equal distances list the lower index
first. When several points tie for the k-th place, the brute force keeps the lowest indices;
the k-d tree keeps a deterministic choice that may differ (the distances never do).

Padded batches: ``point_lengths[b]`` valid points lead ``points[b]``; the rest are never
returned as neighbours and may hold anything (NaN included). Rows of padded queries
(``i >= query_lengths[b]``) get ``idx = 0`` and ``dists = 0`` with zero gradient: index 0 is
always a valid point (``k <= point_lengths[b]``), so the result can be gathered from safely.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from .._validation import (
    capturing_graph,
    check_choice,
    check_cloud,
    check_finite_valid,
    check_index,
    check_index_range,
    check_lengths,
    check_positive_int,
    check_same_device,
    check_tensor,
    format_shape,
    valid_mask,
    zero_padding,
)
from ..errors import DTypeError, InputError, ShapeError

__all__ = [
    "KNN",
    "knn_points",
    "knn_points_naive",
    "knn_graph",
    "knn_graph_naive",
    "knn_gather",
    "knn_gather_naive",
    "knn_max",
    "knn_max_naive",
    "gather_points",
    "gather_points_naive",
    "KNN_BACKENDS",
    "KDTREE_MAX_DIM",
    "KDTREE_MIN_POINTS",
    "BRUTE_CHUNK_ELEMENTS",
    "BRUTE_EXTRA_CANDIDATES",
]

KNN_BACKENDS = ("auto", "kdtree", "brute")
"""The values of :func:`knn_points`'s ``backend``."""
KDTREE_MAX_DIM = 3
"""pykdtree is used (``backend="auto"``) for clouds of at most this many coordinates ..."""
KDTREE_MIN_POINTS = 32
"""... and at least this many points (per batch element, padded size N)."""
BRUTE_CHUNK_ELEMENTS = 1 << 22
"""Most distances the brute-force path holds at once (a (B, chunk, N) block)."""
BRUTE_EXTRA_CANDIDATES = 8
"""Spare candidates the brute-force search keeps beyond k before the exact re-ranking."""


class KNN(NamedTuple):
    """Result of :func:`knn_points`.

    Attributes:
        dists: ``(B, P, k)`` squared Euclidean distances, ascending along the last dimension;
            the input dtype; differentiable with respect to query and points.
        idx: ``(B, P, k)`` int64 indices into ``points`` (dimension 1).
    """

    dists: torch.Tensor
    idx: torch.Tensor


# --------------------------------------------------------------------------------------------
# argument checks


def _check_pair(query: object, points: object) -> tuple[torch.Tensor, torch.Tensor]:
    points = check_cloud(points, "points")
    query = check_cloud(query, "query")
    if query.shape[0] != points.shape[0]:
        raise ShapeError(
            f"query and points must have the same batch size B; got {query.shape[0]} and "
            f"{points.shape[0]}"
        )
    if query.shape[2] != points.shape[2]:
        hint = ""
        if points.shape[1] == query.shape[2]:
            hint = ": points looks channels-first (transpose the last two dimensions)"
        elif query.shape[1] == points.shape[2]:
            hint = ": query looks channels-first (transpose the last two dimensions)"
        raise ShapeError(
            f"query and points must have the same point dimension D; got query "
            f"{format_shape(query.shape)} and points {format_shape(points.shape)}{hint}"
        )
    if query.dtype != points.dtype:
        raise DTypeError(
            f"query and points must have the same dtype; got {query.dtype} and {points.dtype}"
        )
    check_same_device(points=points, query=query)
    return query, points


def _check_k(
    k: object, point_lengths: torch.Tensor | None, count: int, exclude_self: bool
) -> tuple[int, int]:
    """``k`` checked against the valid points; returns ``(k, neighbours available)``."""
    k = check_positive_int(k, "k")
    if point_lengths is None or point_lengths.numel() == 0 or capturing_graph():
        smallest = count  # a captured graph cannot check k against the values of lengths
    else:
        smallest = int(point_lengths.min())
    available = smallest - 1 if exclude_self else smallest
    if k > available:
        what = f"the smallest valid cloud has {smallest} point(s)"
        if exclude_self:
            what += " (k may be at most length - 1 when the point itself is excluded)"
        raise InputError(f"k={k} is larger than the valid points available: {what}")
    return k, available


def _pick_backend(backend: str, points: torch.Tensor) -> str:
    check_choice(backend, "backend", KNN_BACKENDS)
    if backend != "auto":
        return backend
    _, count, dim = points.shape
    if (
        points.device.type == "cpu"
        and dim <= KDTREE_MAX_DIM
        and count >= KDTREE_MIN_POINTS
        and not capturing_graph()
    ):
        return "kdtree"
    return "brute"


# --------------------------------------------------------------------------------------------
# the two searches (not differentiable) and the exact, differentiable distances


def _search_kdtree(
    query: torch.Tensor,
    points: torch.Tensor,
    k: int,
    query_lengths: torch.Tensor | None,
    point_lengths: torch.Tensor | None,
    exclude_self: bool,
) -> torch.Tensor:
    """pykdtree search; rows come ordered by (squared distance, index), the distances being
    pykdtree's, computed in the input precision (float32 or float64)."""
    from pykdtree.kdtree import KDTree

    batch, num_query, _ = query.shape
    count = points.shape[1]
    np_dtype = torch.float64 if points.dtype == torch.float64 else torch.float32
    query_np = query.detach().to("cpu", np_dtype).contiguous().numpy()
    points_np = (
        query_np if points is query else (points.detach().to("cpu", np_dtype).contiguous().numpy())
    )
    q_lens = [num_query] * batch if query_lengths is None else query_lengths.tolist()
    p_lens = [count] * batch if point_lengths is None else point_lengths.tolist()
    wanted = k + 1 if exclude_self else k
    # Padded query rows stay 0; without query lengths every row is written.
    out = (np.empty if query_lengths is None else np.zeros)((batch, num_query, k), dtype=np.int64)
    for b in range(batch):
        n_query, n_points = q_lens[b], p_lens[b]
        if n_query == 0:
            continue
        tree = KDTree(points_np[b, :n_points])
        dist, found = tree.query(query_np[b, :n_query], k=wanted, sqr_dists=True)
        dist, found = dist.reshape(n_query, wanted), found.reshape(n_query, wanted)
        if exclude_self:
            dist, found = _drop_self(dist, found, k)
        equal = dist[:, 1:] == dist[:, :-1]
        if equal.any():  # equal distances: the lower index first
            rows = np.flatnonzero(equal.any(axis=1))
            order = np.lexsort((found[rows], dist[rows]), axis=-1)
            found[rows] = np.take_along_axis(found[rows], order, axis=-1)
        out[b, :n_query] = found
    return torch.from_numpy(out).to(query.device)


def _drop_self(dist: np.ndarray, found: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Remove each row's own index from ``k + 1`` neighbours; if duplicates pushed it out,
    drop the farthest instead: exactly one entry per row goes."""
    rows = np.arange(len(found))
    if bool((found[:, 0] == rows).all()):
        return dist[:, 1:], found[:, 1:]
    drop = found == rows[:, None]
    drop[~drop.any(axis=1), -1] = True
    return dist[~drop].reshape(-1, k), found[~drop].reshape(-1, k)


def _search_brute(
    query: torch.Tensor,
    points: torch.Tensor,
    k: int,
    wanted: int,
    point_valid: torch.Tensor | None,
    point_lengths: torch.Tensor | None,
    exclude_self: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Chunked brute force: ``(dists, idx)``, each ``(B, P, k)``, no gradient, rows in
    (exact squared distance, index) order.

    Per chunk of queries: approximate distances ``||p||² − 2 q·p`` from one batched matmul
    (on clouds centred on the valid points, where the form is most accurate), the ``wanted``
    smallest (``k`` plus spare candidates that absorb its rounding), their exact distances
    ``Σ (q − p)²``, and the first ``k`` in (exact distance, index) order.
    """
    batch, num_query, dim = query.shape
    count = points.shape[1]
    with torch.no_grad():
        if point_valid is None:
            centre = points.mean(dim=1, keepdim=True)
        else:
            weight = point_valid[..., None].to(points.dtype)
            total = point_lengths.clamp(min=1).to(points.dtype)[:, None, None]
            centre = (points * weight).sum(1, keepdim=True) / total
        query_c = query - centre
        points_c = points - centre
        points_sq = (points_c * points_c).sum(-1)  # (B, N)
        if point_valid is not None:
            points_sq = points_sq.masked_fill(~point_valid, math.inf)
        points_sq = points_sq[:, None, :]  # (B, 1, N)
        points_t = points_c.transpose(1, 2)  # (B, D, N)
        # A recorded graph sizes its chunks for B = 1: a dynamic batch size cannot fix them.
        per_row = (1 if capturing_graph() else batch) * max(count, wanted * dim)
        chunk = max(1, BRUTE_CHUNK_ELEMENTS // max(1, per_row))
        out_dists = query.new_empty(batch, num_query, k)
        out_idx = torch.empty(batch, num_query, k, dtype=torch.int64, device=query.device)
        for start in range(0, num_query, chunk):
            stop = min(num_query, start + chunk)
            # ||q||² is constant along a row and does not change its order: left out.
            approx = torch.baddbmm(points_sq, query_c[:, start:stop], points_t, alpha=-2.0)
            if exclude_self:
                approx.diagonal(offset=start, dim1=1, dim2=2).fill_(math.inf)
            candidates = _smallest_k(approx, wanted)  # (B, c, wanted)
            del approx
            exact = _squared_distances(query[:, start:stop], points, candidates)
            if point_valid is not None:
                taken = point_valid.gather(1, candidates.reshape(batch, -1)).view_as(candidates)
                exact = exact.masked_fill(~taken, math.inf)
            if exclude_self:
                rows = torch.arange(start, stop, device=query.device)[None, :, None]
                exact = exact.masked_fill(candidates == rows, math.inf)
            order = _row_order(exact, candidates)
            if order is not None:
                exact, candidates = exact.gather(-1, order), candidates.gather(-1, order)
            out_dists[:, start:stop] = exact[..., :k]
            out_idx[:, start:stop] = candidates[..., :k]
    return out_dists, out_idx


def _smallest_k(dist: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` smallest entries of each row of ``dist (B, c, N)``; among values
    tied at the k-th place, the lowest indices (``topk`` alone picks an arbitrary one, which
    could change with the padded size N)."""
    values, chosen = dist.topk(k, dim=-1, largest=False, sorted=False)
    kth = values.amax(dim=-1, keepdim=True)  # (B, c, 1)
    if capturing_graph():
        # A recorded graph cannot branch on values: every row takes the tie-breaking route
        # (the same neighbour set where nothing is tied; the order is fixed by _row_order).
        columns = torch.arange(dist.shape[-1], device=dist.device).expand_as(dist)
        key = torch.where(dist < kth, -1, torch.where(dist == kth, columns, dist.shape[-1]))
        return key.topk(k, dim=-1, largest=False, sorted=False).indices
    tied = (dist <= kth).sum(-1) > k  # (B, c): more candidates than places at the k-th value
    if bool(tied.any()):
        rows = dist[tied]  # (R, N)
        row_kth = kth[tied]  # (R, 1)
        columns = torch.arange(dist.shape[-1], device=dist.device).expand_as(rows)
        # Key -1 for the sure neighbours (< k of them), the column for the tied ones, N else:
        # integer keys with no ties left among the places that matter.
        key = torch.where(rows < row_kth, -1, torch.where(rows == row_kth, columns, rows.shape[-1]))
        chosen[tied] = key.topk(k, dim=-1, largest=False, sorted=False).indices
    return chosen


def gather_unchecked(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``values (B, N, C)``, ``idx (B, ...)`` int64 in range -> ``(B, ..., C)``."""
    batch, count, channels = values.shape
    offset = (torch.arange(batch, device=idx.device) * count).view(batch, *([1] * (idx.ndim - 1)))
    flat = (idx + offset).reshape(-1)
    return values.reshape(batch * count, channels).index_select(0, flat).view(*idx.shape, channels)


def _squared_distances(query: torch.Tensor, points: torch.Tensor, idx: torch.Tensor):
    """``Σ_d (query − points[idx])²``: ``query (B, P, D)``, ``idx (B, P, k)`` -> ``(B, P, k)``,
    exact in the input dtype and differentiable (under grad mode)."""
    diff = gather_unchecked(points, idx) - query[:, :, None, :]  # (B, P, k, D)
    return (diff * diff).sum(-1)


def _row_order(
    dists: torch.Tensor, idx: torch.Tensor, query_valid: torch.Tensor | None = None
) -> torch.Tensor | None:
    """Permutation of each row into (distance, index) order; ``None`` when already in it.

    One stable sort by distance; only rows with tied distances pay for the second key.
    """
    if dists.shape[-1] == 1:
        return None
    with torch.no_grad():
        if capturing_graph():
            # No branch on values and no stable sort (ONNX has none): each entry's rank in
            # (distance, index) order counts the entries before it; the indices of a row are
            # distinct, so the ranks are too. (B, P, k, k) booleans: k is small.
            d_i, d_j = dists[..., :, None], dists[..., None, :]
            before = (d_j < d_i) | ((d_j == d_i) & (idx[..., None, :] < idx[..., :, None]))
            return before.sum(-1).argsort(dim=-1)
        ascending = (dists[..., 1:] > dists[..., :-1]).all(-1)  # (B, P)
        if query_valid is not None:
            ascending |= ~query_valid
        if bool(ascending.all()):
            return None
        sorted_dists, order = dists.sort(dim=-1, stable=True)
        ties = (sorted_dists[..., 1:] == sorted_dists[..., :-1]).any(-1)  # (B, P)
        if query_valid is not None:
            ties &= query_valid
        if bool(ties.any()):
            tied_order = order[ties]  # (R, k)
            tied_idx = idx[ties].gather(-1, tied_order)
            by_index = tied_idx.argsort(dim=-1)
            by_dist = sorted_dists[ties].gather(-1, by_index).argsort(dim=-1, stable=True)
            order[ties] = tied_order.gather(-1, by_index.gather(-1, by_dist))
    return order


def _knn(
    query: torch.Tensor,
    points: torch.Tensor,
    k: int,
    available: int,
    query_lengths: torch.Tensor | None,
    point_lengths: torch.Tensor | None,
    exclude_self: bool,
    backend: str,
    need_dists: bool = True,
) -> KNN:
    batch, num_query, _ = query.shape
    count = points.shape[1]
    query_valid = valid_mask(query_lengths, batch, num_query, query.device)
    point_valid = valid_mask(point_lengths, batch, count, points.device)
    check_finite_valid(query, query_valid, "query")
    check_finite_valid(points, point_valid, "points")
    query = zero_padding(query, query_valid)
    points = zero_padding(points, point_valid)
    dists = None
    if _pick_backend(backend, points) == "kdtree":
        idx = _search_kdtree(query, points, k, query_lengths, point_lengths, exclude_self)
    else:
        # Spare candidates up to the padded width, not the shortest cloud's: an element with
        # few valid points must not take the others' spares (their exact distances repair the
        # matmul's rounding); padded and self candidates are set to inf after the exact step.
        wanted = min(k + BRUTE_EXTRA_CANDIDATES, count)
        dists, idx = _search_brute(
            query, points, k, wanted, point_valid, point_lengths, exclude_self
        )
        if query_valid is not None:
            idx.masked_fill_(~query_valid[..., None], 0)
    if not need_dists:  # both searches return rows in (distance, index) order
        return KNN(None, idx)
    if dists is None or (torch.is_grad_enabled() and (query.requires_grad or points.requires_grad)):
        dists = _squared_distances(query, points, idx)
        order = _row_order(dists.detach(), idx, query_valid)  # rounding of another route
        if order is not None:
            dists, idx = dists.gather(-1, order), idx.gather(-1, order)
    if query_valid is not None:
        dists = dists * query_valid[..., None].to(dists.dtype)
    return KNN(dists, idx)


# --------------------------------------------------------------------------------------------
# public ops


def knn_points(
    query: torch.Tensor,
    points: torch.Tensor,
    k: int,
    *,
    query_lengths: torch.Tensor | None = None,
    point_lengths: torch.Tensor | None = None,
    backend: str = "auto",
) -> KNN:
    """The ``k`` nearest ``points`` of every ``query`` point, by squared Euclidean distance.

    Args:
        query: ``(B, P, D)`` float32/float64 query points (metres for coordinates, or any
            feature space), points-last.
        points: ``(B, N, D)`` points searched, same dtype and device as ``query``.
        k: number of neighbours, ``1 <= k <= min(point_lengths)`` (``N`` without lengths).
        query_lengths: optional ``(B,)`` integer count of valid query rows; padded rows get
            ``idx = 0``, ``dists = 0``.
        point_lengths: optional ``(B,)`` integer count of valid points; points at index
            ``>= point_lengths[b]`` are never returned.
        backend: ``"auto"`` (see the module docstring: pykdtree on CPU for D <= 3 and
            N >= 32, else chunked brute force), ``"kdtree"`` or ``"brute"``.

    Returns:
        :class:`KNN` ``(dists (B, P, k), idx (B, P, k) int64)``: squared distances ascending,
        ties by lower index. ``dists`` are differentiable w.r.t. ``query`` and ``points``;
        the search itself is not.

    Raises:
        ShapeError, DTypeError, DeviceError: malformed arguments.
        InputError: ``k`` larger than the smallest valid cloud, a non-finite valid point, a
            length outside ``[0, N]``, an unknown backend.
    """
    query, points = _check_pair(query, points)
    batch, num_query, _ = query.shape
    count = points.shape[1]
    query_lengths = check_lengths(
        query_lengths, "query_lengths", batch=batch, max_len=num_query, device=query.device
    )
    point_lengths = check_lengths(
        point_lengths, "point_lengths", batch=batch, max_len=count, device=points.device
    )
    k, available = _check_k(k, point_lengths, count, exclude_self=False)
    return _knn(query, points, k, available, query_lengths, point_lengths, False, backend)


def knn_graph(
    points: torch.Tensor,
    k: int,
    *,
    lengths: torch.Tensor | None = None,
    include_self: bool = False,
    backend: str = "auto",
) -> torch.Tensor:
    """The kNN graph of a cloud: for every point, the indices of its ``k`` nearest points.

    The point itself is excluded by *index* unless ``include_self=True``, so a duplicate of a
    point (distance 0) is still a neighbour of it.

    Args:
        points: ``(B, N, D)`` float32/float64 cloud (coordinates or features), points-last.
        k: neighbours per point, at most ``min(lengths) - 1`` (``min(lengths)`` with
            ``include_self``).
        lengths: optional ``(B,)`` integer valid counts; padded points are never neighbours
            and their rows are 0.
        include_self: keep the point itself as a candidate (it is then usually first).
        backend: as in :func:`knn_points`.

    Returns:
        ``(B, N, k)`` int64 neighbour indices, nearest first (ties by lower index).
        Use :func:`knn_points` for the distances, :func:`knn_gather` for the features.
    """
    points = check_cloud(points, "points")
    batch, count, _ = points.shape
    lengths = check_lengths(lengths, "lengths", batch=batch, max_len=count, device=points.device)
    k, available = _check_k(k, lengths, count, exclude_self=not include_self)
    return _knn(
        points, points, k, available, lengths, lengths, not include_self, backend, need_dists=False
    ).idx


def knn_gather(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather neighbour values: ``out[b, i, j] = values[b, idx[b, i, j]]``.

    Args:
        values: ``(B, N, C)`` per-point values (coordinates, features), any dtype.
        idx: ``(B, P, k)`` integer indices in ``[0, N)``, e.g. :func:`knn_points`'s ``idx``.

    Returns:
        ``(B, P, k, C)``, differentiable with respect to ``values`` (gradients of repeated
        indices add up).
    """
    values = _check_values(values)
    idx = check_index(idx, "idx", ndim=3)
    _check_index_against(values, idx)
    return gather_unchecked(values, idx)


def knn_max(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """The largest neighbour value per channel: ``out[b, i, c] = max_j values[b, idx[b, i, j], c]``.

    Equal to ``knn_gather(values, idx).amax(dim=2)``. With gradients on, the forward pass keeps
    only the winning point per ``(b, i, c)`` (not the gathered tensor), and the backward pass
    adds each output gradient to its winner, ``O(B·P·C)`` work instead of the gather's
    ``O(B·P·k·C)`` zero fill, scatter and index-add. Of tied values the one with the lowest
    ``j`` wins (``amax`` shares the gradient among ties; their sum is the same).

    Args:
        values: ``(B, N, C)`` floating per-point values.
        idx: ``(B, P, k)`` integer indices in ``[0, N)``.

    Returns:
        ``(B, P, C)``.
    """
    values = _check_values(values)
    idx = check_index(idx, "idx", ndim=3)
    _check_index_against(values, idx)
    if not values.is_floating_point():
        raise DTypeError(f"values must be a floating tensor; got {values.dtype}")
    if torch.is_grad_enabled() and values.requires_grad and not capturing_graph():
        return _KnnMax.apply(values, idx)
    return gather_unchecked(values, idx).amax(dim=2)


class _KnnMax(torch.autograd.Function):
    """:func:`knn_max` with the winner-only backward (first-order gradients)."""

    @staticmethod
    def forward(ctx, values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        best, where = gather_unchecked(values, idx).max(dim=2)  # (B, P, C) each
        winner = torch.gather(idx, 2, where)  # (B, P, C): the point that won each channel
        ctx.save_for_backward(winner)
        ctx.count = values.shape[1]
        return best

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        (winner,) = ctx.saved_tensors
        B, _, C = grad.shape
        out = grad.new_zeros(B, ctx.count, C).scatter_add_(1, winner, grad)
        return out, None


def gather_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather a subset of points: ``out[b, s] = values[b, idx[b, s]]``.

    Args:
        values: ``(B, N, C)`` per-point values, any dtype.
        idx: ``(B, S)`` integer indices in ``[0, N)``, e.g. from
            :func:`~prgcn_modules.ops.farthest_point_sample`.

    Returns:
        ``(B, S, C)``, differentiable with respect to ``values``.
    """
    values = _check_values(values)
    idx = check_index(idx, "idx", ndim=2)
    _check_index_against(values, idx)
    return gather_unchecked(values, idx)


def _check_values(values: object) -> torch.Tensor:
    values = check_tensor(values, "values")
    if values.ndim != 3:
        raise ShapeError(f"values must have shape (B, N, C); got {format_shape(values.shape)}")
    return values


def _check_index_against(values: torch.Tensor, idx: torch.Tensor) -> None:
    if idx.shape[0] != values.shape[0]:
        raise ShapeError(
            f"idx and values must have the same batch size B; got {idx.shape[0]} and "
            f"{values.shape[0]}"
        )
    check_same_device(values=values, idx=idx)
    check_index_range(idx, "idx", values.shape[1], "the N points of values")


# --------------------------------------------------------------------------------------------
# naive twins: python loops, the tests' oracles


def knn_points_naive(
    query: torch.Tensor,
    points: torch.Tensor,
    k: int,
    *,
    query_lengths: torch.Tensor | None = None,
    point_lengths: torch.Tensor | None = None,
) -> KNN:
    """Slow oracle of :func:`knn_points`: a loop over every query, a stable sort of all
    distances. Same contract, same padding rule, differentiable in ``dists``."""
    return _knn_naive(query, points, k, query_lengths, point_lengths, exclude_self=False)


def knn_graph_naive(
    points: torch.Tensor, k: int, *, lengths: torch.Tensor | None = None, include_self=False
) -> torch.Tensor:
    """Slow oracle of :func:`knn_graph` (the point itself removed by index)."""
    return _knn_naive(points, points, k, lengths, lengths, exclude_self=not include_self).idx


def _knn_naive(query, points, k, query_lengths, point_lengths, exclude_self) -> KNN:
    batch, num_query, _ = query.shape
    count = points.shape[1]
    dist_rows, idx_rows = [], []
    for b in range(batch):
        n_query = num_query if query_lengths is None else int(query_lengths[b])
        n_points = count if point_lengths is None else int(point_lengths[b])
        for i in range(num_query):
            if i >= n_query:
                dist_rows.append(query.new_zeros(k))
                idx_rows.append(torch.zeros(k, dtype=torch.int64, device=query.device))
                continue
            candidates = [j for j in range(n_points) if not (exclude_self and j == i)]
            cand = torch.tensor(candidates, dtype=torch.int64, device=query.device)
            d = ((points[b, cand] - query[b, i]) ** 2).sum(-1)
            order = torch.sort(d.detach(), stable=True).indices[:k]
            dist_rows.append(d[order])
            idx_rows.append(cand[order])
    dists = (
        torch.stack(dist_rows).view(batch, num_query, k)
        if dist_rows
        else query.new_zeros(batch, num_query, k)
    )
    idx = (
        torch.stack(idx_rows).view(batch, num_query, k)
        if idx_rows
        else torch.zeros(batch, num_query, k, dtype=torch.int64, device=query.device)
    )
    return KNN(dists, idx)


def knn_max_naive(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`knn_max`: the python-loop gather, then ``amax`` over the
    neighbours."""
    return knn_gather_naive(values, idx).amax(dim=2)


def knn_gather_naive(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`knn_gather`: one python loop per entry."""
    batch, num_query, k = idx.shape
    rows = [
        values[b, int(idx[b, i, j])]
        for b in range(batch)
        for i in range(num_query)
        for j in range(k)
    ]
    if not rows:
        return values.new_zeros(batch, num_query, k, values.shape[-1])
    return torch.stack(rows).view(batch, num_query, k, values.shape[-1])


def gather_points_naive(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Slow oracle of :func:`gather_points`: one python loop per entry."""
    batch, size = idx.shape
    rows = [values[b, int(idx[b, s])] for b in range(batch) for s in range(size)]
    if not rows:
        return values.new_zeros(batch, size, values.shape[-1])
    return torch.stack(rows).view(batch, size, values.shape[-1])
