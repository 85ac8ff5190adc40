"""DenseFusion adapter test helpers: the test's own contract-following host and tiny samples
are importable (``df_host``, ``df_samples``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread in these tests: on the shared 2-core machine two OpenMP threads wait
    on each other's time slices (measured: a 6-step Trainer run 48 s with 2, 6 s with 1)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
