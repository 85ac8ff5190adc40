"""MMF-GCN in an upstream PVN3D network (``lib/pvn3d.py`` of He et al.'s code), unchanged.

Upstream's ``PVN3D`` names its parts ``cnn`` (PSPNet: ``rgb (B, 3, H, W) -> (features
(B, C_rgb, H, W), segmentation)``), ``pointnet2`` (PointNet++: ``pointcloud (B, N, 3 + C) ->
(B, C_cld, N)``), ``rgbd_feat`` (the DenseFusion block: ``(rgb_emb (B, C_rgb, N), cld_emb
(B, C_cld, N)) -> (B, 1792, N)``, its ``conv2_rgb`` and ``conv2_cld`` 1×1 Conv1d layers reading
the two embeddings), the heads ``SEG_layer``, ``KpOF_layer``, ``CtrOf_layer`` (channels-first,
on the 1792 features), and ``num_kps``, ``num_classes``. Its
``forward(pointcloud, rgb, choose)`` returns ``(pred_kp_of (B, K, N, 3), pred_rgbd_seg
(B, N, num_classes), pred_ctr_of (B, 1, N, 3))``.

:func:`attach_upstream` (reached through :func:`prgcn_modules.adapters.pvn3d.attach`, which
recognises such a host) returns :class:`UpstreamPVN3DWithMMFGCN`: the host's own ``cnn``,
``pointnet2`` and heads (shared, not copied), and MMF-GCN in ``rgbd_feat``'s place, with
upstream's forward signature and outputs, so PVN3D's training and evaluation code and its
checkpoints of everything but ``rgbd_feat`` work as they are. MMF-GCN's kNN graph is built on
the scene points, ``pointcloud[..., :3]`` (which upstream's DenseFusion block never sees).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import nn

from .._validation import check_tensor, format_shape
from ..errors import DTypeError, HostIncompatibleError, ShapeError
from ..nn import MMFGCN
from ._pvn3d_host import MMFGCNFusion, resolve_mmfgcn

__all__ = [
    "UPSTREAM_CONTRACT",
    "UpstreamPVN3DOutput",
    "UpstreamMMFGCNFusion",
    "UpstreamPVN3DWithMMFGCN",
    "looks_upstream",
    "check_upstream_host",
    "attach_upstream",
]

UPSTREAM_CONTRACT = (
    "cnn",
    "pointnet2",
    "rgbd_feat",
    "SEG_layer",
    "KpOF_layer",
    "CtrOf_layer",
    "num_kps",
    "num_classes",
)
"""The attributes of upstream PVN3D's ``PVN3D`` that :func:`attach_upstream` reads."""

_UPSTREAM_ONLY = ("cnn", "rgbd_feat", "SEG_layer", "KpOF_layer", "CtrOf_layer", "num_kps")


class UpstreamPVN3DOutput(NamedTuple):
    """Upstream PVN3D's outputs, in its order (unpacks as its tuple).

    - kp_offsets: ``(B, K, N, 3)`` keypoint offsets (``pred_kp_of``)
    - segmentation: ``(B, N, num_classes)`` logits (``pred_rgbd_seg``)
    - ctr_offsets: ``(B, 1, N, 3)`` centre offsets (``pred_ctr_of``)
    """

    kp_offsets: torch.Tensor
    segmentation: torch.Tensor
    ctr_offsets: torch.Tensor


class UpstreamMMFGCNFusion(nn.Module):
    """:class:`~prgcn_modules.adapters.pvn3d.MMFGCNFusion` with upstream's channels-first
    tensors.

    Shapes:
        - rgb_emb: ``(B, C_rgb, N)``; cld_emb: ``(B, C_cld, N)``; points: ``(B, N, 3)``
        - output: ``(B, out_channels, N)``
    """

    def __init__(self, mmfgcn: MMFGCN, out_channels: int) -> None:
        super().__init__()
        self.fusion = MMFGCNFusion(mmfgcn, out_channels)
        self.out_channels = out_channels

    def forward(self, rgb_emb, cld_emb, points):
        fused = self.fusion(rgb_emb.transpose(1, 2), cld_emb.transpose(1, 2), points)
        return fused.transpose(1, 2).contiguous()  # (B, out_channels, N)


def _first_conv(module: nn.Module) -> nn.Conv1d | None:
    return next((m for m in module.modules() if isinstance(m, nn.Conv1d)), None)


