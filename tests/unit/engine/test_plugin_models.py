"""A plugin distribution outside the repository: its entry point registers a module and a
model; ``create_module`` builds the module; ``prgcn train / eval / infer`` run the model.

The distribution is built from its own pyproject.toml by pip and the project's build backend
into a folder of its own (``pip install --target``), which goes on ``sys.path`` (this process)
or ``PYTHONPATH`` (the ``prgcn`` processes): the same ``.dist-info`` and entry points an
editable install writes, without touching the virtual environment, so nothing is left behind.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from tiny_run import prgcn_command

from prgcn_modules import create_module
from prgcn_modules.engine.build import load_trained_model
from prgcn_modules.errors import CheckpointError
from prgcn_modules.plugins import get_registry, loaded_plugins, reset_plugins

PLUGIN_MODULE = "toy_prgcn_plugin"

PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "toy-prgcn-plugin"
version = "0.3.0"

[project.entry-points.prgcn_modules]
toy = "toy_prgcn_plugin"

[tool.setuptools]
py-modules = ["toy_prgcn_plugin"]
"""

PLUGIN = '''
"""A third party's plugin: one module and one pose model, registered through the hooks."""
from typing import NamedTuple

import torch
from torch import nn

from prgcn_modules import hookimpl


class ToyBlock(nn.Module):
    """points (B, N, 3) -> features (B, N, channels)."""

    def __init__(self, channels=8):
        super().__init__()
        self.linear = nn.Linear(3, channels)

    def forward(self, points):
        return torch.relu(self.linear(points))


class ToyOutput(NamedTuple):
    rotation: torch.Tensor
    translation: torch.Tensor
    confidence: torch.Tensor
    refined: None


class ToyLoss(NamedTuple):
    total: torch.Tensor
    pose: torch.Tensor


class ToyPoseModel(nn.Module):
    """Translation = a confidence-picked point plus a learnt offset; rotation = identity."""

    def __init__(self, num_objects, num_points, hidden=16):
        super().__init__()
        self.num_objects, self.num_points = num_objects, num_points
        self.block = ToyBlock(hidden)
        self.head = nn.Linear(hidden, 4)
        self.prn = None
        self.discriminator = None

    def forward(self, rgb_crop, choose, points, obj_index, *, crop_sizes=None):
        B = points.shape[0]
        centre = points.mean(1, keepdim=True)
        out = self.head(self.block(points - centre))  # (B, N, 4)
        confidence = torch.sigmoid(out[..., 3])
        per_point = points + 0.05 * out[..., :3]
        best = confidence.argmax(1)
        translation = per_point[torch.arange(B), best]
        rotation = torch.eye(3, device=points.device).expand(B, 3, 3)
        self.per_point = per_point
        return ToyOutput(rotation, translation, confidence, None)

    def loss(self, output, batch):
        error = (self.per_point - batch["translation"][:, None]).norm(dim=-1)  # (B, N)
        c = output.confidence
        pose = (error * c - 0.015 * torch.log(c)).mean()
        return ToyLoss(pose, pose)


@hookimpl
def prgcn_register_modules(registry):
    registry.register_module("toy_block")(ToyBlock)


@hookimpl
def prgcn_register_models(registry):
    registry.register_module("toy-pose", module=ToyPoseModel)
'''


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory) -> Path:
    """The plugin distribution, built and installed into a folder of its own."""
    source = tmp_path_factory.mktemp("toy-plugin-src")
    (source / "pyproject.toml").write_text(PYPROJECT)
    (source / f"{PLUGIN_MODULE}.py").write_text(textwrap.dedent(PLUGIN))
    site = tmp_path_factory.mktemp("toy-plugin-site")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-index",
            "--no-build-isolation",
            "--target",
            str(site),
            str(source),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    assert (site / "toy_prgcn_plugin-0.3.0.dist-info" / "entry_points.txt").is_file()
    return site


@pytest.fixture
def installed(plugin_site, monkeypatch):
    """The plugin importable in this process (undone afterwards)."""
    monkeypatch.syspath_prepend(str(plugin_site))
    importlib.invalidate_caches()
    reset_plugins()
    yield plugin_site
    reset_plugins()
    sys.modules.pop(PLUGIN_MODULE, None)


