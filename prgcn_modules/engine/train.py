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

import contextlib
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from ..errors import CheckpointError, ConfigError, DatasetError, PluginError, PrgcnError
from ..io import LOCK_FILE, FolderLock
from .checkpoint import (
    CheckpointManager,
    check_resume_config,
    load_checkpoint,
    load_module_state,
    save_checkpoint,
)
from .config import RunConfig, config_to_dict
from .data import LoadedBatch, ResumableSampler, SafeDataset, make_loader
from .distributed import (
    DistContext,
    all_reduce_sum,
    all_true,
    barrier,
    broadcast_object,
    resolve_device,
)
from .models import forward_batch
from .runlog import MetricsLog, Progress, TensorBoardSink, format_seconds, format_table
from .seeding import capture_rng_state, restore_rng_state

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

PHASES = ("prn", "alternate", "joint")
LR_SCHEDULES = ("step", "cosine")
_SHOWN = ("total", "pose", "prn", "chamfer", "discriminator")  # in the per-epoch line
STOP_SIGNALS = ("SIGTERM", "SIGINT")


class TrainingInterrupted(PrgcnError, RuntimeError):
    """SIGTERM or SIGINT stopped training after the current step; a checkpoint holding that
    step was written first (``checkpoint``; None on ranks other than 0), so ``--resume``
    continues the run exactly. ``signum`` is the signal's number."""

    def __init__(self, message: str, *, signum: int, checkpoint: Path | None) -> None:
        super().__init__(message)
        self.signum = signum
        self.checkpoint = checkpoint


