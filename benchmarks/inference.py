"""Per-object inference time of PR-GCN on CPU: the paper's Table 4 rows and more.

    python benchmarks/inference.py            # the full run (a few minutes on 2 cores)
    python benchmarks/inference.py --quick    # a fast smoke run: few repeats, no B = 32 memory

Setting: the Linemod configuration (N = 100 raw points, M = 512 refined, k = 30, 13 objects),
a 160 × 160 RGB crop, ``torch.set_num_threads(2)``, eval mode under ``torch.inference_mode``.
Rows (the paper's Table 4 measured PR 8 ms, PE 30 ms and the full pipeline 68 ms, with
segmentation, on a GTX 1080 Ti; the goal here is the same numbers on 2 CPU cores):

- PR: PRN, raw cloud → refined cloud;
- PE: MMF-GCN + pose heads + the most-confident selection, given texture features and the
  refined cloud;
- texture: the PSPNet-ResNet18 texture encoder at the chosen pixels (``forward_at``);
- full: ``PRGCN.forward`` end to end (all input checks included);
- each in fp32 and under ``torch.autocast("cpu", dtype=torch.bfloat16)`` (everything in bf16
  where autocast applies); the texture encoder and the full model also with the model's own
  option ``texture_precision="bf16"`` (the same weights; only the texture encoder's
  convolution trunk autocast, the point branches in fp32) — the setting a trained model is
  saved with.

Also: the EdgeConv fast form against its gather-then-convolve twin on MMF-GCN's layer shapes;
throughput at B = 32; peak memory; the pose difference of each bf16 path against fp32 (the
same weights — untrained unless ``--checkpoint``: it measures what bf16 rounding does to the
selected pose, not accuracy); achieved GFLOP/s of each part (``torch.utils.flop_counter``:
matmuls and convolutions) against the fp32 matmul rate measured in the same process.

Times are medians over repeats after warm-up calls. Peak memory is the growth of the
resident set over one call, in a fresh subprocess per case: after the model and inputs are
built and a warm-up call has run, the kernel's peak-RSS mark is reset
(``/proc/self/clear_refs``) and ``VmHWM − VmRSS`` is read after the call; it sees every
allocator (torch's, numpy's, pykdtree's).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

from prgcn_modules.nn import PRGCN, EdgeConv
from prgcn_modules.nn.heads import select_best
from prgcn_modules.ops import knn_graph, quaternion_to_matrix

THREADS = 2
CROP = 160
NUM_OBJECTS = 13
GOALS_MS = {"PR (PRN)": 8.0, "PE (MMF-GCN + heads)": 30.0, "full model": 68.0}
FP32, AUTOCAST, TEXTURE_BF16 = "fp32", "bf16 autocast", 'texture_precision="bf16"'


# --------------------------------------------------------------------------------------------
# inputs and timing


def make_inputs(batch: int, *, seed: int = 0, num_objects: int = NUM_OBJECTS):
    """A box-like object 0.6 m in front of the camera, a random crop and pixel choice."""
    gen = torch.Generator().manual_seed(seed)
    extent = torch.tensor([0.08, 0.06, 0.05])
    points = (torch.rand(batch, 100, 3, generator=gen) - 0.5) * extent
    points = (
        points
        + torch.tensor([0.03, -0.02, 0.6])
        + 0.003 * torch.randn(batch, 100, 3, generator=gen)
    )
    rgb = torch.rand(batch, 3, CROP, CROP, generator=gen)
    choose = torch.randint(0, CROP * CROP, (batch, 100), generator=gen)
    obj_index = torch.randint(0, num_objects, (batch,), generator=gen)
    return rgb, choose, points, obj_index


def timings_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> tuple[float, float]:
    """``(median, min)`` wall time in ms. On a shared machine the minimum is the better
    estimate of the uncontended time; the median says how stable it was."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def count_flops(fn: Callable[[], object]) -> int:
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return int(counter.get_total_flops())


def matmul_gflops(dtype: torch.dtype, repeats: int) -> float:
    size = 1024
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    ms = timings_ms(lambda: a @ b, repeats, warmup=3)[1]
    return 2 * size**3 / (ms * 1e-3) / 1e9


