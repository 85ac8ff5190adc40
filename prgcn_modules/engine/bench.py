"""``prgcn bench``: PR-GCN training throughput and where the time goes.

:func:`benchmark_training` trains the full model (joint phase: texture encoder, PRN, MMF-GCN,
heads, the discriminator step) for a few steps at batch 32 on a generated dataset, data loading
included, and splits every step's wall time into data (waiting for the next batch), forward
(model and loss), backward, optimiser and discriminator (its forward, backward and step). The
step is the trainer's own (``Trainer.step_module``): the model gets each crop's valid size
(``crop_sizes``), so the texture encoder runs on the unpadded crops, as in training. The
first ``warmup`` steps are left out. It prints a markdown table and returns the numbers.

``prgcn bench --scripts`` also runs the repository's ``benchmarks/*.py`` scripts when they exist
next to the package (a source checkout).
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from .config import RunConfig
from .runlog import format_table

__all__ = ["benchmark_training", "format_training_benchmark", "benchmark_scripts", "run_scripts"]

_PARTS = ("data", "forward", "backward", "optimiser", "discriminator")


def benchmark_training(
    config: RunConfig,
    *,
    batch_size: int = 32,
    steps: int = 4,
    warmup: int = 1,
    threads: int | None = 2,
    print_fn: Callable[[str], None] | None = print,
) -> dict[str, Any]:
    """Measure training samples/s of ``config.model.type`` (PR-GCN by default; joint phase) at
    ``batch_size``, data included. A scene model (``pvn3d``) gets whole frames: its samples
    are frames.

    Returns:
        ``{"samples_per_second", "seconds_per_step", "parts": {part: mean seconds per step},
        "batch_size", "steps", "threads", "device", "num_workers"}``.
    """
    from .datasets import ensure_dataset, open_bop
    from .models import build_model, registered_task
    from .seeding import seed_everything
    from .train import Trainer

    if threads:
        torch.set_num_threads(threads)
    root = ensure_dataset(config.data, progress=False)
    bop = open_bop(root, config.data.train_split, config.data)
    task = registered_task(config)  # object crops, or whole frames for a scene model
    dataset = task.dataset(bop, config.data, train=True, seed=config.train.seed)
    seed_everything(config.train.seed)
    model = build_model(config, num_objects=len(bop.obj_ids))
    from dataclasses import replace

    bench_config = replace(
        config,
        train=replace(
            config.train,
            batch_size=batch_size,
            prn_batch_size=batch_size,
            epochs=1,
            progress=False,
            schedule=replace(config.train.schedule, prn_epochs=0, alternate_epochs=0),
        ),
    )
    scratch = tempfile.mkdtemp(prefix="prgcn-bench-")
    try:
        trainer = Trainer(
            bench_config, model, dataset, collate_fn=task.collate_fn(), output_dir=scratch
        )
        return _measure(trainer, config, batch_size, steps, warmup, print_fn)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _measure(trainer, config, batch_size, steps, warmup, print_fn) -> dict[str, Any]:
    from .data import ResumableSampler, make_loader
    from .models import model_type
    from .step import move_batch

    sampler = ResumableSampler(len(trainer.dataset), seed=config.train.seed)
    sampler.set_epoch(0)
    loader = make_loader(
        trainer.dataset,
        sampler,
        batch_size=batch_size,
        collate_fn=trainer.collate_fn,
        num_workers=config.data.num_workers,
    )
    iterator = iter(loader)
    model = trainer.model
    model.train()
    records: list[dict[str, float]] = []
    for index in range(warmup + steps):
        times: dict[str, float] = {}
        start = time.perf_counter()
        loaded = next(iterator, None)
        if loaded is None:
            sampler.set_epoch(index + 1)
            iterator = iter(
                make_loader(
                    trainer.dataset,
                    sampler,
                    batch_size=batch_size,
                    collate_fn=trainer.collate_fn,
                    num_workers=config.data.num_workers,
                )
            )
            loaded = next(iterator)
        if loaded.batch is None:
            continue
        batch = move_batch(loaded.batch, trainer.device)
        times["data"] = time.perf_counter() - start
        mark = time.perf_counter()
        trainer.optimizer.zero_grad(set_to_none=True)
        loss, _parts, refined = trainer.step_module("joint", batch)
        times["forward"] = time.perf_counter() - mark
        mark = time.perf_counter()
        loss.float().backward()
        times["backward"] = time.perf_counter() - mark
        mark = time.perf_counter()
        trainer.optimizer.step()
        times["optimiser"] = time.perf_counter() - mark
        mark = time.perf_counter()
        if trainer.disc_optimizer is not None and refined is not None:
            trainer.disc_optimizer.zero_grad(set_to_none=True)
            d_loss, _, _ = trainer.step_module("discriminator", batch, refined)
            d_loss.float().backward()
            trainer.disc_optimizer.step()
        times["discriminator"] = time.perf_counter() - mark
        times["samples"] = float(batch["points"].shape[0])
        if index >= warmup:
            records.append(times)
    if not records:
        raise RuntimeError("no benchmark step ran (every batch was unusable)")
    parts = {part: statistics.mean(r[part] for r in records) for part in _PARTS}
    per_step = sum(parts.values())
    samples = statistics.mean(r["samples"] for r in records)
    result = {
        "samples_per_second": samples / per_step,
        "seconds_per_step": per_step,
        "parts": parts,
        "batch_size": batch_size,
        "steps": len(records),
        "threads": torch.get_num_threads(),
        "device": str(trainer.device),
        "num_workers": config.data.num_workers,
        "bf16": config.train.bf16,
        "model_type": model_type(config.model),
    }
    if print_fn is not None:
        print_fn(format_training_benchmark(result))
    return result


def format_training_benchmark(result: dict[str, Any]) -> str:
    """The benchmark as a markdown table (one row per part, then the total)."""
    per_step = result["seconds_per_step"]
    rows = [
        (part, f"{seconds * 1000:.0f}", f"{100 * seconds / per_step:.0f} %")
        for part, seconds in result["parts"].items()
    ]
    rows.append(("total per step", f"{per_step * 1000:.0f}", "100 %"))
    header = (
        f"{result.get('model_type', 'prgcn')} training, batch {result['batch_size']}, "
        f"{result['threads']} threads, "
        f"{result['device']}, {result['num_workers']} data workers"
        f"{', bf16 autocast' if result.get('bf16') else ''}: "
        f"**{result['samples_per_second']:.2f} samples/s** "
        f"(mean of {result['steps']} steps after warm-up)\n\n"
    )
    return header + format_table(["part", "ms per step", "share"], rows)


def benchmark_scripts() -> list[Path]:
    """The repository's ``benchmarks/*.py`` next to the package (empty when installed)."""
    folder = Path(__file__).resolve().parents[2] / "benchmarks"
    return sorted(folder.glob("*.py")) if folder.is_dir() else []


def run_scripts(scripts: list[Path], *, print_fn: Callable[[str], None] = print) -> int:
    """Run each script with this Python; return the number that failed."""
    failed = 0
    for script in scripts:
        print_fn(f"\n## {script.name}\n")
        completed = subprocess.run([sys.executable, str(script)], check=False)
        if completed.returncode != 0:
            failed += 1
            print_fn(f"{script.name} exited with status {completed.returncode}")
    return failed
