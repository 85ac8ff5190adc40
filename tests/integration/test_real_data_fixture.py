"""The real-data tests find LM-O through PRGCN_LMO_ROOT; missing, they skip with a reason that
says where to get it, or fail under PRGCN_REQUIRE_DATA=1 (what .ci/run sets)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
READER_TESTS = "tests/integration/test_lmo_reader.py"


def run_pytest(*args: str, **env: str) -> subprocess.CompletedProcess:
    environment = {
        key: value
        for key, value in os.environ.items()
        if key not in ("PRGCN_LMO_ROOT", "PRGCN_REQUIRE_DATA", "PYTEST_ADDOPTS")
    }
    environment.update(env)
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", *args],
        cwd=REPO,
        env=environment,
        capture_output=True,
        text=True,
    )


@pytest.mark.slow
def test_missing_data_skips_with_where_to_get_it(tmp_path):
    done = run_pytest(READER_TESTS, PRGCN_LMO_ROOT=str(tmp_path / "nowhere"))
    assert done.returncode == 0, done.stdout[-2000:]
    assert "6 skipped" in done.stdout and "passed" not in done.stdout
    reason = next(line for line in done.stdout.splitlines() if line.startswith("SKIPPED"))
    assert f"the real LM-O data is not at {tmp_path / 'nowhere'}" in reason
    assert "set PRGCN_LMO_ROOT" in reason and "BOP website's LM-O" in reason


@pytest.mark.slow
def test_missing_data_fails_when_required(tmp_path):
    done = run_pytest(
        READER_TESTS, PRGCN_LMO_ROOT=str(tmp_path / "nowhere"), PRGCN_REQUIRE_DATA="1"
    )
    assert done.returncode == 1
    assert "6 errors" in done.stdout and "skipped" not in done.stdout
    assert "PRGCN_REQUIRE_DATA is set, so this is a failure" in done.stdout


def test_the_variable_or_the_default_layout_points_the_tests_at_the_data(lmo_root):
    default = REPO.parent / "shared" / "data" / "bop" / "lmo"
    assert lmo_root == Path(os.environ.get("PRGCN_LMO_ROOT") or default).resolve()
    assert (lmo_root / "camera.json").is_file()
