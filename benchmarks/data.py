"""Benchmark of the synthetic generator: frames per second at 640×480 with 4 objects, and
where a frame's time goes (rays, shading, noise, PNG encoding, file writes).

    python benchmarks/data.py [--scenes 12] [--frames-per-scene 10] [--workers 1 2]
                              [--dir D] [--profile-frames 20] [--png]

Prints markdown tables. The goal is ≥ 20 frames/s on 2 cores.

1. End to end: :func:`~prgcn_modules.data.synth.generate_dataset` into ``--dir`` (default:
   the system temp folder, a real disk, so the cost of making files durable counts), once
   per ``--workers`` value, with wall time, CPU time (this process and its workers) and the
   load average before and after (the machine may be shared: compare the CPU columns then).
   For several workers the start-up of the worker processes (``spawn``: a fresh interpreter
   that imports the package, then builds the models) is measured separately and reported.
2. Stage profile: the generator's per-frame steps run one after another in this thread, each
   timed in wall and CPU seconds (``time.thread_time``; OpenCV's own threads are not
   counted). In the generator the writer's steps run in a writer thread, overlapped with the
   next frame's rendering: one process is bounded by the slower of the two threads, several
   processes by the total CPU per frame.
3. ``--png``: encoding time and size of each PNG kind under a few ``cv2.imencode`` settings.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from prgcn_modules.data import synth
from prgcn_modules.data.bop import (
    PNG_PARAMS,
    BopWriter,
    depth_to_uint16,
    encode_mask_png,
    encode_png,
)
from prgcn_modules.data.noise import DepthNoiseConfig, add_depth_noise
from prgcn_modules.data.render import RayCastRenderer, TablePlane, random_light

WIDTH, HEIGHT, OBJECTS = 640, 480, 4


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (the worker processes)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _fsync_ms(folder: str | None) -> float:
    """Milliseconds per write-and-fsync of a small file in ``folder``."""
    with tempfile.NamedTemporaryFile(dir=folder) as handle:
        started = time.perf_counter()
        for _ in range(20):
            handle.write(b"x" * 4096)
            handle.flush()
            os.fsync(handle.fileno())
        return 1000 * (time.perf_counter() - started) / 20


def run(scenes: int, frames_per_scene: int, workers: int, folder: str | None) -> dict[str, float]:
    """One end-to-end generation; wall and CPU seconds, set-up, load averages."""
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(dir=folder) as scratch:
        load_before = os.getloadavg()[0]
        cpu = _cpu_seconds()
        started = time.perf_counter()
        synth.generate_dataset(
            Path(scratch) / "synth",
            num_scenes=scenes,
            frames_per_scene=frames_per_scene,
            seed=0,
            objects_per_frame=OBJECTS,
            width=WIDTH,
            height=HEIGHT,
            split_fraction=0.25,
            workers=workers,
            progress=False,
            timings=timings,
        )
        timings["wall"] = time.perf_counter() - started
        timings["cpu"] = _cpu_seconds() - cpu
        timings["load_before"], timings["load_after"] = load_before, os.getloadavg()[0]
        files = [p for p in Path(scratch).rglob("*") if p.is_file()]
        timings["bytes"] = sum(p.stat().st_size for p in files)
    return timings


def worker_startup(workers: int, folder: str | None) -> float:
    """Seconds to start ``workers`` worker processes: a generation of ``workers`` one-frame
    scenes of 64×48 pixels (negligible work) minus its parent's set-up."""
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(dir=folder) as scratch:
        started = time.perf_counter()
        synth.generate_dataset(
            Path(scratch) / "startup",
            num_scenes=workers,
            frames_per_scene=1,
            width=64,
            height=48,
            workers=workers,
            progress=False,
            timings=timings,
        )
        return time.perf_counter() - started - timings.get("setup", 0.0)


