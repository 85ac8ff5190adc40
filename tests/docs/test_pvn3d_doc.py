"""docs/pvn3d.md: the PVN3D-host tutorial's python blocks run as written, in order, in one
namespace, and print what the page says they print."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
import torch

DOC = Path(__file__).resolve().parents[2] / "docs" / "pvn3d.md"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def python_blocks() -> list[str]:
    return BLOCK.findall(DOC.read_text(encoding="utf-8"))


def test_the_page_covers_the_pieces():
    text = DOC.read_text(encoding="utf-8")
    for name in ("ops.ball_query(", "pointnet2_utils.", "SceneSampleDataset(", "PVN3DNet(",
                 "estimate_poses(", "attach(host, mmfgcn=", "labels_to_masks("):  # fmt: skip
        assert name in text
    assert len(python_blocks()) >= 9


@pytest.mark.slow
def test_tutorial_blocks_run_in_order():
    namespace: dict[str, object] = {"__name__": "pvn3d_tutorial"}
    printed = io.StringIO()
    state = torch.random.get_rng_state()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small ops on 2 shared cores: one thread is faster
    try:
        for number, block in enumerate(python_blocks(), start=1):
            code = compile(block, f"{DOC.name} block {number}", "exec")
            with contextlib.redirect_stdout(printed):
                exec(code, namespace)  # noqa: S102 - the documentation's own examples
    finally:
        torch.random.set_rng_state(state)
        torch.set_num_threads(threads)
    out = printed.getvalue()
    assert "[[[1, 2, 3, 1]]] [[3]]" in out  # index order, padded with the first found
    assert "torch.int32 (2, 3, 64) (2, 3, 64, 16)" in out
    assert "(2, 512, 3) (2, 512, 8, 3)" in out
    error = float(re.search(r"largest vote error (\S+) m", out).group(1))
    assert error < 1e-5
    assert torch.isfinite(namespace["losses"].total)
    found = re.search(r"(\d+) objects found; largest translation error (\S+) m", out)
    assert int(found.group(1)) >= 1 and float(found.group(2)) < 1e-5
    assert "PVN3DWithMMFGCN (2, 512, 7)" in out
    assert "HostIncompatibleError: prn= does not apply" in out
    assert "mask from labels == ground truth: True" in out
    assert "(6, 120, 160) masks from the (untrained) network" in out
