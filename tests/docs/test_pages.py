"""Every runnable documentation page runs, and prints what it shows (tests/docs/conftest.py).

A page dropped into docs/tutorials/ (or any page with ``<!-- docs-test: run -->``) is picked up
by :func:`test_page_runs` without touching this file.
"""

from __future__ import annotations

import pytest


def test_page_runs(doc_page, doc_run, docs_runner):
    run = doc_run(doc_page)
    expected = [block for block in run.blocks if block.kind == "output"]
    assert run.checks == len(expected)  # every expected-output block was compared and matched
    if doc_page.is_relative_to(docs_runner.DOCS / "tutorials") and doc_page.name != "index.md":
        assert expected, f"{doc_page.name}: a tutorial shows its output (```text title=\"Output\")"
        assert any(block.kind in ("python", "shell") for block in run.blocks)


def test_the_tutorials_are_found(docs_runner):
    names = {page.relative_to(docs_runner.DOCS).as_posix() for page in docs_runner.runnable_pages()}
    assert {
        "tutorials/01-refine-with-prn.md",
        "tutorials/02-fuse-with-mmfgcn.md",
        "tutorials/03-train-and-evaluate.md",
        "modules.md",
        "engine.md",
    } <= names
    assert "metrics.md" not in names  # no marker: its examples are shown, not run


@pytest.mark.parametrize(
    ("expected", "got", "ok"),
    [
        ("a\nb\n", "a\nb\n", True),
        ("a\n\nb  \n", "a\nb\n\n", True),  # blank lines and trailing spaces do not count
        ("a\nb\n", "a\nc\n", False),
        ("a\n", "a\nb\n", False),  # an unexpected line fails
        ("a\nb\n", "a\n", False),  # a missing line fails
        ("loss ... m²\n", "loss 0.0123 m²\n", True),
        ("loss ... m²\n", "loss 0.0123 cm²\n", False),
        ("a\n...\nz\n", "a\nb\nc\nz\n", True),
        ("a\n...\nz\n", "a\nz\n", True),  # ... may stand for no line
        ("a\n...\nz\n", "a\nb\n", False),
        ("(1.5, 2)\n", "(1.5, 2)\n", True),  # regex characters are literal
        ("(1.5, 2)\n", "(105, 2)\n", False),
    ],
)
def test_output_matching(docs_runner, expected, got, ok):
    assert docs_runner.output_matches(expected, got) is ok


PAGE = '''\
# A page

```python
import sys
value = 6 * 7
print("value", value)
```

```text title="Output"
value 42
```

<!-- docs-test: skip -->
```python
raise RuntimeError("shown, never run")
```

```yaml
# file: conf/settings.yaml
answer: 42
```

```yaml
not: written
```

```shell
python -c "import pathlib; print(pathlib.Path('conf/settings.yaml').read_text().split()[-1])"
python -c "print('two', \\
  'lines')"
```

```text title="Output"
42
two lines
```

```python
print(value + 1)
```

```text
a plain text block is not checked
```
'''


def test_the_runner_runs_a_page(tmp_path, docs_runner):
    page = tmp_path / "page.md"
    page.write_text(PAGE, encoding="utf-8")
    kinds = [block.kind for block in docs_runner.parse_blocks(PAGE)]
    assert kinds == [
        *("python", "output", "shown", "file", "shown", "shell", "output", "python", "shown")
    ]
    work = tmp_path / "work"
    work.mkdir()
    run = docs_runner.run_page(page, work)
    assert run.checks == 2 and run.namespace["value"] == 42
    assert (work / "conf" / "settings.yaml").read_text().endswith("answer: 42\n")
    assert not (work / "not").exists()
    assert run.output.splitlines() == ["value 42", "42", "two lines", "43"]


def test_the_runner_reports_a_wrong_output(tmp_path, docs_runner):
    page = tmp_path / "page.md"
    page.write_text('```python\nprint("got")\n```\n\n```text title="Output"\nwant\n```\n')
    with pytest.raises(AssertionError, match=r"page.md:5: the page shows\nwant\n"):
        docs_runner.run_page(page, tmp_path)


def test_the_runner_reports_a_failing_command(tmp_path, docs_runner):
    page = tmp_path / "page.md"
    page.write_text('```shell\npython -c "raise SystemExit(3)"\n```\n')
    with pytest.raises(AssertionError, match="exited 3"):
        docs_runner.run_page(page, tmp_path)
    page.write_text("```shell\nls -l\n```\n")
    with pytest.raises(AssertionError, match="runs prgcn or python only"):
        docs_runner.run_page(page, tmp_path)


def test_a_traceback_points_at_the_page_line(tmp_path, docs_runner):
    page = tmp_path / "page.md"
    page.write_text("# t\n\n```python\nx = 1\nraise ValueError('boom')\n```\n")
    with pytest.raises(ValueError, match="boom") as failure:
        docs_runner.run_page(page, tmp_path)
    assert failure.traceback[-1].lineno + 1 == 5  # pytest's lineno is 0-based
    assert str(failure.traceback[-1].path) == str(page)
