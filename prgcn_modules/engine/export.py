"""``prgcn export``: a trained run's model exported with :mod:`prgcn_modules.export`."""

from __future__ import annotations

import os
from pathlib import Path

from .._validation import check_choice
from ..export import EXPORT_FORMATS, ExportResult, example_inputs, save_export
from .checkpoint import resolve_model_file
from .models import load_trained_model

__all__ = ["export_run"]


def export_run(
    run: str | os.PathLike[str],
    *,
    format: str = "onnx",
    output: str | os.PathLike[str] | None = None,
    crop_size: tuple[int, int] = (64, 64),
    dynamic_batch: bool = True,
) -> ExportResult:
    """``prgcn export``: the trained PR-GCN of a run folder or checkpoint (what ``prgcn eval``
    takes) exported to ``output`` (default ``model.pt2`` / ``model.onnx`` beside the weights).

    The example inputs have the run's ``num_points`` and a ``crop_size`` crop (``H × W``,
    static in the export: resize crops to it before calling the exported model).
    """
    format = check_choice(format, "format", EXPORT_FORMATS)
    model_file = resolve_model_file(Path(run))
    model, _, _ = load_trained_model(model_file)
    target = Path(output) if output is not None else model_file.with_name(f"model.{format}")
    inputs = example_inputs(model, crop_size=crop_size)
    return save_export(model, target, format=format, inputs=inputs, dynamic_batch=dynamic_batch)