def autocast(bf16: bool):
    if bf16:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def build_model(checkpoint: str | None = None) -> PRGCN:
    """The Linemod-configuration PRGCN: seeded random weights, or a trained checkpoint
    written by ``prgcn train`` (:func:`prgcn_modules.engine.build.load_trained_model`)."""
    if checkpoint:
        from prgcn_modules.engine.build import load_trained_model

        return load_trained_model(checkpoint)[0].eval()
    torch.manual_seed(0)
    return PRGCN(NUM_OBJECTS).eval()


def with_texture_precision(model: PRGCN, precision: str) -> PRGCN:
    """The same weights, built with ``texture_precision=precision`` (the config option)."""
    config = dataclasses.replace(model.config, texture_precision=precision)
    twin = PRGCN.from_config(config)
    twin.load_state_dict(model.state_dict())
    return twin.eval()


def variants(model: PRGCN) -> dict[str, tuple[PRGCN, bool]]:
    """``{label: (model, autocast everything)}``: fp32, bf16 autocast, texture-only bf16."""
    fp32 = (
        model if model.config.texture_precision == "fp32" else with_texture_precision(model, "fp32")
    )
    return {
        FP32: (fp32, False),
        AUTOCAST: (fp32, True),
        TEXTURE_BF16: (with_texture_precision(model, "bf16"), False),
    }


def part_functions(
    model: PRGCN, inputs, bf16: bool, grad_mode=torch.inference_mode
) -> dict[str, Callable[[], object]]:
    """The four timed parts; ``grad_mode`` is ``torch.no_grad`` for the FLOP counter (its
    module tracker cannot run under inference mode)."""
    rgb, choose, points, obj_index = inputs
    with grad_mode(), autocast(bf16):
        texture = model.texture_features(rgb, choose).to(points.dtype)
        refined = model.prn(points).fine

    def pr():
        with grad_mode(), autocast(bf16):
            return model.prn(points)

    def pe():
        with grad_mode(), autocast(bf16):
            fused = model.fusion(points, texture, refined)
            return select_best(*model.head(fused, points, obj_index))

    def tex():
        with grad_mode(), autocast(bf16):
            return model.texture_features(rgb, choose)

    def full():
        with grad_mode(), autocast(bf16):
            return model(rgb, choose, points, obj_index)

    return {
        "PR (PRN)": pr,
        "PE (MMF-GCN + heads)": pe,
        "texture encoder": tex,
        "full model": full,
    }


# --------------------------------------------------------------------------------------------
# sections


