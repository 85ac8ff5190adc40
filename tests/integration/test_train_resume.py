"""A real `prgcn train` killed mid-epoch (SIGKILL) and resumed ends with the same weights."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit" / "engine"))
from tiny_run import TINY_MODEL, make_dataset, prgcn_command  # noqa: E402

RUN = [
    *TINY_MODEL,
    "train.epochs=2",
    "train.batch_size=2",
    "train.prn_batch_size=4",
    "train.max_steps_per_epoch=3",
    "train.schedule.prn_epochs=1",
    "train.keep_last=3",
]
#: The killed run (and its resumption) checkpoints after every step, so that it can be killed
#: mid-epoch; the uninterrupted run checkpoints at its epochs' ends only (each checkpoint of the
#: real PR-GCN is about 0.2 GB to write and check), so the test also says that the per-step
#: checkpoints leave the training as it was.
EVERY_STEP = ("--set", "train.checkpoint_every_steps=1")


def _train(data: Path, out: Path, *extra: str) -> list[str]:
    sets = [item for setting in RUN for item in ("--set", setting)]
    return prgcn_command("train", "--data", str(data), "--output", str(out), *sets, *extra)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["model"]


@pytest.mark.slow
def test_a_killed_run_resumed_ends_with_the_uninterrupted_weights(tmp_path):
    data = make_dataset(tmp_path / "data")
    env = dict(os.environ, PYTHONHASHSEED="0")
    straight = tmp_path / "straight"
    done = subprocess.run(
        _train(data, straight), env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (straight / "model.pt").is_file()
    run_info = json.loads((straight / "run.json").read_text())
    assert run_info["seed"] == 0 and run_info["library_version"]

    killed = tmp_path / "killed"
    process = subprocess.Popen(
        _train(data, killed, *EVERY_STEP),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    target = killed / "checkpoints" / "checkpoint-000000002.pt"  # step 2 of the 3 of epoch 1
    deadline = time.monotonic() + 240
    while not target.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL, f"the run ended before the kill: {stderr[-2000:]}"
    assert not (killed / "model.pt").exists()

    resumed = subprocess.run(
        _train(data, killed, *EVERY_STEP, "--resume"),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    events = [json.loads(line) for line in (killed / "metrics.jsonl").read_text().splitlines()]
    resume = next(e for e in events if e["event"] == "resume")
    assert 2 <= resume["global_step"] < 6
    expected, got = _weights(straight / "model.pt"), _weights(killed / "model.pt")
    assert expected.keys() == got.keys()
    different = [key for key in expected if not torch.equal(expected[key], got[key])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"
