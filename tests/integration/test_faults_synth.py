"""Faults injected into ``prgcn synth``, a long-running writer (seeded and small).

- SIGKILL at seeded random points (twice), then the same command again: the dataset ends
  byte-identical to one never interrupted (no stray temporary file, no half scene).
- A generator worker process SIGKILLed mid-scene: the run names the scene(s) it lost and
  generates them again (the dataset ends byte-identical), or, with ``--worker-retries 0``,
  stops with one error line naming them while every finished scene stays whole on disk.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from prgcn_modules.data.synth import generate_dataset

SETTINGS = {
    "num_scenes": 4,
    "frames_per_scene": 3,
    "seed": 5,
    "width": 128,
    "height": 96,
    "objects_per_frame": 2,
    "test_scenes": 1,
}
ARGS = [
    "--scenes",
    "4",
    "--frames-per-scene",
    "3",
    "--seed",
    "5",
    "--width",
    "128",
    "--height",
    "96",
    "--objects-per-frame",
    "2",
    "--test-scenes",
    "1",
    "--no-progress",
]
TOTAL_FRAMES = 4 * 3


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(path.relative_to(root)): path.read_bytes()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, bytes]:
    """The files of an uninterrupted single-process run."""
    root = generate_dataset(
        tmp_path_factory.mktemp("synth-reference") / "data", progress=False, **SETTINGS
    )
    return _tree(root)


def _command(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "prgcn_modules.cli", "synth", "--out", str(out), *ARGS, *extra]


def _start(out: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen(
        _command(out, *extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: a kill reaches its workers too
    )


def _frames_written(out: Path) -> int:
    return sum(1 for _ in out.glob("*/*/rgb/*.png"))


def _wait_for(predicate, process: subprocess.Popen, timeout: float = 240.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if process.poll() is not None:
            return False
        time.sleep(0.01)
    raise AssertionError("timed out waiting for the generator")


def _kill_group(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:  # it had finished
        pass
    process.communicate(timeout=60)


@pytest.mark.slow
def test_sigkill_at_random_points_then_rerun_ends_byte_identical(reference, tmp_path):
    out = tmp_path / "data"
    rng = random.Random(20261215)
    killed_at = []
    for _ in range(2):
        threshold = _frames_written(out) + rng.randint(1, 4) if out.exists() else rng.randint(1, 5)
        process = _start(out)
        if _wait_for(lambda n=threshold: out.exists() and _frames_written(out) >= n, process):
            # a random moment after the threshold frame: inside a frame write or a finish
            time.sleep(rng.uniform(0.0, 0.2))
            _kill_group(process)
            killed_at.append(threshold)
        else:
            process.communicate(timeout=60)
    assert killed_at, "the generator finished before any kill"
    finished = subprocess.run(_command(out), capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    assert _tree(out) == reference  # same files, same bytes: nothing stray, nothing lost


def _worker_pids(parent: int) -> list[int]:
    """The pool's worker processes of ``parent`` (not multiprocessing's resource tracker)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and "spawn_main" in cmdline and "resource_tracker" not in cmdline:
            pids.append(int(entry.name))
    return pids


def _kill_a_worker_mid_scene(out: Path, process: subprocess.Popen, frames: int) -> None:
    """SIGKILL one worker once ``frames`` frames of the run are on disk."""
    assert _wait_for(lambda: out.exists() and _frames_written(out) >= frames, process)
    workers = _worker_pids(process.pid)
    assert workers, "no worker process found"
    os.kill(workers[0], signal.SIGKILL)


def _run_with_a_dead_worker(folder: Path, retries: int, attempts: int = 3):
    """Run with 2 workers and SIGKILL one after 2 frames; on a loaded machine the kill can
    land after the last scene was finished (then nothing is lost and the run succeeds):
    try again in a fresh folder, up to ``attempts`` times, until a death was noticed."""
    for attempt in range(attempts):
        out = folder / f"attempt{attempt}"
        process = _start(out, "--workers", "2", "--worker-retries", str(retries))
        _kill_a_worker_mid_scene(out, process, 2)
        _, stderr = process.communicate(timeout=300)
        if "a generator worker process died" in stderr:
            return out, process.returncode, stderr
        assert process.returncode == 0, stderr  # a late kill: nothing was lost
    raise AssertionError(f"no kill landed mid-scene in {attempts} attempts")


@pytest.mark.slow
def test_a_dead_worker_is_named_and_its_scene_generated_again(reference, tmp_path):
    out, returncode, stderr = _run_with_a_dead_worker(tmp_path, retries=1)
    assert returncode == 0, stderr
    assert "a generator worker process died while generating scene" in stderr
    assert "generating them again (retry 1 of 1)" in stderr
    assert str(out) in stderr  # the lost scenes are named by their folders
    assert _tree(out) == reference


@pytest.mark.slow
def test_a_dead_worker_without_retries_stops_with_a_clear_error(reference, tmp_path):
    out, returncode, stderr = _run_with_a_dead_worker(tmp_path, retries=0)
    assert returncode == 2, stderr
    lines = stderr.strip().splitlines()
    assert lines[-1].startswith("prgcn synth: error: a generator worker process died while "), lines
    assert "run the same command again to resume" in lines[-1]
    assert "Traceback" not in stderr
    # every scene that was finished is whole and as in the reference
    files = _tree(out)
    finished = [p.parent for p in out.glob("*/*/scene_gt.json")]
    for scene in finished:
        prefix = str(scene.relative_to(out))
        for name, data in files.items():
            if name.startswith(prefix + "/"):
                assert reference[name] == data, name
    # and the same command resumes to the reference dataset
    resumed = subprocess.run(_command(out), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert _tree(out) == reference
