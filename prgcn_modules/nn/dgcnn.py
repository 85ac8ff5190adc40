"""A plain DGCNN on concatenated features: the baseline of PR-GCN's Table 5 (no MMF-GCN).

Where MMF-GCN keeps the modalities and the two point sets in separate, purpose-built graphs,
this baseline *concatenates* everything into one DGCNN (Wang et al., TOG 2019, segmentation
variant):

- one node per raw point with features ``[rgb_i, (p_i − c)/s, 0]``;
- with a refined cloud (``use_refined=True``), one node per FPS sample ``r_j`` of it with
  ``[0, (r_j − c)/s, 1]`` (no colour; the last channel flags refined nodes) — the two point
  sets concatenated into one graph;
- EdgeConv layers whose first graph is the kNN graph of the node coordinates and whose later
  graphs are rebuilt from the features (dynamic, DGCNN); the layer outputs concatenated,
  a point-wise layer and a global max-pool (DGCNN's global feature) broadcast back;
- point-wise FC layers; the rows of the raw points are returned.

Same constructor keywords and ``forward`` contract as :class:`~prgcn_modules.nn.MMFGCN`, so the
two are interchangeable inside :class:`~prgcn_modules.nn.PRGCN` (``use_mmfgcn=False``).
``c`` and ``s`` are the valid raw centroid and the fixed ``xyz_scale`` (translation invariance).
"""

from __future__ import annotations

import torch
from torch import nn

from .._validation import check_positive_int, valid_mask, zero_padding
from ..errors import InputError
from ..ops import farthest_point_sample, gather_points, knn_graph
from .edgeconv import EdgeConv
from .mmfgcn import PointMLP, check_fusion_inputs, normalise_xyz, valid_centroid

__all__ = ["DGCNN"]


class DGCNN(nn.Module):
    """Plain dynamic-graph CNN over the concatenated per-point features (Table 5 baseline).

    Args:
        rgb_channels: C_rgb, width of the per-point RGB features.
        k: neighbours of the (dynamic) kNN graphs (paper: 30); each node counts itself.
        num_refined_samples: S, refined points kept by FPS and appended as nodes.
        use_refined: append the refined samples as graph nodes (needs ``refined``).
        channels: EdgeConv output widths.
        global_channels: width of the point-wise layer before the global max-pool.
        fc_channels: point-wise FC widths after the global feature; the last is d.
        norm: EdgeConv norm.
        xyz_scale: s in metres.

    Shapes:
        - points: ``(B, N, 3)``; rgb_features: ``(B, N, C_rgb)``; refined: ``(B, M, 3)``, M ≥ S
        - lengths: ``(B,)`` int64, optional
        - output: ``(B, N, d)`` (rows of padded points are zero)
    """

    def __init__(
        self,
        rgb_channels: int = 32,
        *,
        k: int = 30,
        num_refined_samples: int = 100,
        use_refined: bool = True,
        channels: tuple[int, ...] = (64, 64, 128),
        global_channels: int = 512,
        fc_channels: tuple[int, ...] = (512, 512),
        norm: str = "batch",
        xyz_scale: float = 0.1,
    ) -> None:
        super().__init__()
        self.rgb_channels = check_positive_int(rgb_channels, "rgb_channels")
        self.k = check_positive_int(k, "k")
        self.num_refined_samples = check_positive_int(num_refined_samples, "num_refined_samples")
        self.use_refined = bool(use_refined)
        if not float(xyz_scale) > 0:
            raise InputError(f"xyz_scale must be a positive length in metres; got {xyz_scale}")
        self.xyz_scale = float(xyz_scale)
        if not channels:
            raise InputError("channels must name at least one EdgeConv width; got ()")
        node_channels = rgb_channels + 3 + (1 if self.use_refined else 0)
        layers = []
        width = node_channels
        for out in channels:
            layers.append(EdgeConv(width, check_positive_int(out, "channel width"), k=k, norm=norm))
            width = out
        self.edge_layers = nn.ModuleList(layers)
        self.global_layer = PointMLP(
            sum(channels), (check_positive_int(global_channels, "global_channels"),)
        )
        self.fc = PointMLP(sum(channels) + global_channels, tuple(fc_channels))

    @property
    def out_channels(self) -> int:
        return self.fc.out_channels

    def reset_parameters(self) -> None:
        for layer in self.edge_layers:
            layer.reset_parameters()
        self.global_layer.reset_parameters()
        self.fc.reset_parameters()

    def extra_repr(self) -> str:
        return (
            f"rgb_channels={self.rgb_channels}, k={self.k}, use_refined={self.use_refined}, "
            f"num_refined_samples={self.num_refined_samples}, out_channels={self.out_channels}"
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
        coords = points
        node = torch.cat([rgb_features, normalise_xyz(points, centre, self.xyz_scale)], dim=-1)
        offset = 0
        node_lengths = lengths
        if self.use_refined:
            assert refined is not None
            S = self.num_refined_samples
            samples = gather_points(refined, farthest_point_sample(refined, S))  # (B, S, 3)
            node = torch.cat([node, node.new_zeros(B, N, 1)], dim=-1)
            ref_node = torch.cat(
                [
                    samples.new_zeros(B, S, self.rgb_channels),
                    normalise_xyz(samples, centre, self.xyz_scale),
                    samples.new_ones(B, S, 1),
                ],
                dim=-1,
            )
            # Refined nodes first, so that padded raw points stay at the end for `lengths`.
            node = torch.cat([ref_node, node], dim=1)  # (B, S + N, C_node)
            coords = torch.cat([samples, points], dim=1)  # (B, S + N, 3)
            offset = S
            if lengths is not None:
                node_lengths = lengths + S
        idx = knn_graph(
            coords, self.k, lengths=node_lengths, include_self=True
        )
        outputs = []
        for depth, layer in enumerate(self.edge_layers):
            node = layer(node, idx=idx if depth == 0 else None, lengths=node_lengths)
            outputs.append(node)
        local = torch.cat(outputs, dim=-1)  # (B, S + N, ΣC)
        per_node = self.global_layer(local)  # (B, S + N, C_g)
        mask = valid_mask(node_lengths, B, local.shape[1], points.device)
        if mask is not None:
            per_node = per_node.masked_fill(~mask.unsqueeze(-1), float("-inf"))
        code = per_node.amax(dim=1, keepdim=True)  # (B, 1, C_g)
        local = local[:, offset:]  # (B, N, ΣC): the raw points' rows
        fused = self.fc(torch.cat([local, code.expand(B, N, code.shape[-1])], dim=-1))
        return zero_padding(fused, valid_mask(lengths, B, N, points.device))
