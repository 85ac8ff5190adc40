"""A PVN3D-style host (He et al., CVPR 2020) built from our parts, and MMF-GCN injected into it.

:class:`PVN3DNet` follows PVN3D's network with pure-torch operations (no CUDA extension)::

    rgb (B, 3, H, W) ─ TextureEncoder(128) gathered at choose ───────── rgb_emb (B, N, 128)
    points (B, N, 3) + point_features (B, N, C_in) ─ PointNet++ MSG ── cld_emb (B, N, 128)
    DenseFusion block: [rgb_emb, cld_emb] 256 ‖ [relu(W rgb_emb), relu(W cld_emb)] 512
                       ‖ mean over points of relu(W relu(W [rgb_emb, cld_emb])) 1024 = 1792
    heads (1×1 conv + BN + ReLU): 1792→1024→512→128→O+1 segmentation logits,
                                  1792→1024→512→256→3K keypoint offsets,
                                  1792→1024→512→128→3 centre offsets

PointNet++ (PVN3D's ``Pointnet2MSG``): four multi-scale set-abstraction levels (FPS centres,
ball queries of two radii with 16 and 32 samples, shared MLPs, max-pool) and four feature
propagation levels (three-NN inverse-distance interpolation, unit MLPs), on
:mod:`prgcn_modules.ops` (:func:`~prgcn_modules.ops.farthest_point_sample`,
:func:`~prgcn_modules.ops.ball_query`, :func:`~prgcn_modules.ops.group_points`,
:func:`~prgcn_modules.ops.three_nn`, :func:`~prgcn_modules.ops.three_interpolate`).
Differences from PVN3D, on purpose: the RGB branch is our PSPNet-ResNet18 ``TextureEncoder``
(PVN3D: ResNet-34) sampled at the chosen pixels; the point features are the colours (PVN3D
adds normals: pass ``point_feature_channels=6`` and your own features to use them).

Conventions: tensors points-last (class 0 is background, class ``c + 1`` the object of
``obj_index = c``); offsets point FROM each point TO its target (``vote = point + offset``;
PVN3D stores ``point − keypoint``); metres, camera frame; ``p_cam = R @ p_obj + t``.

Training: :class:`PVN3DLoss` = 2 · focal loss (γ = 2) + 1 · keypoint L1 + 1 · centre L1, the
L1 terms masked to object points and normalised per keypoint by their count (PVN3D's weights
and ``of_l1_loss``). Inference: :func:`estimate_poses` — for every object class predicted in a
frame, MeanShift (Gaussian kernel, bandwidth 8 cm, as PVN3D's evaluation) over the centre votes
selects the inlier points; MeanShift over their votes gives each keypoint; a least-squares
rigid fit (:func:`~prgcn_modules.ops.rigid_fit`, reflection-safe) of the object-frame
keypoints and centre to the voted ones gives the pose. One instance per class per frame, as in
PVN3D.

Adapters: :func:`attach` swaps the DenseFusion block for MMF-GCN (its kNN graph over the whole
scene cloud is :func:`~prgcn_modules.ops.knn_graph`'s: a k-d tree per cloud on CPU, chunked
brute force elsewhere, never an ``N × N`` matrix); PRN does not apply to this host and asking
for it raises :class:`~prgcn_modules.errors.HostIncompatibleError`. The segmentation head
doubles as a segmenter (:func:`labels_to_masks`, :func:`segment_frame`): instance masks for the
object-sample path (``make_object_sample(..., mask=...)``) instead of ground-truth masks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .._validation import (
    check_choice,
    check_features,
    check_points,
    check_positive_int,
    check_tensor,
    format_shape,
)
from ..errors import ConfigError, HostIncompatibleError, InputError, ShapeError
from ..nn import MMFGCN, TextureEncoder
from ..ops import (
    ball_query,
    farthest_point_sample,
    gather_points,
    group_points,
    knn_points,
    rigid_fit,
    three_interpolate,
    three_nn,
)

__all__ = [
    "FUSION_CHANNELS",
    "PVN3D_SA_NPOINTS",
    "CPU_SA_NPOINTS",
    "SA_RADII",
    "CPU_RADIUS_SCALE",
    "HEAD_CHANNELS",
    "CPU_HEAD_CHANNELS",
    "CPU_TEXTURE_STRIDE",
    "CPU_POINT_UNIT",
    "CLASS_WEIGHTINGS",
    "PVN3DOutput",
    "PVN3DLosses",
    "VotedPoses",
    "SetAbstractionMSG",
    "FeaturePropagation",
    "PointNet2MSG",
    "DenseFusionBlock",
    "MMFGCNFusion",
    "PVN3DNet",
    "PVN3DWithMMFGCN",
    "PVN3DLoss",
    "focal_loss",
    "masked_offset_l1",
    "mean_shift",
    "vote_pose",
    "estimate_poses",
    "keypoint_table",
    "labels_to_masks",
    "segment_frame",
    "attach",
    "VARIANTS",
    "PVN3DPoseConfig",
    "PVN3DPoseLosses",
    "InstancePoses",
    "PVN3DPoseModel",
]

FUSION_CHANNELS = 1792  # 256 + 512 + 1024, PVN3D's per-point feature
"""Width of PVN3D's per-point fused feature (256 + 512 + 1024), what its heads read."""
PVN3D_SA_NPOINTS = (2048, 1024, 512, 128)  # for 12,288 scene points
"""PVN3D's PointNet++ set-abstraction sample counts, for its 12,288 scene points."""
CPU_SA_NPOINTS = (512, 256, 128, 32)  # for data.scene.CPU_N_SCENE = 2,048 points
"""The set-abstraction sample counts used on the CPU, for ``data.scene.CPU_N_SCENE`` = 2,048
points."""
SA_RADII = ((0.0175, 0.025), (0.025, 0.05), (0.05, 0.1), (0.1, 0.2))
"""PVN3D's ball radii per PointNet++ level (metres), set for its 12,288 scene points."""
CPU_RADIUS_SCALE = 2.5
"""The radii's scale on the CPU (2,048 points): PVN3D's first-level balls hold about 3 of our
points; scaled by 2.5 they hold 10-30, as PVN3D's do at 12,288 points."""
CPU_TEXTURE_STRIDE = 16
"""The RGB backbone's output stride on the CPU (PSPNet, PVN3D: 8): its last layer at 8 costs
a quarter of a CPU step on whole 320 x 240 frames; at 16, 40 % of a step less in all."""
CPU_POINT_UNIT = 0.1
"""The length (metres) in which PointNet++'s layers see grouped coordinates on the CPU (PVN3D:
metres): a ball of a few centimetres in metres is outweighed by the colours beside it. Fitting 6
generated frames for 160 steps, the keypoint / centre offsets' L1 went from 0.079 / 0.051 m
(metres) to 0.063 / 0.047 m, the instances found from 89 to 100 %."""
HEAD_CHANNELS = (1024, 512)
"""PVN3D's hidden widths of the three heads (each then narrows to 128 or 256 before its
output)."""
CPU_HEAD_CHANNELS = (256, 128)
"""The heads' hidden widths on the CPU: PVN3D's widths cost 60 % of a CPU step at 2,048
points."""
SA_NSAMPLES = ((16, 32), (16, 32), (16, 32), (16, 32))
LOSS_WEIGHTS = (2.0, 1.0, 1.0)  # segmentation, keypoints, centre (PVN3D's training script)
FILLS = ("none", "nearest")


class PVN3DOutput(NamedTuple):
    """Per-point predictions, points-last.

    - keypoint_offsets: ``(B, N, K, 3)`` metres, ``keypoint − point``
    - segmentation: ``(B, N, O + 1)`` logits, class 0 = background
    - centre_offsets: ``(B, N, 3)`` metres, ``centre − point``
    """

    keypoint_offsets: torch.Tensor
    segmentation: torch.Tensor
    centre_offsets: torch.Tensor


