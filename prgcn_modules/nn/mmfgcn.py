"""MMF-GCN: the multi-modal fusion graph convolutional network of PR-GCN (Zhou et al., 2021).

Data flow (letters as in DESIGN.md; S = ``num_refined_samples``)::

    f_i    = [rgb_i, (p_i − c) / s]                       (B, N, C_rgb + 3)  node features
    G      = kNN(p, k)                                    (B, N, k)          on raw coordinates
    G_f    = [EC_1(f), EC_2(EC_1(f)), …] concatenated     (B, N, ΣC_f)       GCN_f (DGCNN-style)
    r      = FPS(refined, S)                              (B, S, 3)
    G_ref  = [EC'_1((r − c)/s), …] concatenated           (B, S, ΣC_ref)     GCN_ref, own kNN graph
    carry  = fusion(G_ref → raw points)                   (B, N, C_carry)
    g      = max_i G_f[i]  (``global_feature``)           (B, 1, ΣC_f)       broadcast to each i
    G_o    = T([G_f, carry, g])                           (B, N, d)          point-wise FC layers

``c`` is the centroid of the valid raw points and ``s = xyz_scale`` a fixed length (0.1 m by
default, about the radius of a Linemod object). Centring on ``c`` makes every feature invariant
to a translation of the input (raw and refined clouds moved together); a *fixed* metric scale
(rather than, say, the cloud's radius) keeps the object's size visible to the network, which a
pose regressor whose translations are metric offsets needs.

Fusion of the refined cloud (the paper's "concatenation" of two different point sets; the
``fusion`` option):

- ``"nearest"``: each raw point receives the GCN_ref features of its nearest refined sample
  (local geometry of the completed shape where the raw point is);
- ``"global"``: each raw point receives the max-pool of GCN_ref over the refined samples
  (a code of the completed shape, like DenseFusion's global feature);
- ``"both"`` (default): the two concatenated.

Global context (``global_feature``, default on): GCN_f's graph is local (k neighbours on the
raw cloud), so without it a raw point's fused feature sees only its patch of the object plus
the refined cloud's geometry-only code, and a per-point rotation hypothesis must be guessed
from a patch. ``global_feature=True`` max-pools G_f over the valid raw points (colour and
geometry of the whole visible part) and gives it to every point before T, as DenseFusion's
global feature and DGCNN's segmentation head do. ``global_feature=False`` is the bare data
flow above (no run measured the two against each other yet: docs/engine.md, "Learning").

``use_refined=False`` builds GCN_f and T only (the paper's "Baseline + MMF-GCN" ablation, and
the PVN3D setting); its ``forward`` takes ``refined=None``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .._validation import (
    check_choice,
    check_features,
    check_finite,
    check_finite_valid,
    check_lengths,
    check_points,
    check_positive_int,
    check_same_device,
    format_shape,
    valid_mask,
    zero_padding,
)
from ..errors import InputError, ShapeError
from ..ops import farthest_point_sample, gather_points, knn_graph, knn_points
from .edgeconv import EdgeConv

__all__ = ["MMFGCN", "PointMLP", "normalise_xyz", "valid_centroid", "FUSIONS"]

FUSIONS = ("nearest", "global", "both")


def valid_centroid(points: torch.Tensor, lengths: torch.Tensor | None) -> torch.Tensor:
    """``(B, 1, 3)`` mean of the valid points of ``points (B, N, 3)`` (0 where none is valid);
    padded rows may hold anything."""
    if lengths is None:
        return points.mean(dim=1, keepdim=True)
    mask = valid_mask(lengths, points.shape[0], points.shape[1], points.device)
    total = zero_padding(points, mask).sum(dim=1, keepdim=True)
    return total / lengths.clamp_min(1).to(points.dtype).view(-1, 1, 1)


def normalise_xyz(points: torch.Tensor, centre: torch.Tensor, scale: float) -> torch.Tensor:
    """``(points − centre) / scale``: translation-invariant node coordinates (dimensionless)."""
    return (points - centre) / scale


class PointMLP(nn.Module):
    """Point-wise fully connected layers ``Linear → LeakyReLU`` (no norm: points stay
    independent in train and eval mode, so padding cannot leak through statistics).

    Shapes:
        - features: ``(B, N, C_in)`` → ``(B, N, channels[-1])``
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], *, negative_slope=0.2):
        super().__init__()
        if not channels:
            raise InputError("channels must name at least one layer width; got ()")
        self.in_channels = check_positive_int(in_channels, "in_channels")
        self.channels = tuple(check_positive_int(c, "channels entry") for c in channels)
        self.negative_slope = float(negative_slope)
        widths = (in_channels, *self.channels)
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )

    @property
    def out_channels(self) -> int:
        return self.channels[-1]

    def reset_parameters(self) -> None:
        for layer in self.layers:
            layer.reset_parameters()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.in_channels}, channels={self.channels})"

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            features = F.leaky_relu(layer(features), self.negative_slope)
        return features


