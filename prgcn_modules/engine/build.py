"""The run-config helpers that building a run needs, under the name they were first imported
by: the datasets (:mod:`prgcn_modules.engine.datasets`) and the model
(:mod:`prgcn_modules.engine.models`) of a run.

``from prgcn_modules.engine.build import build_model, load_trained_model, forward_batch``
keeps working. The built-in plugin and the factories of the built-in ``model.type`` names are
in :mod:`prgcn_modules.builtin`, above the engine.
"""

from __future__ import annotations

from typing import Any

from .datasets import (
    batch_kind,
    check_batch_kind,
    default_cache_dir,
    ensure_dataset,
    object_metadata,
    open_bop,
    open_sample_dataset,
    sample_collate,
    synth_dataset_path,
)
from .models import (
    INPUT_KEYS,
    build_model,
    check_trainable_model,
    forward_batch,
    load_trained_model,
    model_config,
    model_type,
    registered_batch_kind,
    registered_task,
)

__all__ = [
    "default_cache_dir",
    "synth_dataset_path",
    "ensure_dataset",
    "open_bop",
    "open_sample_dataset",
    "object_metadata",
    "model_config",
    "model_type",
    "BATCH_KINDS",  # noqa: F822 - looked up when asked for (__getattr__)
    "batch_kind",
    "check_batch_kind",
    "registered_batch_kind",
    "registered_task",
    "sample_collate",
    "check_trainable_model",
    "INPUT_KEYS",
    "forward_batch",
    "build_model",
    "load_trained_model",
]


def __getattr__(name: str) -> Any:
    if name == "BATCH_KINDS":  # the registered tasks, looked up when asked for
        from . import datasets

        return datasets.BATCH_KINDS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
