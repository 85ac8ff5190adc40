"""The inputs of ``prgcn infer`` (image, depth, camera string or file, masks), fuzzed: each
reader returns the documented array or raises the library's error naming the input; the
CLI answers a bad input with one ``prgcn infer: error:`` line naming it, before any model is
loaded (the checkpoint given here does not even exist), never with a traceback."""

from __future__ import annotations

import json
import math
import re

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mutations import (
    CAMERA_FILES,
    CAMERA_STRINGS,
    DEPTH_ARRAY_DTYPES,
    DEPTH_ARRAY_FILLS,
    DEPTH_ARRAY_SHAPES,
    IMAGE_KINDS,
    depth_array,
    infer_input_outcome,
    mutate_image,
)

from prgcn_modules.cli import main
from prgcn_modules.engine.infer import read_depth, read_intrinsics
from prgcn_modules.errors import DatasetError, InputError, PrgcnError

DEPTH = "test/000000/depth/000000.png"
RGB = "test/000000/rgb/000000.png"
MASK = "test/000000/mask_visib/000000_000000.png"


def _is_valid_intrinsics(text: str) -> bool:
    parts = text.split(",")
    if len(parts) != 4:
        return False
    try:
        fx, fy, cx, cy = (float(p) for p in parts)
    except ValueError:
        return False
    return all(math.isfinite(v) for v in (fx, fy, cx, cy)) and fx > 0 and fy > 0


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.sampled_from(["nan", "inf", "-0", "1e400", "", " ", "x", "0x10"]),
)


@settings(max_examples=60)
@given(parts=st.lists(numbers, min_size=0, max_size=6), separator=st.sampled_from([",", ";", ", "]))
@example(parts=[572.4, 573.5, 325.2, 242.0], separator=",")
@example(parts=[0, 573.5, 325.2, 242.0], separator=",")
@example(parts=["nan", 1, 2, 3], separator=",")
def test_camera_strings(parts, separator):
    text = separator.join(str(p) for p in parts)
    try:
        K = read_intrinsics(text)
    except InputError as error:
        assert "intrinsics" in str(error) and not _is_valid_intrinsics(text.replace(" ", ""))
        return
    assert _is_valid_intrinsics(text.replace(" ", "")), text
    assert np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0
    assert K[2].tolist() == [0.0, 0.0, 1.0]


@pytest.mark.parametrize("content", CAMERA_FILES)
def test_camera_files(tmp_path, content):
    path = tmp_path / "camera.json"
    path.write_bytes(content.encode("utf-8", "surrogateescape"))
    with pytest.raises(DatasetError, match="camera file .*camera.json"):
        read_intrinsics(str(path))


@pytest.mark.parametrize(("text", "valid"), CAMERA_STRINGS)
def test_listed_camera_strings(text, valid):
    assert infer_input_outcome("camera", text, "intrinsics") == ("accepted" if valid else "refused")


depth_arrays = st.builds(
    depth_array,
    st.sampled_from(DEPTH_ARRAY_SHAPES),
    st.sampled_from(DEPTH_ARRAY_DTYPES),
    st.sampled_from(DEPTH_ARRAY_FILLS),
)


@settings(max_examples=40)
@given(array=depth_arrays)
@example(array=np.array([[0.5, np.nan]], dtype=np.float32))
@example(array=np.array([[0.5, -0.1]], dtype=np.float32))
def test_depth_arrays(tmp_path_factory, array):
    path = tmp_path_factory.mktemp("npy") / "depth.npy"
    with np.errstate(invalid="ignore"):
        np.save(path, array)
    assert infer_input_outcome("depth", path, "depth.npy") in ("refused", "accepted")


def test_depth_npy_that_is_not_an_array(tmp_path):
    path = tmp_path / "depth.npy"
    np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DatasetError, match="depth.npy cannot be read"):
        read_depth(path)
    path.write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(DatasetError, match="depth.npy cannot be read"):
        read_depth(path)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_depth_scale_must_be_positive(synth_root, scale):
    with pytest.raises(InputError, match="depth_scale must be a finite number > 0"):
        read_depth(synth_root / DEPTH, depth_scale=scale)


@pytest.mark.parametrize("kind", IMAGE_KINDS)
@pytest.mark.parametrize(("relative", "reader"), [(RGB, "rgb"), (DEPTH, "depth"), (MASK, "mask")])
def test_broken_image_files(synth_root, tmp_path, relative, reader, kind):
    data = mutate_image(synth_root / relative, kind)
    path = tmp_path / "image.png"
    if data is not None:
        path.write_bytes(data)
    assert infer_input_outcome(reader, path, "image.png") in ("refused", "accepted")