class MMFGCN(nn.Module):
    """Multi-modal fusion GCN: RGB + raw geometry on one kNN graph, plus the refined cloud.

    See the module docstring for the data flow and the ``fusion`` choices.

    Args:
        rgb_channels: C_rgb, width of the per-point RGB features (the texture encoder's 32).
        k: neighbours of both kNN graphs (paper: 30); each point counts itself (DGCNN).
        num_refined_samples: S, refined points kept by FPS for GCN_ref (paper: 100).
        use_refined: build GCN_ref and the fusion; ``False``: GCN_f alone (``refined=None``).
        geometry_channels: output widths of the EdgeConv layers of GCN_f.
        refined_channels: output widths of the EdgeConv layers of GCN_ref.
        fc_channels: widths of the point-wise FC layers T; the last is d, the output width.
        fusion: ``"nearest"``, ``"global"`` or ``"both"`` (see the module docstring).
        norm: EdgeConv norm (``"batch"``, ``"group"``, ``"none"``).
        xyz_scale: s in metres, the divisor of the centred coordinates.
        dynamic_graph: rebuild GCN_f's graph from the features after the first layer (DGCNN);
            default ``False``: the paper's static graph on the raw coordinates.
        global_feature: give every point the max-pool of G_f over the valid raw points
            (module docstring, "Global context"); ``False``: T sees local features only.

    Padding: with ``lengths``, padded points are no neighbours, do not move the centroid, are
    never matched to refined samples, and their output rows are zero.

    Shapes:
        - points: ``(B, N, 3)`` metres, camera frame
        - rgb_features: ``(B, N, C_rgb)``
        - refined: ``(B, M, 3)`` metres, camera frame, ``M ≥ S`` (required iff ``use_refined``)
        - lengths: ``(B,)`` int64 valid raw points, optional
        - output: ``(B, N, d)``
    """

    def __init__(
        self,
        rgb_channels: int = 32,
        *,
        k: int = 30,
        num_refined_samples: int = 100,
        use_refined: bool = True,
        geometry_channels: tuple[int, ...] = (64, 128, 256),
        refined_channels: tuple[int, ...] = (64, 64, 128),
        fc_channels: tuple[int, ...] = (512, 512),
        fusion: str = "both",
        norm: str = "batch",
        xyz_scale: float = 0.1,
        dynamic_graph: bool = False,
        global_feature: bool = True,
    ) -> None:
        super().__init__()
        self.global_feature = bool(global_feature)
        self.rgb_channels = check_positive_int(rgb_channels, "rgb_channels")
        self.k = check_positive_int(k, "k")
        self.num_refined_samples = check_positive_int(num_refined_samples, "num_refined_samples")
        self.use_refined = bool(use_refined)
        self.fusion = check_choice(fusion, "fusion", FUSIONS)
        if not float(xyz_scale) > 0:
            raise InputError(f"xyz_scale must be a positive length in metres; got {xyz_scale}")
        self.xyz_scale = float(xyz_scale)
        self.dynamic_graph = bool(dynamic_graph)
        if not geometry_channels:
            raise InputError("geometry_channels must name at least one EdgeConv width; got ()")
        self.geometry_layers = _edgeconv_stack(rgb_channels + 3, geometry_channels, k, norm)
        fused = sum(geometry_channels) * (2 if self.global_feature else 1)
        if self.use_refined:
            if not refined_channels:
                raise InputError("refined_channels must name at least one EdgeConv width")
            if k > num_refined_samples:
                raise InputError(
                    f"k must be <= num_refined_samples; got k={k}, "
                    f"num_refined_samples={num_refined_samples}"
                )
            self.refined_layers = _edgeconv_stack(3, refined_channels, k, norm)
            carried = sum(refined_channels)
            fused += carried * (2 if fusion == "both" else 1)
        else:
            self.refined_layers = nn.ModuleList()
        self.fc = PointMLP(fused, tuple(fc_channels))

    @property
    def out_channels(self) -> int:
        """d, the width of the fused per-point features."""
        return self.fc.out_channels

    def reset_parameters(self) -> None:
        for layer in [*self.geometry_layers, *self.refined_layers]:
            layer.reset_parameters()
        self.fc.reset_parameters()

    def extra_repr(self) -> str:
        return (
            f"rgb_channels={self.rgb_channels}, k={self.k}, use_refined={self.use_refined}, "
            f"num_refined_samples={self.num_refined_samples}, fusion={self.fusion!r}, "
            f"xyz_scale={self.xyz_scale}, global_feature={self.global_feature}, "
            f"out_channels={self.out_channels}"
        )

    def forward(
        self,
        points: torch.Tensor,
        rgb_features: torch.Tensor,
        refined: torch.Tensor | None = None,
        *,
        lengths: torch.Tensor | None = None,
    ) -> torch.Tensor:
        points, rgb_features, refined, lengths = check_fusion_inputs(
            self, points, rgb_features, refined, lengths
        )
        B, N, _ = points.shape
        centre = valid_centroid(points, lengths)  # (B, 1, 3)
        node = torch.cat([rgb_features, normalise_xyz(points, centre, self.xyz_scale)], dim=-1)
        idx = knn_graph(points, self.k, lengths=lengths, include_self=True)
        outputs = []
        for depth, layer in enumerate(self.geometry_layers):
            graph = None if (self.dynamic_graph and depth > 0) else idx
            node = layer(node, idx=graph, lengths=lengths)
            outputs.append(node)
        g_f = torch.cat(outputs, dim=-1)  # G_f (B, N, ΣC_f)
        parts = [g_f]
        if self.global_feature:
            mask = valid_mask(lengths, B, N, points.device)
            pooled = g_f if mask is None else g_f.masked_fill(~mask[..., None], float("-inf"))
            code = pooled.amax(dim=1, keepdim=True)  # (B, 1, ΣC_f)
            parts.append(code.expand(B, N, code.shape[-1]))

        if self.use_refined:
            assert refined is not None
            sample_idx = farthest_point_sample(refined, self.num_refined_samples)  # (B, S)
            samples = gather_points(refined, sample_idx)  # (B, S, 3)
            ref_idx = knn_graph(samples, self.k, include_self=True)  # (B, S, k)
            ref_node = normalise_xyz(samples, centre, self.xyz_scale)
            ref_outputs = []
            for layer in self.refined_layers:
                ref_node = layer(ref_node, idx=ref_idx)
                ref_outputs.append(ref_node)
            g_ref = torch.cat(ref_outputs, dim=-1)  # (B, S, ΣC_ref)
            if self.fusion in ("nearest", "both"):
                nearest = knn_points(points, samples, 1, query_lengths=lengths).idx  # (B, N, 1)
                parts.append(gather_points(g_ref, nearest.squeeze(-1)))  # (B, N, ΣC_ref)
            if self.fusion in ("global", "both"):
                code = g_ref.amax(dim=1, keepdim=True)  # (B, 1, ΣC_ref)
                parts.append(code.expand(B, N, code.shape[-1]))
        fused = self.fc(torch.cat(parts, dim=-1))  # (B, N, d)
        return zero_padding(fused, valid_mask(lengths, B, N, points.device))


