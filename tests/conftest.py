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

#: Where the real Linemod-Occluded subset is read from (a BOP-layout LM-O folder).
LMO_ROOT_ENV = "PRGCN_LMO_ROOT"
#: Set to 1 (``.ci/run`` does) to make a missing dataset a failure instead of a skip.
REQUIRE_DATA_ENV = "PRGCN_REQUIRE_DATA"
DEFAULT_LMO_ROOT = REPO_ROOT.parent / "shared" / "data" / "bop" / "lmo"


def lmo_data_root() -> Path:
    """``$PRGCN_LMO_ROOT``, or ``../shared/data/bop/lmo`` beside the repository."""
    return Path(os.environ.get(LMO_ROOT_ENV) or DEFAULT_LMO_ROOT).expanduser().resolve()


def require_real_data(root: Path, what: str, *, marker: str = "camera.json") -> Path:
    """``root`` when ``root / marker`` exists; else skip (or fail under PRGCN_REQUIRE_DATA=1).

    The one place the tests decide what a missing real dataset means.
    """
    if (root / marker).is_file():
        return root
    message = (
        f"{what} is not at {root} (no {marker}): set {LMO_ROOT_ENV} to a BOP-layout "
        "Linemod-Occluded folder — the BOP website's LM-O (bop.felk.cvut.cz/datasets: "
        f"lmo_base + lmo_models + lmo_test_bop19), or ../shared/data/bop/lmo beside this "
        "repository"
    )
    if os.environ.get(REQUIRE_DATA_ENV, "").strip() not in ("", "0"):
        pytest.fail(f"{message}; {REQUIRE_DATA_ENV} is set, so this is a failure")
    pytest.skip(message)


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """The real Linemod-Occluded subset (read-only): $PRGCN_LMO_ROOT or ../shared/data/bop/lmo.

    Missing, the test skips with a reason naming the variable and where to get the data;
    under ``PRGCN_REQUIRE_DATA=1`` (``.ci/run``) it fails instead.
    """
    return require_real_data(lmo_data_root(), "the real LM-O data")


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
