"""EdgeConv: the DGCNN edge convolution (Wang et al., TOG 2019) used by MMF-GCN.

Convention (edge feature order)
-------------------------------
The edge feature of the edge from centre point ``i`` to its neighbour ``j`` is

    e_ij = [f_j − f_i, f_i]        (neighbour minus centre first, the centre second)

as in DGCNN's reference implementation. The PR-GCN paper writes ``h(f_i − f_j, f_i)``; the two
differ only in the sign of the first half of the weight matrix, so we keep DGCNN's order and
pin it with a test (``tests/unit/nn/test_edgeconv.py::test_convention_edge_feature_order``).

The layer computes, for every point ``i`` and its ``k`` graph neighbours ``N(i)``,

    f'_i = max_{j ∈ N(i)} LeakyReLU(Norm(W · e_ij + b))

Fast form
---------
Write ``W = [W₁ | W₂]`` (the halves acting on ``f_j − f_i`` and on ``f_i``). Then

    W · [f_j − f_i, f_i] = W₁ f_j + (W₂ − W₁) f_i,

so :class:`EdgeConv` applies one point-wise linear map ``f ↦ [W₁ f, (W₂ − W₁) f]`` to the ``N``
points and gathers the ``out_channels``-wide result at the neighbours, instead of building the
``(B, N, k, 2C)`` edge tensor and multiplying ``N·k`` edges (:func:`edge_conv_naive`, the slow,
obvious twin the tests compare against). When the normalisation is a per-channel affine map
and the activation is monotone, the max over the neighbours commutes with them: the layer then
takes the max of the gathered ``sign(s)·W₁ f_j`` first (``s`` the per-channel scale; the sign
folded into the weight turns a min into a max) and applies norm and activation to
``(B, N, C_out)`` only.

That holds for BatchNorm in eval mode and for no norm, and also for BatchNorm in train mode:
its batch statistics are those of ``e_ij = a_j + c_i`` (``a = W₁ f``, ``c = (W₂ − W₁) f + b``)
over the edges of the valid centres, and they need no edge tensor either. With ``d_j`` the
number of edges that end at ``j`` and ``A_i = Σ_{j ∈ N(i)} a_j``:

    n·mean = Σ_j d_j a_j + k Σ_i c_i,
    n·E[(e − mean)²] = Σ_j d_j a'_j² + 2 Σ_i c'_i A'_i + k Σ_i c'_i²

(``a'``, ``c'``: ``a`` and ``c`` less their shares of the mean, for accuracy; ``n = k·#valid``).
The running statistics are updated as :class:`torch.nn.BatchNorm1d` updates them (momentum,
unbiased variance). Only the gather and its max touch ``(B, N, k, C_out)`` elements; in the
gather form, BatchNorm, LeakyReLU and the max each do, forward and backward. GroupNorm (its
statistics are per element and group) takes the edge tensor.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .._validation import (
    check_choice,
    check_features,
    check_lengths,
    check_points,
    check_positive_int,
    check_same_device,
    check_tensor,
    checking_values,
    format_shape,
    valid_mask,
    zero_padding,
)
from ..errors import DTypeError, InputError, ShapeError
from ..ops import knn_gather, knn_graph, knn_max

__all__ = ["EdgeConv", "edge_conv_naive"]

NORMS = ("batch", "group", "none")
#: train-mode BatchNorm's neighbour sums come from a ``(B, N, N)`` edge-count matrix and one
#: batched matmul up to this many points, from the gathered values above (2 cores, C = 256,
#: k = 30, B·N = 3,200: 3 ms against 58 ms at N = 100, 26 against 55 at N = 1,024)
ADJACENCY_MAX_POINTS = 1024


class EdgeConv(nn.Module):
    """DGCNN edge convolution with max aggregation over a kNN graph.

    ``f'_i = max_{j ∈ N(i)} LeakyReLU(Norm(W · [f_j − f_i, f_i] + b))`` — see the module
    docstring for the edge-feature convention and the fast form.

    Args:
        in_channels: C, the width of the input point features.
        out_channels: C_out, the width of the output point features.
        k: neighbours per point when the layer builds the graph itself (paper: 30).
        norm: ``"batch"`` (BatchNorm over all edges of the batch, DGCNN's choice; in eval mode a
            fixed affine map, so batch elements are independent — in train mode they are not),
            ``"group"`` (GroupNorm over each element's edges; elements independent in both modes)
            or ``"none"``.
        num_groups: groups for ``norm="group"``; must divide ``out_channels``.
        negative_slope: LeakyReLU slope (DGCNN: 0.2).
        bias: add a bias before the norm; default ``norm == "none"`` (a norm makes it redundant).
        include_self: when the layer builds the graph, count the point itself among its ``k``
            neighbours, as DGCNN's reference code does (its own edge is ``[0, f_i]``).

    Graph (``forward``): ``idx`` if given; else a static kNN graph on ``points``; else a dynamic
    kNN graph on the input ``features`` (DGCNN). Built with :func:`prgcn_modules.ops.knn_graph`,
    which never links a point to a padded one.

    Padding: with ``lengths``, padded points are never neighbours, are left out of the norm
    statistics, and their output rows are zero, so padding never changes a valid point's output.

    Shapes:
        - features: ``(B, N, C)`` float
        - points: ``(B, N, D)`` float, optional (graph coordinates, usually D = 3, metres)
        - idx: ``(B, N, k')`` int64 in ``[0, N)``, optional (``idx[b, i]`` are the neighbours of
          point ``i``; ``k'`` may differ from ``k``; with ``lengths`` it must not link a valid
          point to a padded one)
        - lengths: ``(B,)`` int64 valid counts, optional
        - output: ``(B, N, C_out)``
    """

    #: train-mode BatchNorm from sums over the points (module docstring, "Fast form"); False
    #: normalises the ``(B, N, k, C_out)`` edge tensor with ``nn.BatchNorm1d`` instead, the
    #: path before 2026-12-21 (same values; ``benchmarks/training.py`` times the two)
    edge_free_batch_norm: bool = True

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        k: int = 30,
        norm: str = "batch",
        num_groups: int = 8,
        negative_slope: float = 0.2,
        bias: bool | None = None,
        include_self: bool = True,
    ) -> None:
        super().__init__()
        self.in_channels = check_positive_int(in_channels, "in_channels")
        self.out_channels = check_positive_int(out_channels, "out_channels")
        self.k = check_positive_int(k, "k")
        self.norm_kind = check_choice(norm, "norm", NORMS)
        self.negative_slope = float(negative_slope)
        self.include_self = bool(include_self)
        if bias is None:
            bias = norm == "none"
        self.lin = nn.Linear(2 * in_channels, out_channels, bias=bias)
        if norm == "batch":
            self.norm: nn.Module | None = nn.BatchNorm1d(out_channels)
        elif norm == "group":
            check_positive_int(num_groups, "num_groups")
            if out_channels % num_groups:
                raise InputError(
                    f"num_groups must divide out_channels; got num_groups={num_groups}, "
                    f"out_channels={out_channels}"
                )
            self.norm = nn.GroupNorm(num_groups, out_channels)
        else:
            self.norm = None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.lin.reset_parameters()
        if self.norm is not None:
            self.norm.reset_parameters()
            if isinstance(self.norm, nn.BatchNorm1d):
                self.norm.reset_running_stats()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.in_channels}, {self.out_channels}, k={self.k}, "
            f"norm={self.norm_kind!r}, include_self={self.include_self})"
        )

    # ------------------------------------------------------------------ graph
    def build_graph(
        self,
        features: torch.Tensor,
        *,
        points: torch.Tensor | None = None,
        idx: torch.Tensor | None = None,
        lengths: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The ``(B, N, k)`` neighbour indices ``forward`` uses (given, static or dynamic)."""
        B, N, _ = features.shape
        if idx is not None:
            idx = check_tensor(idx, "idx")
            if idx.ndim != 3 or idx.shape[0] != B or idx.shape[1] != N or idx.shape[2] < 1:
                raise ShapeError(
                    f"idx must have shape ({B}, {N}, k) matching features; got "
                    f"{format_shape(idx.shape)}"
                )
            if idx.dtype != torch.int64:
                raise DTypeError(f"idx must be an int64 tensor; got {idx.dtype}")
            check_same_device(features=features, idx=idx)
            if idx.numel() and checking_values() and (int(idx.min()) < 0 or int(idx.max()) >= N):
                raise InputError(
                    f"idx must lie in [0, {N}); got values in [{int(idx.min())}, {int(idx.max())}]"
                )
            return idx
        coords = features if points is None else points
        return knn_graph(
            coords, self.k, lengths=lengths, include_self=self.include_self
        )

    def _check_inputs(self, features, points, lengths):
        features = check_tensor(features, "features")
        if features.ndim != 3:
            raise ShapeError(
                f"features must have shape (B, N, {self.in_channels}); got "
                f"{format_shape(features.shape)}"
            )
        B, N, C = features.shape
        if C != self.in_channels:
            hint = ""
            if N == self.in_channels:
                hint = ": looks channels-first (transpose the last two dimensions)"
            raise ShapeError(
                f"features must have shape (B, N, {self.in_channels}); got "
                f"{format_shape(features.shape)}{hint}"
            )
        check_features(features, "features", batch=B, count=N)
        if points is not None:
            points = check_tensor(points, "points")
            points = check_points(points, "points", dim=points.shape[-1] if points.ndim else 3)
            if points.shape[:2] != features.shape[:2]:
                raise ShapeError(
                    f"points must have shape ({B}, {N}, D) matching features; got "
                    f"{format_shape(points.shape)}"
                )
            check_same_device(features=features, points=points)
        lengths = check_lengths(lengths, "lengths", batch=B, max_len=N, device=features.device)
        return features, points, lengths

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        features: torch.Tensor,
        *,
        points: torch.Tensor | None = None,
        idx: torch.Tensor | None = None,
        lengths: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Edge convolution in the fast form (linear map before the gather); see the class."""
        features, points, lengths = self._check_inputs(features, points, lengths)
        idx = self.build_graph(features, points=points, idx=idx, lengths=lengths)
        B, N, C = features.shape
        mask = valid_mask(lengths, B, N, features.device)
        features = zero_padding(features, mask)
        C_out = self.out_channels
        weight = self.lin.weight  # (C_out, 2C): [W1 | W2]
        w_neighbour = weight[:, :C]
        w_centre = weight[:, C:] - w_neighbour
        affine = self._fixed_affine()
        # BatchNorm with this batch's statistics is a per-channel affine map too, whose
        # statistics need no edge tensor (module docstring, "Fast form")
        batch_stats = (
            affine is None and type(self.norm) is nn.BatchNorm1d and self.edge_free_batch_norm
        )
        sign = None
        if affine is not None:
            sign = torch.where(affine[0] >= 0, 1.0, -1.0).to(weight.dtype)
        elif batch_stats:
            gamma = self.norm.weight.detach() if self.norm.affine else weight.new_ones(C_out)
            sign = torch.where(gamma >= 0, 1.0, -1.0).to(weight.dtype)
        if sign is not None:
            # Norm and activation are a monotone map per channel, increasing where the scale
            # s >= 0: fold sign(s) into W1 so that one max over the neighbours serves both
            # signs, s·(W1 f_j + c_i) = |s|·(sign(s) W1 f_j) + s·c_i.
            w_neighbour = w_neighbour * sign[:, None]
        projected = features @ torch.cat([w_neighbour, w_centre], dim=0).t()  # (B, N, 2 C_out)
        neighbour_part, centre_part = projected.split(C_out, dim=-1)  # (B, N, C_out) each
        if self.lin.bias is not None:
            centre_part = centre_part + self.lin.bias
        if batch_stats:
            affine = self._batch_affine(neighbour_part, centre_part, idx, mask, sign)
        if affine is not None:
            scale, shift = affine
            best = knn_max(neighbour_part, idx)  # (B, N, C_out): max_j sign(s)·W1 f_j
            out = F.leaky_relu(
                scale.abs() * best + scale * centre_part + shift, self.negative_slope
            )
        else:
            gathered = knn_gather(neighbour_part, idx)  # (B, N, k, C_out)
            edges = gathered + centre_part.unsqueeze(2)  # (B, N, k, C_out)
            edges = self._normalise(edges, mask)
            out = F.leaky_relu(edges, self.negative_slope).amax(dim=2)
        return zero_padding(out, mask)

    def forward_naive(
        self,
        features: torch.Tensor,
        *,
        points: torch.Tensor | None = None,
        idx: torch.Tensor | None = None,
        lengths: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The gather-then-convolve form (:func:`edge_conv_naive`) with this layer's graph."""
        features, points, lengths = self._check_inputs(features, points, lengths)
        idx = self.build_graph(features, points=points, idx=idx, lengths=lengths)
        return edge_conv_naive(self, features, idx, lengths=lengths)

    # ------------------------------------------------------------------ norm
    def _batch_affine(self, neighbour, centre, idx, mask, sign):
        """``(scale, shift)`` of BatchNorm with this batch's statistics of the edges
        ``e_ij = a_j + c_i`` of the valid centres (the module docstring's sums), updating the
        running statistics as BatchNorm does in train mode.

        ``neighbour`` holds ``sign·a`` (``sign``: ±1 per channel). The neighbour sums
        ``A_i`` come from the ``(B, N, N)`` edge counts and one batched matmul when
        ``N <= ADJACENCY_MAX_POINTS``, else from the gathered values.
        """
        bn: nn.BatchNorm1d = self.norm  # type: ignore[assignment]
        B, N, K = idx.shape
        dtype = torch.promote_types(neighbour.dtype, torch.float32)  # bf16/fp16 sums in fp32
        a = neighbour.to(dtype) * sign
        c = centre.to(dtype)
        weights = a.new_ones(B, N) if mask is None else mask.to(a.dtype)
        edge_weights = weights[:, :, None].expand(B, N, K)  # edges of valid centres count
        if N <= ADJACENCY_MAX_POINTS:
            counts = a.new_zeros(B, N, N).scatter_add_(2, idx, edge_weights)  # (B, i, j)
            neighbour_sum = counts @ a  # (B, N, C): Σ_{j ∈ N(i)} a_j (0 for padded i)
            degree = counts.sum(dim=1)[..., None]  # (B, N, 1): edges that end at j
        else:
            neighbour_sum = knn_gather(a, idx).sum(dim=2) * weights[..., None]
            degree = torch.zeros_like(weights).scatter_add_(
                1, idx.reshape(B, N * K), edge_weights.reshape(B, N * K)
            )[..., None]
        count = float(weights.sum()) * K
        if count <= 1:
            raise ValueError(
                f"Expected more than 1 value per channel when training, got {int(count)} "
                "edges (EdgeConv with BatchNorm in train mode)"
            )
        centre_weights = weights[..., None] * K
        share_a = (degree * a).sum(dim=(0, 1)) / count
        share_c = (centre_weights * c).sum(dim=(0, 1)) / count
        a_c, c_c = a - share_a, c - share_c  # e_ij − mean = a'_j + c'_i
        sums_c = neighbour_sum - K * share_a  # Σ_{j ∈ N(i)} a'_j
        residual = (  # Σ (a'_j + c'_i) / n: zero but for rounding
            (degree * a_c).sum(dim=(0, 1)) + (centre_weights * c_c).sum(dim=(0, 1))
        ) / count
        square = (
            (degree * a_c.square()).sum(dim=(0, 1))
            + 2.0 * (weights[..., None] * c_c * sums_c).sum(dim=(0, 1))
            + (centre_weights * c_c.square()).sum(dim=(0, 1))
        ) / count
        var = (square - residual.square()).clamp_min(0.0)
        mean = share_a + share_c + residual
        if bn.training and bn.track_running_stats and bn.running_mean is not None:
            with torch.no_grad():
                factor = 0.0 if bn.momentum is None else bn.momentum
                if bn.num_batches_tracked is not None:
                    bn.num_batches_tracked.add_(1)
                    if bn.momentum is None:
                        factor = 1.0 / float(bn.num_batches_tracked)
                bn.running_mean.lerp_(mean.detach().to(bn.running_mean.dtype), factor)
                unbiased = var.detach() * (count / (count - 1))
                bn.running_var.lerp_(unbiased.to(bn.running_var.dtype), factor)
        scale = torch.rsqrt(var + bn.eps)
        if bn.affine:
            scale = scale * bn.weight.to(dtype)
        shift = -mean * scale
        if bn.affine:
            shift = shift + bn.bias.to(dtype)
        return scale, shift

    def _fixed_affine(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(scale, shift)`` per channel when the norm is a fixed affine map, else ``None``."""
        if self.norm is None:
            ones = self.lin.weight.new_ones(self.out_channels)
            return ones, torch.zeros_like(ones)
        if isinstance(self.norm, nn.BatchNorm1d) and not self.norm.training:
            # the norm's own mode decides (train.frozen_norm puts only the norms in eval mode)
            bn = self.norm
            if bn.running_var is None or bn.running_mean is None:
                return None
            inv_std = torch.rsqrt(bn.running_var + bn.eps)
            scale = inv_std if bn.weight is None else bn.weight * inv_std
            shift = -bn.running_mean * scale
            if bn.bias is not None:
                shift = shift + bn.bias
            return scale, shift
        return None

    def _normalise(self, edges: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """Apply the norm to ``edges (B, N, k, C_out)``; padded points leave the statistics."""
        if self.norm is None:
            return edges
        B, N, K, C_out = edges.shape
        if isinstance(self.norm, nn.BatchNorm1d):
            if mask is None or not self.training:
                return self.norm(edges.reshape(-1, C_out)).view(B, N, K, C_out)
            out = torch.zeros_like(edges)
            valid = edges[mask]  # (V, k, C_out)
            out[mask] = self.norm(valid.reshape(-1, C_out)).view_as(valid)
            return out
        gn: nn.GroupNorm = self.norm  # type: ignore[assignment]
        G = gn.num_groups
        grouped = edges.view(B, N, K, G, C_out // G)
        if mask is None:
            weights = edges.new_ones(B, N, 1, 1, 1)
        else:
            weights = mask.to(edges.dtype).view(B, N, 1, 1, 1)
        count = (weights.sum(dim=(1, 2, 3, 4)) * K * (C_out // G)).clamp_min(1.0)
        count = count.view(B, 1, 1, 1, 1)
        mean = (grouped * weights).sum(dim=(1, 2, 4), keepdim=True) / count
        centred = grouped - mean
        var = (centred.square() * weights).sum(dim=(1, 2, 4), keepdim=True) / count
        normed = (centred * torch.rsqrt(var + gn.eps)).view(B, N, K, C_out)
        if gn.affine:
            normed = normed * gn.weight + gn.bias
        return normed


def edge_conv_naive(
    layer: EdgeConv,
    features: torch.Tensor,
    idx: torch.Tensor,
    *,
    lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """The slow, obvious EdgeConv: build the ``(B, N, k, 2C)`` edge tensor, then convolve.

    Uses ``layer``'s parameters and norm (including its train/eval mode), so it must agree with
    ``layer(features, idx=idx, lengths=lengths)`` up to float rounding.

    Shapes:
        - features: ``(B, N, C)``; idx: ``(B, N, k)`` int64; lengths: ``(B,)`` or None
        - output: ``(B, N, C_out)``
    """
    B, N, C = features.shape
    mask = valid_mask(lengths, B, N, features.device)
    features = zero_padding(features, mask)
    neighbours = knn_gather(features, idx)  # (B, N, k, C)
    centres = features.unsqueeze(2).expand_as(neighbours)  # (B, N, k, C)
    edges = torch.cat([neighbours - centres, centres], dim=-1)  # (B, N, k, 2C)
    hidden = layer.lin(edges)  # (B, N, k, C_out)
    hidden = layer._normalise(hidden, mask)
    out = F.leaky_relu(hidden, layer.negative_slope).amax(dim=2)
    return zero_padding(out, mask)
