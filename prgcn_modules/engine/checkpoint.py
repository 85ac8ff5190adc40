"""Checkpoints: atomic saves, validated loads, the last N kept.

A checkpoint is an ordinary ``torch.save`` file (a zip archive) holding one mapping::

    {"format": "prgcn_modules.checkpoint", "format_version": 1,
     "library_version": "0.1.0", "model": state_dict, ...}    # plus what the trainer adds

so ``torch.load(path)`` opens it anywhere. Saving goes through
:func:`prgcn_modules.io.atomic_open` (temporary file in the same folder, flush, ``fsync``,
``os.replace``): a crash in the middle of a save leaves the previous file untouched, and a
reader never sees half a checkpoint.

Loading validates before anything is restored: the zip members' CRC-32 checksums (a flipped
bit or a truncated file is caught here — ``torch.load`` alone does not check them), the
``format`` tag, the format version and the required keys; each problem raises
:class:`CheckpointError` naming the file, what is wrong and — from
:class:`CheckpointManager` — the newest good checkpoint beside it.
"""

from __future__ import annotations

import os
import re
import warnings
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

from ..errors import CheckpointError, ConfigError
from ..io import atomic_open
from ..nn.state import load_module_state

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_FORMAT_VERSION",
    "save_checkpoint",
    "load_checkpoint",
    "verify_checkpoint",
    "load_module_state",
    "CheckpointManager",
    "RESUME_MAY_CHANGE",
    "resume_config_changes",
    "check_resume_config",
    "resolve_model_file",
]

CHECKPOINT_FORMAT = "prgcn_modules.checkpoint"
CHECKPOINT_FORMAT_VERSION = 1


def _library_version() -> str:
    from .. import __version__

    return __version__


def save_checkpoint(path: str | os.PathLike[str], state: Mapping[str, Any]) -> Path:
    """Write ``state`` (tensors, containers of tensors and plain values) to ``path`` atomically.

    The ``format``, ``format_version`` and ``library_version`` keys are added. The folder is
    created if needed.

    Returns:
        the path written.

    Raises:
        CheckpointError: the write failed (a full disk, an I/O error, a folder that cannot
            be written): the message names the file and the cause; the temporary file is
            removed and a file already at ``path`` keeps its old content.
    """
    path = Path(path)
    payload = dict(state)
    payload["format"] = CHECKPOINT_FORMAT
    payload["format_version"] = CHECKPOINT_FORMAT_VERSION
    payload.setdefault("library_version", _library_version())
    writer = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "wb") as handle:
            writer = _RecordingWriter(handle)
            torch.save(payload, writer)
    except (OSError, RuntimeError) as error:
        # torch's zip writer may report a failed write as a RuntimeError ("unexpected
        # pos"): the OSError the file raised first names the reason ("No space left ...")
        cause = error if isinstance(error, OSError) else getattr(writer, "error", None)
        reason = (
            f"{cause.strerror or cause}" if isinstance(cause, OSError) else f"{error}".strip()
        )
        kept = "; the file already there is unchanged" if path.is_file() else ""
        raise CheckpointError(
            f"could not write checkpoint {path}: {reason}{kept} (nothing half-written is left)"
        ) from error
    return path


class _RecordingWriter:
    """A binary file's ``write``/``flush`` for ``torch.save``, keeping the first OSError."""

    def __init__(self, handle: Any) -> None:
        self.handle = handle
        self.error: OSError | None = None

    def write(self, data: Any) -> int:
        try:
            return self.handle.write(data)
        except OSError as error:
            if self.error is None:
                self.error = error
            raise

    def flush(self) -> None:
        self.handle.flush()


def verify_checkpoint(path: str | os.PathLike[str]) -> str | None:
    """Check a checkpoint file's integrity without loading it: ``None`` if sound, else why not.

    Checks that the file exists, is a zip archive, and that every member's CRC-32 matches.
    """
    path = Path(path)
    if not path.is_file():
        return "the file does not exist"
    if path.stat().st_size == 0:
        return "the file is empty"
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except zipfile.BadZipFile:
        return "it is not a complete torch.save archive (truncated or overwritten?)"
    except (OSError, EOFError, ValueError, RuntimeError) as error:
        return f"it cannot be read: {error}"
    if bad is not None:
        return f"the member {bad!r} fails its CRC-32 check (the file is corrupt)"
    return None


