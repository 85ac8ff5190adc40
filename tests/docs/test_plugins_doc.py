"""docs/plugins.md: the python blocks run as written, in order, in one namespace, and the page
documents every hook, registry kind and switch."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
import torch

from prgcn_modules import hookspecs
from prgcn_modules.plugins import DISABLE_AUTOLOAD_ENV, ENTRY_POINT_GROUP, KINDS, reset_plugins

DOC = Path(__file__).resolve().parents[2] / "docs" / "plugins.md"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


def python_blocks() -> list[str]:
    return BLOCK.findall(DOC.read_text(encoding="utf-8"))


def test_the_page_documents_every_hook_kind_and_switch():
    text = DOC.read_text(encoding="utf-8")
    hooks = [name for name in dir(hookspecs) if name.startswith("prgcn_")]
    assert len(hooks) == 5
    for name in [*hooks, *KINDS, DISABLE_AUTOLOAD_ENV, "prgcn plugins", "hookimpl"]:
        assert name in text, name
    assert f"[project.entry-points.{ENTRY_POINT_GROUP}]" in text
    for name in ("register_into", "register_with_host", "KNearestNeighbor", "model.type"):
        assert name in text, name
    assert "## A new model kind" in text


def test_the_new_model_kind_runs_without_the_rest_of_the_page():
    """The section's blocks, with only the names they take from the page's earlier blocks,
    register a kind the engine trains, evaluates and estimates with (nothing in the engine
    names it)."""
    from prgcn_modules.engine.task import get_task

    text = DOC.read_text(encoding="utf-8")
    section = text.split("## A new model kind", 1)[1].split("\n## ", 1)[0]
    blocks = BLOCK.findall(section)
    assert len(blocks) == 2
    namespace: dict[str, object] = {"__name__": "new_model_kind"}
    exec(  # noqa: S102 - the names the section takes from the page's earlier blocks
        "from typing import NamedTuple\nimport torch\nfrom prgcn_modules import hookimpl\n"
        "from prgcn_modules.plugins import get_registry, register_plugin\n"
        "class CentroidOutput(NamedTuple):\n    rotation: torch.Tensor\n"
        "    translation: torch.Tensor\n    confidence: torch.Tensor\n    refined: None\n"
        "class CentroidLoss(NamedTuple):\n    total: torch.Tensor\n    pose: torch.Tensor\n",
        namespace,
    )
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        for block in blocks:
            exec(compile(block, f"{DOC.name} new model kind", "exec"), namespace)  # noqa: S102
    assert printed.getvalue().splitlines() == [
        "['object', 'points', 'scene']",
        "1 True",
        "PointsCentroid True",
    ]
    assert type(get_task("points")).__name__ == "PointsTask"

    assert len(python_blocks()) >= 8


def test_the_blocks_run_in_order_and_print_what_the_page_promises():
    namespace: dict[str, object] = {"__name__": "plugins_tutorial"}
    printed = io.StringIO()
    state = torch.random.get_rng_state()
    try:
        for number, block in enumerate(python_blocks(), start=1):
            code = compile(block, f"{DOC.name} block {number}", "exec")
            with contextlib.redirect_stdout(printed):
                exec(code, namespace)  # noqa: S102 - the documentation's own examples
    finally:
        torch.random.set_rng_state(state)
    lines = printed.getvalue().splitlines()
    assert lines[0] == "['point_discriminator', 'pose_head', 'prgcn', 'prn']"
    assert lines[1] == "torch.Size([2, 128, 3])"
    models = ["densefusion", "densefusion+both", "densefusion+mmfgcn", "densefusion+prn"]
    assert lines[2] == str([*models, "dgcnn-baseline"])
    assert (
        lines[3].startswith("prgcn_modules.data.bop.BopDataset (")
        and "plugin 'builtin'" in lines[3]
    )
    assert lines[4].startswith("no modules entry named 'mmfgcn'; did you mean 'mmf_gcn'")
    assert lines[5:8] == ["torch.Size([1, 5, 8])", "['builtin', 'my-plugin']", "my-plugin"]
    assert lines[8] == "CentroidModel {'type': 'centroid', 'hidden': 4}"
    assert lines[9] == "its forward cannot be called as forward(rgb_crop, choose"
    # "A new model kind": the toy task registered, trained, evaluated and run on one frame
    assert lines[10:13] == ["['object', 'points', 'scene']", "1 True", "PointsCentroid True"]
    assert lines[13] == "MMFGCN True"
    assert lines[14] == "['coordinate_head', 'dgcnn', 'edge_conv', 'edge_mlp']"
    assert lines[15:] == ["[[[2, 3]]]", "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]"]
