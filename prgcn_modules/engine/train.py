"""Training: the paper's progressive schedule, checkpoints, resume, DDP, skip-and-count.

:class:`Trainer` trains a PR-GCN-like model (the contract is in :class:`TrainableModel`) on an
object-sample dataset:

- **Optimiser** — Adam, lr 1e-4, multiplied by 0.3 once at half the epochs (``train.optim``),
  or warm-up and a cosine decay over the run or its time budget (``optim.schedule="cosine"``,
  :func:`learning_rate_factor`, set before every step); a second Adam for the discriminator.
- **Progressive schedule** (``train.schedule``) — PRN alone on L_prn (batch
  ``train.prn_batch_size``, the paper's 48), then PRN steps and pose steps alternately, then
  everything jointly on ``L = L_pose + mu L_prn``. After every generator step that trains PRN,
  ``discriminator_steps`` discriminator updates on (ground truth, refined) point sets.
- **Checkpoints** — every epoch and every ``checkpoint_every_steps`` steps inside one, written
  atomically, the last ``keep_last`` kept. A checkpoint holds the model (discriminator
  included), both optimisers, every rank's RNG states, the epoch, the position
  inside it and the global step; the data order is a pure function of (seed, epoch) and every
  sample of (seed, epoch, index). So a run killed anywhere and resumed with ``--resume`` ends
  with the same weights as one never interrupted.
- **Distributed** — under ``torchrun`` each process trains on its share of every batch
  (``train.batch_size`` is the global batch: each of R ranks takes ``batch_size / R``) with
  DistributedDataParallel; only rank 0 writes files.
- **Bad data** — a sample that cannot be made is skipped and counted (the step trains on the
  rest of its batch); a step whose loss is not finite is skipped and counted; more than
  ``data.max_bad_fraction`` unusable samples stops the run with a :class:`DatasetError`.
- **Output** — ``OUT/metrics.jsonl`` (one JSON line per ``log_every_steps`` steps and per
  epoch), a progress bar (loss, samples/s, ETA), and a :class:`TrainSummary`.

Norm layers and DDP: with BatchNorm, each rank normalises with its own share's statistics, so a
K-process step equals a single-process step on the combined batch only when the norms do not
use batch statistics: set ``train.frozen_norm=true`` (every BatchNorm in eval mode, running
statistics frozen), or build the model with GroupNorm / no norm, or convert it to SyncBatchNorm
(CUDA). The DDP test uses ``frozen_norm``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..errors import ConfigError, PluginError
from ..io import LOCK_FILE, FolderLock
from .checkpoint import (
    CheckpointManager,
    check_resume_config,
    save_checkpoint,
)
from .config import RunConfig, config_to_dict
from .distributed import (
    barrier,
    broadcast_object,
)
from .object_task import TrainableModel
from .schedule import LR_SCHEDULES, PHASES, WARMUP_SHARE, learning_rate_factor, phase_of_epoch
from .signals import TrainingInterrupted
from .summary import StepInfo, TrainSummary
from .trainer import Trainer
from .validation import build_validation

__all__ = [
    "PHASES",
    "TrainableModel",
    "StepInfo",
    "TrainSummary",
    "Trainer",
    "phase_of_epoch",
    "learning_rate_factor",
    "WARMUP_SHARE",
    "LR_SCHEDULES",
    "export_model",
    "make_deterministic",
    "run_training",
    "TrainingInterrupted",
]


def export_model(
    path: str | Path,
    model: nn.Module,
    *,
    config: RunConfig,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write the weights alone (no optimiser) with the config and metadata, for eval/infer."""
    return save_checkpoint(
        path,
        {
            "kind": "model",
            "model": model.state_dict(),
            "config": config_to_dict(config),
            **dict(metadata or {}),
        },
    )


