"""``prgcn demo``: generate a small synthetic dataset, train PR-GCN briefly, evaluate, report.

With no arguments, on a fresh machine: the synthetic BOP dataset of the demo's recipe
(``configs/demo.yaml``, shipped with the package; :data:`DEMO_CONFIG`; built-in procedural
objects, rendered depth with sensor noise) is generated once into the user's cache folder
(``$XDG_CACHE_HOME/prgcn_modules`` or ``~/.cache/prgcn_modules``), PR-GCN trains under a time
budget (7.5 minutes of training on 2 CPU cores; ``--quick``: about one minute, for CI), then it
is evaluated on the test split and the per-object table is printed.
The output folder (default ``out/demo``) holds the run's config, checkpoints, metrics log,
``model.pt``, ``eval/`` (report md/csv/json, accuracy plots, BOP19 CSV) and ``report.md``, a
short summary that says what was measured.

This is a tiny run on synthetic data: its numbers say that the pipeline works end to end and
how far a few minutes of CPU training get; they are not the paper's accuracy.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..io import atomic_write_text
from .config import RunConfig, load_config, read_shipped_recipe
from .datasets import ensure_dataset, synth_dataset_path
from .runlog import format_seconds, format_table

__all__ = [
    "DEMO_CONFIG",
    "DEMO_RECIPE",
    "QUICK_CONFIG",
    "QUICK_RECIPE",
    "DemoResult",
    "demo_config",
    "run_demo",
]

DEMO_RECIPE = "demo.yaml"
"""The demo's recipe: ``configs/demo.yaml``, shipped with the package (each choice in it was
measured, docs/engine.md, "Learning in a CPU budget")."""
QUICK_RECIPE = "demo-quick.yaml"
"""``--quick``: ``configs/demo-quick.yaml``, the same pipeline in about a minute."""


DEMO_CONFIG: dict[str, Any] = read_shipped_recipe(DEMO_RECIPE)
"""The demo's recipe as read (``train.bf16: auto`` resolved for this machine)."""
QUICK_CONFIG: dict[str, Any] = read_shipped_recipe(QUICK_RECIPE)
"""The ``--quick`` recipe as read: the demo's, with its own smaller dataset and epochs."""


def demo_config(
    *, quick: bool = False, config_path: str | Path | None = None, overrides: Sequence[str] = ()
) -> RunConfig:
    """The demo's :class:`RunConfig` (``--quick`` variant), then a file and ``--set``s."""
    return load_config(
        config_path, base=QUICK_CONFIG if quick else DEMO_CONFIG, overrides=overrides
    )


@dataclass
class DemoResult:
    """Where the demo wrote things and what it measured."""

    output_dir: Path
    dataset: Path
    report: Path
    summary: Any
    evaluation: Any
    seconds: float


