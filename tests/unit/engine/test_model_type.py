"""``model.type`` resolves through the models registry; the engine's model contract is checked."""

from __future__ import annotations

import pytest
import torch
from engine_standin import TinyModel

from prgcn_modules import PRGCN, hookimpl
from prgcn_modules.engine.build import (
    build_model,
    check_trainable_model,
    load_trained_model,
    model_type,
)
from prgcn_modules.engine.checkpoint import save_checkpoint
from prgcn_modules.engine.config import RunConfig, config_to_dict, load_config
from prgcn_modules.engine.train import export_model
from prgcn_modules.errors import CheckpointError, ConfigError, PluginError, UnknownModuleError
from prgcn_modules.nn.dgcnn import DGCNN
from prgcn_modules.nn.mmfgcn import MMFGCN
from prgcn_modules.plugins import register_plugin, reset_plugins

SMALL = ["model.num_refined=16", "model.num_refined_samples=8", "model.k=4"]


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


def tiny_model(num_objects, num_points=8, use_prn=True):
    return TinyModel(num_objects=num_objects, use_prn=use_prn)


def no_sizes_model(use_prn=False):
    return TinyModel(num_objects=2, use_prn=use_prn)


class NotAModule:
    def loss(self, output, batch):
        return output


class WrongForward(torch.nn.Module):
    prn = None
    discriminator = None

    def forward(self, points):
        return points

    def loss(self, output, batch):
        return output


class PrnWithoutItsLoss(TinyModel):
    prn_loss = None


class ModelsPlugin:
    @hookimpl
    def prgcn_register_models(self, registry):
        registry.register_module("tiny", module=tiny_model)
        registry.register_module("no-sizes", module=no_sizes_model)
        registry.register_module("not-a-module", module=lambda **_: NotAModule())
        registry.register_module("wrong-forward", module=lambda **_: WrongForward())
        registry.register_module("prn-no-loss", module=lambda **_: PrnWithoutItsLoss())


@pytest.fixture
def models_plugin():
    register_plugin(ModelsPlugin(), name="test-models")


def config(*overrides):
    return load_config(overrides=list(overrides))


def test_the_resolved_config_names_its_model_type():
    assert RunConfig().model == {"type": "prgcn"}
    assert config("model.k=4").model == {"type": "prgcn", "k": 4}
    assert config("model.type=tiny").model == {"type": "tiny"}
    assert config_to_dict(config())["model"]["type"] == "prgcn"
    assert model_type({}) == "prgcn"
    with pytest.raises(ConfigError, match=r"'model.type' must be a model name .*got 3"):
        model_type({"type": 3})


def test_prgcn_is_the_default_and_dgcnn_baseline_is_table_5s():
    model = build_model(config(*SMALL), num_objects=3)
    assert type(model) is PRGCN and isinstance(model.fusion, MMFGCN)
    baseline = build_model(config(*SMALL, "model.type=dgcnn-baseline"), num_objects=3)
    assert type(baseline) is PRGCN and isinstance(baseline.fusion, DGCNN)
    assert baseline.prn is not None  # the same model but its fusion
    with pytest.raises(ConfigError, match="model.use_mmfgcn must be false for model.type"):
        build_model(
            config(*SMALL, "model.type=dgcnn-baseline", "model.use_mmfgcn=true"), num_objects=3
        )


@pytest.mark.parametrize(
    ("variant", "has_prn", "has_mmfgcn"),
    [
        ("densefusion", False, False),
        ("densefusion+prn", True, False),
        ("densefusion+mmfgcn", False, True),
        ("densefusion+both", True, True),
    ],
)
def test_the_densefusion_variants_are_model_types(variant, has_prn, has_mmfgcn):
    from prgcn_modules.adapters.densefusion import DenseFusionPoseModel

    sets = ["data.num_points=40", f"model.type={variant}", "model.refine_iterations=1"]
    model = build_model(config(*sets), num_objects=3)
    assert type(model) is DenseFusionPoseModel and model.config.variant == variant
    assert model.config.num_objects == 3 and model.config.num_points == 40
    assert (model.prn is not None) == has_prn
    assert isinstance(getattr(model.net, "mmfgcn", None), MMFGCN) == has_mmfgcn
    check_trainable_model(model)
    with pytest.raises(ConfigError, match="model.num_refined_sample"):
        build_model(config(*sets, "model.num_refined_sample=3"), num_objects=3)