def _last_conv(module: nn.Module) -> nn.Conv1d | None:
    convs = [m for m in module.modules() if isinstance(m, nn.Conv1d)]
    return convs[-1] if convs else None


def looks_upstream(host: object) -> bool:
    """Whether ``host`` is named as upstream PVN3D (has one of its own attribute names and
    not this library's ``fusion``)."""
    return not hasattr(host, "fusion") and any(hasattr(host, n) for n in _UPSTREAM_ONLY)


class UpstreamSpec(NamedTuple):
    """What :func:`check_upstream_host` read: the embeddings' widths, the heads' input width,
    ``num_kps`` and ``num_classes``."""

    rgb_channels: int
    cld_channels: int
    feature_channels: int
    num_kps: int
    num_classes: int


def check_upstream_host(host: object) -> UpstreamSpec:
    """Check that ``host`` has upstream PVN3D's attributes and read their widths.

    Raises:
        HostIncompatibleError: listing every missing name of :data:`UPSTREAM_CONTRACT`, or
            naming the layer whose type or width does not fit and what was found.
    """
    missing = [name for name in UPSTREAM_CONTRACT if not hasattr(host, name)]
    if missing:
        raise HostIncompatibleError(
            f"host is missing {missing}: an upstream PVN3D network (lib/pvn3d.py) has "
            f"{list(UPSTREAM_CONTRACT)}; got a {type(host).__name__}. Rename those parts, or "
            "build this library's PVN3DNet"
        )
    for name in UPSTREAM_CONTRACT[:6]:
        if not isinstance(getattr(host, name), nn.Module):
            raise HostIncompatibleError(
                f"host.{name} must be an nn.Module; found {type(getattr(host, name)).__name__}"
            )
    for name in ("num_kps", "num_classes"):
        value = getattr(host, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise HostIncompatibleError(f"host.{name} must be a positive int; found {value!r}")
    widths = {}
    for name in ("conv2_rgb", "conv2_cld"):
        layer = getattr(host.rgbd_feat, name, None)
        if not isinstance(layer, nn.Conv1d):
            found = "nothing" if layer is None else type(layer).__name__
            raise HostIncompatibleError(
                f"host.rgbd_feat.{name} must be a Conv1d (upstream's DenseFusion block: its "
                f"in_channels are the width MMF-GCN receives); found {found}"
            )
        widths[name] = layer.in_channels
    heads = {}
    for name, out in (("SEG_layer", host.num_classes), ("KpOF_layer", 3 * host.num_kps)):
        first, last = _first_conv(getattr(host, name)), _last_conv(getattr(host, name))
        if first is None or last.out_channels != out:
            found = "no Conv1d" if first is None else f"{last.out_channels} outputs"
            raise HostIncompatibleError(
                f"host.{name} must be 1x1 Conv1d layers ending in {out} outputs; found {found}"
            )
        heads[name] = first.in_channels
    ctr_first, ctr_last = _first_conv(host.CtrOf_layer), _last_conv(host.CtrOf_layer)
    if ctr_first is None or ctr_last.out_channels != 3:
        raise HostIncompatibleError("host.CtrOf_layer must be 1x1 Conv1d layers ending in 3")
    heads["CtrOf_layer"] = ctr_first.in_channels
    if len(set(heads.values())) != 1:
        raise HostIncompatibleError(
            f"the heads must read one feature width; found {heads} (first Conv1d in_channels)"
        )
    return UpstreamSpec(
        widths["conv2_rgb"],
        widths["conv2_cld"],
        heads["SEG_layer"],
        host.num_kps,
        host.num_classes,
    )


class UpstreamPVN3DWithMMFGCN(nn.Module):
    """An upstream PVN3D network whose ``rgbd_feat`` is :class:`UpstreamMMFGCNFusion`.

    Same attribute names as the host (``cnn``, ``pointnet2``, ``rgbd_feat``, ``SEG_layer``,
    ``KpOF_layer``, ``CtrOf_layer``, ``num_kps``, ``num_classes``): a host checkpoint loads
    into it with ``strict=False``, all but ``rgbd_feat.*``.
    """

    def __init__(self, host: nn.Module, fusion: UpstreamMMFGCNFusion) -> None:
        super().__init__()
        self.num_kps, self.num_classes = host.num_kps, host.num_classes
        self.cnn, self.pointnet2 = host.cnn, host.pointnet2
        self.rgbd_feat = fusion
        self.SEG_layer, self.KpOF_layer, self.CtrOf_layer = (
            host.SEG_layer,
            host.KpOF_layer,
            host.CtrOf_layer,
        )

    @property
    def adapter_parameters(self) -> list[nn.Parameter]:
        """The parameters the adapter added (MMF-GCN and its projection)."""
        return list(self.rgbd_feat.parameters())

    def forward(
        self, pointcloud: torch.Tensor, rgb: torch.Tensor, choose: torch.Tensor
    ) -> UpstreamPVN3DOutput:
        """Upstream's forward with MMF-GCN as the fusion.

        Args:
            pointcloud: ``(B, N, 3 + C)`` float: xyz (metres, camera frame) then the point
                features PointNet++ reads.
            rgb: ``(B, 3, H, W)`` float image.
            choose: ``(B, 1, N)`` (upstream's layout) or ``(B, N)`` int64, each point's pixel
                in the flattened ``cnn`` feature map.

        Returns:
            :class:`UpstreamPVN3DOutput`.
        """
        pointcloud = check_tensor(pointcloud, "pointcloud")
        if pointcloud.ndim != 3 or pointcloud.shape[-1] < 3:
            raise ShapeError(
                "pointcloud must have shape (B, N, 3 + C) (xyz first, as upstream PVN3D); got "
                f"{format_shape(pointcloud.shape)}"
            )
        B, N, _ = pointcloud.shape
        rgb = check_tensor(rgb, "rgb")
        if rgb.ndim != 4 or rgb.shape[0] != B:
            raise ShapeError(f"rgb must have shape ({B}, 3, H, W); got {format_shape(rgb.shape)}")
        choose = check_tensor(choose, "choose")
        if choose.ndim == 2:
            choose = choose[:, None]
        if choose.shape != (B, 1, N):
            raise ShapeError(
                f"choose must have shape ({B}, 1, {N}) (or ({B}, {N})); got "
                f"{format_shape(choose.shape)}"
            )
        if choose.dtype.is_floating_point or choose.dtype == torch.bool:
            raise DTypeError(f"choose must be an integer tensor; got {choose.dtype}")
        out_rgb = self.cnn(rgb)
        if isinstance(out_rgb, tuple | list):  # upstream's cnn returns (features, segmentation)
            out_rgb = out_rgb[0]
        C = out_rgb.shape[1]
        rgb_emb = out_rgb.reshape(B, C, -1).gather(2, choose.long().expand(B, C, N))  # (B, C, N)
        cld_emb = self.pointnet2(pointcloud)  # (B, C_cld, N)
        fused = self.rgbd_feat(rgb_emb, cld_emb, pointcloud[..., :3])  # (B, F, N)
        segmentation = self.SEG_layer(fused).transpose(1, 2).contiguous()
        kp_offsets = self.KpOF_layer(fused).view(B, self.num_kps, 3, N).permute(0, 1, 3, 2)
        ctr_offsets = self.CtrOf_layer(fused).view(B, 1, 3, N).permute(0, 1, 3, 2)
        return UpstreamPVN3DOutput(kp_offsets.contiguous(), segmentation, ctr_offsets.contiguous())


def attach_upstream(
    host: nn.Module, *, mmfgcn: MMFGCN | bool | Mapping | None = None
) -> UpstreamPVN3DWithMMFGCN:
    """MMF-GCN in place of an upstream PVN3D network's ``rgbd_feat``.

    Args:
        host: upstream PVN3D's ``PVN3D`` (or a module with its :data:`UPSTREAM_CONTRACT`).
        mmfgcn: an :class:`~prgcn_modules.nn.MMFGCN` with ``use_refined=False`` and
            ``rgb_channels`` = the two embeddings' widths (upstream: 128 + 128), ``True`` for
            the paper's, or a dict of its keyword arguments.

    Returns:
        :class:`UpstreamPVN3DWithMMFGCN`; its output has the heads' input width (1792).
    """
    spec = check_upstream_host(host)
    module = resolve_mmfgcn(mmfgcn, spec.rgb_channels + spec.cld_channels)
    return UpstreamPVN3DWithMMFGCN(host, UpstreamMMFGCNFusion(module, spec.feature_channels))