@pytest.fixture(scope="module")
def frame_files(synth_root, tmp_path_factory):
    """rgb, depth and one mask of the generated dataset's first frame, plus broken ones."""
    folder = tmp_path_factory.mktemp("infer-inputs")
    files = {
        "rgb": synth_root / RGB,
        "depth": synth_root / DEPTH,
        "mask": synth_root / MASK,
    }
    depth = cv2.imread(str(files["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
    nan_depth = depth.copy()
    nan_depth[0, 0] = np.nan
    np.save(folder / "nan.npy", nan_depth)
    files["nan_depth"] = folder / "nan.npy"
    small = cv2.imread(str(files["mask"]), cv2.IMREAD_UNCHANGED)[:50, :50]
    cv2.imwrite(str(folder / "small_mask.png"), small)
    files["small_mask"] = folder / "small_mask.png"
    (folder / "camera.json").write_text(json.dumps({"fx": 0, "fy": 1, "cx": 1, "cy": 1}))
    files["bad_camera"] = folder / "camera.json"
    files["folder"] = folder
    return files


CASES = {
    "camera string": (["--camera", "500,500,80"], r"intrinsics must be 'fx,fy,cx,cy'"),
    "zero focal length": (["--camera", "0,500,80,60"], r"focal lengths fx, fy must be > 0"),
    "camera file": (["--camera", "{bad_camera}"], r"camera file .*camera\.json: the focal"),
    "NaN depth": (["--depth", "{nan_depth}"], r"depth array .*nan\.npy holds NaN"),
    "missing depth": (["--depth", "{folder}/none.png"], r"depth image .*none\.png does not exist"),
    "depth scale": (["--depth-scale", "0"], r"depth_scale must be a finite number > 0"),
    "missing rgb": (["--rgb", "{folder}/none.png"], r"rgb image .*none\.png cannot be read"),
    "missing mask": (["--mask", "{folder}/none.png=1"], r"mask .*none\.png cannot be read"),
    "mask spec": (["--mask", "{mask}"], r"--mask must be FILE=OBJ"),
    "mask size": (["--mask", "{small_mask}=1"], r"mask .*small_mask\.png has shape \(50, 50\)"),
    "bop without ids": (["--bop", "{folder}"], r"--bop needs --scene and --image"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_cli_refuses_bad_inputs_with_one_line(frame_files, capsys, case):
    changes, pattern = CASES[case]
    options = {
        "--rgb": str(frame_files["rgb"]),
        "--depth": str(frame_files["depth"]),
        "--camera": "200,200,80,60",
        "--mask": f"{frame_files['mask']}=1",
    }
    names = {key: str(value) for key, value in frame_files.items()}
    for flag, value in zip(changes[::2], changes[1::2], strict=True):
        options[flag] = value.format(**names)
    if "--bop" in options:
        options = {"--bop": options["--bop"]}
    argv = ["infer", str(frame_files["folder"] / "no-model.pt")]
    for flag, value in options.items():
        argv += [flag, value]
    argv += ["--output", str(frame_files["folder"] / "out")]
    try:
        status = main(argv)
    except PrgcnError as error:  # pragma: no cover - main() must turn it into a line
        pytest.fail(f"main() let {error!r} escape")
    captured = capsys.readouterr()
    assert status == 2, captured
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("prgcn infer: error: "), captured.err
    assert re.search(pattern, lines[0]), lines[0]
    assert "no-model.pt" not in lines[0]  # refused before the checkpoint was looked at


def test_the_bad_input_scripts_infer_row_finds_nothing_silent(synth_root, tmp_path):
    """``benchmarks/bad_inputs.py``'s row of ``prgcn infer`` inputs, run whole: every input is
    refused naming it or read as documented; the counts are the table's in docs/benchmarks.md."""
    import sys
    from collections import Counter
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import bad_inputs

    counts: Counter = Counter()
    bad_inputs.infer_inputs(
        synth_root, tmp_path, lambda _row, outcome, _what: counts.update([outcome])
    )
    tried = (
        3 * len(IMAGE_KINDS)
        + len(DEPTH_ARRAY_SHAPES) * len(DEPTH_ARRAY_DTYPES) * len(DEPTH_ARRAY_FILLS)
        + len(CAMERA_STRINGS)
        + len(CAMERA_FILES)
    )
    assert sum(counts.values()) == tried
    assert set(counts) <= {"refused", "accepted"}, counts
    assert counts["accepted"] >= 3  # the valid camera strings at least