def _env(site: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH")]))
    env.pop("PRGCN_DISABLE_PLUGIN_AUTOLOAD", None)
    return env


def test_the_entry_point_registers_a_module_and_a_model(installed):
    block = create_module("toy_block", channels=5)
    assert type(block).__module__ == PLUGIN_MODULE
    assert block(torch.zeros(2, 7, 3)).shape == (2, 7, 5)
    toy = next(info for info in loaded_plugins() if info.name == "toy")
    assert (toy.distribution, toy.version, toy.value) == (
        "toy-prgcn-plugin",
        "0.3.0",
        PLUGIN_MODULE,
    )
    entry = get_registry("models").entry("toy-pose")
    assert entry.plugin == "toy" and "toy-prgcn-plugin 0.3.0" in entry.origin
    assert get_registry("modules").entry("prn").plugin == "builtin"  # built-ins still there


def test_autoload_off_leaves_the_plugin_out(installed, monkeypatch):
    monkeypatch.setenv("PRGCN_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert [info.name for info in loaded_plugins()] == ["builtin"]
    with pytest.raises(KeyError, match=r"no modules entry named 'toy_block'.*PRGCN_DISABLE"):
        create_module("toy_block")


@pytest.mark.slow
def test_prgcn_trains_evaluates_and_infers_the_plugins_model(plugin_site, tiny_dataset, tmp_path):
    env = _env(plugin_site)
    listed = subprocess.run(
        prgcn_command("plugins"), env=env, capture_output=True, text=True, check=True
    ).stdout
    assert re.search(r"^  toy +toy-prgcn-plugin 0\.3\.0  toy_prgcn_plugin$", listed, re.M)
    assert re.search(r"^  toy-pose +toy +toy_prgcn_plugin\.ToyPoseModel$", listed, re.M)
    assert re.search(r"^  toy_block +toy +toy_prgcn_plugin\.ToyBlock$", listed, re.M)

    out = tmp_path / "run"
    train = subprocess.run(
        prgcn_command(
            "train",
            "--data",
            str(tiny_dataset),
            "--output",
            str(out),
            *(
                f"--set={item}"
                for item in (
                    "model.type=toy-pose",
                    "model.hidden=8",
                    "data.num_model_points=50",
                    "data.num_gt_points=32",
                    "train.epochs=2",
                    "train.batch_size=4",
                    "train.max_steps_per_epoch=2",
                    "train.num_threads=1",
                    "train.progress=false",
                    "train.device=cpu",
                    "eval.max_samples=4",
                    "eval.plots=false",
                )
            ),
        ),
        env=env,
        capture_output=True,
        text=True,
    )
    assert train.returncode == 0, train.stderr[-3000:]
    assert "epoch 2/2 [joint]" in train.stdout
    assert "| all |" in train.stdout  # the end-of-run evaluation's table
    assert (out / "eval" / "report.md").is_file()
    saved = torch.load(out / "model.pt", weights_only=True)
    assert saved["config"]["model"] == {"type": "toy-pose", "hidden": 8}  # the type is recorded
    assert set(saved["model"]) == {
        "block.linear.weight",
        "block.linear.bias",
        "head.weight",
        "head.bias",
    }
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("total" in str(record) for record in metrics)

    infer = subprocess.run(
        prgcn_command(
            "infer",
            str(out / "model.pt"),
            "--bop",
            str(tiny_dataset),
            "--scene",
            "0",
            "--image",
            "0",
            "--output",
            str(tmp_path / "infer"),
        ),
        env=env,
        capture_output=True,
        text=True,
    )
    assert infer.returncode == 0, infer.stderr[-3000:]
    poses = json.loads((tmp_path / "infer" / "poses.json").read_text())
    assert poses["instances"] and all(
        item["R"] == [[1, 0, 0], [0, 1, 0], [0, 0, 1]] for item in poses["instances"]
    )

    # without the plugin the checkpoint cannot be rebuilt, and says why
    reset_plugins()
    try:
        with pytest.raises(
            CheckpointError,
            match=r"not registered: no models entry named "
            r"'toy-pose'.*Install the plugin that provides it",
        ):
            load_trained_model(out / "model.pt")
    finally:
        reset_plugins()