def section_parts(models, repeats, matmul_rate):
    inputs = make_inputs(1, num_objects=models[FP32][0].num_objects)
    rows = []
    results = {}
    for precision, (model, bf16) in models.items():
        counted = part_functions(model, inputs, bf16, grad_mode=torch.no_grad)
        for name, fn in part_functions(model, inputs, bf16).items():
            if precision == TEXTURE_BF16 and name not in ("texture encoder", "full model"):
                continue  # the point branches are the fp32 rows
            median, best = timings_ms(fn, repeats)
            flops = count_flops(counted[name])
            results[(name, precision)] = best
            rows.append((name, precision, median, best, flops))
    print("\n## Per-object inference, B = 1 (Linemod configuration, 160×160 crop)\n")
    print(
        f"fp32 matmul rate measured here: {matmul_rate:.0f} GFLOP/s (1024² @ 1024², "
        f"{torch.get_num_threads()} threads). GFLOP/s use the minimum time.\n"
    )
    print("| part | precision | ms median | ms min | goal | GFLOP | GFLOP/s | % of matmul |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for name, precision, median, best, flops in rows:
        goal = GOALS_MS.get(name)
        goal_text = f"≤ {goal:.0f} {'✓' if best <= goal else '✗'}" if goal else "—"
        rate = flops / (best * 1e-3) / 1e9
        print(
            f"| {name} | {precision} | {median:.1f} | {best:.1f} | {goal_text} | "
            f"{flops / 1e9:.3f} | {rate:.1f} | {100 * rate / matmul_rate:.0f} % |"
        )
    return results


def section_edgeconv(repeats):
    print(
        "\n## EdgeConv fast form vs gather-then-convolve (MMF-GCN layers, B = 1, N = 100, "
        "k = 30, eval)\n"
    )
    print("| layer | fast ms (min) | gather ms (min) | speed-up |")
    print("|---|---:|---:|---:|")
    torch.manual_seed(0)
    points = torch.randn(1, 100, 3)
    idx = knn_graph(points, 30, include_self=True)
    for c_in, c_out in ((35, 64), (64, 128), (128, 256), (3, 64)):
        layer = EdgeConv(c_in, c_out).eval()
        features = torch.randn(1, 100, c_in)
        with torch.inference_mode():
            fast = timings_ms(lambda: layer(features, idx=idx), repeats * 4)[1]  # noqa: B023
            naive = timings_ms(
                lambda: layer.forward_naive(features, idx=idx),  # noqa: B023
                repeats * 4,
            )[1]
        print(f"| {c_in} → {c_out} | {fast:.3f} | {naive:.3f} | {naive / fast:.1f}× |")


def angle_deg(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    cos = ((r1.transpose(-1, -2) @ r2).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))


def section_throughput_and_bf16(models, repeats):
    inputs = make_inputs(32, seed=1, num_objects=models[FP32][0].num_objects)
    rgb, choose, points, obj_index = inputs
    print("\n## Throughput, B = 32, and the bf16 paths' pose difference\n")
    print("| precision | ms per batch (min) | objects / s | ms per object |")
    print("|---|---:|---:|---:|")
    outputs = {}
    for precision, (model, bf16) in models.items():

        def call(model=model, bf16=bf16):
            with torch.inference_mode(), autocast(bf16):
                return model(rgb, choose, points, obj_index)

        ms = timings_ms(call, max(3, repeats // 4), warmup=1)[1]
        outputs[precision] = call()
        print(f"| {precision} | {ms:.0f} | {32e3 / ms:.0f} | {ms / 32:.1f} |")
    for precision in (AUTOCAST, TEXTURE_BF16):
        pose_difference(outputs[FP32], outputs[precision], precision)


def pose_difference(ref, low, precision: str) -> None:
    """Tables of what a bf16 path changes in the poses of the fp32 path (same weights)."""
    rows = torch.arange(ref.confidence.shape[0])
    chosen = ref.confidence.argmax(1)
    r_ref = quaternion_to_matrix(ref.point_quaternions.float())
    r_low = quaternion_to_matrix(low.point_quaternions.float())
    t_ref, t_low = ref.point_translations.float(), low.point_translations.float()
    same_choice = (low.confidence.float().argmax(1) == chosen).float().mean()
    print(f"\n{precision} against fp32, the same weights, {len(rows)} objects:\n")
    print("| quantity | median | max |")
    print("|---|---:|---:|")
    for label, values in (
        (
            "fp32's chosen hypothesis: rotation difference (deg)",
            angle_deg(r_ref[rows, chosen], r_low[rows, chosen]),
        ),
        (
            "fp32's chosen hypothesis: translation difference (mm)",
            1e3 * (t_ref[rows, chosen] - t_low[rows, chosen]).norm(dim=-1),
        ),
        ("every hypothesis: rotation difference (deg)", angle_deg(r_ref, r_low).flatten()),
        (
            "every hypothesis: translation difference (mm)",
            1e3 * (t_ref - t_low).norm(dim=-1).flatten(),
        ),
        (
            "every hypothesis: confidence difference",
            (ref.confidence.float() - low.confidence.float()).abs().flatten(),
        ),
        (
            "returned pose: rotation difference (deg)",
            angle_deg(ref.rotation.float(), low.rotation.float()),
        ),
        (
            "returned pose: translation difference (mm)",
            1e3 * (ref.translation.float() - low.translation.float()).norm(dim=-1),
        ),
    ):
        print(f"| {label} | {values.median():.3f} | {values.max():.3f} |")
    spread = (ref.confidence.amax(1) - ref.confidence.amin(1)).median()
    print(
        f"\n{precision} picks the same hypothesis as fp32 for {100 * float(same_choice):.0f} % of "
        f"the objects; the median spread of the fp32 confidences over an object's points is "
        f"{float(spread):.4f} (untrained weights give near-uniform confidences, so the "
        "argmax flips between near-equal hypotheses; run with --checkpoint for a trained "
        "model's numbers)."
    )


# --------------------------------------------------------------------------------------------
# against a plain ResNet-18


RESNET_GOAL = 3.8  # the learning issue's goal: the full model within 3.8x a plain ResNet-18


def plain_resnet18() -> torch.nn.Module:
    """torchvision's plain ResNet-18 classifier (output stride 32, average pool, 1000-way fc),
    built from this library's backbone: the reference every CPU user can picture."""
    from prgcn_modules.nn.resnet import ResNet18Backbone

    torch.manual_seed(0)
    return torch.nn.Sequential(
        ResNet18Backbone(output_stride=32),
        torch.nn.AdaptiveAvgPool2d(1),
        torch.nn.Flatten(),
        torch.nn.Linear(512, 1000),
    ).eval()


def section_resnet_ratio(models, repeats) -> dict[str, float]:
    """The full model at B = 1 against a plain ResNet-18 on the same 160² crop, timed
    round-robin (one call of each in turn, so load from other jobs falls on all alike)."""
    inputs = make_inputs(1, num_objects=models[FP32][0].num_objects)
    resnet = plain_resnet18()
    rgb = inputs[0]
    calls = {"plain ResNet-18 (fp32)": lambda: resnet(rgb)}
    for precision, (model, bf16) in models.items():
        calls[f"full model ({precision})"] = part_functions(model, inputs, bf16)["full model"]
    with torch.inference_mode():
        for fn in calls.values():
            for _ in range(3):
                fn()
        times: dict[str, list[float]] = {name: [] for name in calls}
        for _ in range(repeats):
            for name, fn in calls.items():
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
    reference = "plain ResNet-18 (fp32)"
    print("\n## The full model against a plain ResNet-18 (B = 1, 160×160, round-robin)\n")
    print("| call | ms median | ms min | × ResNet-18 (median) | × ResNet-18 (min) |")
    print("|---|---:|---:|---:|---:|")
    ratios = {}
    for name, values in times.items():
        median, best = 1e3 * statistics.median(values), 1e3 * min(values)
        ref_median = 1e3 * statistics.median(times[reference])
        ref_best = 1e3 * min(times[reference])
        ratios[name] = median / ref_median
        print(
            f"| {name} | {median:.1f} | {best:.1f} | {median / ref_median:.2f} | "
            f"{best / ref_best:.2f} |"
        )
    default = f"full model ({models_default_label(models)})"
    print(
        f"\ngoal: the default full PR-GCN within {RESNET_GOAL}× a plain ResNet-18: "
        f"{ratios[default]:.2f}× ({'met' if ratios[default] <= RESNET_GOAL else 'not met'}; "
        f"the {default} row)"
    )
    return ratios


def models_default_label(models) -> str:
    """The label of the variant the model's own config runs (PRGCN's default texture path)."""
    import inspect

    default_precision = inspect.signature(PRGCN).parameters["texture_precision"].default
    return TEXTURE_BF16 if default_precision == "bf16" else FP32


# --------------------------------------------------------------------------------------------
# peak memory, one subprocess per case


def _memory_case(name: str, checkpoint: str | None, threads: int) -> None:
    torch.set_num_threads(threads)
    batch, bf16, texture = {
        "full-b1-fp32": (1, False, "fp32"),
        "full-b32-fp32": (32, False, "fp32"),
        "full-b32-bf16": (32, True, "fp32"),
        "full-b32-texture-bf16": (32, False, "bf16"),
    }[name]
    model = with_texture_precision(build_model(checkpoint), texture)
    rgb, choose, points, obj_index = make_inputs(batch, num_objects=model.num_objects)

    def call():
        with torch.inference_mode(), autocast(bf16):
            return model(rgb, choose, points, obj_index)

    def status_kb() -> dict[str, int]:
        fields = dict(
            line.split(":", 1)
            for line in open("/proc/self/status").read().splitlines()
            if ":" in line
        )
        return {key: int(fields[key].split()[0]) for key in ("VmHWM", "VmRSS")}

    def reset_peak() -> None:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")  # the peak-RSS mark back to the current RSS

    result: dict[str, object] = {}
    try:
        for label in ("first_call_mb", "steady_mb"):  # the cold call, then a warm one
            reset_peak()
            before = status_kb()["VmRSS"]
            call()
            result[label] = max(0, status_kb()["VmHWM"] - before) / 1024
        result["how"] = "VmHWM after clear_refs − VmRSS before the call"
        result["rss_mb"] = status_kb()["VmRSS"] / 1024
    except OSError:
        import resource

        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        call()
        grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
        result.update(
            first_call_mb=grown / 1024,
            steady_mb=float("nan"),
            how="ru_maxrss growth",
            rss_mb=float("nan"),
        )
    result["params_mb"] = sum(p.numel() * p.element_size() for p in model.parameters()) / 2**20
    print(json.dumps(result))


def section_memory(quick: bool, checkpoint: str | None, threads: int):
    cases = ["full-b1-fp32"]
    if not quick:
        cases += ["full-b32-fp32", "full-b32-bf16", "full-b32-texture-bf16"]
    print("\n## Peak memory of a forward call (fresh process per case)\n")
    print(
        "| case | first call: peak growth (MiB) | warm call: peak growth (MiB) | "
        "process RSS after (MiB) | weights (MiB) |"
    )
    print("|---|---:|---:|---:|---:|")
    how = ""
    for name in cases:
        result = subprocess.run(
            [sys.executable, __file__, "--memory-case", name],
            capture_output=True,
            text=True,
            check=True,
        )
        data = json.loads(result.stdout.strip().splitlines()[-1])
        how = data["how"]
        print(
            f"| {name} | {data['first_call_mb']:.1f} | {data['steady_mb']:.1f} | "
            f"{data['rss_mb']:.0f} | {data['params_mb']:.1f} |"
        )
    print(
        f"\n(method: {how}; the first call includes one-time allocations such as oneDNN's "
        "primitive caches)"
    )


# --------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few repeats, fewer cases")
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats per case")
    parser.add_argument("--checkpoint", default=None, help="a trained PRGCN checkpoint")
    parser.add_argument(
        "--threads", type=int, default=THREADS, help="torch threads (the goal is set for 2)"
    )
    parser.add_argument("--memory-case", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_case:
        _memory_case(args.memory_case, args.checkpoint, args.threads)
        return
    torch.set_num_threads(args.threads)
    repeats = args.repeats or (5 if args.quick else 30)
    print("# PR-GCN inference benchmark\n")
    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} threads, repeats {repeats}"
    )
    matmul_rate = matmul_gflops(torch.float32, repeats)
    bf16_rate = matmul_gflops(torch.bfloat16, repeats)
    print(f"matmul 1024³: fp32 {matmul_rate:.0f} GFLOP/s, bf16 {bf16_rate:.0f} GFLOP/s")
    models = variants(build_model(args.checkpoint))
    print("weights:", args.checkpoint or "random (seed 0), untrained")
    results = section_parts(models, repeats, matmul_rate)
    section_resnet_ratio(models, repeats)
    section_edgeconv(repeats)
    section_throughput_and_bf16(models, repeats)
    section_memory(args.quick, args.checkpoint, args.threads)
    full = {precision: results[("full model", precision)] for precision in models}
    best = min(full.values())
    print(
        "\nfull model, B = 1 (min): "
        + ", ".join(f"{precision} {ms:.1f} ms" for precision, ms in full.items())
        + f" (goal ≤ {GOALS_MS['full model']:.0f} ms: {'met' if best <= 68 else 'not met'}"
        " by the best path)"
    )
    if not all(math.isfinite(ms) for ms in full.values()):
        raise SystemExit("non-finite timing")


if __name__ == "__main__":
    main()
