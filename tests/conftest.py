"""Shared pytest set-up: hypothesis profiles and deterministic torch threads."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.register_profile(
    "dev", deadline=None, max_examples=40, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

torch.set_num_threads(min(2, os.cpu_count() or 1))

REPO_ROOT = Path(__file__).resolve().parents[1]
LMO_ROOT = (REPO_ROOT.parent / "shared" / "data" / "bop" / "lmo").resolve()


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """The real Linemod-Occluded subset (read-only), ../shared/data/bop/lmo."""
    if not (LMO_ROOT / "camera.json").is_file():
        pytest.fail(f"the shared LM-O data is missing at {LMO_ROOT}; see ../shared/data/README.md")
    return LMO_ROOT


@pytest.fixture(scope="session")
def tiny_scene_dataset(tmp_path_factory) -> Path:
    """A tiny generated BOP dataset for scene-level (PVN3D-style) tests: 160x120 images,
    1 train + 1 test scene of 2 frames, 3 objects each; generated once per session."""
    from prgcn_modules.data.synth import generate_dataset

    return generate_dataset(
        tmp_path_factory.mktemp("scene-data") / "tiny",
        num_scenes=2,
        frames_per_scene=2,
        seed=3,
        width=160,
        height=120,
        objects_per_frame=3,
        test_scenes=1,
        progress=False,
    )
