"""One training step's parts: the loss's scalar fields, the module a step runs (DDP wraps it),
the optimisers, frozen normalisation, the batch moved to the device.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

from .models import forward_batch


def _scalar_parts(losses: Any) -> dict[str, torch.Tensor]:
    """The scalar tensor fields of a loss NamedTuple (or mapping), detached."""
    if isinstance(losses, torch.Tensor):
        return {"loss": losses.detach()}
    items = losses._asdict().items() if hasattr(losses, "_asdict") else dict(losses).items()
    return {
        key: value.detach()
        for key, value in items
        if isinstance(value, torch.Tensor) and value.ndim == 0
    }


class StepModule(nn.Module):
    """The model's training computations as one ``forward(kind, batch)`` (what DDP wraps).

    Returns ``(loss, parts, refined)``: the scalar loss to back-propagate (the only tensor
    with a graph, so DDP's unused-parameter search sees exactly the parameters it uses), a
    dict of detached scalar parts, and the detached refined points (B, M, 3) or None.

    ``autocast`` (a context-manager factory) wraps the model's forward passes only; the model's
    loss methods take their outputs as they come (``train.bf16``: bf16) and compute in float32.
    """

    def __init__(self, model: nn.Module, autocast: Callable[[], Any] | None = None) -> None:
        super().__init__()
        self.model = model
        self.autocast = autocast or contextlib.nullcontext

    def forward(self, kind: str, batch: Mapping[str, torch.Tensor], refined=None):
        model = self.model
        if kind == "discriminator":
            loss = model.discriminator_loss(refined, batch)
            return loss, {"discriminator": loss.detach()}, None
        if kind == "prn":
            with self.autocast():
                prn_output = model.prn(batch["points"])
            losses = model.prn_loss(prn_output, batch)
            parts = {f"prn_{k}": v for k, v in _scalar_parts(losses).items()}
            parts["prn"] = losses.loss.detach()
            return losses.loss, parts, _detached(prn_output)
        with self.autocast():
            output = forward_batch(model, batch)
        losses = model.loss(output, batch)
        loss = losses.pose if kind == "pose" else losses.total
        refined = getattr(output, "refined", None)
        return loss, _scalar_parts(losses), None if refined is None else _detached(refined)


def make_adam(params: list[nn.Parameter], **options: Any) -> torch.optim.Adam:
    """Adam, fused where torch has the kernel (CPU and CUDA floating-point parameters): one
    pass over every tensor instead of a Python loop over them — half the optimiser time of the
    demo model on a CPU (122 → 58 ms per step, 20 M parameters in 188 tensors, one thread)."""
    fused = bool(params) and all(
        p.device.type in ("cpu", "cuda") and p.dtype.is_floating_point for p in params
    )
    return torch.optim.Adam(params, fused=fused or None, **options)


def _detached(prn_output: Any) -> Any:
    return type(prn_output)(*(t.detach() for t in prn_output))


def set_frozen_norm(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()


def move_batch(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """Every tensor of a collated batch on ``device`` (non-blocking copies)."""
    return {key: value.to(device, non_blocking=True) for key, value in batch.items()}
