"""Training throughput at batch 32: the path before the learning work against today's, one run.

    python benchmarks/training.py               # demo and paper-size models, 4 timed steps each
    python benchmarks/training.py --steps 2     # quicker
    python benchmarks/training.py --repeats 3   # each row three times, its best kept

Each row is :func:`prgcn_modules.engine.bench.benchmark_training` (the trainer's own joint
step: texture encoder, PRN, MMF-GCN, heads, losses, backward, Adam, the discriminator step;
data loading included) on the demo's generated dataset, with the model section and precision
of the row. The "before" rows are the configuration as it stood before the learning issue
(native crop sizes, so one texture-encoder call per crop size in a batch; per-point pose
hypotheses; fp32); the "after" rows are the first learning settings of 2026-12-15 (crops
resized to 64 × 64 for one encoder call; dense coordinates + rigid fit) with and without bf16
autocast; the "shipped" row is what ``prgcn demo`` and ``configs/lmo.yaml`` train now
(32² crops, per-point translation votes, each point's colour at the head, bf16), first with
EdgeConv's train-mode BatchNorm on the ``(B, N, k, C)`` edge tensor (the path until
2026-12-21, ``EdgeConv.edge_free_batch_norm = False``; every row before it runs that path too),
then from sums over the points (the default since). Rows alternate model by model, so a busy
machine slows both sides alike; with ``--repeats R`` the whole sequence runs R times and each
row keeps its best rate (noise only ever slows a row down). The ratio column is against the
"before" row of the same model, measured in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import torch

from prgcn_modules.engine.bench import benchmark_training
from prgcn_modules.engine.demo import demo_config
from prgcn_modules.nn.edgeconv import EdgeConv

DEMO = {"num_refined": 128, "num_refined_samples": 64, "k": 16, "fused_channels": [256, 256]}
PAPER: dict = {}  # PRGCNConfig's defaults: M = 512, S = 100, k = 30, d = 512
BEFORE = {"head": "hypotheses", "texture_size": None, "point_colour": False}
AFTER = {"head": "coordinates", "texture_size": 64, "point_colour": True, "translation": "fit"}
# what the demo (and the LM-O recipe) ship now: 32² crops, per-point votes, the colour skip
SHIPPED = {
    "head": "coordinates",
    "texture_size": 32,
    "point_colour": True,
    "translation": "offset",
    "coordinate_weight": 10.0,
    "colour_skip": True,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    paths = (
        ("before (native crops, hypotheses, fp32)", BEFORE, False, False),
        ("after (64² crops, coordinates, fp32)", AFTER, False, False),
        ("after (64² crops, coordinates, bf16)", AFTER, True, False),
        ("shipped (32², votes, colour skip, bf16), edge BN", SHIPPED, True, False),
        ("shipped, edge-free BN (default)", SHIPPED, True, True),
    )
    best: dict[tuple[str, str], float] = {}
    for repeat in range(args.repeats):
        for name, size in (("demo", DEMO), ("paper", PAPER)):
            for label, section, bf16, edge_free in paths:
                EdgeConv.edge_free_batch_norm = edge_free
                config = demo_config(overrides=[f"train.bf16={str(bf16).lower()}"])
                # the row's whole model section
                config = dataclasses.replace(config, model={**size, **section})
                result = benchmark_training(
                    config, batch_size=32, steps=args.steps, threads=args.threads, print_fn=None
                )
                rate = result["samples_per_second"]
                best[name, label] = max(rate, best.get((name, label), 0.0))
                print(f"{repeat} {name:5s} {label:50s} {rate:7.2f} samples/s", flush=True)
    EdgeConv.edge_free_batch_norm = True
    print()
    print(
        f"{platform.node()} {time.strftime('%Y-%m-%d')} torch {torch.__version__}, "
        f"{args.threads} threads, batch 32, {args.steps} timed steps, best of {args.repeats}"
    )
    print("| model | path | samples/s | vs before |")
    print("|---|---|--:|--:|")
    for name in ("demo", "paper"):
        base = best[name, paths[0][0]]
        for label, *_ in paths:
            rate = best[name, label]
            print(f"| {name} | {label} | {rate:.2f} | {rate / base:.2f}× |")


if __name__ == "__main__":
    main()