class PVN3DLosses(NamedTuple):
    """``total = 2 · segmentation + keypoints + centre`` and its terms (scalars)."""

    total: torch.Tensor
    segmentation: torch.Tensor
    keypoints: torch.Tensor
    centre: torch.Tensor


class VotedPoses(NamedTuple):
    """Poses per object class of one frame or a batch (leading ``B`` for a batch).

    - rotation: ``(…, O, 3, 3)``; translation: ``(…, O, 3)`` metres (identity/zero if not found)
    - found: ``(…, O)`` bool, the class was predicted on at least ``min_points`` points
    - keypoints: ``(…, O, K + 1, 3)`` voted keypoints then centre, camera frame
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    found: torch.Tensor
    keypoints: torch.Tensor


# ---------------------------------------------------------------------------------------------
# PointNet++ (pure torch, points-last)
# ---------------------------------------------------------------------------------------------


def _shared_mlp_2d(widths: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        layers += [nn.Conv2d(a, b, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _shared_mlp_1d(widths: Sequence[int], *, last_plain: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    pairs = list(zip(widths[:-1], widths[1:], strict=True))
    for i, (a, b) in enumerate(pairs):
        if last_plain and i == len(pairs) - 1:
            layers.append(nn.Conv1d(a, b, 1))
        else:
            layers += [nn.Conv1d(a, b, 1, bias=False), nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstractionMSG(nn.Module):
    """PointNet++ multi-scale set abstraction (PVN3D's ``PointnetSAModuleMSG``).

    ``npoint`` FPS centres; per scale a ball query (``radius``, ``nsample``), grouping of
    ``[xyz − centre, features]``, a shared MLP (1×1 conv, BN, ReLU) and a max over the group.

    Shapes:
        - xyz: ``(B, N, 3)``; features: ``(B, N, C)`` or None
        - output: ``(new_xyz (B, npoint, 3), new_features (B, npoint, Σ mlps[s][-1]))``
    """

    def __init__(
        self,
        npoint: int,
        radii: Sequence[float],
        nsamples: Sequence[int],
        mlps: Sequence[Sequence[int]],
        *,
        in_channels: int,
    ) -> None:
        super().__init__()
        if not (len(radii) == len(nsamples) == len(mlps)):
            raise InputError(
                f"radii, nsamples and mlps must have one entry per scale; got {len(radii)}, "
                f"{len(nsamples)} and {len(mlps)}"
            )
        self.npoint = check_positive_int(npoint, "npoint")
        self.radii = tuple(float(r) for r in radii)
        self.nsamples = tuple(check_positive_int(n, "nsamples entry") for n in nsamples)
        self.in_channels = in_channels
        self.mlps = nn.ModuleList(_shared_mlp_2d([in_channels + 3, *m]) for m in mlps)
        self.out_channels = sum(m[-1] for m in mlps)

    def extra_repr(self) -> str:
        return f"npoint={self.npoint}, radii={self.radii}, nsamples={self.nsamples}"

    def forward(
        self,
        xyz: torch.Tensor,
        features: torch.Tensor | None,
        unit: torch.Tensor | float = 1.0,
    ):
        """``unit``: the length (metres) in which the MLPs see the grouped ``xyz − centre``
        (the balls stay in metres)."""
        idx = farthest_point_sample(xyz, self.npoint)  # (B, npoint)
        new_xyz = gather_points(xyz, idx)  # (B, npoint, 3)
        outputs = []
        for radius, nsample, mlp in zip(self.radii, self.nsamples, self.mlps, strict=True):
            ball = ball_query(new_xyz, xyz, radius, nsample).idx  # (B, npoint, nsample)
            grouped = group_points(xyz / unit, ball, centres=new_xyz / unit, features=features)
            grouped = grouped.permute(0, 3, 1, 2)  # (B, 3 + C, npoint, nsample)
            outputs.append(mlp(grouped).amax(dim=-1))  # (B, C', npoint)
        return new_xyz, torch.cat(outputs, dim=1).transpose(1, 2)


class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation (PVN3D's ``PointnetFPModule``): the known level's
    features interpolated at the unknown points (three-NN, inverse-distance weights without
    gradient, as PVN3D), concatenated with the unknown level's own, then a unit MLP.

    Shapes:
        - unknown: ``(B, n, 3)``; known: ``(B, m, 3)``
        - unknown_features: ``(B, n, C1)`` or None; known_features: ``(B, m, C2)``
        - output: ``(B, n, mlp[-1])``
    """

    def __init__(self, mlp: Sequence[int]) -> None:
        super().__init__()
        self.mlp = _shared_mlp_1d(list(mlp))

    def forward(self, unknown, known, unknown_features, known_features):
        nearest = three_nn(unknown, known)
        weights = nearest.weights.detach().to(known_features.dtype)  # bf16 under autocast
        interpolated = three_interpolate(known_features, nearest.idx, weights)  # (B, n, C2)
        if unknown_features is not None:
            interpolated = torch.cat([interpolated, unknown_features], dim=-1)
        return self.mlp(interpolated.transpose(1, 2)).transpose(1, 2)


class PointNet2MSG(nn.Module):
    """PVN3D's PointNet++ geometry branch: 4 MSG set-abstraction + 4 feature-propagation
    levels, per-point ``out_channels = 128``.

    Args:
        in_channels: C_in, per-point input features besides xyz (colours: 3).
        npoints: FPS centres per level (PVN3D :data:`PVN3D_SA_NPOINTS` for 12,288 points).
        radii, nsamples: per level, the two ball radii (metres) and sample counts.
        unit: the length (metres) in which the set-abstraction MLPs see the grouped
            coordinates ``xyz − centre`` (PVN3D: 1, metres). A saved buffer; a state dict saved
            before it existed loads with 1.

    Shapes:
        - points: ``(B, N, 3)`` metres, ``N >= npoints[0]``; features: ``(B, N, C_in)``
        - output: ``(B, N, 128)``
    """

    def __init__(
        self,
        in_channels: int = 3,
        *,
        npoints: Sequence[int] = PVN3D_SA_NPOINTS,
        radii: Sequence[Sequence[float]] = SA_RADII,
        nsamples: Sequence[Sequence[int]] = SA_NSAMPLES,
        unit: float = 1.0,
    ) -> None:
        super().__init__()
        if not (isinstance(unit, int | float) and unit > 0):
            raise InputError(f"unit must be a positive length in metres; got {unit!r}")
        self.register_buffer("unit", torch.tensor(float(unit)))
        if len(npoints) != 4 or len(radii) != 4 or len(nsamples) != 4:
            raise InputError("npoints, radii and nsamples must describe 4 levels each")
        self.npoints = tuple(int(n) for n in npoints)
        if list(self.npoints) != sorted(self.npoints, reverse=True):
            raise InputError(f"npoints must not increase from level to level; got {npoints}")
        mlps = (
            ((16, 16, 32), (32, 32, 64)),
            ((64, 64, 128), (64, 96, 128)),
            ((128, 196, 256), (128, 196, 256)),
            ((256, 256, 512), (256, 384, 512)),
        )
        self.in_channels = check_positive_int(in_channels, "in_channels")
        self.sa = nn.ModuleList()
        width = in_channels
        widths = [in_channels]
        for level in range(4):
            module = SetAbstractionMSG(
                self.npoints[level], radii[level], nsamples[level], mlps[level], in_channels=width
            )
            self.sa.append(module)
            width = module.out_channels
            widths.append(width)  # in, 96, 256, 512, 1024
        self.fp = nn.ModuleList(
            [
                FeaturePropagation((256 + widths[0], 128, 128)),
                FeaturePropagation((512 + widths[1], 256, 256)),
                FeaturePropagation((512 + widths[2], 512, 512)),
                FeaturePropagation((widths[4] + widths[3], 512, 512)),
            ]
        )
        self.out_channels = 128

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Saved before the unit existed: those layers saw metres.
        state_dict.setdefault(prefix + "unit", torch.tensor(1.0))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, points: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        xyz, feats = [points], [features]
        unit = self.unit.to(points.dtype)
        for module in self.sa:
            new_xyz, new_features = module(xyz[-1], feats[-1], unit)
            xyz.append(new_xyz)
            feats.append(new_features)
        for level in range(3, -1, -1):  # coarse to fine
            fp = self.fp[level]
            feats[level] = fp(xyz[level], xyz[level + 1], feats[level], feats[level + 1])
        return feats[0]


# ---------------------------------------------------------------------------------------------
# Fusion blocks
# ---------------------------------------------------------------------------------------------


class DenseFusionBlock(nn.Module):
    """PVN3D's DenseFusion block: per-point 1792 = 256 + 512 + 1024 (module docstring).

    Shapes:
        - rgb_emb: ``(B, N, 128)``; cld_emb: ``(B, N, 128)``; points: ``(B, N, 3)`` (unused)
        - output: ``(B, N, 1792)``
    """

    def __init__(self, rgb_channels: int = 128, geometry_channels: int = 128) -> None:
        super().__init__()
        self.rgb_channels, self.geometry_channels = rgb_channels, geometry_channels
        self.conv2_rgb = nn.Linear(rgb_channels, 256)
        self.conv2_cld = nn.Linear(geometry_channels, 256)
        self.conv3 = nn.Linear(rgb_channels + geometry_channels, 512)
        self.conv4 = nn.Linear(512, 1024)
        self.out_channels = rgb_channels + geometry_channels + 512 + 1024

    def forward(self, rgb_emb, cld_emb, points):
        per_point, pooled = self.forward_parts(rgb_emb, cld_emb)
        pooled = pooled[:, None].expand(-1, per_point.shape[1], -1)  # PVN3D's AvgPool1d(N)
        return torch.cat([per_point, pooled], dim=-1)

    def forward_parts(self, rgb_emb, cld_emb) -> tuple[torch.Tensor, torch.Tensor]:
        """The output in two parts: the per-point ``(B, N, 768)`` and the frame's pooled
        ``(B, 1024)``, which :meth:`forward` repeats at every point (a layer that reads the
        1792 can take the pooled part once per frame)."""
        feat_1 = torch.cat([rgb_emb, cld_emb], dim=-1)  # (B, N, 256)
        feat_2 = torch.cat([F.relu(self.conv2_rgb(rgb_emb)), F.relu(self.conv2_cld(cld_emb))], -1)
        rgbd = F.relu(self.conv4(F.relu(self.conv3(feat_1))))  # (B, N, 1024)
        return torch.cat([feat_1, feat_2], dim=-1), rgbd.mean(dim=1)


class MMFGCNFusion(nn.Module):
    """MMF-GCN in the DenseFusion block's place: node features ``[rgb_emb, cld_emb]``, the kNN
    graph on the raw scene points, output ``d`` brought to ``out_channels`` (1792) by a
    point-wise linear layer when they differ, so the host's heads are unchanged.

    Shapes: as :class:`DenseFusionBlock`.
    """

    def __init__(self, mmfgcn: MMFGCN, out_channels: int = FUSION_CHANNELS) -> None:
        super().__init__()
        self.mmfgcn = mmfgcn
        d = mmfgcn.out_channels
        self.project = nn.Identity() if d == out_channels else nn.Linear(d, out_channels)
        self.out_channels = out_channels

    def forward(self, rgb_emb, cld_emb, points):
        fused = self.mmfgcn(points, torch.cat([rgb_emb, cld_emb], dim=-1))  # (B, N, d)
        return self.project(fused)


# ---------------------------------------------------------------------------------------------
# The host
# ---------------------------------------------------------------------------------------------


def _run_head(
    head: nn.Sequential, fused: torch.Tensor, pooled: torch.Tensor | None, split: int = 0
) -> torch.Tensor:
    """``head(cat([fused[:, :split], pooled repeated at every point, fused[:, split:]], 1))``,
    computed without repeating ``pooled``: the first 1×1 convolution's pooled columns act
    once per frame (the same value, a fraction of the cost).

    Shapes: fused ``(B, split + E, N)`` (the DenseFusion block's per-point part, then ``E``
    extra channels such as the colours); pooled ``(B, P)`` or None (then ``head(fused)``);
    output ``(B, C', N)``.
    """
    if pooled is None:
        return head(fused)
    first = head[0]
    weight = first.weight[..., 0]  # (C_out, split + P + E)
    end = split + pooled.shape[1]
    if weight.shape[1] != fused.shape[1] + pooled.shape[1]:
        raise ShapeError(
            f"the head's first layer reads {weight.shape[1]} channels; got {fused.shape[1]} "
            f"per point and {pooled.shape[1]} pooled"
        )
    point_weight = torch.cat([weight[:, :split], weight[:, end:]], dim=1)[..., None]
    frame = F.linear(pooled.to(weight.dtype), weight[:, split:end])  # (B, C_out)
    out = F.conv1d(fused.to(weight.dtype), point_weight, first.bias) + frame[..., None]
    return head[1:](out)


class _PVN3DBody(nn.Module):
    """The forward pass shared by :class:`PVN3DNet` and :class:`PVN3DWithMMFGCN`."""

    texture: nn.Module
    pointnet2: PointNet2MSG
    fusion: nn.Module
    seg_head: nn.Module
    keypoint_head: nn.Module
    centre_head: nn.Module
    num_objects: int
    num_keypoints: int
    point_feature_channels: int
    colour_skip: bool
    offset_unit: torch.Tensor

    def heads(self) -> tuple[nn.Module, nn.Module, nn.Module]:
        """The segmentation, keypoint and centre heads, in that order."""
        return self.seg_head, self.keypoint_head, self.centre_head

    def _check_inputs(self, rgb, points, choose, point_features):
        points = check_points(points, "points")
        B, N, _ = points.shape
        point_features = check_features(
            point_features, "point_features", batch=B, count=N, channels=self.point_feature_channels
        )
        if N < self.pointnet2.npoints[0]:
            raise InputError(
                f"points must hold at least {self.pointnet2.npoints[0]} points (the first "
                f"PointNet++ level's FPS centres); got N={N}: sample more scene points or "
                "build the host with smaller npoints"
            )
        rgb = check_tensor(rgb, "rgb")
        if rgb.ndim != 4 or rgb.shape[0] != B:
            raise ShapeError(f"rgb must have shape ({B}, 3, H, W); got {format_shape(rgb.shape)}")
        choose = check_tensor(choose, "choose")
        if choose.ndim == 3 and choose.shape[1] == 1:  # PVN3D's (B, 1, N)
            choose = choose[:, 0]
        if choose.shape != (B, N):
            raise ShapeError(
                f"choose must have shape ({B}, {N}) (or PVN3D's ({B}, 1, {N})); got "
                f"{format_shape(choose.shape)}"
            )
        return rgb, points, choose, point_features

    def forward(
        self,
        rgb: torch.Tensor,
        points: torch.Tensor,
        choose: torch.Tensor,
        point_features: torch.Tensor,
    ) -> PVN3DOutput:
        """Per-point segmentation and votes.

        Args:
            rgb: ``(B, 3, H, W)`` float in [0, 1], the whole image.
            points: ``(B, N, 3)`` metres, camera frame, the scene cloud.
            choose: ``(B, N)`` int64 pixel of each point in the flattened image.
            point_features: ``(B, N, C_in)`` per-point inputs of PointNet++ (colours).

        Returns:
            :class:`PVN3DOutput`.
        """
        rgb, points, choose, point_features = self._check_inputs(
            rgb, points, choose, point_features
        )
        B, N, _ = points.shape
        rgb_emb = self.texture.forward_at(rgb, choose)  # (B, N, 128)
        cld_emb = self.pointnet2(points, point_features)  # (B, N, 128)
        if isinstance(self.fusion, DenseFusionBlock):  # its pooled 1024 read once per frame
            fused, pooled = self.fusion.forward_parts(rgb_emb, cld_emb)
        else:
            fused, pooled = self.fusion(rgb_emb, cld_emb, points), None
        fused = fused.transpose(1, 2)  # (B, C, N)
        if self.colour_skip:  # each point's own features beside the fusion
            fused = torch.cat([fused, point_features.transpose(1, 2).to(fused.dtype)], dim=1)
        split = fused.shape[1] - (point_features.shape[-1] if self.colour_skip else 0)
        heads = [_run_head(h, fused, pooled, split) for h in self.heads()]
        segmentation = heads[0].transpose(1, 2)  # (B, N, O + 1)
        keypoints = heads[1].view(B, self.num_keypoints, 3, N)
        centre = heads[2]  # (B, 3, N)
        unit = self.offset_unit.to(centre.dtype)
        return PVN3DOutput(
            keypoint_offsets=keypoints.permute(0, 3, 1, 2) * unit,  # (B, N, K, 3)
            segmentation=segmentation,
            centre_offsets=centre.transpose(1, 2) * unit,
        )

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Saved before the unit existed: those heads predicted metres.
        state_dict.setdefault(prefix + "offset_unit", torch.tensor(1.0))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward_batch(self, batch: Mapping[str, torch.Tensor]) -> PVN3DOutput:
        """:meth:`forward` on a :func:`~prgcn_modules.data.scene.collate_scenes` batch (the
        colours are the point features)."""
        return self(batch["rgb"], batch["points"], batch["choose"], batch["colours"])


class PVN3DNet(_PVN3DBody):
    """A faithful, batched PVN3D network from our parts (see the module docstring).

    Args:
        num_objects: O object classes (the segmentation has O + 1 classes, 0 = background).
        num_keypoints: K keypoints per object (PVN3D: 8).
        point_feature_channels: C_in, PointNet++'s per-point inputs (colours: 3).
        rgb_channels: width of the RGB embedding (PVN3D: 128).
        sa_npoints: FPS centres of the 4 PointNet++ levels (PVN3D: 2048, 1024, 512, 128 for
            12,288 points; :meth:`cpu` uses :data:`CPU_SA_NPOINTS` for 2,048).
        radius_scale: every ball radius is PVN3D's (:data:`SA_RADII`) times this; scale it
            with the points' spacing (:meth:`cpu`: :data:`CPU_RADIUS_SCALE`).
        head_channels: the two hidden widths of the heads (PVN3D: :data:`HEAD_CHANNELS`;
            :meth:`cpu`: :data:`CPU_HEAD_CHANNELS`); each head then narrows to 128 (keypoints:
            256) or the hidden width if smaller, then to its output.
        colour_skip: the heads also read each point's own input features (its colour) beside
            the fused 1792 (PVN3D: False), as PR-GCN's ``colour_skip``.
        zero_offset_init: the last layers of the keypoint and centre heads start at zero, so
            the first votes are the points themselves (PVN3D: False, PyTorch's default init,
            whose first offsets are about 2 m long where the targets are about 0.1 m).
        point_unit: the length (metres) in which PointNet++'s set-abstraction MLPs see the
            grouped coordinates ``xyz − centre`` (PVN3D: 1, metres; see :class:`PointNet2MSG`).
        offset_unit: the length (metres) in which the keypoint and centre heads predict: their
            outputs times ``offset_unit`` are the offsets in metres (PVN3D: 1). A saved buffer;
            a state dict saved before it existed loads with 1.
        texture: the RGB branch, default ``TextureEncoder(rgb_channels)``; any module with
            ``forward_at(rgb, choose) -> (B, N, rgb_channels)``.

    Shapes: see :meth:`forward`. BatchNorm: in eval mode a batch element's output does not
    depend on its batch-mates.
    """

    def __init__(
        self,
        num_objects: int,
        *,
        num_keypoints: int = 8,
        point_feature_channels: int = 3,
        rgb_channels: int = 128,
        sa_npoints: Sequence[int] = PVN3D_SA_NPOINTS,
        radius_scale: float = 1.0,
        head_channels: Sequence[int] = HEAD_CHANNELS,
        colour_skip: bool = False,
        zero_offset_init: bool = False,
        point_unit: float = 1.0,
        offset_unit: float = 1.0,
        texture: nn.Module | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("offset_unit", offset_unit), ("point_unit", point_unit)):
            if not (isinstance(value, int | float) and value > 0):
                raise InputError(f"{name} must be a positive length in metres; got {value!r}")
        self.register_buffer("offset_unit", torch.tensor(float(offset_unit)))
        if not (isinstance(radius_scale, int | float) and radius_scale > 0):
            raise InputError(f"radius_scale must be a positive number; got {radius_scale!r}")
        head_channels = tuple(head_channels)
        if len(head_channels) != 2:
            raise InputError(
                f"head_channels must be the heads' two hidden widths; got {head_channels!r}"
            )
        head_channels = tuple(check_positive_int(c, "head_channels entry") for c in head_channels)
        self.num_objects = check_positive_int(num_objects, "num_objects")
        self.num_keypoints = check_positive_int(num_keypoints, "num_keypoints")
        self.point_feature_channels = check_positive_int(
            point_feature_channels, "point_feature_channels"
        )
        self.rgb_channels = check_positive_int(rgb_channels, "rgb_channels")
        self.texture = TextureEncoder(rgb_channels) if texture is None else texture
        self.radius_scale = float(radius_scale)
        self.head_channels = head_channels
        radii = tuple(tuple(r * self.radius_scale for r in level) for level in SA_RADII)
        self.pointnet2 = PointNet2MSG(
            point_feature_channels, npoints=sa_npoints, radii=radii, unit=point_unit
        )
        self.fusion = DenseFusionBlock(rgb_channels, self.pointnet2.out_channels)
        self.colour_skip = bool(colour_skip)
        width = self.fusion.out_channels + (point_feature_channels if self.colour_skip else 0)
        narrow = lambda last: min(last, head_channels[1])  # noqa: E731
        self.seg_head = _shared_mlp_1d(
            (width, *head_channels, narrow(128), num_objects + 1), last_plain=True
        )
        self.keypoint_head = _shared_mlp_1d(
            (width, *head_channels, narrow(256), 3 * num_keypoints), last_plain=True
        )
        self.centre_head = _shared_mlp_1d((width, *head_channels, narrow(128), 3), last_plain=True)
        self.zero_offset_init = bool(zero_offset_init)
        if self.zero_offset_init:
            for head in (self.keypoint_head, self.centre_head):
                nn.init.zeros_(head[-1].weight)
                nn.init.zeros_(head[-1].bias)

    @classmethod
    def cpu(cls, num_objects: int, **overrides) -> PVN3DNet:
        """The CPU-sized host for ``data.scene.CPU_N_SCENE`` points: :data:`CPU_SA_NPOINTS`,
        :data:`CPU_RADIUS_SCALE`, :data:`CPU_HEAD_CHANNELS`, :data:`CPU_POINT_UNIT`."""
        overrides.setdefault("point_unit", CPU_POINT_UNIT)
        overrides.setdefault("sa_npoints", CPU_SA_NPOINTS)
        overrides.setdefault("radius_scale", CPU_RADIUS_SCALE)
        overrides.setdefault("head_channels", CPU_HEAD_CHANNELS)
        return cls(num_objects, **overrides)

    def extra_repr(self) -> str:
        return (
            f"num_objects={self.num_objects}, num_keypoints={self.num_keypoints}, "
            f"sa_npoints={self.pointnet2.npoints}"
        )


class PVN3DWithMMFGCN(_PVN3DBody):
    """A PVN3D-style host whose DenseFusion block is replaced by :class:`MMFGCNFusion`: same
    ``forward`` signature and :class:`PVN3DOutput`. Shares the host's RGB branch, PointNet++
    and heads (the host's own fusion block is not part of this module)."""

    def __init__(self, host: PVN3DNet, fusion: MMFGCNFusion) -> None:
        super().__init__()
        self.num_objects = host.num_objects
        self.num_keypoints = host.num_keypoints
        self.point_feature_channels = host.point_feature_channels
        self.texture = host.texture
        self.pointnet2 = host.pointnet2
        self.fusion = fusion
        self.colour_skip = host.colour_skip
        self.register_buffer("offset_unit", host.offset_unit.clone())
        self.seg_head = host.seg_head
        self.keypoint_head = host.keypoint_head
        self.centre_head = host.centre_head

    @property
    def adapter_parameters(self) -> list[nn.Parameter]:
        """The parameters the adapter added (MMF-GCN and its projection)."""
        return list(self.fusion.parameters())


_HOST_CONTRACT = (
    "texture",
    "pointnet2",
    "fusion",
    "seg_head",
    "keypoint_head",
    "centre_head",
    "num_objects",
    "num_keypoints",
    "point_feature_channels",
)


def attach(
    host: nn.Module,
    *,
    mmfgcn: MMFGCN | bool | Mapping | None = None,
    prn: object | None = None,
) -> nn.Module:
    """Put MMF-GCN into a PVN3D-style host in place of its DenseFusion block.

    Args:
        host: a :class:`PVN3DNet` (or a module with its attributes: ``texture``, ``pointnet2``,
            ``fusion``, ``seg_head``, ``keypoint_head``, ``centre_head``, ``num_objects``,
            ``num_keypoints``, ``point_feature_channels``), or upstream PVN3D's own network
            (``cnn``, ``pointnet2``, ``rgbd_feat``, ``SEG_layer``, ...): then
            :func:`~prgcn_modules.adapters.pvn3d_upstream.attach_upstream` does the work.
        mmfgcn: an :class:`~prgcn_modules.nn.MMFGCN` built with ``use_refined=False`` and
            ``rgb_channels`` = RGB + PointNet++ widths (256), or ``True`` for the default one
            (paper settings, k = 30), or a dict of MMFGCN keyword arguments.
        prn: not supported: raises :class:`~prgcn_modules.errors.HostIncompatibleError`.

    Returns:
        :class:`PVN3DWithMMFGCN` with the host's forward signature and outputs (for an
        upstream host: :class:`~prgcn_modules.adapters.pvn3d_upstream.UpstreamPVN3DWithMMFGCN`,
        with upstream's).
    """
    if prn is not None:
        raise HostIncompatibleError(
            "prn= does not apply to a PVN3D-style host: PVN3D never crops an object, it "
            "segments and votes on the whole scene cloud (every object and the background at "
            "once), so there is no partial object cloud for PRN to refine. Attach mmfgcn= "
            "alone, or use PRN with a DenseFusion-style host (prgcn_modules.adapters.densefusion)"
        )
    from .pvn3d_upstream import attach_upstream, looks_upstream

    if looks_upstream(host):
        return attach_upstream(host, mmfgcn=mmfgcn)
    missing = [name for name in _HOST_CONTRACT if not hasattr(host, name)]
    if missing:
        raise HostIncompatibleError(
            f"host has no attribute {missing[0]!r} (missing: {missing}); a PVN3D-style host "
            f"needs {list(_HOST_CONTRACT)} "
            f"(got a {type(host).__name__}); build it with PVN3DNet, or pass an upstream PVN3D "
            "network (cnn, pointnet2, rgbd_feat, SEG_layer, ...)"
        )
    rgb_width = getattr(host.texture, "out_channels", None) or getattr(host, "rgb_channels", None)
    geometry_width = getattr(host.pointnet2, "out_channels", None)
    if not isinstance(rgb_width, int) or not isinstance(geometry_width, int):
        raise HostIncompatibleError(
            "host.texture.out_channels (or host.rgb_channels) and host.pointnet2.out_channels "
            f"must be integers (the widths MMF-GCN receives); got {rgb_width!r} and "
            f"{geometry_width!r}"
        )
    mmfgcn = _resolve_mmfgcn(mmfgcn, rgb_width + geometry_width)
    fusion = MMFGCNFusion(mmfgcn, getattr(host.fusion, "out_channels", FUSION_CHANNELS))
    return PVN3DWithMMFGCN(host, fusion)


def _resolve_mmfgcn(mmfgcn: MMFGCN | bool | Mapping | None, width: int) -> MMFGCN:
    """The MMF-GCN that :func:`attach` puts into a PVN3D host whose RGB and geometry
    embeddings are ``width`` wide together: ``mmfgcn`` itself (checked), ``True`` for the
    paper's, or a dict of MMFGCN keyword arguments."""
    if mmfgcn is None or mmfgcn is False:
        raise InputError("attach needs mmfgcn= (an MMFGCN, True or a dict of its arguments)")
    if mmfgcn is True:
        mmfgcn = MMFGCN(width, use_refined=False)
    elif isinstance(mmfgcn, Mapping):
        mmfgcn = MMFGCN(**{"rgb_channels": width, "use_refined": False, **mmfgcn})
    if not isinstance(mmfgcn, MMFGCN):
        raise HostIncompatibleError(
            f"mmfgcn must be an MMFGCN, True or a dict; got {type(mmfgcn).__name__}"
        )
    if mmfgcn.use_refined:
        raise HostIncompatibleError(
            "mmfgcn was built with use_refined=True, but a PVN3D-style host has no refined "
            "cloud (no PRN: PVN3D never crops an object); build it with use_refined=False"
        )
    if mmfgcn.rgb_channels != width:
        raise HostIncompatibleError(
            f"mmfgcn.rgb_channels must be {width} (the host's RGB embedding and PointNet++ "
            f"features, concatenated); got {mmfgcn.rgb_channels}: build MMFGCN({width}, "
            "use_refined=False)"
        )
    return mmfgcn


# ---------------------------------------------------------------------------------------------
# Losses
# ---------------------------------------------------------------------------------------------


CLASS_WEIGHTINGS = ("none", "balanced")
"""The focal loss's per-class weightings (:func:`focal_loss`): PVN3D's ``"none"``, or
``"balanced"`` (``1 / sqrt(share of the class)`` per point)."""


def focal_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    *,
    gamma: float = 2.0,
    class_weighting: str = "none",
) -> torch.Tensor:
    """Mean focal loss ``−(1 − p_t)^γ log p_t`` over all points (Lin et al.; PVN3D, γ = 2).

    ``class_weighting="balanced"`` weights each point by ``1 / sqrt(f_c)``, ``f_c`` the share
    of the batch's points of its class, normalised so that the weights average 1 over the
    points: an object that covers 2 % of a scene then counts 7 times as much per point as the
    background's 90 %. ``"none"`` (PVN3D) weights every point alike.

    Args:
        logits: ``(B, N, O + 1)``; labels: ``(B, N)`` int64 in ``[0, O]``.
    """
    check_choice(class_weighting, "class_weighting", CLASS_WEIGHTINGS)
    labels = labels.long()
    log_p = F.log_softmax(logits, dim=-1).gather(-1, labels[..., None])[..., 0]
    weight = (1.0 - log_p.detach().exp()) ** gamma  # PVN3D takes p_t without gradient
    if class_weighting == "balanced":
        counts = torch.bincount(labels.reshape(-1), minlength=logits.shape[-1]).to(log_p.dtype)
        per_class = (counts.clamp_min(1) / labels.numel()).rsqrt()  # 1 / sqrt(share)
        per_point = per_class[labels]
        weight = weight * per_point / per_point.mean()
    return -(weight * log_p).mean()