class _SignalWatch:
    """While active (main thread only), SIGTERM and SIGINT only set :attr:`signum`; the
    training loop stops after the step in progress. A second signal acts at once (SIGINT:
    ``KeyboardInterrupt``; SIGTERM: the default action)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: Any) -> None:
        import signal

        if self.signum is None:
            self.signum = signum
            return
        signal.signal(signum, self._previous.get(signum, signal.SIG_DFL))
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        os.kill(os.getpid(), signum)

    def __enter__(self) -> _SignalWatch:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for name in STOP_SIGNALS:
                number = getattr(signal, name)
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()


class TrainableModel(Protocol):
    """What :class:`Trainer` needs from a model (:class:`prgcn_modules.nn.prgcn.PRGCN` has it).

    - ``model(rgb_crop, choose, points, obj_index, crop_sizes=batch["crop_size"])`` (the
      keyword None when the batch has no ``crop_size``; :func:`~.build.forward_batch`) → an
      output with ``.refined`` (a :class:`~prgcn_modules.nn.prn.PRNOutput`, or None without
      PRN);
    - ``model.loss(output, batch)`` → a NamedTuple with ``total`` (L = L_pose + mu L_prn) and
      ``pose`` (L_pose) and further scalar parts (logged);
    - ``model.prn``: the PRN submodule, or None — the PRN phase calls ``model.prn(points)``
      and ``model.prn_loss(prn_output, batch)`` → a NamedTuple with ``loss`` (L_prn, the same
      as inside ``model.loss``) and further scalar parts;
    - ``model.discriminator`` (None without PRN) and ``model.discriminator_loss(refined,
      batch)``, ``refined`` the (detached) PRNOutput of the generator step.

    With ``train.bf16`` the forward passes run under autocast and the three losses get their
    outputs as they come (bf16): they are the model's to compute in float32 (PRGCN's do).

    A *scene model* (``batch_kind = "scene"``, e.g. ``pvn3d``) is fed
    :func:`~prgcn_modules.data.scene.collate_scenes` batches instead: ``model.forward_batch(batch)``
    → its output, ``model.loss(output, batch)`` as above, ``model.estimate_poses(output,
    batch)`` → one pose per instance row (evaluation, inference), and ``prn`` /
    ``discriminator`` None (:func:`~.build.check_trainable_model`, docs/plugins.md).
    """


def phase_of_epoch(epoch: int, config: RunConfig, *, has_prn: bool) -> str:
    """``"prn"``, ``"alternate"`` or ``"joint"`` for a 0-based epoch (see ScheduleConfig)."""
    schedule = config.train.schedule
    if not has_prn:
        return "joint"
    if epoch < schedule.prn_epochs:
        return "prn"
    if epoch < schedule.prn_epochs + schedule.alternate_epochs:
        return "alternate"
    return "joint"


WARMUP_SHARE = 0.05
"""The share of a time budget after which the warm-up is over, however few steps it took."""


def learning_rate_factor(
    optim: Any,
    *,
    epoch: int,
    global_step: int,
    epochs: int,
    total_steps: int,
    elapsed: float = 0.0,
    budget: float | None = None,
) -> float:
    """The multiplier of ``optim.lr`` for the next step (:class:`~.config.OptimConfig`).

    - warm-up: ``min(1, max((global_step + 1) / warmup_steps, elapsed / (WARMUP_SHARE ·
      budget)))`` when ``warmup_steps > 0``: linear over ``warmup_steps`` steps, and over at the
      latest after :data:`WARMUP_SHARE` of a time budget (a slow model that takes few steps in
      its budget still gets its full rate, which the cosine then follows by the clock);
    - ``"step"`` (the paper): ``lr_decay`` from epoch ``max(1, round(lr_decay_at · epochs))``
      on, or from the moment ``elapsed ≥ lr_decay_at · budget`` when a time budget is set;
    - ``"cosine"``: ``(1 + cos(π p)) / 2`` with the run's progress
      ``p = max(global_step / total_steps, elapsed / budget)`` clipped to [0, 1].

    A budgeted run's rate follows the clock, so a budgeted run that is resumed is not bitwise
    equal to one never interrupted (a run without a budget is).
    """
    warmup = int(optim.warmup_steps)
    time_share = elapsed / budget if budget else 0.0
    factor = (
        min(1.0, max((global_step + 1) / warmup, time_share / WARMUP_SHARE)) if warmup > 0 else 1.0
    )
    if optim.schedule == "step":
        milestone = max(1, int(round(optim.lr_decay_at * epochs)))
        if epoch >= milestone or (budget and time_share >= optim.lr_decay_at):
            factor *= optim.lr_decay
        return factor
    if optim.schedule != "cosine":
        raise ConfigError(
            f"train.optim.schedule must be one of {list(LR_SCHEDULES)}; got {optim.schedule!r}"
        )
    progress = max(global_step / total_steps if total_steps else 0.0, time_share)
    progress = min(max(progress, 0.0), 1.0)
    return factor * 0.5 * (1.0 + math.cos(math.pi * progress))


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


@dataclass
class _State:
    epoch: int = 0
    position: int = 0  # this rank's samples consumed in the current epoch
    global_step: int = 0
    samples_seen: int = 0
    skipped: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)
    skip_examples: dict[str, str] = field(default_factory=dict)
    nonfinite_steps: int = 0
    train_seconds: float = 0.0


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


class _StepModule(nn.Module):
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


def _adam(params: list[nn.Parameter], **options: Any) -> torch.optim.Adam:
    """Adam, fused where torch has the kernel (CPU and CUDA floating-point parameters): one
    pass over every tensor instead of a Python loop over them — half the optimiser time of the
    demo model on a CPU (122 → 58 ms per step, 20 M parameters in 188 tensors, one thread)."""
    fused = bool(params) and all(
        p.device.type in ("cpu", "cuda") and p.dtype.is_floating_point for p in params
    )
    return torch.optim.Adam(params, fused=fused or None, **options)


def _detached(prn_output: Any) -> Any:
    return type(prn_output)(*(t.detach() for t in prn_output))


def _set_frozen_norm(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()


def move_batch(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """Every tensor of a collated batch on ``device`` (non-blocking copies)."""
    return {key: value.to(device, non_blocking=True) for key, value in batch.items()}


class Trainer:
    """Train ``model`` on ``train_dataset`` as ``config`` says (see the module docstring).

    Args:
        config: the resolved run configuration.
        model: a :class:`TrainableModel`, already built (and seeded) on the CPU.
        train_dataset: a map-style dataset of object samples (e.g.
            :class:`prgcn_modules.data.samples.ObjectSampleDataset` with ``augment=True``).
        collate_fn: batches samples into the dict of tensors the model eats.
        context: the distributed context (default: a single process).
        output_dir: where checkpoints and logs go (default ``config.output_dir``).
        metadata: extra entries saved in every checkpoint (e.g. the object list).
        on_step_end: callbacks called with a :class:`StepInfo` after every step.
        print_fn: prints one line per epoch (rank 0; default: silent, the bar only).
    """

    def __init__(
        self,
        config: RunConfig,
        model: nn.Module,
        train_dataset: Any,
        *,
        collate_fn: Callable[[list[Any]], dict[str, torch.Tensor]],
        context: DistContext | None = None,
        output_dir: str | Path | None = None,
        metadata: Mapping[str, Any] | None = None,
        on_step_end: Sequence[Callable[[StepInfo], None]] = (),
        print_fn: Callable[[str], None] | None = None,
        validate: Callable[[nn.Module], Mapping[str, float]] | None = None,
    ) -> None:
        self.config = config
        self.validate = validate
        self.train_config = config.train
        self.context = context or DistContext()
        self.device = resolve_device(config.train.device, self.context)
        self.output_dir = Path(output_dir or config.output_dir)
        self.metadata = dict(metadata or {})
        self.on_step_end = list(on_step_end)
        self.print_fn = print_fn
        self.model = model.to(self.device)
        self.collate_fn = collate_fn
        self.dataset = SafeDataset(train_dataset, seed=config.train.seed)
        if len(self.dataset) == 0:
            raise DatasetError("the training set holds no usable sample")
        self.prn = getattr(model, "prn", None)
        self.discriminator = getattr(model, "discriminator", None)
        self.has_prn = self.prn is not None
        disc_ids = {id(p) for p in self.discriminator.parameters()} if self.discriminator else set()
        prn_ids = {id(p) for p in self.prn.parameters()} if self.prn is not None else set()
        self.generator_params = [
            p for p in model.parameters() if p.requires_grad and id(p) not in disc_ids
        ]
        self.prn_params = [p for p in self.generator_params if id(p) in prn_ids]
        self.pose_params = [p for p in self.generator_params if id(p) not in prn_ids]
        self.disc_params = [p for p in model.parameters() if id(p) in disc_ids]
        optim = config.train.optim
        self.optimizer = _adam(
            self.generator_params, lr=optim.lr, betas=optim.betas, weight_decay=optim.weight_decay
        )
        self.disc_optimizer = (
            _adam(self.disc_params, lr=optim.discriminator_lr, betas=optim.betas)
            if self.disc_params
            else None
        )
        if optim.schedule not in LR_SCHEDULES:
            raise ConfigError(
                f"train.optim.schedule must be one of {list(LR_SCHEDULES)}; got {optim.schedule!r}"
            )
        self.step_module: nn.Module = _StepModule(model, autocast=self._autocast)
        if self.context.is_distributed:
            self.step_module = DistributedDataParallel(
                self.step_module,
                device_ids=[self.device] if self.device.type == "cuda" else None,
                find_unused_parameters=True,
            )
        self.checkpoints = CheckpointManager(
            self.output_dir / "checkpoints", keep_last=config.train.keep_last
        )
        sinks = []
        if config.train.tensorboard and self.context.is_main:
            sinks.append(TensorBoardSink(self.output_dir / "tensorboard"))
        self.log = MetricsLog(
            self.output_dir / "metrics.jsonl", enabled=self.context.is_main, sinks=sinks
        )
        self.state = _State()
        self._total_steps: int | None = None
        self.resumed_from: Path | None = None
        self.last_checkpoint: Path | None = None
        self._check_batch_sizes()

    # ------------------------------------------------------------------ configuration

    def _per_rank(self, batch_size: int, name: str) -> int:
        world = self.context.world_size
        if batch_size % world:
            raise ConfigError(
                f"{name} ({batch_size}) must be a multiple of the number of processes ({world}): "
                "it is the global batch, split evenly over the ranks"
            )
        return batch_size // world

    def _check_batch_sizes(self) -> None:
        per_rank_samples = math.ceil(len(self.dataset) / self.context.world_size)
        for epoch in range(self.train_config.epochs):
            batch = self.batch_size_for(epoch)
            if batch > per_rank_samples:
                name = "prn_batch_size" if self.phase(epoch) == "prn" else "batch_size"
                raise ConfigError(
                    f"train.{name} ({batch * self.context.world_size} in all) is larger than the "
                    f"training set ({len(self.dataset)} samples): no full batch; lower it"
                )

    def phase(self, epoch: int) -> str:
        return phase_of_epoch(epoch, self.config, has_prn=self.has_prn)

    def batch_size_for(self, epoch: int) -> int:
        """This rank's batch size in ``epoch``."""
        if self.phase(epoch) == "prn":
            return self._per_rank(self.train_config.prn_batch_size, "train.prn_batch_size")
        return self._per_rank(self.train_config.batch_size, "train.batch_size")

    def steps_in_epoch(self, epoch: int) -> int:
        sampler = ResumableSampler(
            len(self.dataset),
            seed=self.train_config.seed,
            num_replicas=self.context.world_size,
            rank=self.context.rank,
        )
        steps = sampler.num_samples // self.batch_size_for(epoch)
        if self.train_config.max_steps_per_epoch is not None:
            steps = min(steps, self.train_config.max_steps_per_epoch)
        return steps

    def kind_of_step(self, phase: str, step_in_epoch: int) -> str:
        if phase == "prn":
            return "prn"
        if phase == "alternate":
            turn = step_in_epoch // max(1, self.train_config.schedule.alternate_every)
            return "prn" if turn % 2 == 0 else "pose"
        return "joint"

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Everything a resume needs (rank-local RNG states of every rank on rank 0)."""
        rng = capture_rng_state()
        if self.context.is_distributed:
            gathered: list[Any] = [None] * self.context.world_size
            dist.all_gather_object(gathered, rng)
            rng_per_rank = gathered
        else:
            rng_per_rank = [rng]
        state = self.state
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "discriminator_optimizer": (
                self.disc_optimizer.state_dict() if self.disc_optimizer else None
            ),
            "rng_per_rank": rng_per_rank,
            "world_size": self.context.world_size,
            "epoch": state.epoch,
            "position": state.position,
            "global_step": state.global_step,
            "samples_seen": state.samples_seen,
            "skipped": state.skipped,
            "skip_reasons": dict(state.skip_reasons),
            "skip_examples": dict(state.skip_examples),
            "nonfinite_steps": state.nonfinite_steps,
            "train_seconds": state.train_seconds,
            "config": config_to_dict(self.config),
            **self.metadata,
        }

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint now (rank 0); every rank takes part (RNG states are gathered)."""
        state = self.state_dict()
        path = None
        if self.context.is_main:
            path = self.checkpoints.save(state, step=self.state.global_step)
            self.last_checkpoint = path
        barrier(self.context)
        return path

    def load_checkpoint(self, path: str | Path) -> None:
        """Restore everything :meth:`state_dict` saved (on every rank)."""
        path = Path(path)
        state = load_checkpoint(
            path,
            required=("model", "optimizer", "rng_per_rank", "epoch", "position"),
        )
        check_resume_config(state.get("config"), config_to_dict(self.config), path)
        load_module_state(self.model, state["model"], name="model", source=path)
        try:
            self.optimizer.load_state_dict(state["optimizer"])
            if self.disc_optimizer is not None:
                self.disc_optimizer.load_state_dict(state["discriminator_optimizer"])
        except (KeyError, ValueError, TypeError, RuntimeError) as error:
            raise CheckpointError(
                f"checkpoint {path}: its optimiser state does not fit this model: {error}"
            ) from error
        if int(state.get("world_size", 1)) != self.context.world_size:
            raise CheckpointError(
                f"checkpoint {path} was written by a run of {state.get('world_size')} "
                f"process(es); resume it with the same number (this run has "
                f"{self.context.world_size}), since the data split depends on it"
            )
        rng = state["rng_per_rank"]
        restore_rng_state(rng[self.context.rank])
        self.state = _State(
            epoch=int(state["epoch"]),
            position=int(state["position"]),
            global_step=int(state["global_step"]),
            samples_seen=int(state.get("samples_seen", 0)),
            skipped=int(state.get("skipped", 0)),
            skip_reasons=dict(state.get("skip_reasons", {})),
            skip_examples=dict(state.get("skip_examples", {})),
            nonfinite_steps=int(state.get("nonfinite_steps", 0)),
            train_seconds=float(state.get("train_seconds", 0.0)),
        )
        self.resumed_from = path

    # ------------------------------------------------------------------ one step

    def total_steps(self) -> int:
        """Steps of the whole run as configured (every epoch to its end)."""
        if self._total_steps is None:
            self._total_steps = sum(self.steps_in_epoch(e) for e in range(self.train_config.epochs))
        return self._total_steps

    def _update_learning_rate(self, epoch: int, elapsed: float) -> None:
        """Set both optimisers' rates for the next step: the configured rate times
        :func:`learning_rate_factor` times the model's own ``lr_factor``.

        ``lr_factor`` is a duck-typed hook: any model may define it (a float attribute or
        property, read before every step; 1.0 when absent), e.g. a schedule the model keeps
        in its own state (:class:`~prgcn_modules.adapters.densefusion.DenseFusionPoseModel`
        decays it once its training distance is below ``decay_margin``). It is read from the
        unwrapped model (``self.model``, not the DDP-wrapped step module).
        """
        optim = self.train_config.optim
        factor = learning_rate_factor(
            optim,
            epoch=epoch,
            global_step=self.state.global_step,
            epochs=self.train_config.epochs,
            total_steps=self.total_steps(),
            elapsed=elapsed,
            budget=self.train_config.time_budget_s,
        ) * float(getattr(self.model, "lr_factor", 1.0))
        for group in self.optimizer.param_groups:
            group["lr"] = optim.lr * factor
        if self.disc_optimizer is not None:
            for group in self.disc_optimizer.param_groups:
                group["lr"] = optim.discriminator_lr * factor

    def _autocast(self):
        if not self.train_config.bf16:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)

    def _apply(self, loss: torch.Tensor, params: list[nn.Parameter], optimizer, keep: set[int]):
        """Backward, drop the gradients of the parameters not trained, step; False if skipped."""
        loss.backward()
        finite = bool(torch.isfinite(loss.detach()).item())
        finite = all_true(finite, self.context, self.device)
        if not finite:
            optimizer.zero_grad(set_to_none=True)
            return False
        for param in params:
            if id(param) not in keep:
                param.grad = None
        clip = self.train_config.optim.grad_clip_norm
        if clip is not None:
            torch.nn.utils.clip_grad_norm_([p for p in params if p.grad is not None], clip)
        optimizer.step()
        return True

    def train_step(self, batch: dict[str, torch.Tensor], kind: str) -> dict[str, float] | None:
        """One generator step of ``kind`` (+ discriminator steps); the loss parts, or None."""
        self.optimizer.zero_grad(set_to_none=True)
        loss, parts, refined = self.step_module(kind, batch)
        trained = {
            "prn": self.prn_params,
            "pose": self.pose_params,
            "joint": self.generator_params,
        }[kind]
        ok = self._apply(
            loss.float(), self.generator_params, self.optimizer, {id(p) for p in trained}
        )
        if self.disc_optimizer is not None:
            for param in self.disc_params:  # the generator loss reached them too
                param.grad = None
        if not ok:
            return None
        result = {key: float(value) for key, value in parts.items()}
        if (
            kind in ("prn", "joint")
            and self.disc_optimizer is not None
            and refined is not None
            and self.train_config.schedule.discriminator_steps > 0
        ):
            for _ in range(self.train_config.schedule.discriminator_steps):
                self.disc_optimizer.zero_grad(set_to_none=True)
                d_loss, d_parts, _ = self.step_module("discriminator", batch, refined)
                if self._apply(
                    d_loss.float(),
                    self.disc_params,
                    self.disc_optimizer,
                    {id(p) for p in self.disc_params},
                ):
                    result.update({k: float(v) for k, v in d_parts.items()})
        return result

    # ------------------------------------------------------------------ the loop

    def _record_skips(self, loaded: LoadedBatch) -> None:
        for bad in loaded.skipped:
            kind = bad.reason.split(":", 1)[0]
            self.state.skip_reasons[kind] = self.state.skip_reasons.get(kind, 0) + 1
            self.state.skip_examples.setdefault(kind, bad.reason)
        self.state.skipped += len(loaded.skipped)

    def _check_bad_fraction(self) -> None:
        state = self.state
        total = state.samples_seen + state.skipped
        if total >= 20 and state.skipped > self.config.data.max_bad_fraction * total:
            raise DatasetError(
                f"{state.skipped} of {total} training samples were unusable "
                f"({state.skip_reasons}, e.g. {next(iter(state.skip_examples.values()), '')!r}); "
                "more than data.max_bad_fraction = "
                f"{self.config.data.max_bad_fraction}: check the dataset"
            )

    def fit(self, *, resume: str | Path | None = None) -> TrainSummary:
        """Train until ``train.epochs`` (or the time budget); return the summary.

        Args:
            resume: a checkpoint path, a run's checkpoint folder, or ``"auto"`` (the newest
                sound checkpoint in ``OUT/checkpoints``; a fresh start when there is none).

        Raises:
            CheckpointError: the resume checkpoint is corrupt or does not fit (nothing is
                deleted; the message names the newest good checkpoint).
        """
        if resume is not None:
            path = self.checkpoints.resolve_resume(resume)
            if path is not None:
                self.load_checkpoint(path)
        config = self.train_config
        start_clock = time.perf_counter()
        state = self.state
        last_losses: dict[str, float] = {}
        timings = {"data": 0.0, "step": 0.0}
        self.model.train()
        if config.frozen_norm:
            _set_frozen_norm(self.model)
        if resume is not None and self.context.is_main:
            self.log.write(
                {
                    "event": "resume",
                    "from": str(self.resumed_from),
                    "epoch": state.epoch,
                    "position": state.position,
                    "global_step": state.global_step,
                }
            )
        with _SignalWatch() as signals:
            stopped = self._train_epochs(signals, start_clock, last_losses, timings)
        seconds = state.train_seconds + time.perf_counter() - start_clock
        state.train_seconds = seconds
        total_skipped = int(all_reduce_sum(torch.tensor([state.skipped]), self.context).item())
        summary = TrainSummary(
            output_dir=self.output_dir,
            epochs_completed=state.epoch,
            global_step=state.global_step,
            samples_seen=state.samples_seen,
            seconds=seconds,
            samples_per_second=state.samples_seen / max(seconds, 1e-9),
            last_losses=last_losses,
            skipped_samples=total_skipped,
            skip_reasons=dict(state.skip_reasons),
            skip_examples=dict(state.skip_examples),
            nonfinite_steps=state.nonfinite_steps,
            stopped_early=stopped,
            checkpoint=self.last_checkpoint,
            resumed_from=self.resumed_from,
            timings=timings,
        )
        self.log.write(
            {
                "event": "summary",
                **{
                    "epochs_completed": summary.epochs_completed,
                    "global_step": summary.global_step,
                    "seconds": summary.seconds,
                    "samples_per_second": summary.samples_per_second,
                    "skipped_samples": summary.skipped_samples,
                    "skip_reasons": summary.skip_reasons,
                    "nonfinite_steps": summary.nonfinite_steps,
                    "stopped_early": summary.stopped_early,
                    "last_losses": summary.last_losses,
                },
            }
        )
        self.log.close()  # the TensorBoard events, when train.tensorboard is on
        if stopped == "signal":
            import signal

            signum = signals.signum or int(signal.SIGTERM)  # a rank told by another
            name = signal.Signals(signum).name
            where = (
                f"checkpoint {self.last_checkpoint} written"
                if self.last_checkpoint is not None
                else "checkpoint written by rank 0"
            )
            raise TrainingInterrupted(
                f"training stopped by {name} after step {state.global_step} (epoch "
                f"{state.epoch + 1}/{config.epochs}): {where}; continue it with "
                f"`prgcn train --resume` (output {self.output_dir})",
                signum=signum,
                checkpoint=self.last_checkpoint,
            )
        return summary

    def _signalled(self, signals: _SignalWatch) -> bool:
        """Whether any rank received a stop signal (every rank agrees)."""
        return not all_true(signals.signum is None, self.context, self.device)

    def _train_epochs(
        self,
        signals: _SignalWatch,
        start_clock: float,
        last_losses: dict[str, float],
        timings: dict[str, float],
    ) -> str | None:
        """The epochs of :meth:`fit`; returns why it stopped early (None: it did not)."""
        config = self.train_config
        budget = config.time_budget_s
        state = self.state
        stopped: str | None = None
        while state.epoch < config.epochs and stopped is None:
            epoch = state.epoch
            phase = self.phase(epoch)
            batch_size = self.batch_size_for(epoch)
            steps_total = self.steps_in_epoch(epoch)
            step_in_epoch = state.position // batch_size
            sampler = ResumableSampler(
                len(self.dataset),
                seed=config.seed,
                num_replicas=self.context.world_size,
                rank=self.context.rank,
                shuffle=True,
            )
            sampler.set_epoch(epoch)
            sampler.set_position(min(state.position, sampler.num_samples))
            loader = make_loader(
                self.dataset,
                sampler,
                batch_size=batch_size,
                collate_fn=self.collate_fn,
                num_workers=self.config.data.num_workers,
                pin_memory=self.device.type == "cuda",
            )
            progress = Progress(
                steps_total,
                description=f"epoch {epoch + 1}/{config.epochs} [{phase}]",
                enabled=config.progress and self.context.is_main,
                initial=step_in_epoch,
            )
            sums: dict[str, float] = {}
            counted = 0
            epoch_start = time.perf_counter()
            iterator = iter(loader)
            try:
                while step_in_epoch < steps_total:
                    fetch_start = time.perf_counter()
                    loaded = next(iterator, None)
                    if loaded is None:
                        break
                    timings["data"] += time.perf_counter() - fetch_start
                    self._record_skips(loaded)
                    kind = self.kind_of_step(phase, step_in_epoch)
                    self._update_learning_rate(
                        epoch, state.train_seconds + time.perf_counter() - start_clock
                    )
                    have_batch = all_true(loaded.batch is not None, self.context, self.device)
                    step_start = time.perf_counter()
                    losses = None
                    samples = 0
                    if have_batch:
                        batch = move_batch(loaded.batch, self.device)
                        samples = int(batch["points"].shape[0])
                        losses = self.train_step(batch, kind)
                        if losses is None:
                            state.nonfinite_steps += 1
                    timings["step"] += time.perf_counter() - step_start
                    step_in_epoch += 1
                    state.position = step_in_epoch * batch_size
                    state.global_step += 1
                    state.samples_seen += samples
                    if losses:
                        last_losses.clear()
                        last_losses.update(losses)
                        counted += 1
                        for key, value in losses.items():
                            sums[key] = sums.get(key, 0.0) + value
                    progress.update(
                        samples=samples * self.context.world_size,
                        loss=(losses or {}).get("total", (losses or {}).get("prn")),
                    )
                    elapsed = state.train_seconds + time.perf_counter() - start_clock
                    if config.log_every_steps and state.global_step % config.log_every_steps == 0:
                        self.log.write(
                            {
                                "event": "step",
                                "epoch": epoch,
                                "step": state.global_step,
                                "phase": phase,
                                "kind": kind,
                                "lr": self.optimizer.param_groups[0]["lr"],
                                "losses": losses or {},
                                "samples_seen": state.samples_seen * self.context.world_size,
                                "samples_per_s": state.samples_seen
                                * self.context.world_size
                                / max(elapsed, 1e-9),
                                "skipped": state.skipped,
                            }
                        )
                    info = StepInfo(
                        epoch, step_in_epoch, state.global_step, phase, kind, losses or {}, samples
                    )
                    for callback in self.on_step_end:
                        callback(info)
                    if self._signalled(signals):
                        stopped = "signal"
                        break
                    over_budget = budget is not None and elapsed >= budget
                    over_budget = not all_true(not over_budget, self.context, self.device)
                    epoch_done = step_in_epoch >= steps_total
                    if over_budget and not epoch_done:
                        stopped = "time_budget"
                        break
                    every = config.checkpoint_every_steps
                    if every and state.global_step % every == 0 and not epoch_done:
                        self._save_with_time(start_clock)
            finally:
                progress.close()
                del iterator
            self._check_bad_fraction()
            if stopped is not None:
                self._save_with_time(start_clock)
                if stopped != "signal":
                    self._run_validation(epoch)
                break
            state.epoch = epoch + 1
            state.position = 0
            means = {key: value / max(counted, 1) for key, value in sums.items()}
            self._save_with_time(start_clock)
            self.log.write(
                {
                    "event": "epoch",
                    "epoch": epoch,
                    "phase": phase,
                    "step": state.global_step,
                    "losses": means,
                    "seconds": time.perf_counter() - epoch_start,
                    "skipped": state.skipped,
                    "nonfinite_steps": state.nonfinite_steps,
                }
            )
            if self._signalled(signals):  # the epoch's checkpoint is written
                return "signal"
            val = self._run_validation(epoch)
            if self.print_fn is not None and self.context.is_main:
                shown = ", ".join(f"{k} {v:.4g}" for k, v in means.items() if k in _SHOWN)
                if val:
                    shown += "; val " + ", ".join(f"{k} {v * 100:.1f} %" for k, v in val.items())
                seconds = time.perf_counter() - epoch_start
                self.print_fn(
                    f"epoch {epoch + 1}/{config.epochs} [{phase}]: {step_in_epoch} steps in "
                    f"{format_seconds(seconds)}, {shown}"
                )
            if budget is not None and state.epoch < config.epochs:
                elapsed = state.train_seconds + time.perf_counter() - start_clock
                if not all_true(elapsed < budget, self.context, self.device):
                    stopped = "time_budget"
        return stopped

    def _run_validation(self, epoch: int) -> dict[str, float]:
        if self.validate is None or not self.context.is_main:
            return {}
        started = time.perf_counter()
        metrics = {key: float(value) for key, value in self.validate(self.model).items()}
        self.model.train()
        if self.train_config.frozen_norm:
            _set_frozen_norm(self.model)
        self.log.write(
            {
                "event": "val",
                "epoch": epoch,
                "step": self.state.global_step,
                "samples_seen": self.state.samples_seen * self.context.world_size,
                "metrics": metrics,
                "seconds": time.perf_counter() - started,
            }
        )
        return metrics

    def _save_with_time(self, start_clock: float) -> None:
        saved = self.state.train_seconds
        self.state.train_seconds = saved + time.perf_counter() - start_clock
        try:
            self.save_checkpoint()
        finally:
            self.state.train_seconds = saved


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


