"""The PVN3D adapter: :func:`attach` puts MMF-GCN into a PVN3D-style host (ours or upstream
PVN3D's network) in place of its DenseFusion block (:mod:`prgcn_modules.adapters.pvn3d`).
"""

from __future__ import annotations

from collections.abc import Mapping

from torch import nn

from ..errors import HostIncompatibleError
from ..nn import MMFGCN
from ._pvn3d_host import (
    FUSION_CHANNELS,
    HOST_CONTRACT,
    MMFGCNFusion,
    PVN3DWithMMFGCN,
    resolve_mmfgcn,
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
    missing = [name for name in HOST_CONTRACT if not hasattr(host, name)]
    if missing:
        raise HostIncompatibleError(
            f"host has no attribute {missing[0]!r} (missing: {missing}); a PVN3D-style host "
            f"needs {list(HOST_CONTRACT)} "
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
    mmfgcn = resolve_mmfgcn(mmfgcn, rgb_width + geometry_width)
    fusion = MMFGCNFusion(mmfgcn, getattr(host.fusion, "out_channels", FUSION_CHANNELS))
    return PVN3DWithMMFGCN(host, fusion)


