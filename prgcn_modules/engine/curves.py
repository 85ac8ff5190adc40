"""Learning curves of a run: the loss parts and the validation accuracy, from ``metrics.jsonl``.

:func:`read_curves` turns the run's log into plain series; :func:`plot_learning_curves` draws
them into ``OUT/curves.png`` (two panels: the training loss parts against the samples seen, and
the per-epoch validation ADD(-S) < 0.1 d and ADD(-S) AUC with the trivial baseline's level as a
dashed line), so "the loss went down" and "the model estimates poses" can be told apart at a
glance. :func:`format_curves` gives the validation series as a markdown table (the demo's
report shows it).
"""

from __future__ import annotations

import importlib.util
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from ..io import atomic_open
from .runlog import MetricsLog

__all__ = ["Curves", "read_curves", "plot_learning_curves", "format_curves"]

_LOSS_PARTS = ("total", "pose", "prn", "chamfer", "adversarial", "discriminator")


@dataclass
class Curves:
    """Series read from a run's ``metrics.jsonl``.

    Attributes:
        samples: samples seen at each logged training step.
        losses: ``{part: values}`` aligned with ``samples`` (NaN where a step lacked the part).
        val_samples: samples seen at each validation.
        val: ``{metric: values}`` aligned with ``val_samples`` (fractions in [0, 1]).
        baseline: ``{metric: value}`` of the trivial baseline on the validation samples.
    """

    samples: list[int] = field(default_factory=list)
    losses: dict[str, list[float]] = field(default_factory=dict)
    val_samples: list[int] = field(default_factory=list)
    val: dict[str, list[float]] = field(default_factory=dict)
    baseline: dict[str, float] = field(default_factory=dict)


def read_curves(path: str | os.PathLike[str]) -> Curves:
    """The loss and validation series of ``metrics.jsonl`` (a resumed run's lines included)."""
    curves = Curves()
    for record in MetricsLog(path).read():
        event = record.get("event")
        if event == "step" and "samples_seen" in record:
            losses = record.get("losses") or {}
            if not losses:
                continue
            curves.samples.append(int(record["samples_seen"]))
            for part in _LOSS_PARTS:
                curves.losses.setdefault(part, [])
            for part in _LOSS_PARTS:
                curves.losses[part].append(float(losses.get(part, float("nan"))))
        elif event == "val":
            curves.val_samples.append(int(record["samples_seen"]))
            for key, value in (record.get("metrics") or {}).items():
                curves.val.setdefault(key, []).append(float(value))
        elif event == "baseline":
            curves.baseline = {k: float(v) for k, v in (record.get("metrics") or {}).items()}
    curves.losses = {
        k: v for k, v in curves.losses.items() if any(x == x for x in v)  # drop all-NaN parts
    }
    return curves


def format_curves(curves: Curves) -> str:
    """The validation series as a markdown table (percent), with the baseline row."""
    keys = sorted(curves.val)
    if not keys:
        return "No validation during training (train.val_samples = 0)."
    lines = [
        "| samples seen | " + " | ".join(f"{k} (%)" for k in keys) + " |",
        "|--:|" + "--:|" * len(keys),
    ]
    for i, seen in enumerate(curves.val_samples):
        cells = " | ".join(f"{curves.val[k][i] * 100:.1f}" for k in keys)
        lines.append(f"| {seen} | {cells} |")
    if curves.baseline:
        cells = " | ".join(
            f"{curves.baseline[k] * 100:.1f}" if k in curves.baseline else "" for k in keys
        )
        lines.append(f"| trivial baseline | {cells} |")
    return "\n".join(lines)


def plot_learning_curves(
    metrics_path: str | os.PathLike[str], output: str | os.PathLike[str]
) -> Path | None:
    """Draw ``metrics_path``'s curves into the PNG ``output`` (atomically); None (with a
    warning) when matplotlib is missing or the log holds no training step."""
    curves = read_curves(metrics_path)
    if not curves.samples:
        return None
    if importlib.util.find_spec("matplotlib") is None:
        warnings.warn(
            "matplotlib is not installed (pip install 'prgcn-modules[viz]'): no learning curves",
            stacklevel=2,
        )
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6), dpi=100)
    for part, values in curves.losses.items():
        left.plot(curves.samples, values, label=part, linewidth=1)
    left.set_yscale("log")
    left.set_xlabel("training samples seen")
    left.set_ylabel("loss")
    left.set_title("training losses")
    left.grid(alpha=0.3)
    left.legend(fontsize=8)
    colours = {}
    for key, values in sorted(curves.val.items()):
        (line,) = right.plot(
            curves.val_samples, [v * 100 for v in values], marker="o", markersize=3, label=key
        )
        colours[key] = line.get_color()
    for key, value in curves.baseline.items():
        right.axhline(
            value * 100, linestyle="--", linewidth=1, color=colours.get(key, "grey"),
            label=f"{key}, trivial baseline",
        )
    right.set_xlabel("training samples seen")
    right.set_ylabel("percent")
    right.set_ylim(0, 100)
    right.set_title("validation (eval split subset)")
    right.grid(alpha=0.3)
    if curves.val or curves.baseline:
        right.legend(fontsize=7, loc="upper left")
    figure.tight_layout()
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(output, "wb") as handle:
        figure.savefig(handle, format="png")
    plt.close(figure)
    return output
