"""What a training run reports: :class:`StepInfo` after every step (``on_step_end``
callbacks) and :class:`TrainSummary` at the end (:meth:`prgcn_modules.engine.trainer.Trainer.fit`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from .runlog import format_seconds, format_table

__all__ = ["StepInfo", "TrainSummary"]


class StepInfo(NamedTuple):
    """Passed to ``on_step_end`` callbacks after every optimiser step."""

    epoch: int
    step_in_epoch: int
    global_step: int
    phase: str
    kind: str  # "prn", "pose" or "joint": what this step trained
    losses: dict[str, float]
    samples: int


@dataclass
class TrainSummary:
    """What a :meth:`Trainer.fit` call did."""

    output_dir: Path
    epochs_completed: int
    global_step: int
    samples_seen: int
    seconds: float
    samples_per_second: float
    last_losses: dict[str, float]
    skipped_samples: int
    skip_reasons: dict[str, int]
    skip_examples: dict[str, str]  # the first message of each reason
    nonfinite_steps: int
    stopped_early: str | None = None  # "time_budget" when it stopped before the last epoch
    checkpoint: Path | None = None
    resumed_from: Path | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def ended_by(self) -> str:
        """``"time budget"`` when the budget stopped the run, else ``"epochs"``."""
        return "time budget" if self.stopped_early == "time_budget" else "epochs"

    def to_text(self) -> str:
        rows = [
            ("epochs completed", self.epochs_completed),
            ("steps", self.global_step),
            ("samples seen (this process)", self.samples_seen),
            ("training time (this process)", format_seconds(self.seconds)),
            ("throughput", f"{self.samples_per_second:.2f} samples/s"),
            ("skipped samples", f"{self.skipped_samples} {self.skip_reasons or ''}".strip()),
            *((f"first {kind}", text[:120]) for kind, text in self.skip_examples.items()),
            ("skipped steps (non-finite loss)", self.nonfinite_steps),
        ]
        rows += [(f"last {key}", f"{value:.5g}") for key, value in self.last_losses.items()]
        rows.append(("run ended by", self.ended_by))
        if self.resumed_from:
            rows.append(("resumed from", str(self.resumed_from)))
        if self.checkpoint:
            rows.append(("last checkpoint", str(self.checkpoint)))
        return format_table(["training", "value"], rows)
