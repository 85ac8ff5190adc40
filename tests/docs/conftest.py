"""The runner of the documentation's code: every runnable page under docs/ runs as a test.

Which pages run: every page of docs/tutorials/, and any other page under docs/ that holds the
line ``<!-- docs-test: run -->``. On such a page, in order, in one namespace, in a fresh
temporary working folder (``XDG_CACHE_HOME`` inside it, so nothing lands in the user's cache):

- a ```` ```python ```` block is executed;
- a ```` ```shell ```` block runs each line as a command (``prgcn ...``: the installed console
  script; ``python ...``: this interpreter; nothing else); a line ending in ``\\`` continues
  on the next; ``#`` comments and blank lines are ignored; a non-zero exit fails the page;
- a ```` ```yaml ```` block whose first line is ``# file: NAME`` is written to ``NAME``;
- a ```` ```text title="Output" ```` block is the expected output: what the code since the
  previous such block printed (stdout of the python blocks and of the commands), line by line,
  blank lines ignored, trailing spaces stripped. A line ``...`` stands for any number of
  lines, ``...`` inside a line for any text (doctest's ELLIPSIS): write it where a number
  depends on the machine.
- ``<!-- docs-test: skip -->`` on the line before a block: shown, never run.

docs/tutorials/index.md says the same for authors. A tutorial page must have at least one
expected-output block. Each page runs once per session (:func:`doc_run`); the page-specific
tests (test_modules_doc.py, test_engine_doc.py) check the namespace and files of that run.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
TUTORIALS = DOCS / "tutorials"
RUN_MARKER = "<!-- docs-test: run -->"
SKIP_MARKER = "<!-- docs-test: skip -->"
OUTPUT_INFO = re.compile(r'^text\s+title="Output"\s*$')
FENCE = re.compile(r"^```([^`\n]*)\n(.*?)^```[ \t]*$", re.S | re.M)
ENTRY_POINTS = {
    "prgcn": str(Path(sys.executable).with_name("prgcn")),
    "python": sys.executable,
}
COMMAND_TIMEOUT_S = 300


@dataclass(frozen=True)
class Block:
    """One fenced block of a page: its info string, its body and its 1-based line number."""

    kind: str  # "python", "shell", "file", "output" or "shown"
    info: str
    body: str
    line: int


@dataclass
class PageRun:
    """What running a page left behind."""

    page: Path
    workdir: Path
    namespace: dict = field(default_factory=dict)
    output: str = ""  # everything printed, in order
    checks: int = 0  # expected-output blocks that matched
    blocks: list[Block] = field(default_factory=list)


def _kind(info: str, body: str, skipped: bool) -> str:
    language = info.split()[0] if info.split() else ""
    if OUTPUT_INFO.match(info.strip()):
        return "output"
    if skipped:
        return "shown"
    if language == "python":
        return "python"
    if language == "shell":
        return "shell"
    if language == "yaml" and body.startswith("# file:"):
        return "file"
    return "shown"


def parse_blocks(text: str) -> list[Block]:
    """The fenced blocks of a page, each with the kind the runner gives it."""
    blocks = []
    for match in FENCE.finditer(text):
        info, body = match.group(1).strip(), match.group(2)
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1].strip()
        line = text.count("\n", 0, match.start()) + 1
        blocks.append(Block(_kind(info, body, before == SKIP_MARKER), info, body, line))
    return blocks


def is_runnable(page: Path) -> bool:
    """A page of docs/tutorials/, or one that holds the run marker."""
    return page.is_relative_to(TUTORIALS) or RUN_MARKER in page.read_text(encoding="utf-8")


def runnable_pages() -> list[Path]:
    return sorted(page for page in DOCS.rglob("*.md") if is_runnable(page))


def _ellipsis_pattern(line: str) -> re.Pattern[str]:
    return re.compile(".*".join(re.escape(part) for part in line.split("...")) + r"\Z", re.S)


def output_matches(expected: str, got: str) -> bool:
    """``got`` matches ``expected`` line by line (blank lines ignored; ``...`` as above)."""
    want = [line.rstrip() for line in expected.splitlines() if line.strip()]
    have = [line.rstrip() for line in got.splitlines() if line.strip()]

    def match(i: int, j: int) -> bool:
        if i == len(want):
            return j == len(have)
        if want[i] == "...":
            return any(match(i + 1, k) for k in range(j, len(have) + 1))
        return j < len(have) and bool(_ellipsis_pattern(want[i]).match(have[j])) and match(
            i + 1, j + 1
        )

    return match(0, 0)


def _shell_lines(body: str) -> list[str]:
    lines, pending = [], ""
    for raw in body.splitlines():
        text = pending + raw.strip()
        if text.endswith("\\"):
            pending = text[:-1] + " "
            continue
        pending = ""
        if text and not text.startswith("#"):
            lines.append(text)
    return lines


def _run_command(line: str, where: str, workdir: Path, env: dict[str, str]) -> str:
    words = shlex.split(line, comments=True)
    program = ENTRY_POINTS.get(words[0])
    if program is None:
        raise AssertionError(f"{where}: a shell block runs prgcn or python only; got {line!r}")
    done = subprocess.run(
        [program, *words[1:]],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=COMMAND_TIMEOUT_S,
    )
    if done.returncode != 0:
        raise AssertionError(
            f"{where}: {line!r} exited {done.returncode}\n"
            f"stdout:\n{done.stdout[-2000:]}\nstderr:\n{done.stderr[-3000:]}"
        )
    return done.stdout


def run_page(page: Path, workdir: Path) -> PageRun:
    """Run ``page``'s blocks in ``workdir``; an AssertionError names the page and line."""
    text = page.read_text(encoding="utf-8")
    name = page.relative_to(DOCS).as_posix() if page.is_relative_to(DOCS) else page.name
    run = PageRun(page, workdir, {"__name__": f"docs:{name}"}, blocks=parse_blocks(text))
    printed = io.StringIO()
    since = 0  # where the output of the current check starts
    env = {**os.environ, "XDG_CACHE_HOME": str(workdir / ".cache"), "NO_COLOR": "1"}
    saved_env = {key: os.environ.get(key) for key in ("XDG_CACHE_HOME",)}
    rng = torch.random.get_rng_state()
    cwd = Path.cwd()
    os.chdir(workdir)
    os.environ["XDG_CACHE_HOME"] = env["XDG_CACHE_HOME"]
    try:
        for block in run.blocks:
            where = f"{name}:{block.line}"
            if block.kind == "python":
                # padded so that a traceback gives the line numbers of the page
                code = compile("\n" * block.line + block.body, str(page), "exec")
                with contextlib.redirect_stdout(printed):
                    exec(code, run.namespace)  # noqa: S102 - the documentation's own examples
            elif block.kind == "shell":
                for line in _shell_lines(block.body):
                    printed.write(_run_command(line, where, workdir, env))
            elif block.kind == "file":
                first, _, content = block.body.partition("\n")
                target = first.removeprefix("# file:").strip()
                assert target, f"{where}: '# file:' names no file"
                (workdir / target).parent.mkdir(parents=True, exist_ok=True)
                (workdir / target).write_text(block.body, encoding="utf-8")
            elif block.kind == "output":
                got = printed.getvalue()[since:]
                since = len(printed.getvalue())
                if not output_matches(block.body, got):
                    raise AssertionError(
                        f"{where}: the page shows\n{block.body}\nbut the code printed\n{got}"
                    )
                run.checks += 1
    finally:
        os.chdir(cwd)
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        torch.random.set_rng_state(rng)
        run.output = printed.getvalue()
    return run


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "doc_page" in metafunc.fixturenames:
        pages = runnable_pages()
        metafunc.parametrize(
            "doc_page", pages, ids=[page.relative_to(DOCS).as_posix() for page in pages]
        )


@pytest.fixture(scope="session")
def doc_run(tmp_path_factory):
    """``doc_run("modules.md")``: the :class:`PageRun` of that page, run once per session."""
    runs: dict[Path, PageRun | Exception] = {}

    def get(page: str | Path) -> PageRun:
        path = (DOCS / page).resolve()
        if path not in runs:
            workdir = tmp_path_factory.mktemp(re.sub(r"\W", "_", path.stem))
            try:
                runs[path] = run_page(path, workdir)
            except Exception as error:  # a failed page fails every test of it, run once
                runs[path] = error
        result = runs[path]
        if isinstance(result, Exception):
            raise result
        return result

    return get


@pytest.fixture(scope="session")
def docs_runner() -> SimpleNamespace:
    """The runner's functions, for the tests of the runner itself."""
    return SimpleNamespace(
        parse_blocks=parse_blocks,
        run_page=run_page,
        output_matches=output_matches,
        is_runnable=is_runnable,
        runnable_pages=runnable_pages,
        DOCS=DOCS,
    )
