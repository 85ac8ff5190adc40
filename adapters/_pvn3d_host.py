"""The PVN3D-style host: its sizes, outputs, fusion blocks and networks
(:mod:`prgcn_modules.adapters.pvn3d`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .._validation import (
    check_features,
    check_points,
    check_positive_int,
    check_tensor,
    format_shape,
)
from ..errors import HostIncompatibleError, InputError, ShapeError
from ..nn import MMFGCN, TextureEncoder, pointnet2
from ..nn.pointnet2 import PointNet2MSG, shared_mlp_1d

FUSION_CHANNELS = 1792  # 256 + 512 + 1024, PVN3D's per-point feature
"""Width of PVN3D's per-point fused feature (256 + 512 + 1024), what its heads read."""
PVN3D_SA_NPOINTS = pointnet2.PVN3D_SA_NPOINTS  # PointNet2MSG's default
"""PVN3D's PointNet++ set-abstraction sample counts, for its 12,288 scene points."""
SA_RADII = pointnet2.SA_RADII  # PointNet2MSG's default
"""PVN3D's ball radii per PointNet++ level (metres), set for its 12,288 scene points."""


CPU_SA_NPOINTS = (512, 256, 128, 32)  # for data.scene.CPU_N_SCENE = 2,048 points
"""The set-abstraction sample counts used on the CPU, for ``data.scene.CPU_N_SCENE`` = 2,048
points."""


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


class PVN3DBody(nn.Module):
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


class PVN3DNet(PVN3DBody):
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
        self.seg_head = shared_mlp_1d(
            (width, *head_channels, narrow(128), num_objects + 1), last_plain=True
        )
        self.keypoint_head = shared_mlp_1d(
            (width, *head_channels, narrow(256), 3 * num_keypoints), last_plain=True
        )
        self.centre_head = shared_mlp_1d((width, *head_channels, narrow(128), 3), last_plain=True)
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


class PVN3DWithMMFGCN(PVN3DBody):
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


HOST_CONTRACT = (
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


def resolve_mmfgcn(mmfgcn: MMFGCN | bool | Mapping | None, width: int) -> MMFGCN:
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
