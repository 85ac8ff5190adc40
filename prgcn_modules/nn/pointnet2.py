"""PointNet++ (Qi et al., NeurIPS 2017) in pure torch, points-last: PVN3D's geometry branch.

Four multi-scale set-abstraction levels (FPS centres, ball queries of two radii with 16 and 32
samples, shared MLPs, max-pool) and four feature-propagation levels (three-NN inverse-distance
interpolation, unit MLPs), on :mod:`prgcn_modules.ops`. The PVN3D-style host
(:mod:`prgcn_modules.adapters.pvn3d`) is built on :class:`PointNet2MSG`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .._validation import (
    check_positive_int,
)
from ..errors import InputError
from ..ops import (
    ball_query,
    farthest_point_sample,
    gather_points,
    group_points,
    three_interpolate,
    three_nn,
)

PVN3D_SA_NPOINTS = (2048, 1024, 512, 128)  # for 12,288 scene points
"""PVN3D's PointNet++ set-abstraction sample counts, for its 12,288 scene points."""


SA_RADII = ((0.0175, 0.025), (0.025, 0.05), (0.05, 0.1), (0.1, 0.2))
"""PVN3D's ball radii per PointNet++ level (metres), set for its 12,288 scene points."""


SA_NSAMPLES = ((16, 32), (16, 32), (16, 32), (16, 32))


def shared_mlp_2d(widths: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        layers += [nn.Conv2d(a, b, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def shared_mlp_1d(widths: Sequence[int], *, last_plain: bool = False) -> nn.Sequential:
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
        self.mlps = nn.ModuleList(shared_mlp_2d([in_channels + 3, *m]) for m in mlps)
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
        self.mlp = shared_mlp_1d(list(mlp))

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