def _validation(
    config: RunConfig,
    root: Path,
    objects: Mapping[str, Any],
    *,
    trainer_log: Path,
    kind: str = "object",
):
    """``validate(model)`` over the first ``train.val_samples`` samples of the eval split
    (loaded once; for a scene model, frames), or None without that split. Logs the trivial
    baseline's level on the same samples once (``{"event": "baseline"}``) for the curves (a
    scene model: at its first validation, from the same pass)."""
    from dataclasses import replace

    from .baseline import baseline_predictor
    from .datasets import open_bop, open_sample_dataset, sample_collate
    from .evaluate import (
        evaluate_model,
        evaluate_predictions,
        evaluate_scene_model,
        remap_obj_index,
    )

    if not (root / config.data.eval_split).is_dir():
        return None
    bop = open_bop(root, config.data.eval_split, config.data)
    dataset = open_sample_dataset(bop, config.data, train=False, seed=config.train.seed, kind=kind)
    collate = sample_collate(kind)
    samples = []
    for index in range(len(dataset)):
        if len(samples) >= config.train.val_samples:
            break
        try:
            samples.append(dataset[index])
        except (ValueError, OSError):  # skip-and-count happens in the real evaluation
            continue
    if not samples:
        return None
    size = config.eval.batch_size
    collated = (collate(samples[i : i + size]) for i in range(0, len(samples), size))
    eval_config = replace(config.eval, max_samples=None)

    def metrics(report) -> dict[str, float]:
        return {
            "ADD(-S) < 0.1d": report.mean.add_or_adds_accuracy,
            "ADD(-S) AUC": report.mean.add_or_adds_auc,
        }

    if kind == "scene":
        scene_batches = list(collated)
        pending = [baseline_predictor(objects["mean_rotations"])]

        def validate_scenes(model: nn.Module) -> dict[str, float]:
            device = next(model.parameters()).device
            result = evaluate_scene_model(
                model,
                scene_batches,
                objects=objects,
                device=device,
                bf16=config.train.bf16,
                config=eval_config,
                baseline=pending.pop() if pending else None,
            )
            if result.baseline is not None:
                MetricsLog(trainer_log).write(
                    {
                        "event": "baseline",
                        "samples": len(result.records),
                        "metrics": metrics(result.baseline),
                    }
                )
            return metrics(result.report)

        return validate_scenes
    batches = list(remap_obj_index(collated, objects["obj_ids"]))

    baseline = evaluate_predictions(
        baseline_predictor(objects["mean_rotations"]), batches, config=eval_config
    )
    MetricsLog(trainer_log).write(
        {"event": "baseline", "samples": len(samples), "metrics": metrics(baseline.report)}
    )

    def validate(model: nn.Module) -> dict[str, float]:
        device = next(model.parameters()).device
        result = evaluate_model(
            model, batches, device=device, bf16=config.train.bf16, config=eval_config
        )
        return metrics(result.report)

    return validate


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
    from .datasets import (
        batch_kind,
        ensure_dataset,
        object_metadata,
        open_bop,
        open_sample_dataset,
        sample_collate,
    )
    from .distributed import init_distributed, shutdown_distributed
    from .models import build_model, registered_batch_kind
    from .runlog import write_run_info
    from .seeding import seed_everything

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
        dataset = open_sample_dataset(
            bop, config.data, train=True, seed=config.train.seed, kind=kind
        )
        index_stats = getattr(dataset, "index_stats", None)
        talk(
            f"training data: {root} [{config.data.train_split}], {len(bop)} frames, "
            f"{len(bop.obj_ids)} objects, "
            + (index_stats.summary() if index_stats is not None else f"{len(dataset)} samples")
        )
        from .baseline import training_mean_rotations

        objects = object_metadata(bop, seed=config.train.seed)
        objects["mean_rotations"] = training_mean_rotations(bop)  # the trivial baseline's
        if kind == "scene":  # the voting targets, for infer without the dataset
            from ..adapters.pvn3d import keypoint_table

            table = keypoint_table(dataset.keypoints, bop.obj_ids)
            objects["keypoints"], objects["centres"] = table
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
        collate = sample_collate(kind)

        validate = None
        if config.train.val_samples > 0 and context.is_main:
            validate = _validation(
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
