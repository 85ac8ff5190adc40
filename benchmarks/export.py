"""PR-GCN exported: export time, exported vs eager outputs, onnxruntime vs eager latency.

    python benchmarks/export.py            # the paper's Linemod sizes, 2 threads
    python benchmarks/export.py --quick    # tiny model, few repeats (a smoke run)

Setting as benchmarks/inference.py: N = 100 raw points, M = 512 refined, k = 30, 13 objects,
a 160 × 160 crop, ``torch.set_num_threads(2)`` and onnxruntime with 2 intra-op threads,
seeded random weights, eval mode. One process measures: the seconds of ``torch.export``
(``export_program``) and of the ONNX conversion; the largest absolute difference of every
output against eager on new inputs (B = 1 and B = 4, which the example's B = 2 did not have);
eager (``torch.inference_mode``), the ``.pt2`` program and onnxruntime at B = 1, as the median
and the minimum of repeated calls, interleaved so that a shared machine's load hits them alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from prgcn_modules import export as ex
from prgcn_modules.nn import PRGCN

THREADS = 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    torch.set_num_threads(THREADS)
    torch.manual_seed(0)
    if args.quick:
        model = PRGCN(3, num_points=16, num_refined=32, num_refined_samples=8, k=4).eval()
        crop, repeats = (32, 32), 5
    else:
        model, crop, repeats = PRGCN(13).eval(), (160, 160), args.repeats
    inputs = ex.example_inputs(model, 2, crop_size=crop)
    folder = Path(tempfile.mkdtemp(prefix="prgcn-export-bench-"))

    start = time.perf_counter()
    ex.export_program(model, inputs)
    export_s = time.perf_counter() - start
    pt2 = ex.save_export(model, folder / "model.pt2", inputs=inputs)
    onnx = ex.save_export(model, folder / "model.onnx", inputs=inputs)
    run = {"pt2": ex.load_export(pt2.path), "onnx": _onnx_runner(onnx.path)}

    diffs = {}
    for batch in (1, 4):
        new = ex.example_inputs(model, batch, seed=100 + batch, crop_size=crop)
        with torch.inference_mode():
            want = ex.flatten_outputs(model(*new.values()))
        for kind, fn in run.items():
            got = fn(**new)
            diffs[f"{kind} B={batch}"] = max(
                float((got[name] - want[name]).abs().max()) for name in want
            )
    one = ex.example_inputs(model, 1, seed=7, crop_size=crop)

    def eager():
        with torch.inference_mode():
            model(*one.values())

    calls = {
        "eager": eager,
        "pt2": lambda: run["pt2"](**one),
        "onnxruntime": lambda: run["onnx"](**one),
    }
    for fn in calls.values():  # warm-up
        fn()
        fn()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, fn in calls.items():
            start = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - start))
    result = {
        "model": "tiny" if args.quick else "Linemod sizes (N=100, M=512, k=30, 13 objects)",
        "crop": list(crop),
        "torch_export_s": round(export_s, 2),
        "save_pt2_s": round(pt2.seconds, 2),
        "save_onnx_s (export + conversion)": round(onnx.seconds, 2),
        "max_abs_diff_vs_eager": diffs,
        "B1_latency_ms (median, min)": {
            name: [round(statistics.median(v), 2), round(min(v), 2)] for name, v in times.items()
        },
        "threads": THREADS,
        "torch": torch.__version__,
    }
    print(json.dumps(result, indent=2))
    return 0


def _onnx_runner(path: Path):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = THREADS
    options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(
        str(path), options, providers=["CPUExecutionProvider"]
    )
    names = [o.name for o in session.get_outputs()]

    def run(**inputs):
        values = session.run(names, {k: v.numpy() for k, v in inputs.items()})
        return {n: torch.from_numpy(v) for n, v in zip(names, values, strict=True)}

    return run


if __name__ == "__main__":
    sys.exit(main())