class _Clock:
    """Wall and thread-CPU milliseconds per named stage."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._since = (time.perf_counter(), time.thread_time())

    def start(self) -> None:
        self._since = (time.perf_counter(), time.thread_time())

    def tick(self, stage: str) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        self.wall[stage] = self.wall.get(stage, 0.0) + 1000 * (wall - self._since[0])
        self.cpu[stage] = self.cpu.get(stage, 0.0) + 1000 * (cpu - self._since[1])
        self._since = (wall, cpu)


def profile(frames: int, frames_per_scene: int, folder: str | None) -> tuple[_Clock, dict]:
    """The generator's per-frame steps (as in ``synth._SceneGenerator.scene``), serially.

    Rays and shading are split by rendering each frame twice: without colour (rays and
    z-buffer) and with it; shading is the difference.
    """
    meshes, _ = synth._load_models(None)
    renderer = RayCastRenderer(meshes)
    hulls = {o: np.asarray(m.convex_hull.vertices, dtype=np.float64) for o, m in meshes.items()}
    K = synth.default_intrinsics(WIDTH, HEIGHT)
    config = DepthNoiseConfig()
    clock = _Clock()
    last: dict = {}
    with tempfile.TemporaryDirectory(dir=folder) as scratch:
        writer = BopWriter(Path(scratch) / "profile")
        scenes = -(-frames // frames_per_scene)
        warm = synth._make_scene(np.random.default_rng([1, 0]), hulls, OBJECTS)
        R_cw, t_cw = synth._frame_camera(np.random.default_rng(1), warm, hulls, K, WIDTH)
        renderer.render(
            [(p.obj_id, R_cw @ p.R, R_cw @ p.t + t_cw) for p in warm.objects], K, WIDTH, HEIGHT
        )  # builds the acceleration structures
        for index in range(scenes):
            clock.start()
            layout = synth._make_scene(np.random.default_rng([0, index]), hulls, OBJECTS)
            clock.tick("layout and camera")
            for im_id in range(frames_per_scene):
                clock.start()
                rng = np.random.default_rng([0, index, im_id + 1])
                R_cw, t_cw = synth._frame_camera(rng, layout, hulls, K, WIDTH)
                instances = [(p.obj_id, R_cw @ p.R, R_cw @ p.t + t_cw) for p in layout.objects]
                table = TablePlane(rotation=R_cw, translation=t_cw, **layout.table)
                light = random_light(rng)
                clock.tick("layout and camera")
                options = {"light": light, "table": table, "background": layout.background}
                renderer.render(instances, K, WIDTH, HEIGHT, rgb=False, **options)
                clock.tick("rays and z-buffer")
                frame = renderer.render(instances, K, WIDTH, HEIGHT, **options)
                clock.tick("render with shading")
                rgb = synth._sensor_rgb(frame.rgb, rng)
                clock.tick("RGB noise")
                depth = add_depth_noise(frame.depth, rng, config)
                clock.tick("depth noise")
                gt_info = synth._gt_info(frame, depth)
                clock.tick("gt_info")
                writer.write_frame(
                    "train",
                    index,
                    im_id,
                    rgb=rgb,
                    depth=depth,
                    K=K,
                    instances=instances,
                    masks=list(frame.masks),
                    masks_visib=list(frame.masks_visib),
                    gt_info=gt_info,
                )
                clock.tick("write_frame")
                bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
                encode_png(bgr, Path("rgb.png"), "rgb")
                clock.tick("(PNG rgb)")
                encode_png(depth_to_uint16(depth, 1.0), Path("depth.png"))
                clock.tick("(PNG depth)")
                for mask in [*frame.masks, *frame.masks_visib]:
                    encode_mask_png(mask, Path("mask.png"))
                clock.tick("(PNG masks)")
                last = {
                    "rgb": bgr,
                    "depth": depth_to_uint16(depth, 1.0),
                    "mask": frame.masks_visib[0],
                }
                clock.start()
            writer.finish_scene("train", index)
            clock.tick("finish_scene (sync, JSON)")
    for table in (clock.wall, clock.cpu):
        table["shading"] = table.pop("render with shading") - table["rays and z-buffer"]
    clock.frames = scenes * frames_per_scene  # type: ignore[attr-defined]
    return clock, last


def png_table(images: dict) -> None:
    C, S, F = cv2.IMWRITE_PNG_COMPRESSION, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_FILTER
    options = {
        "OpenCV default (1, RLE, sub)": [],
        "level 0 (stored)": [C, 0],
        "level 1": [C, 1],
        "level 1, up filter": [C, 1, F, cv2.IMWRITE_PNG_FILTER_UP],
        "RLE, no filter": [S, cv2.IMWRITE_PNG_STRATEGY_RLE, F, cv2.IMWRITE_PNG_FILTER_NONE],
        "level 3": [C, 3],
    }
    print("\n| PNG | settings | ms | KiB |")
    print("|---|---|---:|---:|")
    for kind, image in images.items():
        if kind == "mask":
            image = image.view(np.uint8) * np.uint8(255)
        chosen = [k for k, v in options.items() if v == list(PNG_PARAMS[kind])]
        for name, params in options.items():
            best, size = np.inf, 0
            for _ in range(5):
                started = time.perf_counter()
                ok, buffer = cv2.imencode(".png", image, params)
                best = min(best, time.perf_counter() - started)
                size = buffer.size
            mark = " **(written)**" if name in chosen else ""
            print(f"| {kind} | {name}{mark} | {1000 * best:.2f} | {size / 1024:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--frames-per-scene", type=int, default=10)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--dir", default=None, help="where to write (default: system temp)")
    parser.add_argument("--profile-frames", type=int, default=20)
    parser.add_argument("--png", action="store_true", help="also compare PNG settings")
    args = parser.parse_args()
    frames = args.scenes * args.frames_per_scene
    where = args.dir or tempfile.gettempdir()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()

    print(f"## Synthetic generator: {WIDTH}×{HEIGHT}, {OBJECTS} objects\n")
    print(
        f"{cores} cores, load average {os.getloadavg()[0]:.1f} at the start; output in "
        f"{where} ({_fsync_ms(args.dir):.2f} ms per fsync).\n"
    )
    results = {w: run(args.scenes, args.frames_per_scene, w, args.dir) for w in args.workers}
    startup = {w: worker_startup(w, args.dir) for w in args.workers if w > 1}

    print(f"End to end, {frames} frames ({args.scenes} scenes):\n")
    print(
        "| workers | frames/s | frames/s excl. set-up | CPU ms/frame | set-up s | "
        "worker start-up s | MB/frame | load before → after |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    for workers, t in results.items():
        setup = t.get("setup", 0.0) + startup.get(workers, 0.0)
        start = f"{startup[workers]:.2f}" if workers in startup else "–"
        print(
            f"| {workers} | {frames / t['wall']:.1f} | {frames / max(t['wall'] - setup, 1e-9):.1f} "
            f"| {1000 * t['cpu'] / frames:.0f} | {t.get('setup', 0.0):.2f} | {start} "
            f"| {t['bytes'] / frames / 1e6:.2f} | {t['load_before']:.1f} → {t['load_after']:.1f} |"
        )
    print(
        "\n'excl. set-up' leaves out the parent's set-up (models, camera) and, for several "
        "workers, their start-up measured separately (so it is an estimate); CPU counts "
        "every thread of the parent and the workers, set-up and start-up included."
    )

    clock, images = profile(args.profile_frames, args.frames_per_scene, args.dir)
    n = clock.frames  # type: ignore[attr-defined]
    main_stages = [
        "layout and camera",
        "rays and z-buffer",
        "shading",
        "RGB noise",
        "depth noise",
        "gt_info",
    ]
    writer_stages = ["write_frame", "finish_scene (sync, JSON)"]
    print(f"\nStage profile, {n} frames one after another (ms per frame):\n")
    print("| stage | thread | wall | CPU |")
    print("|---|---|---:|---:|")
    for stage in main_stages:
        print(f"| {stage} | main | {clock.wall[stage] / n:.1f} | {clock.cpu[stage] / n:.1f} |")
    for stage in writer_stages:
        print(f"| {stage} | writer | {clock.wall[stage] / n:.1f} | {clock.cpu[stage] / n:.1f} |")
    for stage in ("(PNG rgb)", "(PNG depth)", "(PNG masks)"):
        print(
            f"| {stage[1:-1]}, part of write_frame | writer | {clock.wall[stage] / n:.1f} "
            f"| {clock.cpu[stage] / n:.1f} |"
        )
    main_cpu = sum(clock.cpu[s] for s in main_stages) / n
    writer_cpu = sum(clock.cpu[s] for s in writer_stages) / n
    print(
        f"| **main thread** | | {sum(clock.wall[s] for s in main_stages) / n:.1f} "
        f"| {main_cpu:.1f} |"
    )
    print(
        f"| **writer thread** | | {sum(clock.wall[s] for s in writer_stages) / n:.1f} "
        f"| {writer_cpu:.1f} |"
    )
    print(
        f"\nFrom the CPU column: one process (main and writer threads on 2 free cores) is "
        f"bounded by ≈ {1000 / max(main_cpu, writer_cpu):.0f} frames/s, 2 processes by "
        f"≈ {2000 / (main_cpu + writer_cpu):.0f} frames/s (before the GIL and start-up)."
    )
    if args.png:
        png_table(images)


if __name__ == "__main__":
    main()
