"""The :class:`Trainer`: one model trained on one dataset as a run config says (the
progressive schedule, checkpoints and resume, DDP, skip-and-count;
:mod:`prgcn_modules.engine.train`).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from ..errors import CheckpointError, ConfigError, DatasetError
from .checkpoint import (
    CheckpointManager,
    check_resume_config,
    load_checkpoint,
    load_module_state,
)
from .config import RunConfig, config_to_dict
from .data import LoadedBatch, ResumableSampler, SafeDataset, make_loader
from .distributed import (
    DistContext,
    all_reduce_sum,
    all_true,
    barrier,
    resolve_device,
)
from .runlog import MetricsLog, Progress, TensorBoardSink, format_seconds
from .schedule import LR_SCHEDULES, learning_rate_factor, phase_of_epoch
from .seeding import capture_rng_state, restore_rng_state
from .signals import SignalWatch, TrainingInterrupted
from .step import StepModule, make_adam, move_batch, set_frozen_norm
from .summary import StepInfo, TrainSummary

_SHOWN = ("total", "pose", "prn", "chamfer", "discriminator")  # in the per-epoch line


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
        self.optimizer = make_adam(
            self.generator_params, lr=optim.lr, betas=optim.betas, weight_decay=optim.weight_decay
        )
        self.disc_optimizer = (
            make_adam(self.disc_params, lr=optim.discriminator_lr, betas=optim.betas)
            if self.disc_params
            else None
        )
        if optim.schedule not in LR_SCHEDULES:
            raise ConfigError(
                f"train.optim.schedule must be one of {list(LR_SCHEDULES)}; got {optim.schedule!r}"
            )
        self.step_module: nn.Module = StepModule(model, autocast=self._autocast)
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
            set_frozen_norm(self.model)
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
        with SignalWatch() as signals:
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

    def _signalled(self, signals: SignalWatch) -> bool:
        """Whether any rank received a stop signal (every rank agrees)."""
        return not all_true(signals.signum is None, self.context, self.device)

    def _train_epochs(
        self,
        signals: SignalWatch,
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
            set_frozen_norm(self.model)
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
