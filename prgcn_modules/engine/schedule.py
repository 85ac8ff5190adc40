"""The paper's progressive training schedule: which phase an epoch is in
(:func:`phase_of_epoch`) and the learning rate's factor (:func:`learning_rate_factor`).
"""

from __future__ import annotations

import math
from typing import Any

from ..errors import ConfigError
from .config import RunConfig

PHASES = ("prn", "alternate", "joint")
LR_SCHEDULES = ("step", "cosine")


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
