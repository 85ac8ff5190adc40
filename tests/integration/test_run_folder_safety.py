"""Real processes: a `prgcn synth` into a folder another writer holds and two `prgcn train` on
one folder (refused, naming the holder), SIGTERM to a training run (a checkpoint, one line,
exit 143), a fresh run in a used folder and a resume under a changed configuration
(refused)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit" / "engine"))
from tiny_run import TINY_MODEL, prgcn_command  # noqa: E402

from prgcn_modules.cli import main  # noqa: E402
from prgcn_modules.io import LOCK_FILE, FolderLock  # noqa: E402

SYNTH = ["--scenes", "2", "--frames-per-scene", "2", "--width", "96", "--height", "72"]


def _wait_for(path: Path, process: subprocess.Popen, seconds: float = 120) -> None:
    deadline = time.monotonic() + seconds
    while not path.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert path.exists(), process.communicate(timeout=30)[1][-2000:]


@pytest.mark.slow
def test_two_writers_of_one_folder_and_a_stopped_run(tmp_path, capsys):
    from prgcn_modules.data.synth import generate_dataset

    data = generate_dataset(
        tmp_path / "data", num_scenes=2, frames_per_scene=2, width=96, height=72, progress=False
    )
    out = tmp_path / "run"
    sets = [*TINY_MODEL, "train.epochs=500", "train.batch_size=2"]  # runs until the signal
    arguments = ["train", "--data", str(data), "--output", str(out)]
    arguments += [item for setting in sets for item in ("--set", setting)]
    run = subprocess.Popen(prgcn_command(*arguments), stderr=subprocess.PIPE, text=True)
    # meanwhile a `prgcn synth` into a folder another writer holds is refused naming it, then
    # generates once the folder is free. The holder is this process: two `prgcn synth`
    # started together race (the first may finish before the second starts, and then the
    # second rightly finds a complete dataset)
    synth = tmp_path / "synth"
    command = prgcn_command("synth", "--out", str(synth), *SYNTH, "--no-progress")
    holder = FolderLock(synth, what="dataset folder").acquire()
    refused = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)

    _wait_for(out / "metrics.jsonl", run)  # training has started
    # a second run into the same folder, even a resume, is refused while the first runs
    assert main([*arguments, "--resume"]) == 2
    held = capsys.readouterr().err
    assert f"run folder {out} is in use by another process (pid {run.pid}" in held
    run.send_signal(signal.SIGTERM)
    _, stderr = run.communicate(timeout=120)
    assert run.returncode == 128 + signal.SIGTERM, stderr[-2000:]
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("prgcn train: training stopped by SIGTERM after step "), last
    assert "checkpoint-" in last and "--resume" in last and "Traceback" not in stderr
    step = int(last.split("after step ")[1].split()[0])
    assert (out / "checkpoints" / f"checkpoint-{step:09d}.pt").is_file()
    assert not (out / LOCK_FILE).exists()

    error = refused.communicate(timeout=300)[1]
    assert refused.returncode == 2, error[-2000:]
    assert f"dataset folder {synth} is in use by another process (pid {os.getpid()}" in error
    assert not (synth / "camera.json").exists()  # nothing written beside the holder
    holder.release()
    generated = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert generated.returncode == 0, generated.stderr[-2000:]
    assert (synth / "camera.json").is_file() and not (synth / LOCK_FILE).exists()

    # a fresh run in the used folder is refused; so is a resume under another seed
    assert main(arguments) == 2
    assert f"run folder {out} already holds a run" in capsys.readouterr().err
    assert main([*arguments, "--resume", "--set", "train.seed=3"]) == 2
    err = capsys.readouterr().err
    assert "under a changed configuration: train.seed: 0 in the run, 3 now" in err
