"""The cost of adding PRN / MMF-GCN to a DenseFusion-style host: throughput ratios.

    python benchmarks/adapters.py                 # B = 1 and B = 32, a few minutes on 2 cores
    python benchmarks/adapters.py --quick         # a smoke run (B = 1 and 2, one repeat)
    python benchmarks/adapters.py --markdown out.md   # also write the table

Setting: :class:`prgcn_modules.adapters.densefusion.DenseFusionPoseModel` in its four variants
(``densefusion``, ``+prn``, ``+mmfgcn``, ``+both``) at CPU size: N = 100 raw points, an
80 × 80 RGB crop, 13 objects, M = 512 refined points, k = 30, DenseFusion's iterative refiner
(2 iterations) in every variant, DenseFusion's PSPNet-ResNet18 head (``--texture slim``: the
library's cheaper default head), ``torch.set_num_threads(--threads)``.

- inference: ``model.eval()`` under ``torch.inference_mode``, the whole forward (texture
  encoder, PRN, feature module, heads, refiner);
- training: ``model.train()``, forward + ``model.loss`` + backward + one Adam step over every
  parameter (the discriminator's objective and step too where PRN has one).

The variants are timed round-robin (every repeat times each variant once, in turn), so a change
of machine load during the run reaches them alike; each figure is the median over the repeats
after one warm-up call (``--clock cpu``: the process's CPU time instead of elapsed time, for a
shared machine where waiting for a core would swamp the figures; use it with one thread).
Ratios are plain-host time / variant time of the same run (throughput
relative to the plain host: 0.8 means 20 % fewer samples per second).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import time

import torch
from prgcn_modules.adapters.densefusion import VARIANTS, DenseFusionPoseModel

NUM_POINTS = 100
NUM_OBJECTS = 13
CROP = 80
SLIM_TEXTURE = dict(
    texture_pyramid_channels=128, texture_psp_channels=256, texture_up_channels=(128, 64)
)


def make_batch(batch: int, *, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(batch, NUM_POINTS, 3, generator=g) * 0.03 + torch.tensor([0, 0, 0.6])
    model_points = torch.randn(batch, 500, 3, generator=g) * 0.04
    return {
        "rgb_crop": torch.rand(batch, 3, CROP, CROP, generator=g),
        "choose": torch.stack(
            [torch.randperm(CROP * CROP, generator=g)[:NUM_POINTS] for _ in range(batch)]
        ),
        "points": points,
        "obj_index": torch.randint(0, NUM_OBJECTS, (batch,), generator=g),
        "model_points": model_points,
        "target": model_points + torch.tensor([0, 0, 0.6]),
        "gt_points": torch.randn(batch, 1024, 3, generator=g) * 0.04 + torch.tensor([0, 0, 0.6]),
        "symmetric": torch.arange(batch) % 4 == 0,
    }


def build(variant: str, texture: str) -> DenseFusionPoseModel:
    torch.manual_seed(0)
    options = SLIM_TEXTURE if texture == "slim" else {}
    return DenseFusionPoseModel(NUM_OBJECTS, NUM_POINTS, variant=variant, **options)


def forward(model, batch):
    return model(
        batch["rgb_crop"], batch["choose"], batch["points"], batch["obj_index"], crop_sizes=None
    )


class Case:
    """One variant: its model, optimisers and the two timed calls."""

    def __init__(self, variant: str, texture: str) -> None:
        self.variant = variant
        self.model = build(variant, texture)
        disc = self.model.discriminator
        skip = set() if disc is None else {id(p) for p in disc.parameters()}
        self.optimizer = torch.optim.Adam(
            [p for p in self.model.parameters() if id(p) not in skip], lr=1e-4
        )
        self.disc_optimizer = None if disc is None else torch.optim.Adam(disc.parameters())

    def infer(self, batch) -> None:
        self.model.eval()
        with torch.inference_mode():
            forward(self.model, batch)

    def train_step(self, batch) -> None:
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        output = forward(self.model, batch)
        self.model.loss(output, batch).total.backward()
        self.optimizer.step()
        if self.disc_optimizer is not None:
            self.disc_optimizer.zero_grad(set_to_none=True)
            self.model.discriminator_loss(output.refined, batch).backward()
            self.disc_optimizer.step()


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def timed(call, batch, clock=time.perf_counter) -> float:
    start = clock()
    call(batch)
    return clock() - start


def run(batch_sizes, repeats: int, texture: str, clock=time.perf_counter) -> list[dict]:
    cases = [Case(v, texture) for v in VARIANTS]
    rows = []
    for size in batch_sizes:
        batch = make_batch(size)
        for mode in ("inference", "training"):
            times: dict[str, list[float]] = {c.variant: [] for c in cases}
            for case in cases:  # warm-up
                timed(case.infer if mode == "inference" else case.train_step, batch, clock)
            for _ in range(repeats):
                for case in cases:
                    call = case.infer if mode == "inference" else case.train_step
                    times[case.variant].append(timed(call, batch, clock))
            base = statistics.median(times[VARIANTS[0]])
            for case in cases:
                median = statistics.median(times[case.variant])
                rows.append(
                    {
                        "mode": mode,
                        "batch": size,
                        "variant": case.variant,
                        "ms": 1000 * median,
                        "samples_per_s": size / median,
                        "ratio": base / median,
                    }
                )
                print(
                    f"{mode:9s} B={size:<3d} {case.variant:19s} {1000 * median:9.1f} ms  "
                    f"{size / median:8.2f} samples/s  x{base / median:.2f} of plain",
                    flush=True,
                )
    return rows


def to_markdown(rows: list[dict], header: str) -> str:
    lines = [
        header,
        "",
        "| mode | B | variant | median ms / call | samples/s | throughput vs plain |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['batch']} | {r['variant']} | {r['ms']:,.1f} | "
            f"{r['samples_per_s']:,.2f} | {r['ratio']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 32])
    parser.add_argument("--texture", choices=("densefusion", "slim"), default="densefusion")
    parser.add_argument(
        "--clock",
        choices=tuple(CLOCKS),
        default="wall",
        help="wall: elapsed time (a quiet machine); cpu: this process's CPU time (a shared, "
        "oversubscribed machine, with --threads 1: waiting for a core is not counted)",
    )
    parser.add_argument("--quick", action="store_true", help="B = 1 and 2, one repeat")
    parser.add_argument("--markdown", help="also write the table to this file")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_sizes, args.repeats = [1, 2], 1
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    rows = run(args.batch_sizes, args.repeats, args.texture, CLOCKS[args.clock])
    load_after = os.getloadavg()
    header = (
        f"{_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()} "
        f"{platform.processor() or ''} {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{args.threads} thread(s), {args.clock} clock, texture {args.texture}, "
        f"{args.repeats} repeats, load "
        f"average {load_before[0]:.1f} before / {load_after[0]:.1f} after"
    )
    text = to_markdown(rows, header)
    print(text)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as handle:
            handle.write(text)


if __name__ == "__main__":
    main()
