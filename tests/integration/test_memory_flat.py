"""Memory of a long evaluation is flat: ``prgcn eval`` over 10·N object samples peaks no
higher than over N, give or take the threshold below (fresh processes, peak RSS from
``wait4``; the helpers of benchmarks/memory.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import memory  # noqa: E402

N = 30
GROWTH_LIMIT_MIB = 20.0
"""Allowed growth of the peak from N to 10·N samples. Measured on the 2-core machine
(2026-12-22, 160×120 frames, the tiny PR-GCN): 720 MiB at 32 samples, 714 MiB at 304
(−7 MiB); docs/benchmarks.md: +7 MiB from 320 to 3008. What 10·N samples rightly add is
a record and a pose each, ~1 KB; keeping one depth frame (77 KB) per sample would add
21 MiB."""


@pytest.mark.slow
def test_the_peak_memory_of_an_evaluation_does_not_grow_with_its_length(tmp_path):
    from prgcn_modules.data.bop import BopDataset
    from prgcn_modules.data.samples import ObjectSampleDataset
    from prgcn_modules.data.synth import generate_dataset

    root = generate_dataset(
        tmp_path / "data", num_scenes=1, frames_per_scene=4, seed=1, width=160, height=120,
        objects_per_frame=4, test_scenes=1, progress=False,
    )  # fmt: skip
    bop = BopDataset(root, "test")
    per_copy = {"000000": len(ObjectSampleDataset(bop, num_model_points=50, num_gt_points=32))}
    model = memory.export_tiny_model(root, tmp_path / "model.pt")
    peaks = []
    for samples in (N, 10 * N):
        split, total = memory.make_long_split(root, samples, per_copy)
        assert total >= samples
        result = memory.measure(
            memory.prgcn(
                "eval", str(model), "--data", str(root), "--split", split,
                "--output", str(tmp_path / f"eval_{split}"),
                "--set", "eval.plots=false", "--set", "eval.bop_csv=false",
                "--set", "eval.bop19=false",
            )
        )  # fmt: skip
        peaks.append(result["peak_mib"])
    assert peaks[1] - peaks[0] <= GROWTH_LIMIT_MIB, peaks


def test_a_rerun_with_the_same_work_folder_replaces_its_own_runs(tmp_path):
    """``benchmarks/memory.py --dir D`` twice: the second call empties the run folders of the
    first (``prgcn train``/``eval`` refuse a used folder) and keeps everything else."""
    run = tmp_path / "eval_long_30"
    (run / "checkpoints").mkdir(parents=True)
    (run / "report.json").write_text("{}")
    (tmp_path / "data").mkdir()
    assert memory.fresh(run) == run and not run.exists()
    assert (tmp_path / "data").is_dir()
    assert memory.fresh(tmp_path / "never_made") == tmp_path / "never_made"


TRAIN_GROWTH_LIMIT_MIB = 40.0
"""Allowed growth of ``prgcn train``'s peak from 1 to 4 epochs (3 steps each, the tiny PR-GCN,
160×120 frames). Measured on the 2-core machine (2026-12-22, other jobs running): 804 MiB after
1 epoch, 828 MiB after 4 (+24 MiB); the benchmark's 2 → 10 epochs grew 9 MiB, all of it in the
first epoch. A leak of one batch per step (~0.3 MiB of crops,
points and graphs) over the 9 more steps stays under this; a kept autograd graph per step or
an optimiser state per epoch would not."""


@pytest.mark.slow
def test_the_peak_memory_of_training_does_not_grow_with_its_epochs(tmp_path):
    from prgcn_modules.data.synth import generate_dataset

    root = generate_dataset(
        tmp_path / "data", num_scenes=2, frames_per_scene=4, seed=1, width=160, height=120,
        objects_per_frame=3, test_scenes=1, progress=False,
    )  # fmt: skip
    peaks = []
    for epochs in (1, 4):
        result = memory.measure(
            memory.prgcn(
                "train", "--data", str(root), "--output", str(tmp_path / f"train_{epochs}"),
                *[f"--set={o}" for o in memory.TINY_MODEL],
                f"--set=train.epochs={epochs}", "--set=train.max_steps_per_epoch=3",
                "--set=train.batch_size=4", "--set=train.prn_batch_size=4",
                "--set=train.keep_last=1",
            )
        )  # fmt: skip
        peaks.append(result["peak_mib"])
    print(f"peak RSS: 1 epoch {peaks[0]:.0f} MiB, 4 epochs {peaks[1]:.0f} MiB")
    assert peaks[1] - peaks[0] <= TRAIN_GROWTH_LIMIT_MIB, peaks
