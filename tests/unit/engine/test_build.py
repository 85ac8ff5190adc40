"""Run building blocks: the cache folder, the cached synthetic dataset, demo configs, the model
config checks, object metadata."""

from __future__ import annotations

import pytest
import torch

from prgcn_modules.data import synth
from prgcn_modules.engine import build
from prgcn_modules.engine.build import (
    default_cache_dir,
    ensure_dataset,
    model_config,
    object_metadata,
    open_bop,
    synth_dataset_path,
)
from prgcn_modules.engine.config import DataConfig, SynthConfig, load_config
from prgcn_modules.engine.demo import demo_config
from prgcn_modules.errors import ConfigError


def test_cache_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "prgcn_modules"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "prgcn_modules"


def test_synth_path_is_named_by_its_settings(tmp_path):
    a = synth_dataset_path(SynthConfig(cache_dir=str(tmp_path)))
    assert a == synth_dataset_path(SynthConfig(cache_dir=str(tmp_path)))
    assert a.parent == tmp_path / "datasets"
    assert a != synth_dataset_path(SynthConfig(cache_dir=str(tmp_path), seed=1))
    assert a != synth_dataset_path(SynthConfig(cache_dir=str(tmp_path), options={"width": 320}))


def test_synth_path_changes_with_the_generator_version(monkeypatch, tmp_path):
    from prgcn_modules.data import synth

    a = synth_dataset_path(SynthConfig(cache_dir=str(tmp_path)))
    monkeypatch.setattr(synth, "GENERATOR_VERSION", synth.GENERATOR_VERSION + 1)
    assert synth_dataset_path(SynthConfig(cache_dir=str(tmp_path))) != a


def test_ensure_dataset_generates_once(monkeypatch, tmp_path):
    calls = []

    def fake_generate(path, **kwargs):
        calls.append(kwargs)
        path.mkdir(parents=True)
        return path

    monkeypatch.setattr(synth, "generate_dataset", fake_generate)
    data = DataConfig(synth=SynthConfig(cache_dir=str(tmp_path), options={"width": 320}))
    first = ensure_dataset(data, progress=False)
    second = ensure_dataset(data, progress=False)
    assert first == second and (first / ".complete").is_file()
    assert len(calls) == 1 and calls[0]["width"] == 320 and calls[0]["num_scenes"] == 6
    given = DataConfig(root=str(tmp_path / "mine"))
    assert ensure_dataset(given) == tmp_path / "mine"
    assert len(calls) == 1


def test_demo_configs():
    full, quick = demo_config(), demo_config(quick=True)
    assert full.train.time_budget_s <= 480 and quick.train.time_budget_s <= 60
    assert quick.data.synth.num_scenes < full.data.synth.num_scenes
    assert quick.model == full.model  # the same model, less data and fewer steps
    assert full.output_dir == "out/demo" and quick.output_dir == "out/demo-quick"
    assert demo_config(overrides=["train.epochs=2"]).train.epochs == 2


def test_model_config_takes_the_data_sizes_and_refuses_contradictions():
    config = load_config(overrides=["model.k=8"])
    cfg = model_config(config.model, num_objects=3, num_points=100)
    assert (cfg.num_objects, cfg.num_points, cfg.k) == (3, 100, 8)
    with pytest.raises(ConfigError, match="model.num_points is 50 but the data gives 100"):
        model_config({"num_points": 50}, num_objects=3, num_points=100)
    with pytest.raises(ConfigError, match=r"unknown config key 'model\.kk'"):
        model_config({"kk": 3}, num_objects=3, num_points=100)


def test_object_metadata(tiny_dataset):
    config = load_config()
    bop = open_bop(tiny_dataset, "train", config.data)
    meta = object_metadata(bop, num_points=20)
    count = len(bop.obj_ids)
    assert meta["obj_ids"] == list(bop.obj_ids)
    assert len(meta["names"]) == len(meta["diameters"]) == len(meta["symmetric"]) == count
    assert meta["points"].shape == (count, 20, 3)
    assert meta["extents"].shape == meta["min_corner"].shape == (count, 3)
    # surface points lie inside the models_info box
    low = meta["min_corner"][:, None] - 1e-4
    high = (meta["min_corner"] + meta["extents"])[:, None] + 1e-4
    assert bool(((meta["points"] >= low) & (meta["points"] <= high)).all())
    assert build.object_metadata(bop, num_points=20)["points"].equal(meta["points"])  # seeded


def test_forward_batch_passes_each_crops_valid_size():
    seen = {}

    def model(rgb_crop, choose, points, obj_index, *, crop_sizes=None):
        seen.update(args=(rgb_crop, choose, points, obj_index), crop_sizes=crop_sizes)
        return "output"

    batch = {key: torch.zeros(1) for key in build.INPUT_KEYS}
    batch["crop_size"] = torch.tensor([[40, 80]])
    assert build.forward_batch(model, batch) == "output"
    assert seen["args"] == tuple(batch[key] for key in build.INPUT_KEYS)
    assert seen["crop_sizes"] is batch["crop_size"]
    del batch["crop_size"]
    build.forward_batch(model, batch)
    assert seen["crop_sizes"] is None
