"""Pure-torch stand-ins for PVN3D's CUDA-only ``lib.pointnet2_utils.pointnet2_utils``.

PVN3D (He et al., CVPR 2020) builds its PointNet++ branch on ``pointnet2_utils``, whose
operations are CUDA kernels that must be compiled (and have no CPU path: "CPU not supported").
This module offers the same names, call signatures and tensor layouts (channels-first features,
int32 indices) on any device, as thin wrappers over :mod:`prgcn_modules.ops`. One call
before PVN3D's code is imported makes PVN3D's own
``from lib.pointnet2_utils import pointnet2_utils`` give this module, so its
``pointnet2_modules.py``, ``pvn3d.py`` and training scripts run unchanged (the compiled
``_ext`` is never imported)::

    from prgcn_modules.integrations.pointnet2_utils import install_pvn3d_pointnet2

    install_pvn3d_pointnet2()                 # then: from lib.pvn3d import PVN3D

or, without touching a script (run from PVN3D's ``pvn3d/`` folder, as its shell scripts do)::

    python -m prgcn_modules.integrations.pointnet2_utils -m train.train_ycb_pvn3d ARGS...

Semantics, as the CUDA kernels define them (each checked against a loop that follows the
kernel in tests/unit/integrations/test_pointnet2_utils.py):

- :func:`furthest_point_sample`: the first index is 0; each next one is the point with the
  largest squared distance to the selected set. Points with ``x² + y² + z² <= 1e-3`` (within
  3.2 cm of the origin) are never selected after the first, as the kernel skips them. Ties:
  the lowest index (the kernel's thread reduction may pick another tied index). Asking for
  more samples than points outside that sphere raises (the kernel repeats indices instead).
- :func:`gather_operation`: ``out[b, c, s] = features[b, c, idx[b, s]]``.
- :func:`ball_query`: the first ``nsample`` points in index order with squared distance
  strictly below ``radius²``, the row padded with the first one; an empty ball gives zeros.
- :func:`grouping_operation`: ``out[b, c, p, j] = features[b, c, idx[b, p, j]]``.
- :func:`three_nn`: the **Euclidean** distances (the kernel computes squared distances and the
  wrapper takes their square root) and int32 indices of the 3 nearest known points, ascending.
- :func:`three_interpolate`: ``out[b, c, n] = Σ_j weight[b, n, j] · features[b, c, idx[b, n, j]]``.

Gradients follow the originals: ``gather_operation``, ``grouping_operation`` and
``three_interpolate`` are differentiable with respect to ``features`` only (the originals'
backward returns None for ``weight``); ``furthest_point_sample``, ``ball_query`` and
``three_nn`` return no gradient. :class:`QueryAndGroup` and :class:`GroupAll` (pure torch in
the original too) are included so that PVN3D's ``pointnet2_modules.py`` runs unchanged.
"""

from __future__ import annotations

import importlib
import sys
import types

import torch
from torch import nn

from .._validation import check_positive_int, check_tensor, format_shape
from ..errors import InputError, ShapeError
from ..ops import (
    ball_query as _ball_query,
)
from ..ops import (
    farthest_point_sample,
    gather_points,
    group_points,
    knn_gather,
    knn_points,
)
from ..ops import (
    three_interpolate as _three_interpolate,
)
from .stand_ins import check_module_name, install_stand_ins

__all__ = [
    "FPS_SKIP_NORM2",
    "furthest_point_sample",
    "gather_operation",
    "ball_query",
    "grouping_operation",
    "three_nn",
    "three_interpolate",
    "QueryAndGroup",
    "GroupAll",
    "install_pvn3d_pointnet2",
]

FPS_SKIP_NORM2 = 1e-3
"""The FPS kernel never selects a point whose squared norm is at most this (after the first),
as PVN3D's CUDA kernel does."""


def _channels_first(features: object, name: str = "features") -> torch.Tensor:
    features = check_tensor(features, name)
    if features.ndim != 3:
        raise ShapeError(
            f"{name} must have shape (B, C, N) (channels-first, as pointnet2_utils); got "
            f"{format_shape(features.shape)}"
        )
    return features