def masked_offset_l1(
    predicted: torch.Tensor, target: torch.Tensor, labels: torch.Tensor
) -> torch.Tensor:
    """PVN3D's ``of_l1_loss``: L1 over object points (``labels > 0``), summed over points and
    xyz, divided by the object points (+ 1e-3) per batch element and target, averaged.

    Args:
        predicted, target: ``(B, N, K, 3)`` (or ``(B, N, 3)`` for one target).
        labels: ``(B, N)``.
    """
    if predicted.ndim == 3:
        predicted, target = predicted[:, :, None], target[:, :, None]
    weight = (labels > 0).to(predicted.dtype)[:, :, None, None]  # (B, N, 1, 1)
    total = ((predicted - target).abs() * weight).sum(dim=(1, 3))  # (B, K)
    return (total / (weight.sum(dim=(1, 3)) + 1e-3)).mean()


class PVN3DLoss(nn.Module):
    """``2 · focal + keypoint L1 + centre L1`` (PVN3D's training weights).

    ``loss(output, batch)`` with ``batch`` a :func:`~prgcn_modules.data.scene.collate_scenes`
    batch (``labels``, ``keypoint_offsets``, ``centre_offsets``) -> :class:`PVN3DLosses`.
    """

    def __init__(
        self,
        *,
        gamma: float = 2.0,
        weights: Sequence[float] = LOSS_WEIGHTS,
        class_weighting: str = "none",
    ) -> None:
        super().__init__()
        self.gamma = float(gamma)
        self.class_weighting = check_choice(class_weighting, "class_weighting", CLASS_WEIGHTINGS)
        self.weights = tuple(float(w) for w in weights)

    def forward(self, output: PVN3DOutput, batch: Mapping[str, torch.Tensor]) -> PVN3DLosses:
        labels = batch["labels"]
        seg = focal_loss(
            output.segmentation, labels, gamma=self.gamma, class_weighting=self.class_weighting
        )
        kp = masked_offset_l1(output.keypoint_offsets, batch["keypoint_offsets"], labels)
        ctr = masked_offset_l1(output.centre_offsets, batch["centre_offsets"], labels)
        w_seg, w_kp, w_ctr = self.weights
        return PVN3DLosses(w_seg * seg + w_kp * kp + w_ctr * ctr, seg, kp, ctr)