def _edgeconv_stack(in_channels: int, widths, k: int, norm: str) -> nn.ModuleList:
    layers = []
    width = in_channels
    for out in widths:
        layers.append(EdgeConv(width, check_positive_int(out, "channel width"), k=k, norm=norm))
        width = out
    return nn.ModuleList(layers)


def check_fusion_inputs(module, points, rgb_features, refined, lengths):
    """Shared input checks of :class:`MMFGCN` and the DGCNN baseline (same contract)."""
    points = check_points(points, "points")
    B, N, _ = points.shape
    rgb_features = check_features(
        rgb_features, "rgb_features", batch=B, count=N, channels=module.rgb_channels
    )
    check_same_device(points=points, rgb_features=rgb_features)
    if module.use_refined:
        if refined is None:
            raise InputError(
                f"{type(module).__name__} was built with use_refined=True and needs the refined "
                "cloud (B, M, 3); pass refined=..., or build it with use_refined=False"
            )
        refined = check_points(refined, "refined")
        if refined.shape[0] != B:
            raise ShapeError(
                f"refined must have shape ({B}, M, 3) matching points; got "
                f"{format_shape(refined.shape)}"
            )
        if refined.shape[1] < module.num_refined_samples:
            raise InputError(
                f"refined must hold at least num_refined_samples={module.num_refined_samples} "
                f"points; got M={refined.shape[1]}"
            )
        check_finite(refined, "refined")
        check_same_device(points=points, refined=refined)
    elif refined is not None:
        raise InputError(
            f"{type(module).__name__} was built with use_refined=False; got a refined cloud. "
            "Build it with use_refined=True to fuse it"
        )
    lengths = check_lengths(lengths, "lengths", batch=B, max_len=N, device=points.device)
    mask = valid_mask(lengths, B, N, points.device)
    check_finite_valid(points, mask, "points")
    check_finite_valid(rgb_features, mask, "rgb_features")
    return zero_padding(points, mask), zero_padding(rgb_features, mask), refined, lengths
