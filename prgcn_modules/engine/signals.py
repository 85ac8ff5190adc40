"""Stopping training cleanly: SIGTERM / SIGINT end it after the current step, with a checkpoint
(:class:`TrainingInterrupted`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..errors import PrgcnError

STOP_SIGNALS = ("SIGTERM", "SIGINT")


class TrainingInterrupted(PrgcnError, RuntimeError):
    """SIGTERM or SIGINT stopped training after the current step; a checkpoint holding that
    step was written first (``checkpoint``; None on ranks other than 0), so ``--resume``
    continues the run exactly. ``signum`` is the signal's number."""

    def __init__(self, message: str, *, signum: int, checkpoint: Path | None) -> None:
        super().__init__(message)
        self.signum = signum
        self.checkpoint = checkpoint


class SignalWatch:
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

    def __enter__(self) -> SignalWatch:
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
