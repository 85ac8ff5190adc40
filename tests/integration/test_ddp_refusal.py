"""Under torchrun, a run folder that rank 0 refuses stops every rank with rank 0's reason:
none of them waits at a barrier for a rank that has already left."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ENGINE_TESTS = Path(__file__).resolve().parents[1] / "unit" / "engine"
sys.path.insert(0, str(ENGINE_TESTS))
from tiny_run import TINY_MODEL, make_dataset  # noqa: E402


@pytest.mark.slow
def test_a_used_folder_refused_by_rank_0_stops_both_ranks_with_its_reason(tmp_path):
    data = make_dataset(tmp_path / "data")
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.jsonl").write_text("{}\n")  # an old run's file: a fresh run is refused
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
        "-m", "prgcn_modules.cli", "train", "--data", str(data), "--output", str(out),
        *[f"--set={option}" for option in TINY_MODEL],
        "--set=train.device=cpu", "--set=train.epochs=1",
    ]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    text = done.stdout + done.stderr
    assert done.returncode != 0, text[-3000:]
    assert "already holds a run (metrics.jsonl)" in text, text[-3000:]
    assert "rank 0 refused the run folder, so this rank stops too" in text, text[-3000:]
    assert (out / "metrics.jsonl").read_text() == "{}\n"  # nothing mixed into the old run
