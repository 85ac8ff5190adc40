"""Loading a saved state into a module, with a message that says what differs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from ..errors import CheckpointError

__all__ = ["load_module_state"]


def load_module_state(
    module: torch.nn.Module, state_dict: Mapping[str, Any], *, name: str, source: str | Path
) -> None:
    """``module.load_state_dict(state_dict)`` (strict); a CheckpointError says what differs.

    Args:
        module: the module to fill.
        state_dict: its saved state.
        name: what the module is, for the message (``"model"``, ``"discriminator"``).
        source: the checkpoint path, for the message.

    A module with an ``upgrade_state_dict(state_dict)`` method (e.g. the DenseFusion-style
    model, whose refiner schedule buffers are newer than some checkpoints) gets to fill in
    what an older state lacks before the keys are compared.
    """
    upgrade = getattr(module, "upgrade_state_dict", None)
    if callable(upgrade):
        state_dict = upgrade(state_dict)
    own = module.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    mismatched = [
        f"{key}: saved {tuple(state_dict[key].shape)}, model {tuple(own[key].shape)}"
        for key in sorted(set(own) & set(state_dict))
        if isinstance(state_dict[key], torch.Tensor) and state_dict[key].shape != own[key].shape
    ]
    if missing or unexpected or mismatched:
        parts = []
        if missing:
            parts.append(f"missing keys {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected keys {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if mismatched:
            parts.append(f"shape mismatches {mismatched[:5]}")
        raise CheckpointError(
            f"checkpoint {source} does not match this {name}: {'; '.join(parts)}; "
            "was it written with another model config?"
        )
    module.load_state_dict(state_dict)
