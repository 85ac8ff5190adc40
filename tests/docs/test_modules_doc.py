"""docs/modules.md: the tutorial's python blocks run as written, in order, in one namespace.

The page runs through the docs runner (tests/docs/conftest.py, once per session); these tests
check what it printed and what it left in its namespace.
"""

from __future__ import annotations

import torch

PAGE = "modules.md"


def test_the_tutorial_covers_the_three_modules(docs_runner):
    page = docs_runner.DOCS / PAGE
    text = page.read_text(encoding="utf-8")
    for name in ("pm.PRN(", "pm.MMFGCN(", "pm.PRGCN("):
        assert name in text
    assert docs_runner.is_runnable(page)
    kinds = [block.kind for block in docs_runner.parse_blocks(text)]
    assert kinds.count("python") >= 10


def test_tutorial_blocks_run_in_order(doc_run):
    run = doc_run(PAGE)
    namespace, out = run.namespace, run.output
    assert "torch.Size([2, 512, 3])" in out  # the refined cloud
    assert "DGCNN None" in out  # the Table 5 baseline's fusion, and no refined cloud without PRN
    losses = namespace["losses"]
    assert type(losses).__name__ == "PRGCNLoss" and torch.isfinite(losses.total)
    assert torch.isfinite(namespace["fast"].translation).all()
    # a crop padded to a bigger batch-mate's size gets the pose it gets alone (crop_sizes)
    batched, alone = namespace["batched"], namespace["alone"]
    for name in ("rotation", "translation", "point_translations", "confidence"):
        torch.testing.assert_close(
            getattr(batched, name)[:1], getattr(alone, name), atol=1e-5, rtol=1e-4
        )
    assert type(namespace["prn_losses"]).__name__ == "PRNLoss"
    assert namespace["low_losses"].total.dtype == torch.float32