def load_checkpoint(
    path: str | os.PathLike[str],
    *,
    map_location: str | torch.device | None = "cpu",
    required: Iterable[str] = ("model",),
) -> dict[str, Any]:
    """Load and validate a checkpoint written by :func:`save_checkpoint`.

    Args:
        path: the checkpoint file.
        map_location: where tensors go (default CPU; the trainer moves them).
        required: keys the checkpoint must hold.

    Raises:
        CheckpointError: the file is missing, truncated, corrupt (CRC mismatch), not a
            prgcn_modules checkpoint, from a newer format, or lacks a required key.
    """
    path = Path(path)
    problem = verify_checkpoint(path)
    if problem is not None:
        raise CheckpointError(f"cannot use checkpoint {path}: {problem}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch raises RuntimeError, pickle errors, ...
        raise CheckpointError(f"cannot use checkpoint {path}: torch.load failed: {error}") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"cannot use checkpoint {path}: it is not a prgcn_modules checkpoint "
            f"(no format tag {CHECKPOINT_FORMAT!r}); a bare state_dict loads with "
            "model.load_state_dict(torch.load(path))"
        )
    version = state.get("format_version")
    if not isinstance(version, int) or version > CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(
            f"cannot use checkpoint {path}: format version {version!r} is newer than this "
            f"library reads ({CHECKPOINT_FORMAT_VERSION}); upgrade prgcn_modules"
        )
    missing = [key for key in required if key not in state]
    if missing:
        raise CheckpointError(
            f"cannot use checkpoint {path}: it lacks {', '.join(map(repr, missing))} "
            f"(it holds {', '.join(sorted(map(str, state)))})"
        )
    return state


_NAME = re.compile(r"^(?P<prefix>.+)-(?P<step>\d{9})\.pt$")


class CheckpointManager:
    """The checkpoints of one run: ``DIR/checkpoint-<global step, 9 digits>.pt``.

    :meth:`save` writes atomically, reads the new file back for a CRC check, then deletes the
    oldest checkpoints beyond ``keep_last`` (never the one just written) and any temporary
    files a killed save left behind.

    Args:
        directory: the checkpoint folder (created on the first save).
        keep_last: how many checkpoints to keep (>= 1).
        prefix: file-name prefix.
    """

    def __init__(
        self, directory: str | os.PathLike[str], *, keep_last: int = 3, prefix: str = "checkpoint"
    ) -> None:
        if isinstance(keep_last, bool) or not isinstance(keep_last, int) or keep_last < 1:
            raise CheckpointError(f"keep_last must be an integer >= 1; got {keep_last!r}")
        self.directory = Path(directory)
        self.keep_last = keep_last
        self.prefix = prefix

    def __repr__(self) -> str:
        return f"CheckpointManager({str(self.directory)!r}, keep_last={self.keep_last})"

    def path_for(self, step: int) -> Path:
        return self.directory / f"{self.prefix}-{int(step):09d}.pt"

    def checkpoints(self) -> list[Path]:
        """Every checkpoint file of this run, oldest (smallest step) first."""
        if not self.directory.is_dir():
            return []
        found = []
        for path in self.directory.iterdir():
            match = _NAME.match(path.name)
            if match and match["prefix"] == self.prefix and path.is_file():
                found.append((int(match["step"]), path))
        return [path for _, path in sorted(found)]

    def latest(self) -> Path | None:
        """The newest checkpoint file (not checked)."""
        found = self.checkpoints()
        return found[-1] if found else None

    def latest_valid(self, *, exclude: Iterable[Path] = ()) -> Path | None:
        """The newest checkpoint whose archive passes :func:`verify_checkpoint`."""
        excluded = {Path(p).resolve() for p in exclude}
        for path in reversed(self.checkpoints()):
            if path.resolve() in excluded:
                continue
            if verify_checkpoint(path) is None:
                return path
        return None

    def save(self, state: Mapping[str, Any], *, step: int) -> Path:
        """Write the checkpoint of global step ``step``; prune; return its path.

        Raises:
            CheckpointError: the file read back is not sound (disk trouble); the older
                checkpoints are then all kept.
        """
        self.directory.mkdir(parents=True, exist_ok=True)
        self._remove_stale_temporaries()
        path = save_checkpoint(self.path_for(step), state)
        problem = verify_checkpoint(path)
        if problem is not None:
            raise CheckpointError(f"checkpoint {path} was written but reads back bad: {problem}")
        self.prune(keep=path)
        return path

    def prune(self, *, keep: Path | None = None) -> list[Path]:
        """Delete the oldest checkpoints beyond ``keep_last``; return the deleted paths."""
        found = self.checkpoints()
        removed = []
        for path in found[: max(0, len(found) - self.keep_last)]:
            if keep is not None and path == keep:
                continue
            path.unlink(missing_ok=True)
            removed.append(path)
        return removed

    def _remove_stale_temporaries(self) -> None:
        # atomic_open's temporaries are ".<name>.<hex>.tmp"; a SIGKILL mid-save leaves one.
        for path in self.directory.glob(f".{self.prefix}-*.tmp"):
            try:
                path.unlink()
            except OSError:
                pass

    def resolve_resume(self, resume: str | os.PathLike[str]) -> Path | None:
        """Turn a ``--resume`` value into a checkpoint path.

        ``"auto"`` / ``"latest"``: the newest sound checkpoint of this run, or None when the
        run has none (a fresh start); newer corrupt files are reported with a warning and left
        in place. A path: that file, which must be sound — otherwise :class:`CheckpointError`
        names the problem and the newest good checkpoint beside it; nothing is deleted.
        """
        if str(resume) in ("auto", "latest"):
            newest = self.latest()
            good = self.latest_valid()
            if newest is not None and good != newest:
                skipped = [p.name for p in self.checkpoints() if good is None or p > good]
                warnings.warn(
                    f"skipping corrupt checkpoint(s) {', '.join(skipped)} in {self.directory}; "
                    + (
                        f"resuming from {good.name}" if good else "no sound one left: starting over"
                    ),
                    stacklevel=2,
                )
            return good
        path = Path(resume)
        if path.is_dir():
            return CheckpointManager(path, keep_last=self.keep_last).resolve_resume("auto")
        problem = verify_checkpoint(path)
        if problem is not None:
            folder = CheckpointManager(path.parent, keep_last=self.keep_last, prefix=self.prefix)
            good = folder.latest_valid(exclude=[path])
            hint = (
                f"; the newest good checkpoint beside it is {good} (--resume {good})"
                if good
                else ""
            )
            raise CheckpointError(f"refusing to resume from {path}: {problem}{hint}")
        return path


