"""docs/engine.md: the tutorial's shell, yaml and python blocks run as written, in order.

The page runs through the docs runner (tests/docs/conftest.py, once per session, in a fresh
folder); these tests check the files the run left there.
"""

from __future__ import annotations

import json

import pytest

PAGE = "engine.md"


def tutorial_blocks(docs_runner):
    text = (docs_runner.DOCS / PAGE).read_text(encoding="utf-8")
    tutorial = text.split("\n## Tutorial\n", 1)
    blocks = docs_runner.parse_blocks(text)
    return blocks, text.count("\n", 0, len(tutorial[0])) + 1


def test_the_tutorial_has_every_kind_of_block(docs_runner):
    blocks, tutorial_line = tutorial_blocks(docs_runner)
    assert docs_runner.is_runnable(docs_runner.DOCS / PAGE)
    run = [block for block in blocks if block.kind in ("shell", "file", "python")]
    assert run and all(block.line > tutorial_line for block in run), "only the tutorial runs"
    kinds = [block.kind for block in run]
    yaml = [b for b in blocks if b.info.split()[:1] == ["yaml"] and b.line > tutorial_line]
    assert yaml and all(b.kind == "file" for b in yaml), "a yaml block names its file"
    assert kinds.count("shell") >= 3 and "file" in kinds and "python" in kinds
    # every command of every shell block is prgcn
    for block in run:
        if block.kind == "shell":
            assert all(line.startswith("prgcn ") for line in block.body.strip().splitlines())


def test_every_command_is_documented(docs_runner):
    text = (docs_runner.DOCS / PAGE).read_text(encoding="utf-8")
    for command in ("demo", "train", "eval", "infer", "bench"):
        assert f"## `prgcn {command}`" in text


@pytest.mark.slow
def test_tutorial_runs(doc_run):
    tmp_path = doc_run(PAGE).workdir
    run = tmp_path / "runs" / "tiny"
    events = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events].count("resume") == 1
    assert events[-1]["event"] == "summary" and events[-1]["epochs_completed"] == 3
    assert (run / "eval-again" / "report.md").is_file()
    poses = json.loads((run / "infer" / "poses.json").read_text())
    assert poses["instances"] and (run / "infer" / "overlay.png").is_file()
    assert (tmp_path / "runs" / "api" / "model.pt").is_file()