def make_deterministic() -> None:
    """Bitwise-reproducible arithmetic, also across processes (``train.deterministic``).

    ``torch.use_deterministic_algorithms(True)``; on the CPU, MKL's conditional numerical
    reproducibility ``MKL_CBWR=COMPATIBLE`` (MKL otherwise picks code paths by memory
    alignment, so two processes can differ in the last bits — enough for a resumed run to
    drift from an uninterrupted one; measured ~3x slower matrix products); on CUDA,
    ``CUBLAS_WORKSPACE_CONFIG=:4096:8``. Environment variables already set are kept; MKL reads
    its variable at its first call, so call this before any computation (``run_training`` does).
    """
    os.environ.setdefault("MKL_CBWR", "COMPATIBLE")
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True)


def run_training(
    config: RunConfig,
    *,
    resume: str | Path | None = None,
    command: Sequence[str] | None = None,
    print_fn: Callable[[str], None] = print,
    on_step_end: Sequence[Callable[[StepInfo], None]] = (),
    fresh_folder: bool = False,
):
    """``prgcn train``: dataset → model → :class:`Trainer` → exported model → evaluation.

    Under ``torchrun`` every process calls this; rank 0 writes and prints.

    One writer per run folder: rank 0 holds a :class:`~prgcn_modules.io.FolderLock` on
    ``config.output_dir`` for the whole call, so a second run into the same folder is
    refused, naming the first. With ``fresh_folder`` (``prgcn train`` without ``--resume``) a
    folder that already holds files is refused rather than mixed into. On resume, the run's
    saved configuration (``run.json``, then the checkpoint's) must equal this one apart from
    :data:`~prgcn_modules.engine.checkpoint.RESUME_MAY_CHANGE`. SIGTERM or SIGINT stop the
    run after the current step with a checkpoint (:class:`TrainingInterrupted`).

    Writes into ``config.output_dir``: ``config.yaml`` and ``run.json`` (resolved config,
    library version, seed), ``checkpoints/``, ``metrics.jsonl``, ``model.pt`` (weights, config
    and object list: what ``eval`` and ``infer`` load) and, with ``train.eval_at_end``,
    ``eval/`` (see :func:`prgcn_modules.engine.evaluate.write_evaluation`).

    Returns:
        ``(TrainSummary, EvaluationResult | None)``.
    """
    from .datasets import batch_kind, ensure_dataset, object_metadata, open_bop
    from .distributed import init_distributed, shutdown_distributed
    from .models import build_model, registered_batch_kind
    from .runlog import write_run_info
    from .seeding import seed_everything
    from .task import get_task

    if config.train.deterministic:
        make_deterministic()
    if resume is not None:  # refuse a bad checkpoint before building anything
        checkpoints = CheckpointManager(
            Path(config.output_dir) / "checkpoints", keep_last=config.train.keep_last
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Trainer.fit warns once, for real
            checkpoints.resolve_resume(resume)
    context = init_distributed(device=config.train.device)
    lock = None
    try:
        refusal: BaseException | None = None
        if context.is_main:
            try:
                lock = _claim_run_folder(config, resume=resume, fresh_folder=fresh_folder)
            except Exception as error:  # the other ranks must hear it, not wait at a barrier
                refusal = error
        told = broadcast_object(None if refusal is None else str(refusal), context)
        if refusal is not None:
            raise refusal
        if told is not None:
            raise ConfigError(f"rank 0 refused the run folder, so this rank stops too: {told}")
        if config.train.num_threads:
            torch.set_num_threads(config.train.num_threads)
        talk = print_fn if context.is_main else (lambda _text: None)
        root = ensure_dataset(config.data, context=context, progress=config.train.progress)
        bop = open_bop(root, config.data.train_split, config.data)
        kind = registered_batch_kind(config)
        task = get_task(kind)
        dataset = task.dataset(bop, config.data, train=True, seed=config.train.seed)
        index_stats = getattr(dataset, "index_stats", None)
        talk(
            f"training data: {root} [{config.data.train_split}], {len(bop)} frames, "
            f"{len(bop.obj_ids)} objects, "
            + (index_stats.summary() if index_stats is not None else f"{len(dataset)} samples")
        )
        from .baseline import training_mean_rotations

        objects = object_metadata(bop, seed=config.train.seed)
        objects["mean_rotations"] = training_mean_rotations(bop)  # the trivial baseline's
        objects.update(task.metadata(dataset, bop))  # e.g. a frame model's voting targets
        metadata = {
            "objects": objects,
            "dataset": {"root": str(root), "split": config.data.train_split},
        }
        seed_everything(config.train.seed)
        model = build_model(config, num_objects=len(bop.obj_ids))
        if batch_kind(model) != kind:
            raise PluginError(
                f"model.type {config.model.get('type')!r}: its factory declares batch_kind "
                f"{kind!r} but the model it built has batch_kind {batch_kind(model)!r}; give "
                "both the same batch_kind"
            )
        out = Path(config.output_dir)
        if context.is_main:
            write_run_info(
                out,
                config,
                seed=config.train.seed,
                command=command,
                world_size=context.world_size,
                extra={
                    "dataset": metadata["dataset"],
                    "resume": None if resume is None else str(resume),
                },
            )
        collate = task.collate_fn()

        validate = None
        if config.train.val_samples > 0 and context.is_main:
            validate = build_validation(
                config, root, objects, trainer_log=out / "metrics.jsonl", kind=kind
            )
            if validate is None:
                talk(f"no {config.data.eval_split!r} split in {root}: no validation curves")
        trainer = Trainer(
            config,
            model,
            dataset,
            collate_fn=collate,
            context=context,
            output_dir=out,
            metadata=metadata,
            on_step_end=on_step_end,
            print_fn=talk,
            validate=validate,
        )
        summary = trainer.fit(resume=resume)
        evaluation = None
        if context.is_main:
            export_model(out / "model.pt", model, config=config, metadata=metadata)
            from .curves import plot_learning_curves

            curves = plot_learning_curves(out / "metrics.jsonl", out / "curves.png")
            if curves is not None:
                talk(f"learning curves: {curves}")
            talk(summary.to_text())
            talk(f"model: {out / 'model.pt'}; log: {out / 'metrics.jsonl'}")
            if config.train.eval_at_end:
                from .evaluate import run_evaluation

                evaluation = run_evaluation(
                    model=model,
                    objects=metadata["objects"],
                    config=config,
                    dataset_root=root,
                    output_dir=out / "eval",
                    device=trainer.device,
                    print_fn=talk,
                )
        barrier(context)
        return summary, evaluation
    finally:
        if lock is not None:
            lock.release()
        shutdown_distributed(context)


def _claim_run_folder(config: RunConfig, *, resume: Any, fresh_folder: bool) -> FolderLock:
    """Lock ``config.output_dir``; refuse a used folder for a fresh run (``fresh_folder``)
    and a resume under a changed configuration (against ``run.json``)."""
    import json

    out = Path(config.output_dir)
    lock = FolderLock(out, what="run folder").acquire()
    try:
        if resume is None and fresh_folder:
            used = sorted(p.name for p in out.iterdir() if p.name != LOCK_FILE)
            if used:
                shown = ", ".join(used[:5]) + (", ..." if len(used) > 5 else "")
                raise ConfigError(
                    f"run folder {out} already holds a run ({shown}): continue it with "
                    "--resume, or choose another output folder; a new run never mixes "
                    "into an old one"
                )
        run_info = out / "run.json"
        if resume is not None and run_info.is_file():
            try:
                saved = json.loads(run_info.read_text(encoding="utf-8")).get("config")
            except (OSError, ValueError, AttributeError):
                saved = None  # unreadable: the checkpoint's own copy is compared instead
            check_resume_config(saved, config_to_dict(config), run_info)
    except BaseException:
        lock.release()
        raise
    return lock