# ---------------------------------------------------------------------------------------------
# Voting
# ---------------------------------------------------------------------------------------------


def mean_shift(
    votes: torch.Tensor,
    *,
    bandwidth: float = 0.08,
    max_iter: int = 300,
    max_seeds: int = 512,
    chunk: int = 256,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian-kernel MeanShift mode of a vote cloud (PVN3D's ``MeanShiftTorch``).

    Seeds (every vote, or ``max_seeds`` evenly strided votes) move to the kernel-weighted mean
    of all votes until no seed moves more than ``bandwidth · 1e-3`` (or ``max_iter``
    iterations); the mode is the converged seed with the most votes within ``bandwidth`` (PVN3D
    counts around the seed's starting vote instead), the inliers are those votes. Memory is
    ``chunk × V`` at a time.

    Args:
        votes: ``(V, 3)`` float, ``V >= 1``.

    Returns:
        ``(mode (3,), inliers (V,) bool)``; at least one inlier (the vote nearest the mode).
    """
    votes = check_points(votes, "votes", batched=False)
    count = votes.shape[0]
    if count == 0:
        raise InputError("votes must hold at least one vote; got 0")
    votes = votes.detach()
    if count > max_seeds:
        seeds = votes[torch.linspace(0, count - 1, max_seeds, device=votes.device).long()]
    else:
        seeds = votes.clone()
    scale = -0.5 / bandwidth**2
    tol = bandwidth * 1e-3
    for _ in range(max_iter):
        new = torch.empty_like(seeds)
        for start in range(0, seeds.shape[0], chunk):
            part = seeds[start : start + chunk]
            weight = torch.exp(scale * torch.cdist(part, votes).square())  # (c, V)
            total = weight.sum(-1, keepdim=True).clamp_min(torch.finfo(votes.dtype).tiny)
            new[start : start + chunk] = weight @ votes / total
        moved = (new - seeds).norm(dim=-1).max()
        seeds = new
        if bool(moved < tol):
            break
    support = torch.zeros(seeds.shape[0], dtype=torch.int64, device=votes.device)
    for start in range(0, seeds.shape[0], chunk):
        support[start : start + chunk] = (
            torch.cdist(seeds[start : start + chunk], votes) < bandwidth
        ).sum(-1)
    mode = seeds[int(support.argmax())]
    distance = (votes - mode).norm(dim=-1)
    inliers = distance < bandwidth
    if not bool(inliers.any()):
        inliers[int(distance.argmin())] = True
    return mode, inliers


def vote_pose(
    points: torch.Tensor,
    keypoint_offsets: torch.Tensor,
    centre_offsets: torch.Tensor,
    model_keypoints: torch.Tensor,
    model_centre: torch.Tensor,
    *,
    bandwidth: float = 0.08,
    max_seeds: int = 512,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One object's pose from its points' votes (PVN3D's ``eval_one_frame_pose``).

    Args:
        points: ``(V, 3)`` the object's points (camera frame, metres).
        keypoint_offsets: ``(V, K, 3)``; centre_offsets: ``(V, 3)`` (``target − point``).
        model_keypoints: ``(K, 3)``; model_centre: ``(3,)``, object frame.

    Returns:
        ``(R (3, 3), t (3,), voted (K + 1, 3))`` with ``voted ≈ R @ model + t``.
    """
    centre_votes = points + centre_offsets
    centre, inliers = mean_shift(centre_votes, bandwidth=bandwidth, max_seeds=max_seeds)
    voted = []
    for k in range(keypoint_offsets.shape[1]):
        votes = points[inliers] + keypoint_offsets[inliers, k]
        voted.append(mean_shift(votes, bandwidth=bandwidth, max_seeds=max_seeds)[0])
    voted.append(centre)
    dst = torch.stack(voted)  # (K + 1, 3)
    src = torch.cat([model_keypoints, model_centre[None]]).to(dst)
    rotation, translation = rigid_fit(src[None], dst[None])
    return rotation[0], translation[0], dst


def estimate_poses(
    output: PVN3DOutput,
    points: torch.Tensor,
    model_keypoints: torch.Tensor,
    model_centres: torch.Tensor,
    *,
    bandwidth: float = 0.08,
    min_points: int = 1,
    max_seeds: int = 512,
    labels: torch.Tensor | None = None,
) -> VotedPoses:
    """Poses of every object class in each frame of a batch, by voting.

    Args:
        output: :class:`PVN3DOutput` of ``B`` frames.
        points: ``(B, N, 3)`` the scene clouds it was computed on.
        model_keypoints: ``(O, K, 3)``; model_centres: ``(O, 3)`` object frame
            (:func:`keypoint_table`).
        bandwidth: MeanShift bandwidth, metres (PVN3D: 0.08).
        min_points: a class predicted on fewer points is not found.
        labels: optional ``(B, N)`` labels to use instead of the predicted ones (e.g. the
            ground truth, to evaluate the votes alone).

    Returns:
        :class:`VotedPoses` with a leading ``B``.
    """
    points = check_points(points, "points")
    B, N, _ = points.shape
    O, K, _ = model_keypoints.shape
    if labels is None:
        labels = output.segmentation.argmax(dim=-1)
    dtype = points.dtype
    rotation = torch.eye(3, dtype=dtype).repeat(B, O, 1, 1)
    translation = torch.zeros(B, O, 3, dtype=dtype)
    found = torch.zeros(B, O, dtype=torch.bool)
    voted = torch.zeros(B, O, K + 1, 3, dtype=dtype)
    with torch.no_grad():
        for b in range(B):
            for cls in torch.unique(labels[b]).tolist():
                if cls == 0 or cls > O:
                    continue
                mine = labels[b] == cls
                if int(mine.sum()) < min_points:
                    continue
                R, t, dst = vote_pose(
                    points[b, mine].detach(),
                    output.keypoint_offsets[b, mine].detach().to(dtype),
                    output.centre_offsets[b, mine].detach().to(dtype),
                    model_keypoints[cls - 1].to(dtype),
                    model_centres[cls - 1].to(dtype),
                    bandwidth=bandwidth,
                    max_seeds=max_seeds,
                )
                rotation[b, cls - 1], translation[b, cls - 1] = R.cpu(), t.cpu()
                voted[b, cls - 1], found[b, cls - 1] = dst.cpu(), True
    return VotedPoses(rotation, translation, found, voted)


def keypoint_table(
    keypoints: Mapping[int, object], obj_ids: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(O, K, 3)`` keypoints and ``(O, 3)`` centres in class-index order, from
    :func:`prgcn_modules.data.scene.object_keypoints`'s ``{obj_id: ObjectKeypoints}``."""
    kps = torch.from_numpy(np.stack([np.asarray(keypoints[o].keypoints) for o in obj_ids]))
    ctrs = torch.from_numpy(np.stack([np.asarray(keypoints[o].centre) for o in obj_ids]))
    return kps.float(), ctrs.float()


# ---------------------------------------------------------------------------------------------
# The segmenter
# ---------------------------------------------------------------------------------------------


def labels_to_masks(
    labels: torch.Tensor,
    choose: torch.Tensor,
    image_size: tuple[int, int],
    *,
    num_objects: int,
    valid: torch.Tensor | None = None,
    fill: str = "none",
) -> torch.Tensor:
    """Per-class image masks from per-point labels (PVN3D's semantic head as a segmenter).

    Args:
        labels: ``(N,)`` int labels (0 background, ``c + 1`` object class ``c``).
        choose: ``(N,)`` the points' pixels in the flattened ``H × W`` image.
        image_size: ``(H, W)``.
        num_objects: O.
        valid: optional ``(H, W)`` bool pixels that may be labelled (e.g. ``depth > 0``);
            required by ``fill="nearest"``.
        fill: ``"none"``: only the chosen pixels are labelled; ``"nearest"``: every valid pixel
            takes the label of the nearest chosen pixel (the scene cloud is a subsample).

    Returns:
        ``(O, H, W)`` bool: mask ``c`` is the pixels labelled ``c + 1`` (at most one class per
        pixel), usable as ``make_object_sample``'s ``mask``.
    """
    check_choice(fill, "fill", FILLS)
    height, width = (int(v) for v in image_size)
    labels = check_tensor(labels, "labels").reshape(-1).long().cpu()
    choose = check_tensor(choose, "choose").reshape(-1).long().cpu()
    if labels.shape != choose.shape:
        raise ShapeError(
            f"labels and choose must have one shape (N,); got {format_shape(labels.shape)} and "
            f"{format_shape(choose.shape)}"
        )
    if choose.numel() and (int(choose.min()) < 0 or int(choose.max()) >= height * width):
        raise InputError(f"choose must index the flattened {height}×{width} image")
    label_map = torch.zeros(height * width, dtype=torch.int64)
    label_map[choose] = labels
    if fill == "nearest":
        if valid is None:
            raise InputError('fill="nearest" needs valid= (the (H, W) pixels to label)')
        valid = check_tensor(valid, "valid").cpu().reshape(-1).bool()
        targets = torch.nonzero(valid).flatten()
        if targets.numel() and choose.numel():
            coords = lambda flat: torch.stack([flat // width, flat % width], -1).double()  # noqa: E731
            nearest = knn_points(coords(targets)[None], coords(choose)[None], 1).idx[0, :, 0]
            label_map[targets] = labels[nearest]
    if valid is not None:
        label_map[~check_tensor(valid, "valid").cpu().reshape(-1).bool()] = 0
    classes = torch.arange(1, num_objects + 1)[:, None]
    return (label_map[None] == classes).view(num_objects, height, width)


def segment_frame(
    model: _PVN3DBody,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    n_scene: int | None = None,
    seed: int = 0,
    fill: str = "nearest",
) -> torch.Tensor:
    """Instance masks of one frame from the host's semantic head (no ground truth used).

    The frame's scene cloud (:func:`prgcn_modules.data.scene.scene_points`, ``n_scene``
    points, default every valid pixel) goes through ``model`` in eval mode; the argmax labels
    become masks with :func:`labels_to_masks` (``valid = depth > 0``).

    Returns:
        ``(O, H, W)`` bool, mask ``c`` for class index ``c`` (one instance per class).
    """
    from ..data.scene import scene_points

    if isinstance(model, PVN3DPoseModel):
        model = model.net
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    count = int(valid.sum())
    n_scene = max(count, model.pointnet2.npoints[0]) if n_scene is None else n_scene
    found = scene_points(rgb, depth, K, rng=np.random.default_rng(seed), n_scene=n_scene)
    height, width = depth.shape
    if found is None:
        return torch.zeros(model.num_objects, height, width, dtype=torch.bool)
    choose, points, colours, _ = found
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            device = next(model.parameters()).device
            image = torch.from_numpy(np.asarray(rgb, dtype=np.float32) / 255).permute(2, 0, 1)
            output = model(
                image[None].to(device),
                torch.from_numpy(points)[None].to(device),
                torch.from_numpy(choose)[None].to(device),
                torch.from_numpy(colours)[None].to(device),
            )
    finally:
        model.train(was_training)
    labels = output.segmentation[0].argmax(-1)
    return labels_to_masks(
        labels,
        torch.from_numpy(choose),
        (height, width),
        num_objects=model.num_objects,
        valid=torch.from_numpy(valid),
        fill=fill,
    )


# ---------------------------------------------------------------------------------------------
# The engine's scene model (model.type pvn3d / pvn3d+mmfgcn)
# ---------------------------------------------------------------------------------------------

VARIANTS = ("pvn3d", "pvn3d+mmfgcn")
"""The registered ``model.type`` names of the PVN3D-style host (the paper's Table 6 rows)."""


@dataclasses.dataclass(frozen=True)
class PVN3DPoseConfig:
    """Saved configuration of :class:`PVN3DPoseModel` (the ``model`` section's keys)."""

    num_objects: int  # O classes
    variant: str = "pvn3d"  # one of VARIANTS
    num_keypoints: int = 8  # K FPS keypoints per object (PVN3D)
    rgb_channels: int = 128  # RGB embedding width (PVN3D)
    sa_npoints: tuple[int, ...] = CPU_SA_NPOINTS  # PointNet++ FPS centres; PVN3D_SA_NPOINTS on GPU
    radius_scale: float = CPU_RADIUS_SCALE  # PointNet++ ball radii x this; PVN3D (12,288 pts): 1
    head_channels: tuple[int, ...] = CPU_HEAD_CHANNELS  # heads' hidden widths; PVN3D: 1024, 512
    colour_skip: bool = True  # the heads also read each point's colour (PVN3D: False)
    zero_offset_init: bool = True  # votes start at the points (PVN3D: default init, ~2 m off)
    point_unit: float = CPU_POINT_UNIT  # PointNet++ sees grouped xyz in it, metres; PVN3D: 1
    offset_unit: float = 1.0  # the vote heads predict in this length, metres; PVN3D: 1
    texture_pyramid_channels: int = 128  # the RGB branch's PSPNet widths (TextureEncoder's)
    texture_psp_channels: int = 256
    texture_up_channels: tuple[int, ...] = (128, 64)
    texture_output_stride: int = CPU_TEXTURE_STRIDE  # RGB backbone's output stride; PVN3D: 8
    texture_precision: str = "fp32"  # "bf16": autocast the RGB branch's convolutions
    k: int = 30  # MMF-GCN's kNN neighbours over the scene cloud (paper), pvn3d+mmfgcn only
    gamma: float = 2.0  # focal loss exponent (PVN3D)
    class_weighting: str = "balanced"  # focal loss per-class weights; PVN3D: "none"
    loss_weights: tuple[float, ...] = LOSS_WEIGHTS  # segmentation, keypoints, centre
    bandwidth: float = 0.08  # MeanShift bandwidth in metres (PVN3D's evaluation)
    min_points: int = 1  # an object predicted on fewer scene points is not found
    max_seeds: int = 512  # MeanShift seeds per vote cloud (memory bound)


class PVN3DPoseLosses(NamedTuple):
    """The engine's loss parts: ``total = pose = 2 · segmentation + keypoints + centre``
    (PVN3D has no PRN term, so its pose loss is all of it)."""

    total: torch.Tensor
    pose: torch.Tensor
    segmentation: torch.Tensor
    keypoints: torch.Tensor
    centre: torch.Tensor


class InstancePoses(NamedTuple):
    """One pose per instance row of a scene batch (``batch["obj_index"]`` ``(B, I)``).

    - rotation ``(B, I, 3, 3)``, translation ``(B, I, 3)`` metres: NaN where not found
    - found ``(B, I)`` bool: the instance's class was predicted on ``>= min_points`` points
    - score ``(B, I)``: mean softmax probability of the class over those points (0 if not found)
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    found: torch.Tensor
    score: torch.Tensor


class PVN3DPoseModel(nn.Module):
    """``model.type: pvn3d`` / ``pvn3d+mmfgcn``: the PVN3D-style host as an engine scene model.

    It keeps the engine's scene-model contract (docs/plugins.md, "The model contract"):
    ``batch_kind = "scene"`` (the engine feeds it :func:`~prgcn_modules.data.scene.collate_scenes`
    batches), :meth:`forward_batch`, :meth:`loss` and :meth:`estimate_poses`; ``prn`` and
    ``discriminator`` are None (PRN does not apply to a host that never crops an object).

    Args:
        num_objects: O object classes.
        variant: ``"pvn3d"`` (:class:`PVN3DNet`) or ``"pvn3d+mmfgcn"`` (:func:`attach` with
            ``MMFGCN(256, k=k, use_refined=False)``).
        Others: :class:`PVN3DPoseConfig`.
    """

    batch_kind = "scene"
    prn = None
    discriminator = None

    def __init__(
        self,
        num_objects: int,
        *,
        variant: str = "pvn3d",
        num_keypoints: int = 8,
        rgb_channels: int = 128,
        sa_npoints: Sequence[int] = CPU_SA_NPOINTS,
        radius_scale: float = CPU_RADIUS_SCALE,
        head_channels: Sequence[int] = CPU_HEAD_CHANNELS,
        colour_skip: bool = True,
        zero_offset_init: bool = True,
        point_unit: float = CPU_POINT_UNIT,
        offset_unit: float = 1.0,
        texture_pyramid_channels: int = 128,
        texture_psp_channels: int = 256,
        texture_up_channels: Sequence[int] = (128, 64),
        texture_output_stride: int = CPU_TEXTURE_STRIDE,
        texture_precision: str = "fp32",
        k: int = 30,
        gamma: float = 2.0,
        class_weighting: str = "balanced",
        loss_weights: Sequence[float] = LOSS_WEIGHTS,
        bandwidth: float = 0.08,
        min_points: int = 1,
        max_seeds: int = 512,
    ) -> None:
        super().__init__()
        self.variant = check_choice(variant, "variant", VARIANTS)
        if not float(bandwidth) > 0:
            raise InputError(f"bandwidth must be a positive length in metres; got {bandwidth!r}")
        self.bandwidth = float(bandwidth)
        self.min_points = check_positive_int(min_points, "min_points")
        self.max_seeds = check_positive_int(max_seeds, "max_seeds")
        host = PVN3DNet(
            num_objects,
            num_keypoints=num_keypoints,
            rgb_channels=rgb_channels,
            sa_npoints=tuple(sa_npoints),
            radius_scale=radius_scale,
            head_channels=tuple(head_channels),
            colour_skip=colour_skip,
            zero_offset_init=zero_offset_init,
            point_unit=point_unit,
            offset_unit=offset_unit,
            texture=TextureEncoder(
                rgb_channels,
                pyramid_channels=texture_pyramid_channels,
                psp_channels=texture_psp_channels,
                up_channels=tuple(texture_up_channels),
                output_stride=texture_output_stride,
                precision=texture_precision,
            ),
        )
        self.net: _PVN3DBody = host if self.variant == "pvn3d" else attach(host, mmfgcn={"k": k})
        loss_weights = tuple(float(w) for w in loss_weights)
        if len(loss_weights) != 3 or not all(w >= 0 for w in loss_weights):
            raise InputError(
                "loss_weights must be three non-negative weights (segmentation, keypoints, "
                f"centre); got {loss_weights!r}"
            )
        self.criterion = PVN3DLoss(
            gamma=gamma, class_weighting=class_weighting, weights=loss_weights
        )

    @classmethod
    def from_config(cls, config: PVN3DPoseConfig) -> PVN3DPoseModel:
        """Build from a :class:`PVN3DPoseConfig`."""
        if not isinstance(config, PVN3DPoseConfig):
            raise ConfigError(f"config must be a PVN3DPoseConfig; got {type(config).__name__}")
        values = dataclasses.asdict(config)
        return cls(values.pop("num_objects"), **values)

    @property
    def num_objects(self) -> int:
        return self.net.num_objects

    @property
    def num_keypoints(self) -> int:
        return self.net.num_keypoints

    def extra_repr(self) -> str:
        return f"variant={self.variant!r}, bandwidth={self.bandwidth}, min_points={self.min_points}"

    def forward(self, rgb, points, choose, point_features) -> PVN3DOutput:
        """The host's forward (:meth:`PVN3DNet.forward`)."""
        return self.net(rgb, points, choose, point_features)

    def forward_batch(self, batch: Mapping[str, torch.Tensor]) -> PVN3DOutput:
        """:meth:`forward` on a :func:`~prgcn_modules.data.scene.collate_scenes` batch."""
        return self(batch["rgb"], batch["points"], batch["choose"], batch["colours"])

    def loss(self, output: PVN3DOutput, batch: Mapping[str, torch.Tensor]) -> PVN3DPoseLosses:
        """:class:`PVN3DLoss` in float32 (bf16 outputs are cast) as :class:`PVN3DPoseLosses`."""
        output = PVN3DOutput(*(t.float() for t in output))
        parts = self.criterion(output, batch)
        return PVN3DPoseLosses(parts.total, parts.total, *parts[1:])

    def estimate_poses(
        self, output: PVN3DOutput, batch: Mapping[str, torch.Tensor]
    ) -> InstancePoses:
        """A pose for every instance row of ``batch`` by MeanShift voting (:func:`vote_pose`).

        The rows come from ``batch["obj_index"]`` ``(B, I)`` (the model's class index, -1 for
        padding), ``batch["keypoints"]`` ``(B, I, K, 3)`` and ``batch["centres"]`` ``(B, I, 3)``
        (object frame); only ``num_instances`` rows per frame are real. An instance is voted on
        the points whose predicted label is its class (one instance per class, as PVN3D: two
        rows of one class get the same pose); fewer than ``min_points`` such points: not found
        (NaN pose, score 0), which an evaluation counts as a failure.
        """
        points = batch["points"]
        B, I = batch["obj_index"].shape
        dtype = torch.float32
        rotation = torch.full((B, I, 3, 3), math.nan, dtype=dtype)
        translation = torch.full((B, I, 3), math.nan, dtype=dtype)
        found = torch.zeros(B, I, dtype=torch.bool)
        score = torch.zeros(B, I, dtype=dtype)
        counts = batch.get("num_instances")
        with torch.no_grad():
            probabilities = output.segmentation.float().softmax(dim=-1)  # (B, N, O + 1)
            labels = probabilities.argmax(dim=-1)
            for b in range(B):
                rows = I if counts is None else int(counts[b])
                for i in range(rows):
                    cls = int(batch["obj_index"][b, i])
                    if cls < 0 or cls >= self.num_objects:
                        continue
                    mine = labels[b] == cls + 1
                    if int(mine.sum()) < self.min_points:
                        continue
                    R, t, _ = vote_pose(
                        points[b, mine].detach().float(),
                        output.keypoint_offsets[b, mine].detach().float(),
                        output.centre_offsets[b, mine].detach().float(),
                        batch["keypoints"][b, i].float().to(points.device),
                        batch["centres"][b, i].float().to(points.device),
                        bandwidth=self.bandwidth,
                        max_seeds=self.max_seeds,
                    )
                    rotation[b, i], translation[b, i] = R.cpu(), t.cpu()
                    found[b, i] = True
                    score[b, i] = probabilities[b, mine, cls + 1].mean().cpu()
        return InstancePoses(rotation, translation, found, score)
