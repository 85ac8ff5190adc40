"""Resident memory of long runs: ``prgcn eval`` over a long generated split at N and 10·N
object samples, and ``prgcn train`` over few and many epochs.

    python benchmarks/memory.py [--samples 300] [--epochs 2 10] [--dir D]

With ``--dir D`` a rerun reuses the generated dataset in D and replaces the runs it made there.

1. A small synthetic dataset is generated (2 test scenes of 8 frames, 4 objects, 160×120),
   and from it long splits: ``long_<n>`` holds copies of its test scenes (the JSON files
   copied, the images hard-linked) until the split has at least n object samples — a long
   split of real files, read as any split, made in seconds.
2. A tiny real PR-GCN (untrained, seeded) is exported as ``model.pt`` for its objects.
3. ``prgcn eval`` runs in a fresh process per split; its peak resident set (``ru_maxrss``
   from ``os.wait4``) and its resident set sampled every 0.1 s are reported. Flat memory:
   the 10·N peak is the N peak plus what the per-sample results take (a record and a pose
   per sample, ~1 KB), not a multiple of it.
4. ``prgcn train`` runs on the train split (a few steps per epoch) for each ``--epochs``
   value, peak resident set likewise.

Prints a markdown table; the numbers in docs/benchmarks.md came from this script.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

TINY_MODEL = [
    "model.num_refined=16",
    "model.num_refined_samples=8",
    "model.k=4",
    "model.fused_channels=[16]",
    "data.num_model_points=50",
    "data.num_gt_points=32",
    "train.num_threads=1",
    "train.progress=false",
    "train.eval_at_end=false",
    "train.device=cpu",
]


def make_dataset(folder: Path) -> Path:
    from prgcn_modules.data.synth import generate_dataset

    return generate_dataset(
        folder,
        num_scenes=3,
        frames_per_scene=8,
        seed=1,
        width=160,
        height=120,
        objects_per_frame=4,
        test_scenes=2,
        progress=False,
    )


def make_long_split(root: Path, samples: int, per_copy: dict[str, int]) -> tuple[str, int]:
    """``long_<samples>``: copies of the test scenes until it holds >= ``samples``."""
    split = f"long_{samples}"
    target = root / split
    if target.exists():
        shutil.rmtree(target)
    total, index = 0, 0
    scenes = sorted(per_copy)
    while total < samples:
        source = root / "test" / scenes[index % len(scenes)]
        scene = target / f"{index:06d}"
        scene.mkdir(parents=True)
        for entry in source.iterdir():
            if entry.is_dir():
                (scene / entry.name).mkdir()
                for image in entry.iterdir():
                    os.link(image, scene / entry.name / image.name)
            else:
                shutil.copyfile(entry, scene / entry.name)
        total += per_copy[source.name]
        index += 1
    return split, total


def export_tiny_model(root: Path, path: Path) -> Path:
    from prgcn_modules.engine.build import build_model, object_metadata, open_bop
    from prgcn_modules.engine.config import load_config
    from prgcn_modules.engine.seeding import seed_everything
    from prgcn_modules.engine.train import export_model

    config = load_config(overrides=[*TINY_MODEL, f"data.root={root}"])
    bop = open_bop(root, "test", config.data)
    seed_everything(0)
    model = build_model(config, num_objects=len(bop.obj_ids))
    metadata = {"objects": object_metadata(bop), "dataset": {"root": str(root), "split": "test"}}
    return export_model(path, model, config=config, metadata=metadata)


def measure(command: list[str]) -> dict[str, float]:
    """Run ``command``; its peak RSS (MiB, from wait4) and RSS samples over time."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    started = time.perf_counter()
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True
    )
    samples: list[float] = []

    def sample() -> None:
        status = Path(f"/proc/{process.pid}/status")
        while process.poll() is None:
            try:
                for line in status.read_text().splitlines():
                    if line.startswith("VmRSS:"):
                        samples.append(int(line.split()[1]) / 1024)
            except OSError:
                break
            time.sleep(0.1)

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    thread.join()
    stderr = process.stderr.read() if process.stderr else ""
    if process.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({process.returncode}):\n{stderr}")
    quarter = samples[len(samples) // 4] if samples else float("nan")
    return {
        "peak_mib": usage.ru_maxrss / 1024,
        "rss_at_25%_mib": quarter,
        "rss_at_end_mib": samples[-1] if samples else float("nan"),
        "seconds": time.perf_counter() - started,
    }


def fresh(folder: Path) -> Path:
    """``folder`` emptied: this script's own run output from an earlier call with the same
    ``--dir`` (``prgcn train`` and ``eval`` refuse a used folder)."""
    if folder.exists():
        shutil.rmtree(folder)
    return folder


def prgcn(*args: str) -> list[str]:
    return [sys.executable, "-m", "prgcn_modules.cli", *args]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=300, help="N (the long split is 10·N)")
    parser.add_argument("--epochs", type=int, nargs="+", default=[2, 10])
    parser.add_argument("--steps-per-epoch", type=int, default=4)
    parser.add_argument("--dir", type=Path, default=None, help="work folder (default: temp)")
    args = parser.parse_args()
    work = Path(args.dir or tempfile.mkdtemp(prefix="prgcn-memory-"))
    root = work / "data"
    if not (root / "test_targets_bop19.json").is_file():
        make_dataset(root)
    per_copy = {}
    for scene in sorted(p.name for p in (root / "test").iterdir()):
        from prgcn_modules.data.bop import BopDataset
        from prgcn_modules.data.samples import ObjectSampleDataset

        bop = BopDataset(root, "test", scene_ids=[int(scene)])
        per_copy[scene] = len(ObjectSampleDataset(bop, num_model_points=50, num_gt_points=32))
    model = export_tiny_model(root, work / "model.pt")
    rows = []
    for samples in (args.samples, 10 * args.samples):
        split, total = make_long_split(root, samples, per_copy)
        result = measure(
            prgcn(
                "eval", str(model), "--data", str(root), "--split", split,
                "--output", str(fresh(work / f"eval_{split}")), "--set", "eval.plots=false",
            )
        )  # fmt: skip
        report = json.loads((work / f"eval_{split}" / "report.json").read_text())
        rows.append((f"eval, {total} object samples", result, report))
    for epochs in args.epochs:
        result = measure(
            prgcn(
                "train", "--data", str(root), "--output", str(fresh(work / f"train_{epochs}")),
                *[f"--set={o}" for o in TINY_MODEL],
                f"--set=train.epochs={epochs}",
                f"--set=train.max_steps_per_epoch={args.steps_per_epoch}",
                "--set=train.batch_size=4", "--set=train.prn_batch_size=4",
                "--set=train.keep_last=1", "--set=data.augment=true",
            )
        )  # fmt: skip
        rows.append((f"train, {epochs} epochs x {args.steps_per_epoch} steps", result, None))
    print(f"\nload average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n")
    print("| run | peak RSS (MiB) | RSS at 25 % of the run | RSS at the end | wall s |")
    print("|---|---:|---:|---:|---:|")
    for name, result, _ in rows:
        print(
            f"| {name} | {result['peak_mib']:.0f} | {result['rss_at_25%_mib']:.0f} | "
            f"{result['rss_at_end_mib']:.0f} | {result['seconds']:.1f} |"
        )


if __name__ == "__main__":
    main()
