"""What the models that train PRN share: the losses' dtype, the batch check, and PRN's two
training objectives (the generator's ``L_prn`` and the discriminator's loss), written once for
:class:`~prgcn_modules.nn.prgcn.PRGCN` and the DenseFusion-style engine model.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch

from ..errors import InputError
from ..losses import PRNLoss, adversarial_losses
from .prn import PRNOutput

__all__ = [
    "loss_dtype",
    "cast_floats",
    "full_precision",
    "check_batch",
    "check_prn_output",
    "prn_training_loss",
    "discriminator_training_loss",
]


def loss_dtype(tensor: torch.Tensor) -> torch.dtype:
    """float64 stays float64; everything else (bf16/fp16 autocast outputs, float32) → float32."""
    return torch.float64 if tensor.dtype == torch.float64 else torch.float32


def cast_floats(value: Any, dtype: torch.dtype) -> Any:
    """Floating tensors (also inside NamedTuples, e.g. ``output.refined``) as ``dtype``."""
    if isinstance(value, torch.Tensor):
        return value.to(dtype) if value.is_floating_point() else value
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(cast_floats(item, dtype) for item in value))
    return value


def full_precision(device: torch.device):
    """Autocast off (losses in the dtype of their inputs, even inside an autocast region)."""
    return torch.autocast(device_type=device.type, enabled=False)


def check_batch(batch: Mapping[str, torch.Tensor], needed: tuple[str, ...], where: str) -> None:
    """``batch`` is a mapping holding every key of ``needed``; the message names ``where``
    (``"PRGCN.loss"``) and the keys it needs."""
    if not isinstance(batch, Mapping):
        raise InputError(f"batch must be a mapping of tensors; got {type(batch).__name__}")
    missing = [key for key in needed if key not in batch]
    if missing:
        raise InputError(
            f"batch is missing {missing}; {where} needs {list(needed)} (the data collate's keys)"
        )


def check_prn_output(value: object, name: str) -> PRNOutput:
    """``value`` if it is a PRNOutput (it has a tensor ``fine``), else an InputError naming
    ``name``."""
    fine = getattr(value, "fine", None)
    if not isinstance(fine, torch.Tensor):
        raise InputError(
            f"{name} must be a PRNOutput (fine, mid, coarse), e.g. model.prn(points); "
            f"got {type(value).__name__}"
        )
    return value


def prn_training_loss(
    prn_output: PRNOutput,
    batch: Mapping[str, torch.Tensor],
    objective: Callable[[PRNOutput, torch.Tensor], PRNLoss],
    owner: str,
) -> PRNLoss:
    """``objective(refined, gt_points)`` (the model's ``L_prn``) on ``batch["gt_points"]``:
    bf16 autocast outputs cast to float32 (float64 stays), autocast off.

    ``owner`` names the model class in the batch check's message (``"PRGCN"``).
    """
    check_batch(batch, ("gt_points",), f"{owner}.prn_loss")
    dtype = loss_dtype(prn_output.fine)
    prn_output = cast_floats(prn_output, dtype)
    with full_precision(prn_output.fine.device):
        return objective(prn_output, batch["gt_points"].to(dtype))


def discriminator_training_loss(
    discriminator: torch.nn.Module,
    refined: PRNOutput,
    batch: Mapping[str, torch.Tensor],
    owner: str,
) -> torch.Tensor:
    """The discriminator's adversarial loss (its optimiser's objective) on the detached
    ``refined.fine`` against ``batch["gt_points"]``, autocast off.

    ``owner`` names the model class in the batch check's message (``"PRGCN"``).
    """
    check_batch(batch, ("gt_points",), f"{owner}.discriminator_loss")
    fine = refined.fine.detach()
    dtype = loss_dtype(fine)
    with full_precision(fine.device):
        losses = adversarial_losses(discriminator, batch["gt_points"].to(dtype), fine.to(dtype))
    return losses.discriminator
