"""The bad-input table of docs/benchmarks.md: every mutation of ``tests/fuzz/mutations.py``,
enumerated (not drawn), through the reader and the samples, each outcome judged by its oracle.

    python benchmarks/bad_inputs.py [--lmo ../shared/data/bop/lmo] [--dir D] [--limit N]

Rows:

1. JSON fields of a generated dataset (1 test scene of 2 frames, 3 objects, 160×120, depth,
   masks, gt_info), through to the samples: every field of camera.json, of the first image
   (first instance) of scene_camera.json / scene_gt.json / scene_gt_info.json and of every
   object of models_info.json, × every mutation kind that applies to it (``kinds_for``), on
   the first and on the last element of a vector.
2. The same on the real LM-O subset, opened (it has no depth: no samples; the meshes are
   loaded for a models_info.json mutation).
3. The × 1000 and ÷ 1000 unit errors among rows 1 and 2 (also counted there).
4. Images: rgb, depth, mask, mask_visib × ``IMAGE_KINDS``.
5. Cross-checks: a 0/1 mask, an anti-aliased one, an inverted one, a depth PNG in another
   unit, an image of another size than camera.json, a PNG beside a JPEG of one image, a JSON
   key written twice, an instance listed twice.
6. Meshes × ``MESH_KINDS``.
7. What ``prgcn infer`` reads: rgb, depth and mask files × ``IMAGE_KINDS``, ``.npy`` depths
   (shapes × dtypes × values), camera strings and camera files (:func:`infer_inputs`).

Outcomes (``tests/fuzz/mutations.py``): *refused* (the library's error, naming the file and
the mutated key), *skipped* (more instances skipped than in the untouched dataset, each
counted with a reason), *accepted* (opened; every value physically possible and as the file
says; for images, one of the documented conversions), *silent* (accepted with a NaN, an
impossible value, a value unlike the file's, or a mutation that must be refused), *raw* (any
other exception), *unnamed* (refused without naming the file and key). The goal: 0 silent,
0 raw, 0 unnamed. Prints the markdown table; docs/benchmarks.md holds its output.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fuzz"))

from mutations import (  # noqa: E402
    CAMERA_FILES,
    CAMERA_STRINGS,
    DEPTH_ARRAY_DTYPES,
    DEPTH_ARRAY_FILLS,
    DEPTH_ARRAY_SHAPES,
    IMAGE_KINDS,
    JSON_FILES,
    MESH_KINDS,
    FieldMutation,
    check_invariants,
    depth_array,
    field_paths,
    generate_fuzz_dataset,
    infer_input_outcome,
    judge,
    kinds_for,
    must_refuse,
    mutate_image,
    mutate_mesh,
    mutation_bytes,
    names_file_and_key,
    run_pipeline,
    scene_files,
    shadow,
)

FILES = JSON_FILES
IMAGES = {
    "rgb": "test/000000/rgb/000000.png",
    "depth": "test/000000/depth/000000.png",
    "mask": "test/000000/mask/000000_000000.png",
    "mask_visib": "test/000000/mask_visib/000000_000000.png",
}
UNIT_ROW = "× 1000 / ÷ 1000 unit errors (of the two rows above)"
OUTCOMES = ("refused", "skipped", "accepted", "silent", "raw", "unnamed")


def _cache_meshes() -> None:
    """Load each mesh file once (a shadow links the same file for every mutation)."""
    import prgcn_modules.data.bop as bop

    real, cache = bop.load_mesh, {}

    def cached(path):
        key = Path(path).resolve()
        if key not in cache:
            cache[key] = real(path)
        return cache[key]

    bop.load_mesh = cached


def _value(data, path):
    for key in path:
        data = data[key]
    return data


def field_mutations(root: Path) -> list[FieldMutation]:
    """Every field × kind × (first, last element) of the five JSON files of ``root``."""
    out = []
    for name in FILES:
        file = scene_files(root)[name]
        data = json.loads((root / file).read_text())
        for path in field_paths(file, data):
            value = _value(data, path)
            elements = (0, -1) if isinstance(value, list) and len(value) > 1 else (0,)
            for kind in kinds_for(value):
                for element in elements:
                    out.append(FieldMutation(file, path, kind, element))
    return list(dict.fromkeys(out))


def judge_field(root: Path, mutation: FieldMutation, baseline, scratch: Path, **options) -> str:
    with tempfile.TemporaryDirectory(dir=scratch) as folder:
        mutated = shadow(root, Path(folder) / "d", {mutation.file: mutation_bytes(root, mutation)})
        try:
            outcome = judge(run_pipeline(mutated, **options), baseline)
        except Exception:  # noqa: BLE001 - a raw exception is what this counts
            return "raw"
        if outcome.kind == "refused":
            return "refused" if names_file_and_key(outcome.error, mutation) else "unnamed"
        if must_refuse(mutation) or check_invariants(outcome, mutated):
            return "silent"
        if outcome.kind == "skipped" and not outcome.reasons:
            return "silent"
        return outcome.kind


def judge_file(root: Path, relative: str, data: bytes | None, baseline, allowed, scratch: Path):
    """An image or mesh mutation: ``allowed`` is the set of documented outcomes."""
    with tempfile.TemporaryDirectory(dir=scratch) as folder:
        mutated = shadow(root, Path(folder) / "d", {relative: data})
        try:
            outcome = judge(run_pipeline(mutated), baseline)
        except Exception:  # noqa: BLE001
            return "raw"
        name = Path(relative).name
        if outcome.kind == "refused":
            return "refused" if name in outcome.error else "unnamed"
        if check_invariants(outcome, mutated) or outcome.kind not in allowed:
            return "silent"
        if outcome.kind == "skipped" and not outcome.reasons:
            return "silent"
        return outcome.kind


def cross_checks(root: Path) -> dict[str, tuple[str, bytes | None, dict[str, bytes]]]:
    """Hand-made mutations of the physical cross-checks: ``name: (file, bytes, extra)``."""
    mask_path = root / IMAGES["mask_visib"]
    mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)

    def png(image) -> bytes:
        return cv2.imencode(".png", image)[1].tobytes()

    soft = mask.copy()
    rows, cols = np.nonzero(mask)
    soft[rows[: len(rows) // 3], cols[: len(cols) // 3]] = 128
    depth = cv2.imread(str(root / IMAGES["depth"]), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imread(str(root / IMAGES["rgb"]))
    gt_file = scene_files(root)["scene_gt.json"]
    gt = json.loads((root / gt_file).read_text())
    gt["0"].append(gt["0"][0])
    info_file = scene_files(root)["scene_gt_info.json"]
    info = json.loads((root / info_file).read_text())
    info["0"].append(info["0"][0])
    camera = (root / "camera.json").read_text()
    return {
        "mask 0/1": (IMAGES["mask_visib"], png((mask > 0).astype(np.uint8)), {}),
        "mask anti-aliased": (IMAGES["mask_visib"], png(soft), {}),
        "mask inverted": (IMAGES["mask_visib"], png(255 - mask), {}),
        "depth x2 (another unit)": (
            IMAGES["depth"],
            png(np.minimum(depth.astype(np.int64) * 2, 65535).astype(np.uint16)),
            {},
        ),
        "depth /2": (IMAGES["depth"], png((depth // 2).astype(np.uint16)), {}),
        "rgb of another size": (IMAGES["rgb"], png(cv2.resize(rgb, (150, 110))), {}),
        "a jpg beside the png": (
            "test/000000/rgb/000000.jpg",
            cv2.imencode(".jpg", rgb)[1].tobytes(),
            {},
        ),
        "a key written twice": (
            "camera.json",
            camera.replace('"fx":', '"fx": 1.0, "fx":', 1).encode(),
            {},
        ),
        "an instance listed twice": (
            gt_file,
            json.dumps(gt).encode(),
            {info_file: json.dumps(info).encode()},
        ),
    }


INFER_ROW = "`prgcn infer` inputs (rgb, depth, mask × 12 kinds; .npy depths; cameras)"


def infer_inputs(synth: Path, scratch: Path, count) -> None:
    """Row 7: what ``prgcn infer`` reads before any model is loaded, each judged by
    ``infer_input_outcome`` (refused naming the file or the camera string, or the documented
    array): rgb, depth and mask files × ``IMAGE_KINDS``, every ``.npy`` depth of
    ``DEPTH_ARRAY_*``, the camera strings (a valid one accepted, every other refused) and the
    camera files (every one refused)."""
    with tempfile.TemporaryDirectory(dir=scratch) as name:
        folder = Path(name)
        for reader, image in (("rgb", "rgb"), ("depth", "depth"), ("mask", "mask_visib")):
            for kind in IMAGE_KINDS:
                path = folder / f"{reader}_{kind}.png"
                data = mutate_image(synth / IMAGES[image], kind)
                if data is not None:
                    path.write_bytes(data)
                count(INFER_ROW, infer_input_outcome(reader, path, path.name), f"{reader} {kind}")
        for shape in DEPTH_ARRAY_SHAPES:
            for dtype in DEPTH_ARRAY_DTYPES:
                for fill in DEPTH_ARRAY_FILLS:
                    path = folder / f"depth_{len(list(folder.iterdir()))}.npy"
                    with np.errstate(invalid="ignore"):
                        np.save(path, depth_array(shape, dtype, fill))
                    outcome = infer_input_outcome("depth", path, path.name)
                    count(INFER_ROW, outcome, f"depth.npy {shape} {dtype} {fill}")
        for text, valid in CAMERA_STRINGS:
            outcome = infer_input_outcome("camera", text, "intrinsics")
            if outcome == "accepted" and not valid or outcome == "refused" and valid:
                outcome = "silent" if not valid else "raw"
            count(INFER_ROW, outcome, f"camera {text!r}")
        for number, content in enumerate(CAMERA_FILES):
            path = folder / f"camera_{number}.json"
            path.write_bytes(content.encode("utf-8", "surrogateescape"))
            outcome = infer_input_outcome("camera", path, path.name)
            count(
                INFER_ROW,
                "silent" if outcome == "accepted" else outcome,
                f"camera file {content!r}",
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lmo", type=Path, default=ROOT.parent / "shared/data/bop/lmo")
    parser.add_argument("--dir", type=Path, default=None, help="scratch folder")
    parser.add_argument("--limit", type=int, default=None, help="at most N mutations per row")
    args = parser.parse_args()
    _cache_meshes()
    scratch = Path(tempfile.mkdtemp(dir=args.dir, prefix="bad-inputs-"))
    synth = generate_fuzz_dataset(scratch / "synth")
    rows: dict[str, Counter] = {}
    started = time.perf_counter()

    def count(row: str, outcome: str, what: str) -> None:
        rows.setdefault(row, Counter())[outcome] += 1
        if outcome in ("silent", "raw", "unnamed") or (outcome == "accepted" and "000" in what):
            print(f"  {outcome}: {row}: {what}", file=sys.stderr)

    unit_kinds = ("times_1000", "divided_1000")
    synth_base = run_pipeline(synth)
    for mutation in field_mutations(synth)[: args.limit]:
        outcome = judge_field(synth, mutation, synth_base, scratch)
        count("JSON fields, generated dataset, through to samples", outcome, mutation.describe())
        if mutation.kind in unit_kinds:
            count(UNIT_ROW, outcome, mutation.describe())
    if args.lmo.is_dir():
        lmo_base = run_pipeline(args.lmo, preset="lmo", samples=False, meshes=False)
        for mutation in field_mutations(args.lmo)[: args.limit]:
            meshes = mutation.file.endswith("models_info.json")
            options = {"preset": "lmo", "samples": False, "meshes": meshes}
            outcome = judge_field(args.lmo, mutation, lmo_base, scratch, **options)
            count("JSON fields, real LM-O copy, opened", outcome, mutation.describe())
            if mutation.kind in unit_kinds:
                count(UNIT_ROW, outcome, mutation.describe())
    sys.path.insert(0, str(ROOT / "tests" / "fuzz"))
    from test_bop_images_fuzz import EXPECTED

    for image, relative in sorted(IMAGES.items()):
        for kind in IMAGE_KINDS:
            default = {"accepted"} if image == "mask" else {"refused", "skipped"}
            allowed = EXPECTED.get((image, kind), default)
            data = mutate_image(synth / relative, kind)
            outcome = judge_file(synth, relative, data, synth_base, allowed, scratch)
            count("images (rgb, depth, mask, mask_visib × 12 kinds)", outcome, f"{image} {kind}")
    for name, (relative, data, extra) in cross_checks(synth).items():
        with tempfile.TemporaryDirectory(dir=scratch) as folder:
            mutated = shadow(synth, Path(folder) / "d", {relative: data, **extra})
            try:
                outcome = judge(run_pipeline(mutated), synth_base)
                kind = outcome.kind
                if kind == "refused" and Path(relative).name not in outcome.error:
                    kind = "unnamed"
                elif kind == "accepted" or check_invariants(outcome, mutated):
                    kind = "silent"
            except Exception:  # noqa: BLE001
                kind = "raw"
        count("cross-checks (masks, depth unit, size, png+jpg, key twice, instance twice)",
              kind, name)  # fmt: skip
    for kind in MESH_KINDS:
        relative = "models/obj_000001.ply"
        data = mutate_mesh(synth / relative, kind)
        outcome = judge_file(synth, relative, data, synth_base, {"refused"}, scratch)
        count("meshes (9 kinds)", outcome, kind)

    infer_inputs(synth, scratch, count)

    print(f"\n{time.perf_counter() - started:.0f} s\n")
    print("| input | tried | refused, named | skipped, counted | accepted (valid, faithful) "
          "| silent | raw | refused, unnamed |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for row, counts in rows.items():
        cells = [counts[o] for o in OUTCOMES]
        print(f"| {row} | {sum(cells)} | " + " | ".join(map(str, cells)) + " |")


if __name__ == "__main__":
    main()
