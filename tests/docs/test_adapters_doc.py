"""docs/adapters.md: the DenseFusion section's python blocks run as written, in order, in one
namespace, and say what the page claims."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import torch

DOC = Path(__file__).resolve().parents[2] / "docs" / "adapters.md"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def python_blocks() -> list[str]:
    return BLOCK.findall(DOC.read_text(encoding="utf-8"))


def test_the_page_covers_the_densefusion_adapter():
    text = DOC.read_text(encoding="utf-8")
    for name in ("DenseFusionNet(", "DenseFusionLoss(", "DenseFusionRefiner(", "attach(",
                 "load_host_state_dict(", "DenseFusionPoseModel(", "HostIncompatibleError"):
        assert name in text
    assert len(python_blocks()) >= 6


def test_the_blocks_run_in_order():
    namespace: dict[str, object] = {"__name__": "adapters_tutorial"}
    printed = io.StringIO()
    state = torch.random.get_rng_state()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for number, block in enumerate(python_blocks(), start=1):
            code = compile(block, f"{DOC.name} block {number}", "exec")
            with contextlib.redirect_stdout(printed):
                exec(code, namespace)  # noqa: S102 - the documentation's own examples
    finally:
        torch.random.set_rng_state(state)
        torch.set_num_threads(threads)
    out = printed.getvalue()
    assert "torch.Size([2, 32, 4]) torch.Size([2, 32, 3]) torch.Size([2, 32, 1])" in out
    assert "HostSpec(num_points=32, num_objects=3, emb_channels=32, feature_channels=1408)" in out
    assert "identical until trained: True" in out
    assert "MMF-GCN width 64 projected to 1408" in out
    assert "host weights loaded: True" in out
    assert "host.conv1_r must be Conv1d" in namespace["message"]
    for variant in ("densefusion ", "densefusion+prn", "densefusion+mmfgcn", "densefusion+both"):
        assert variant in out
    assert torch.isfinite(namespace["parts"].total)
    assert namespace["refined_pose"].quaternions.shape == (2, 2, 4)