def _xyz(value: object, name: str) -> torch.Tensor:
    value = check_tensor(value, name)
    if value.ndim != 3 or value.shape[-1] != 3:
        hint = ""
        if value.ndim == 3 and value.shape[1] == 3:
            hint = ": looks channels-first; pointnet2_utils takes xyz as (B, N, 3)"
        raise ShapeError(f"{name} must have shape (B, N, 3); got {format_shape(value.shape)}{hint}")
    return value


def furthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """``(B, N, 3)`` float -> ``(B, npoint)`` int32 indices (PointNet++'s iterative FPS).

    Exactly :func:`prgcn_modules.ops.farthest_point_sample` started at index 0 over the point
    0 and the points outside the ``FPS_SKIP_NORM2`` sphere (the kernel's skip), in index order.
    """
    xyz = _xyz(xyz, "xyz")
    npoint = check_positive_int(npoint, "npoint")
    batch, count, _ = xyz.shape
    if count == 0:
        raise InputError("xyz must hold at least one point; got N = 0")
    with torch.no_grad():
        usable = (xyz.detach() ** 2).sum(-1) > FPS_SKIP_NORM2  # (B, N)
        usable[:, 0] = True  # the kernel always starts at 0
        lengths = usable.sum(-1)  # (B,)
        smallest = int(lengths.min()) if batch else count
        if npoint > smallest:
            raise InputError(
                f"npoint={npoint} is larger than the points the FPS kernel can select: "
                f"{smallest} point(s) of a cloud lie outside the {FPS_SKIP_NORM2} m² sphere "
                "around the origin that it skips (plus point 0)"
            )
        # Usable points first, in index order (a stable sort keeps it), point 0 first of all.
        order = torch.sort((~usable).to(torch.int8), dim=-1, stable=True).indices  # (B, N)
        packed = gather_points(xyz.detach(), order)
        picked = farthest_point_sample(
            packed, npoint, lengths=lengths if bool((lengths < count).any()) else None
        )
        return order.gather(1, picked).to(torch.int32)


