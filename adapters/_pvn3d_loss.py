"""The PVN3D-style host's training loss: focal segmentation + masked keypoint and centre L1
(:mod:`prgcn_modules.adapters.pvn3d`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .._validation import (
    check_choice,
)
from ._pvn3d_host import LOSS_WEIGHTS, PVN3DLosses, PVN3DOutput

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
