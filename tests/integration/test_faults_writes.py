"""Faults injected into what the engine writes.

- A checkpoint (or ``model.pt``) write that fails midway — the disk full after a seeded
  random number of bytes, simulated in the writer's file object (ENOSPC), or an I/O error —
  is a CheckpointError naming the file and the cause; the previous checkpoint and
  ``model.pt`` are intact and load, nothing half-written is left, no checkpoint is pruned.
- An output folder that cannot be written is refused by every command before any work
  starts, with one error line naming the folder.
"""

from __future__ import annotations

import errno
import io
import os

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import prgcn_modules.io as io_module
from prgcn_modules.cli import main
from prgcn_modules.engine.checkpoint import CheckpointManager, load_checkpoint
from prgcn_modules.engine.config import load_config
from prgcn_modules.engine.train import export_model
from prgcn_modules.errors import CheckpointError


class _FailingFile(io.RawIOBase):
    """A writable file that fails with ``error`` once ``limit`` bytes were written."""

    def __init__(self, handle, limit: int, error: OSError) -> None:
        self.handle, self.limit, self.error, self.written = handle, limit, error, 0

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        if self.written + len(data) > self.limit:
            part = max(0, self.limit - self.written)
            self.handle.write(bytes(data[:part]))  # what a full disk takes before it fails
            self.written += part
            raise self.error
        self.written += len(data)
        return self.handle.write(data)

    def flush(self) -> None:
        if not self.handle.closed:
            self.handle.flush()

    def fileno(self) -> int:
        return self.handle.fileno()

    def close(self) -> None:
        self.handle.close()
        super().close()


def _failing_writes(monkeypatch, limit: int, error: OSError) -> None:
    real = os.fdopen

    def fdopen(descriptor, mode="r", *args, **kwargs):
        handle = real(descriptor, mode, *args, **kwargs)
        return _FailingFile(handle, limit, error) if "b" in mode and "w" in mode else handle

    monkeypatch.setattr(io_module.os, "fdopen", fdopen)


def _model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(32, 64), torch.nn.ReLU(), torch.nn.Linear(64, 8))


@pytest.fixture
def run(tmp_path):
    """A run folder with two sound checkpoints and a model.pt."""
    model = _model()
    manager = CheckpointManager(tmp_path / "checkpoints", keep_last=2)
    manager.save({"model": model.state_dict(), "step": 1}, step=1)
    manager.save({"model": model.state_dict(), "step": 2}, step=2)
    config = load_config()
    export_model(tmp_path / "model.pt", model, config=config, metadata={"objects": {}})
    before = {p.name: p.read_bytes() for p in tmp_path.rglob("*.pt")}
    return tmp_path, manager, model, config, before


FAULTS = {
    "ENOSPC": OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)),
    "EIO": OSError(errno.EIO, os.strerror(errno.EIO)),
}


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(fraction=st.floats(0.0, 0.999), fault=st.sampled_from(sorted(FAULTS)))
def test_a_checkpoint_write_failing_midway(monkeypatch, run, fraction, fault):
    folder, manager, model, config, before = run
    size = len(before["checkpoint-000000002.pt"])
    error = FAULTS[fault]
    with monkeypatch.context() as patch:
        _failing_writes(patch, int(fraction * size), error)
        with pytest.raises(CheckpointError, match=rf"checkpoint-000000003\.pt: {error.strerror}"):
            manager.save({"model": model.state_dict(), "step": 3}, step=3)
        with pytest.raises(CheckpointError, match=rf"model\.pt: {error.strerror}; the file"):
            export_model(folder / "model.pt", model, config=config, metadata={"objects": {}})
    # nothing half-written, nothing pruned, everything earlier byte-identical and loadable
    assert sorted(p.name for p in folder.rglob("*") if p.is_file()) == [
        "checkpoint-000000001.pt",
        "checkpoint-000000002.pt",
        "model.pt",
    ]
    assert {p.name: p.read_bytes() for p in folder.rglob("*.pt")} == before
    assert manager.resolve_resume("auto") == folder / "checkpoints" / "checkpoint-000000002.pt"
    for path in folder.rglob("*.pt"):
        state = load_checkpoint(path)
        for key, value in model.state_dict().items():
            assert torch.equal(state["model"][key], value)


# -- output folders that cannot be written ------------------------------------------------------


def _commands(blocked, lmo_root, tmp_path):
    dummy = tmp_path / "model.pt"
    return {
        "synth": ["synth", "--out", str(blocked), "--scenes", "1", "--no-progress"],
        "render-depth": ["render-depth", str(lmo_root), str(blocked), "--no-progress"],
        "train": ["train", "--output", str(blocked), "--data", str(tmp_path)],
        "eval": ["eval", str(dummy), "--output", str(blocked)],
        "infer": ["infer", str(dummy), "--output", str(blocked), "--camera", "1,1,1,1"],
    }


COMMANDS = ("synth", "render-depth", "train", "eval", "infer")


def _blocked_by_a_file(tmp_path, monkeypatch):
    (tmp_path / "a_file").write_text("in the way")
    return tmp_path / "a_file" / "out"


def _blocked_by_permissions(tmp_path, monkeypatch):
    """EACCES for anything created under the folder (as a read-only mount or missing
    permission gives; root ignores permission bits, so the OS call is made to fail)."""
    folder = tmp_path / "read_only"
    folder.mkdir()
    real_open, real_mkdir = os.open, os.mkdir

    def denied(path):
        return str(path).startswith(str(folder))

    def fake_open(path, flags, *args, **kwargs):
        if denied(path) and flags & os.O_CREAT:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, flags, *args, **kwargs)

    def fake_mkdir(path, *args, **kwargs):
        if denied(path):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    return folder / "out"


BLOCKERS = {"a file in the way": _blocked_by_a_file, "permission denied": _blocked_by_permissions}


@pytest.mark.parametrize("blocker", sorted(BLOCKERS))
@pytest.mark.parametrize("command", COMMANDS)
def test_an_unwritable_output_folder_is_refused_before_any_work(
    tmp_path, monkeypatch, capsys, lmo_root, command, blocker
):
    blocked = BLOCKERS[blocker](tmp_path, monkeypatch)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    status = main(_commands(blocked, lmo_root, tmp_path)[command])
    monkeypatch.undo()
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert err[0].startswith(f"prgcn {command}: error: "), err
    assert str(blocked) in err[0] and "cannot be" in err[0], err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # no work, nothing written
