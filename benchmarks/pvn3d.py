"""Benchmark the PVN3D-style host per frame at the CPU scene size: plain vs + MMF-GCN.

    python benchmarks/pvn3d.py              # 640×480 frame, N = 2,048 scene points, 2 threads
    python benchmarks/pvn3d.py --quick      # a smoke run: 160×120, N = 512, few repeats

One frame of a generated dataset (``prgcn_modules.data.synth``, into a temporary folder) is
turned into a scene sample (``data.scene``); both networks (``PVN3DNet.cpu`` and
``attach(host, mmfgcn=True)``, MMF-GCN at the paper's settings, k = 30) run on it in eval mode
under ``torch.inference_mode()``, interleaved round-robin so that load from other processes
spreads evenly; the ratio of the medians is the cost of MMF-GCN. The voting step
(``estimate_poses``: MeanShift per object and keypoint, then ``rigid_fit``) does not depend on
the fusion block; it is timed once on the frame's ground-truth labels and offsets with 2 mm of
noise (an untrained network's random labels would time something no trained model does).
Times are the median (and minimum) over repeats, in milliseconds.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch


def _time_interleaved(
    fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 2
) -> dict[str, tuple[float, float]]:
    times: dict[str, list[float]] = {name: [] for name in fns}
    with torch.inference_mode():
        for fn in fns.values():
            for _ in range(warmup):
                fn()
        for _ in range(repeats):
            for name, fn in fns.items():
                start = time.perf_counter()
                fn()
                times[name].append((time.perf_counter() - start) * 1e3)
    return {name: (statistics.median(t), min(t)) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small frame, few repeats")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--n-scene", type=int, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    from prgcn_modules.adapters.pvn3d import (
        PVN3DNet,
        PVN3DOutput,
        attach,
        estimate_poses,
        keypoint_table,
    )

    from prgcn_modules.data.bop import BopDataset
    from prgcn_modules.data.scene import (
        CPU_N_SCENE,
        SceneSampleDataset,
        collate_scenes,
        object_keypoints,
    )
    from prgcn_modules.data.synth import generate_dataset

    width, height = (160, 120) if args.quick else (640, 480)
    n_scene = args.n_scene or (512 if args.quick else CPU_N_SCENE)
    repeats = args.repeats or (2 if args.quick else 7)
    with tempfile.TemporaryDirectory() as folder:
        root = generate_dataset(
            Path(folder) / "frame",
            num_scenes=2,
            frames_per_scene=1,
            objects_per_frame=4,
            width=width,
            height=height,
            test_scenes=1,
            seed=0,
            progress=False,
        )
        bop = BopDataset(root, "test")
        keypoints = object_keypoints(bop)
        sample = SceneSampleDataset(bop, n_scene=n_scene, keypoints=keypoints)[0]
    batch = collate_scenes([sample])
    num_objects = len(bop.obj_ids)
    sa = tuple(max(4, n_scene * f // CPU_N_SCENE) for f in (512, 256, 128, 32))
    host = PVN3DNet.cpu(num_objects, sa_npoints=sa).eval()
    wrapped = attach(host, mmfgcn=True).eval()
    inputs = (batch["rgb"], batch["points"], batch["choose"], batch["colours"])
    forward = _time_interleaved(
        {"plain": lambda: host(*inputs), "mmfgcn": lambda: wrapped(*inputs)}, repeats
    )
    with torch.inference_mode():
        rgb_emb = host.texture.forward_at(batch["rgb"], batch["choose"])
        cld_emb = host.pointnet2(batch["points"], batch["colours"])
        fused = host.fusion(rgb_emb, cld_emb, batch["points"]).transpose(1, 2).contiguous()
    points = batch["points"]
    parts = _time_interleaved(
        {
            "rgb": lambda: host.texture.forward_at(batch["rgb"], batch["choose"]),
            "pointnet2": lambda: host.pointnet2(points, batch["colours"]),
            "densefusion": lambda: host.fusion(rgb_emb, cld_emb, points),
            "mmfgcn": lambda: wrapped.fusion(rgb_emb, cld_emb, points),
            "heads": lambda: (host.seg_head(fused), host.keypoint_head(fused),
                              host.centre_head(fused)),
        },
        repeats,
    )

    generator = torch.Generator().manual_seed(0)
    O = num_objects
    segmentation = torch.nn.functional.one_hot(batch["labels"], O + 1).float()
    kp_noise = torch.randn(batch["keypoint_offsets"].shape, generator=generator)
    ctr_noise = torch.randn(batch["centre_offsets"].shape, generator=generator)
    noisy = PVN3DOutput(
        batch["keypoint_offsets"] + 0.002 * kp_noise,
        segmentation,
        batch["centre_offsets"] + 0.002 * ctr_noise,
    )
    model_kp, model_ctr = keypoint_table(keypoints, bop.obj_ids)
    voting = _time_interleaved(
        {"vote": lambda: estimate_poses(noisy, batch["points"], model_kp, model_ctr)},
        repeats,
        warmup=1,
    )["vote"]
    objects = int((torch.unique(batch["labels"]) > 0).sum())

    plain, mmf = forward["plain"], forward["mmfgcn"]
    print(
        f"# PVN3D-style host, one {width}x{height} frame, N = {n_scene} scene points, "
        f"{objects} objects voted, {args.threads} thread(s), {repeats} repeats"
    )
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, {stamp}")
    print("| step | plain ms (min) | + MMF-GCN ms (min) | ratio |")
    print("|---|---:|---:|---:|")
    print(
        f"| network forward | {plain[0]:.0f} ({plain[1]:.0f}) | {mmf[0]:.0f} ({mmf[1]:.0f}) | "
        f"{mmf[0] / plain[0]:.2f} |"
    )
    for label, key in (("RGB branch (TextureEncoder)", "rgb"), ("PointNet++", "pointnet2"),
                       ("heads", "heads")):
        print(f"| {label} | {parts[key][0]:.0f} ({parts[key][1]:.0f}) | same | - |")
    dense, gcn = parts["densefusion"], parts["mmfgcn"]
    print(
        f"| fusion block | {dense[0]:.0f} ({dense[1]:.0f}) | {gcn[0]:.0f} ({gcn[1]:.0f}) | "
        f"{gcn[0] / dense[0]:.1f} |"
    )
    print(f"| voting (MeanShift + rigid fit) | {voting[0]:.0f} ({voting[1]:.0f}) | same | - |")
    total_plain, total_mmf = plain[0] + voting[0], mmf[0] + voting[0]
    print(
        f"| **per frame** | {total_plain:.0f} | {total_mmf:.0f} | "
        f"{total_mmf / total_plain:.2f} |"
    )


if __name__ == "__main__":
    main()