def test_prgcn_keys_keep_their_messages():
    with pytest.raises(ConfigError, match=r"unknown config key 'model.kk'; did you mean 'model.k'"):
        build_model(config("model.kk=3"), num_objects=3)
    with pytest.raises(ConfigError, match="model.num_objects is 4 but the data gives 3"):
        build_model(config("model.num_objects=4"), num_objects=3)


def test_a_registered_model_gets_its_section_and_the_data_sizes(models_plugin):
    model = build_model(config("model.type=tiny", "model.use_prn=false"), num_objects=5)
    assert type(model) is TinyModel and model.num_objects == 5 and model.prn is None
    # a factory that takes neither size gets neither
    assert type(build_model(config("model.type=no-sizes"), num_objects=5)) is TinyModel


def test_a_key_the_factory_does_not_take_is_a_config_error(models_plugin):
    with pytest.raises(
        ConfigError,
        match=r"model.type 'tiny' \(.*tiny_model .*registered by plugin 'test-models'.*\) does "
        r"not take model.use_pnr \(did you mean model.use_prn\?\); it takes num_objects, "
        r"num_points, use_prn",
    ):
        build_model(config("model.type=tiny", "model.use_pnr=false"), num_objects=2)


def test_an_unknown_type_lists_close_matches(models_plugin):
    with pytest.raises(
        UnknownModuleError, match=r"no models entry named 'tyni'; did you mean 'tiny'"
    ):
        build_model(config("model.type=tyni"), num_objects=2)


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("not-a-module", "it is a NotAModule, not a torch.nn.Module"),
        (
            "wrong-forward",
            r"its forward cannot be called as forward\(rgb_crop, choose, points, obj_index, "
            r"crop_sizes=...\)",
        ),
        ("prn-no-loss", r"it has a prn but no method prn_loss\(prn_output, batch\)"),
    ],
)
def test_a_model_breaking_the_contract_is_a_clear_error(models_plugin, name, problem):
    with pytest.raises(
        PluginError,
        match=rf"model.type '{name}' \(.*registered by plugin 'test-models'.*\) does not keep "
        rf"the engine's model contract: {problem}.*docs/plugins.md",
    ):
        build_model(config(f"model.type={name}"), num_objects=2)


def test_the_contract_check_accepts_what_the_engine_trains():
    check_trainable_model(TinyModel())
    check_trainable_model(TinyModel(use_prn=False))
    with pytest.raises(PluginError, match="it has no method loss"):
        check_trainable_model(torch.nn.Linear(2, 2))
    with pytest.raises(PluginError, match="discriminator is a str"):
        model = TinyModel()
        model.__dict__["discriminator"] = "a string"
        check_trainable_model(model)


def test_the_checkpoint_records_the_type_and_reloads_the_model(models_plugin, tmp_path):
    cfg = config("model.type=tiny", "model.use_prn=false")
    model = build_model(cfg, num_objects=2)
    objects = {"obj_ids": [1, 2]}
    path = export_model(tmp_path / "model.pt", model, config=cfg, metadata={"objects": objects})
    assert torch.load(path, weights_only=True)["config"]["model"] == {
        "type": "tiny",
        "use_prn": False,
    }
    loaded, _, loaded_config = load_trained_model(path)
    assert type(loaded) is TinyModel and loaded_config.model["type"] == "tiny"
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], tensor)
    reset_plugins()  # the plugin is gone: the checkpoint says what is missing
    with pytest.raises(
        CheckpointError,
        match=r"holds a model.type that is not registered: "
        r"no models entry named 'tiny'.*Install the plugin",
    ):
        load_trained_model(path)


