"""DenseFusion adapter test helpers: the test's own contract-following host and tiny samples
are importable (``df_host``, ``df_samples``)."""

from __future__ import annotations

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)
