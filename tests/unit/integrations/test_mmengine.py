"""mmengine glue, with the real mmengine package: our names built from ``type=`` configs."""

from __future__ import annotations

import re

import pytest
import torch
from mmengine.registry import Registry
from prgcn_modules.integrations.mmengine import register_into

import prgcn_modules
from prgcn_modules import hookimpl
from prgcn_modules.errors import DuplicateModuleError, InputError, UnknownModuleError
from prgcn_modules.plugins import register_plugin, reset_plugins
from prgcn_modules.registry import get_registry


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


def test_modules_build_from_mmengine_configs():
    models = Registry("model", scope="prgcn_test")
    names = register_into(models)
    assert names == get_registry("modules").list()
    prn = models.build(dict(type="prn", num_points=30, num_refined=64))
    assert type(prn) is prgcn_modules.PRN
    assert prn(torch.rand(2, 30, 3)).fine.shape == (2, 64, 3)
    fusion = models.build(dict(type="mmf_gcn", rgb_channels=8, k=4, num_refined_samples=8))
    assert type(fusion) is prgcn_modules.MMFGCN


def test_models_kind_prefix_and_a_subset():
    registry = Registry("pose_model", scope="prgcn_test")
    assert register_into(registry, "models", names=["prgcn"], prefix="prgcn_") == ["prgcn_prgcn"]
    model = registry.build(
        dict(type="prgcn_prgcn", num_objects=2, num_refined=16, num_refined_samples=8, k=4)
    )
    assert type(model) is prgcn_modules.PRGCN and model.num_objects == 2
    with pytest.raises(UnknownModuleError, match="no models entry named 'nope'"):
        register_into(registry, "models", names=["nope"])


def test_a_plugins_module_reaches_mmengine_too():
    class Block(torch.nn.Module):
        def __init__(self, width=3):
            super().__init__()
            self.width = width

    class Plugin:
        @hookimpl
        def prgcn_register_modules(self, registry):
            registry.register_module("mm_block", module=Block)

    register_plugin(Plugin(), name="mm-plugin")
    registry = Registry("model", scope="prgcn_test")
    register_into(registry)
    assert registry.build(dict(type="mm_block", width=7)).width == 7


def test_a_taken_name_names_both_and_registers_nothing():
    registry = Registry("model", scope="prgcn_test")

    @registry.register_module(name="prn")
    class HostPRN:
        pass

    with pytest.raises(
        DuplicateModuleError,
        match=r"'prn' is taken in mmengine registry 'model' "
        r"by .*HostPRN; ours is prgcn_modules.nn.prn.PRN .*prefix='prgcn_'",
    ):
        register_into(registry)
    assert list(registry.module_dict) == ["prn"]
    register_into(registry, force=True)
    assert registry.get("prn") is prgcn_modules.PRN
    assert register_into(registry) == get_registry("modules").list()  # again: a no-op


def test_bad_arguments():
    with pytest.raises(
        InputError, match="registry must be an mmengine.registry.Registry; got dict"
    ):
        register_into({})
    with pytest.raises(InputError, match="kind must be one of"):
        register_into(Registry("model", scope="prgcn_test"), "model")
    with pytest.raises(InputError, match="prefix must be a string without '.'"):
        register_into(Registry("model", scope="prgcn_test"), prefix="prgcn.")


def test_the_mmengine_extra_is_declared_and_installed_by_make():
    from importlib import metadata
    from pathlib import Path

    requires = metadata.requires("prgcn-modules") or []
    assert 'mmengine-lite>=0.10; extra == "mmengine"' in requires
    makefile = (Path(__file__).resolve().parents[3] / "Makefile").read_text()
    extras = re.search(r"pip install --quiet -e '\.\[([a-z0-9,]+)\]'", makefile).group(1)
    assert set(metadata.metadata("prgcn-modules").get_all("Provides-Extra")) <= set(
        extras.split(",")
    )