def test_old_checkpoints_without_a_type_are_prgcn(tmp_path):
    cfg = config(*SMALL)
    model = build_model(cfg, num_objects=2)
    data = config_to_dict(cfg)
    del data["model"]["type"]  # as written before model.type existed
    state = {"model": model.state_dict(), "config": data, "objects": {"obj_ids": [1, 2]}}
    path = save_checkpoint(tmp_path / "old.pt", state)
    loaded, _, loaded_config = load_trained_model(path)
    assert type(loaded) is PRGCN and loaded_config.model["type"] == "prgcn"


def test_coordinate_head_checkpoints_from_before_the_votes_load_as_fit(tmp_path):
    """A coordinate-head model saved before ``model.translation`` existed has no vote weights:
    it loads as ``translation="fit"``, with its weights; a current one keeps its votes."""
    cfg = config(*SMALL, "model.head=coordinates", "model.translation=fit")
    model = build_model(cfg, num_objects=2)
    data = config_to_dict(cfg)
    del data["model"]["translation"]  # as written before the votes existed
    state = {"model": model.state_dict(), "config": data, "objects": {"obj_ids": [1, 2]}}
    path = save_checkpoint(tmp_path / "old.pt", state)
    loaded, _, loaded_config = load_trained_model(path)
    assert loaded_config.model["translation"] == "fit" and loaded.head.translation == "fit"
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], tensor)
    votes = build_model(config(*SMALL, "model.head=coordinates"), num_objects=2)
    data = config_to_dict(config(*SMALL, "model.head=coordinates"))
    assert "translation" not in data["model"]  # the default: votes, and their weights
    state = {"model": votes.state_dict(), "config": data, "objects": {"obj_ids": [1, 2]}}
    loaded, _, loaded_config = load_trained_model(save_checkpoint(tmp_path / "new.pt", state))
    assert "translation" not in loaded_config.model and loaded.head.translation == "offset"


def test_pvn3d_checkpoints_from_before_the_cpu_sizing_load_with_pvn3d_widths(tmp_path):
    """A PVN3D-style model saved before ``head_channels``, ``radius_scale`` and
    ``texture_output_stride`` existed had PVN3D's 1024-wide heads, radii and stride 8: it loads
    with those, weights and all; a current one keeps today's CPU sizing."""
    small = ["model.type=pvn3d", "model.texture_psp_channels=32", "model.texture_up_channels=[]"]
    old_cfg = config(
        *small, "model.head_channels=[1024,512]", "model.radius_scale=1.0",
        "model.texture_output_stride=8", "model.colour_skip=false",
    )
    model = build_model(old_cfg, num_objects=2)
    data = config_to_dict(old_cfg)
    for key in ("head_channels", "radius_scale", "texture_output_stride", "colour_skip"):
        del data["model"][key]  # as written before these keys existed
    state = {"model": model.state_dict(), "config": data, "objects": {"obj_ids": [1, 2]}}
    loaded, _, loaded_config = load_trained_model(save_checkpoint(tmp_path / "old.pt", state))
    assert loaded_config.model["head_channels"] == [1024, 512]
    assert loaded.net.radius_scale == 1.0 and loaded.net.pointnet2.sa[0].radii == (0.0175, 0.025)
    assert loaded.net.texture.config.output_stride == 8
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], tensor)
    current = build_model(config(*small), num_objects=2)
    data = config_to_dict(config(*small))
    state = {"model": current.state_dict(), "config": data, "objects": {"obj_ids": [1, 2]}}
    loaded, _, loaded_config = load_trained_model(save_checkpoint(tmp_path / "new.pt", state))
    assert "head_channels" not in loaded_config.model
    assert loaded.net.head_channels == (256, 128) and loaded.net.radius_scale == 2.5
    assert loaded.net.colour_skip  # the CPU default: each point's colour at the heads
