"""The Chamfer distance of PR-GCN (Zhou et al., ICCV 2021), batched and padded.

Public: :func:`chamfer_distance` and its oracle :func:`chamfer_distance_naive`.
"""

from __future__ import annotations

import torch

from .._validation import (
    capturing_graph,
    check_cloud,
    check_lengths,
    check_same_device,
    format_shape,
)
from ..errors import DTypeError, InputError, ShapeError
from .knn import knn_points

__all__ = ["chamfer_distance", "chamfer_distance_naive"]


def _check_chamfer(p, q, p_lengths, q_lengths):
    p = check_cloud(p, "p", dim=3)
    q = check_cloud(q, "q", dim=3)
    if p.shape[0] != q.shape[0]:
        raise ShapeError(
            f"p and q must have the same batch size B; got p {format_shape(p.shape)} and "
            f"q {format_shape(q.shape)}"
        )
    if p.dtype != q.dtype:
        raise DTypeError(f"p and q must have the same dtype; got {p.dtype} and {q.dtype}")
    check_same_device(p=p, q=q)
    batch = p.shape[0]
    p_lengths = check_lengths(
        p_lengths, "p_lengths", batch=batch, max_len=p.shape[1], device=p.device
    )
    q_lengths = check_lengths(
        q_lengths, "q_lengths", batch=batch, max_len=q.shape[1], device=q.device
    )
    for name, cloud, lengths in (("p", p, p_lengths), ("q", q, q_lengths)):
        read = lengths is not None and batch > 0 and not capturing_graph()
        smallest = int(lengths.min()) if read else cloud.shape[1]
        if smallest < 1:
            raise InputError(
                f"{name} must hold at least one valid point in every batch element (a mean over "
                f"no points is undefined); the smallest has {smallest}"
            )
    return p, q, p_lengths, q_lengths


def chamfer_distance(
    p: torch.Tensor,
    q: torch.Tensor,
    *,
    p_lengths: torch.Tensor | None = None,
    q_lengths: torch.Tensor | None = None,
    backend: str = "auto",
) -> torch.Tensor:
    """The paper's Chamfer distance d_C between two clouds, per batch element.

    ``d_C(P, Q) = 1/|P| Σ_{p∈P} min_{q∈Q} ||p − q||² + 1/|Q| Σ_{q∈Q} min_{p∈P} ||q − p||²``:
    squared distances (not square-rooted), means (not sums), both directions added. It is
    symmetric, >= 0, zero for two orderings of one set, and invariant to a rigid transform of
    both clouds.

    Nearest neighbours come from :func:`~prgcn_modules.ops.knn_points` (k = 1; a k-d tree on
    CPU for clouds of 32+ points, chunked brute force otherwise, never a |P|×|Q| matrix in memory);
    their squared distances are recomputed from the gathered coordinates, so gradients reach
    both ``p`` and ``q`` (the subgradient through the selected nearest points).

    Args:
        p: ``(B, P, 3)`` float32/float64 points in metres, e.g. the refined cloud.
        q: ``(B, Q, 3)`` points of the same dtype and device, e.g. the target cloud.
        p_lengths: optional ``(B,)`` integer valid counts of ``p`` (>= 1); padding is ignored.
        q_lengths: optional ``(B,)`` integer valid counts of ``q`` (>= 1).
        backend: the kNN search, as in :func:`~prgcn_modules.ops.knn_points`.

    Returns:
        ``(B,)`` Chamfer distances in square metres, the dtype of the inputs.
    """
    p, q, p_lengths, q_lengths = _check_chamfer(p, q, p_lengths, q_lengths)
    p_to_q = knn_points(
        p, q, 1, query_lengths=p_lengths, point_lengths=q_lengths, backend=backend
    ).dists[..., 0]  # (B, P); padded rows are 0
    q_to_p = knn_points(
        q, p, 1, query_lengths=q_lengths, point_lengths=p_lengths, backend=backend
    ).dists[..., 0]  # (B, Q)
    p_count = p.new_full((p.shape[0],), p.shape[1]) if p_lengths is None else p_lengths.to(p.dtype)
    q_count = q.new_full((q.shape[0],), q.shape[1]) if q_lengths is None else q_lengths.to(q.dtype)
    return p_to_q.sum(-1) / p_count + q_to_p.sum(-1) / q_count


def chamfer_distance_naive(
    p: torch.Tensor,
    q: torch.Tensor,
    *,
    p_lengths: torch.Tensor | None = None,
    q_lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """Slow oracle of :func:`chamfer_distance`: for every point, a loop over every point of
    the other cloud. Differentiable in both clouds."""
    p, q, p_lengths, q_lengths = _check_chamfer(p, q, p_lengths, q_lengths)
    out = []
    for b in range(p.shape[0]):
        n_p = p.shape[1] if p_lengths is None else int(p_lengths[b])
        n_q = q.shape[1] if q_lengths is None else int(q_lengths[b])
        cloud_p, cloud_q = p[b, :n_p], q[b, :n_q]

        def mean_nearest(src, dst):
            total = src.new_zeros(())
            for point in src:
                total = total + min(((point - other) ** 2).sum() for other in dst)
            return total / len(src)

        out.append(mean_nearest(cloud_p, cloud_q) + mean_nearest(cloud_q, cloud_p))
    return torch.stack(out) if out else p.new_zeros(0)
