"""docs/export.md: the tutorial's python blocks run as written, in order, in one namespace."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
import torch

DOC = Path(__file__).resolve().parents[2] / "docs" / "export.md"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def python_blocks() -> list[str]:
    return BLOCK.findall(DOC.read_text(encoding="utf-8"))


def test_the_page_covers_pt2_onnx_and_the_command():
    text = DOC.read_text(encoding="utf-8")
    for needle in ("save_export", "load_export", "onnxruntime.InferenceSession",
                   "prgcn export RUN --format pt2|onnx", "assert_module_contract"):
        assert needle in text
    assert len(python_blocks()) >= 5


@pytest.mark.slow
def test_tutorial_blocks_run_in_order():
    namespace: dict[str, object] = {"__name__": "export_tutorial"}
    printed = io.StringIO()
    state = torch.random.get_rng_state()
    try:
        for number, block in enumerate(python_blocks(), start=1):
            code = compile(block, f"{DOC.name} block {number}", "exec")
            with contextlib.redirect_stdout(printed):
                exec(code, namespace)  # noqa: S102 - the documentation's own examples
    finally:
        torch.random.set_rng_state(state)
    out = printed.getvalue()
    assert "pt2 model.pt2" in out
    assert "  rgb_crop: float32[B, 3, 16, 16]" in out and "  refined_fine: float32[B, 32, 3]" in out
    assert namespace["pt2_diff"] <= 1e-6 and namespace["onnx_diff"] <= 1e-5
    assert "rotation (1, 3, 3)" in out
    assert namespace["status"] == 0
    assert "wrote " in out and "model.pt2 (pt2, exported in" in out
    assert "['model.pt', 'model.pt2']" in out
    assert namespace["report"].checks[-1] == "export"
