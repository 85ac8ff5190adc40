"""The engine's scene model on the PVN3D-style host (``model.type`` ``pvn3d`` / ``pvn3d+mmfgcn``;
:mod:`prgcn_modules.adapters.pvn3d`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import torch
from torch import nn

from .._validation import (
    check_choice,
    check_positive_int,
)
from ..errors import ConfigError, InputError
from ..nn import TextureEncoder
from ._pvn3d_attach import attach
from ._pvn3d_host import (
    CPU_HEAD_CHANNELS,
    CPU_POINT_UNIT,
    CPU_RADIUS_SCALE,
    CPU_SA_NPOINTS,
    CPU_TEXTURE_STRIDE,
    LOSS_WEIGHTS,
    PVN3DBody,
    PVN3DNet,
    PVN3DOutput,
)
from ._pvn3d_loss import PVN3DLoss
from ._pvn3d_voting import vote_pose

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
        self.net: PVN3DBody = host if self.variant == "pvn3d" else attach(host, mmfgcn={"k": k})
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