def gather_operation(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``features (B, C, N)``, ``idx (B, npoint)`` int -> ``(B, C, npoint)``."""
    features = _channels_first(features)
    gathered = gather_points(features.transpose(1, 2), check_tensor(idx, "idx").long())
    return gathered.transpose(1, 2).contiguous()


def ball_query(
    radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor
) -> torch.Tensor:
    """``xyz (B, N, 3)``, ``new_xyz (B, npoint, 3)`` -> ``(B, npoint, nsample)`` int32."""
    xyz, new_xyz = _xyz(xyz, "xyz"), _xyz(new_xyz, "new_xyz")
    with torch.no_grad():
        return _ball_query(new_xyz.detach(), xyz.detach(), radius, nsample).idx.to(torch.int32)


def grouping_operation(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``features (B, C, N)``, ``idx (B, npoint, nsample)`` int -> ``(B, C, npoint, nsample)``."""
    features = _channels_first(features)
    grouped = knn_gather(features.transpose(1, 2), check_tensor(idx, "idx").long())
    return grouped.permute(0, 3, 1, 2).contiguous()  # (B, C, npoint, nsample)


def three_nn(unknown: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``unknown (B, n, 3)``, ``known (B, m, 3)`` -> ``(dist (B, n, 3), idx (B, n, 3) int32)``.

    ``dist`` is the Euclidean distance (the original's ``sqrt(dist2)``), no gradient.
    """
    unknown, known = _xyz(unknown, "unknown"), _xyz(known, "known")
    if known.shape[1] < 3:
        raise InputError(f"known must hold at least 3 points; got m = {known.shape[1]}")
    with torch.no_grad():
        result = knn_points(unknown.detach(), known.detach(), 3)
        return result.dists.sqrt(), result.idx.to(torch.int32)


def three_interpolate(
    features: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """``features (B, c, m)``, ``idx (B, n, 3)``, ``weight (B, n, 3)`` -> ``(B, c, n)``.

    Differentiable with respect to ``features`` (``weight`` gets no gradient, as originally).
    """
    features = _channels_first(features)
    weight = check_tensor(weight, "weight").detach().to(features.dtype)
    out = _three_interpolate(features.transpose(1, 2), check_tensor(idx, "idx").long(), weight)
    return out.transpose(1, 2).contiguous()


class QueryAndGroup(nn.Module):
    """Ball query then grouping: ``forward(xyz (B, N, 3), new_xyz (B, npoint, 3),
    features (B, C, N) | None) -> (B, 3 + C, npoint, nsample)``, relative xyz first."""

    def __init__(self, radius: float, nsample: int, use_xyz: bool = True) -> None:
        super().__init__()
        self.radius, self.nsample, self.use_xyz = radius, nsample, use_xyz

    def forward(self, xyz, new_xyz, features=None):
        idx = _ball_query(new_xyz.detach(), xyz.detach(), self.radius, self.nsample).idx
        if features is None and not self.use_xyz:
            raise InputError("QueryAndGroup with use_xyz=False needs features")
        per_point = None if features is None else _channels_first(features).transpose(1, 2)
        grouped = group_points(
            xyz, idx, centres=new_xyz, features=per_point, use_xyz=self.use_xyz
        )  # (B, npoint, nsample, 3 + C)
        return grouped.permute(0, 3, 1, 2).contiguous()


class GroupAll(nn.Module):
    """One group of every point: ``forward(xyz, new_xyz (ignored), features) ->
    (B, 3 + C, 1, N)`` with absolute xyz first."""

    def __init__(self, use_xyz: bool = True) -> None:
        super().__init__()
        self.use_xyz = use_xyz

    def forward(self, xyz, new_xyz=None, features=None):
        grouped_xyz = _xyz(xyz, "xyz").transpose(1, 2).unsqueeze(2)  # (B, 3, 1, N)
        if features is None:
            return grouped_xyz
        grouped = _channels_first(features).unsqueeze(2)
        return torch.cat([grouped_xyz, grouped], dim=1) if self.use_xyz else grouped


def _missing_extension(package: str) -> types.ModuleType:
    """A stand-in for PVN3D's compiled ``_ext``: importing it works, using it explains."""
    name = package + "._ext"
    ext = types.ModuleType(name, "PVN3D's compiled pointnet2 extension, not built here")

    def __getattr__(attribute: str):
        if attribute.startswith("__"):
            raise AttributeError(attribute)
        raise AttributeError(
            f"{name}.{attribute}: {name} is PVN3D's compiled CUDA extension, which "
            "install_pvn3d_pointnet2() replaced; call the functions of "
            f"{package}.pointnet2_utils (prgcn_modules.integrations.pointnet2_utils) instead"
        )

    ext.__getattr__ = __getattr__
    return ext


def install_pvn3d_pointnet2(package: str = "lib.pointnet2_utils") -> types.ModuleType:
    """Make PVN3D's ``<package>.pointnet2_utils`` import as this module (its ``_ext`` too).

    After this call PVN3D's ``from lib.pointnet2_utils import pointnet2_utils``
    (``pointnet2_modules.py``) gets this module, and its package ``__init__``
    (``from . import pointnet2_utils``, ``from . import _ext``) imports without the compiled
    extension; everything else of PVN3D is its own code. A ``pointnet2_utils`` imported
    before is replaced. Call it before PVN3D's ``lib`` is imported; calling it again is
    harmless. Undo with ``prgcn_modules.integrations.stand_ins.remove_stand_ins(package)``.

    Args:
        package: PVN3D's pointnet2 package (``lib.pointnet2_utils``, with ``pvn3d/`` on the
            path as PVN3D's scripts run).

    Returns:
        This module (``prgcn_modules.integrations.pointnet2_utils``).
    """
    package = check_module_name(package, "package")
    this = importlib.import_module("prgcn_modules.integrations.pointnet2_utils")
    install_stand_ins(
        {package + ".pointnet2_utils": this, package + "._ext": _missing_extension(package)}
    )
    return this


if __name__ == "__main__":
    from prgcn_modules.integrations.pointnet2_utils import install_pvn3d_pointnet2 as _install
    from prgcn_modules.integrations.stand_ins import run_with_stand_ins

    run_with_stand_ins(_install, sys.argv[1:], "prgcn_modules.integrations.pointnet2_utils")