RESUME_MAY_CHANGE = (
    "output_dir",
    "train.epochs",
    "train.time_budget_s",
    "train.progress",
    "train.log_every_steps",
    "train.tensorboard",
    "train.checkpoint_every_steps",
    "train.keep_last",
    "train.eval_at_end",
    "train.device",
    "train.num_threads",
    "data.num_workers",
    "eval.",
)
"""Config keys a resumed run may change (a trailing ``.``: every key of that section): the
budget (epochs, time), where the run writes and how often, where it runs (device, threads,
loader workers: a sample is a pure function of seed, epoch and index) and the evaluation after
training. Any other change (seed, learning rate, batch size, dataset, model, ...) would make a
resumed run differ from the run it continues, so it is refused."""


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}{key}."))
        if not value and prefix:
            out[prefix[:-1]] = {}
        return out
    if isinstance(value, tuple):
        value = list(value)
    return {prefix[:-1]: value}


def resume_config_changes(saved: Mapping[str, Any], new: Mapping[str, Any]) -> list[tuple]:
    """``(key, saved value, new value)`` for every dotted config key that differs and that
    :data:`RESUME_MAY_CHANGE` does not allow; a key on one side only counts as changed
    (``"<absent>"`` on the other)."""
    from .config import RunConfig, config_from_dict, config_to_dict

    def full(data: Mapping[str, Any]) -> dict[str, Any]:
        try:  # fill the defaults of keys added since the run was saved
            return _flatten(config_to_dict(config_from_dict(RunConfig, dict(data))))
        except ConfigError:
            return _flatten(dict(data))

    before, after = full(saved), full(new)
    changes = []
    for key in sorted(set(before) | set(after)):
        if any(key == k or (k.endswith(".") and key.startswith(k)) for k in RESUME_MAY_CHANGE):
            continue
        old, now = before.get(key, "<absent>"), after.get(key, "<absent>")
        if old != now:
            changes.append((key, old, now))
    return changes


def check_resume_config(
    saved: Mapping[str, Any] | None, new: Mapping[str, Any], source: str | os.PathLike[str]
) -> None:
    """Refuse to resume a run saved with ``saved`` under the config ``new``.

    Raises:
        ConfigError: a key outside :data:`RESUME_MAY_CHANGE` changed; names every such key
            with both values and ``source`` (the checkpoint or run.json).
    """
    if saved is None:
        return
    changes = resume_config_changes(saved, new)
    if changes:
        listed = "; ".join(f"{key}: {old!r} in the run, {now!r} now" for key, old, now in changes)
        raise ConfigError(
            f"cannot resume {source} under a changed configuration: {listed}. Only the budget, "
            "the output and where it runs may change on resume; restore these values, or "
            "start a new run in another folder"
        )


def resolve_model_file(path: str | os.PathLike[str]) -> Path:
    """The model file of what ``prgcn eval`` / ``export`` take: a run folder (its ``model.pt``,
    else its newest sound checkpoint), or a file as given.

    Raises:
        CheckpointError: a folder with neither a ``model.pt`` nor a sound checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        if (path / "model.pt").is_file():
            return path / "model.pt"
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = CheckpointManager(folder).resolve_resume("auto")
        if found is None:
            raise CheckpointError(f"no model.pt and no sound checkpoint in {path}")
        return found
    return path