def _report_text(config: RunConfig, dataset: Path, summary, evaluation, seconds: float) -> str:
    lines = [
        "# prgcn demo — a tiny synthetic run",
        "",
        "PR-GCN (texture encoder, PRN, MMF-GCN, pose heads) trained for a few minutes on the CPU "
        "on a small synthetic BOP dataset of procedural objects, then evaluated on its test "
        "split. These numbers show the pipeline works end to end; they are **not** the paper's "
        "accuracy, which needs real data and days of GPU training.",
        "",
        f"- dataset: `{dataset}` ({config.data.synth.num_scenes} scenes x "
        f"{config.data.synth.frames_per_scene} frames, seed {config.data.synth.seed})",
        f"- output: `{config.output_dir}`",
        f"- total time: {format_seconds(seconds)}",
        "",
        "## Training",
        "",
        f"{summary.samples_seen} training samples seen in {format_seconds(summary.seconds)} "
        f"({summary.samples_per_second:.1f} samples/s); the run ended by its "
        f"**{summary.ended_by}** "
        + (
            f"({format_seconds(config.train.time_budget_s)})."
            if summary.ended_by == "time budget"
            else f"({summary.epochs_completed} of {config.train.epochs})."
        ),
        "",
        summary.to_text(),
        "",
    ]
    out = Path(config.output_dir)
    if (out / "metrics.jsonl").is_file():
        from .curves import format_curves, read_curves

        lines += [
            "## Learning curves",
            "",
            "Validation after every epoch on the first "
            f"{config.train.val_samples} samples of the test split (monitoring only: nothing "
            "is selected on it), beside the trivial baseline on the same samples.",
            "",
            format_curves(read_curves(out / "metrics.jsonl")),
            "",
        ]
        if (out / "curves.png").is_file():
            lines += ["![learning curves](curves.png)", ""]
    if evaluation is not None:
        files = evaluation.files
        lines += [
            "## Evaluation (test split)",
            "",
            f"{len(evaluation.records)} object samples; "
            f"{evaluation.seconds_per_sample * 1000:.1f} ms per sample (model only).",
            "",
            evaluation.report.to_markdown(),
            "",
        ]
        if evaluation.baseline is not None:
            from .evaluate import compare_to_baseline

            lines += [
                "### Against the trivial baseline",
                "",
                compare_to_baseline(evaluation.report, evaluation.baseline),
                "",
            ]
        if evaluation.refinement is not None:
            lines += ["### PRN's refinement", "", evaluation.refinement.to_markdown(), ""]
        lines += [
            "Files: " + ", ".join(f"{key} `{path}`" for key, path in files.items()),
            "",
        ]
        if "plots" in files:
            lines += [
                f"![accuracy]({Path(p).relative_to(Path(config.output_dir))})"
                for p in sorted(Path(files["plots"]).glob("*.png"))
            ]
    else:
        lines.append("No evaluation: the dataset has no test split.")
    return "\n".join(lines) + "\n"


def run_demo(
    *,
    quick: bool = False,
    config_path: str | Path | None = None,
    overrides: Sequence[str] = (),
    print_fn: Callable[[str], None] = print,
) -> DemoResult:
    """Generate (or reuse) the demo dataset, train, evaluate, write ``report.md``."""
    from .train import run_training

    started = time.perf_counter()
    config = demo_config(quick=quick, config_path=config_path, overrides=overrides)
    location = Path(config.data.root) if config.data.root else synth_dataset_path(config.data.synth)
    cached = (location / ".complete").is_file() or config.data.root is not None
    print_fn(
        f"prgcn demo{' --quick' if quick else ''}: a tiny synthetic run "
        f"(training budget {format_seconds(config.train.time_budget_s or 0)})"
    )
    print_fn(
        ("using the cached dataset " if cached else "generating the dataset into ") + str(location)
    )
    dataset = ensure_dataset(config.data, progress=config.train.progress)
    summary, evaluation = run_training(config, command=["prgcn", "demo"], print_fn=print_fn)
    seconds = time.perf_counter() - started
    out = Path(config.output_dir)
    report = out / "report.md"
    atomic_write_text(report, _report_text(config, dataset, summary, evaluation, seconds))
    rows = [("output folder", out), ("report", report), ("dataset (cached)", dataset)]
    if evaluation is not None:
        baseline = evaluation.baseline
        rows += [
            ("evaluation tables", evaluation.files.get("markdown")),
            ("accuracy plots", evaluation.files.get("plots")),
            ("BOP19 results", evaluation.files.get("bop")),
            (
                "ADD(-S) < 0.1d, all samples",
                f"{evaluation.report.all.add_or_adds_accuracy * 100:.1f} %",
            ),
            (
                "ADD(-S) < 0.1d, mean over objects",
                f"{evaluation.report.mean.add_or_adds_accuracy * 100:.1f} %"
                + (
                    f" (trivial baseline {baseline.mean.add_or_adds_accuracy * 100:.1f} %)"
                    if baseline is not None
                    else ""
                ),
            ),
            ("ADD-S AUC, all samples", f"{evaluation.report.all.adds_auc * 100:.1f} %"),
        ]
    rows += [
        ("training samples seen", summary.samples_seen),
        ("run ended by", summary.ended_by),
    ]
    if (out / "curves.png").is_file():
        rows.append(("learning curves", out / "curves.png"))
    rows.append(("total time", format_seconds(seconds)))
    print_fn(format_table(["demo", "where / what"], rows))
    print_fn(
        "A tiny synthetic run: these numbers show the pipeline works, not the paper's accuracy."
    )
    return DemoResult(out, dataset, report, summary, evaluation, seconds)
