"""mmengine glue, with the real mmengine package: our names built from ``type=`` configs."""

from __future__ import annotations

import re
import sys
import textwrap

import pytest
import torch
from mmengine.registry import Registry
from prgcn_modules.integrations.mmengine import register_into

import prgcn_modules
from prgcn_modules import hookimpl
from prgcn_modules.errors import DuplicateModuleError, InputError, UnknownModuleError
from prgcn_modules.plugins import get_registry, register_plugin, reset_plugins


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


def test_modules_build_from_mmengine_configs():
    models = Registry("model", scope="prgcn_test")
    names = register_into(models)
    snake = get_registry("modules").list()
    assert names[::2] == snake and "PRN" in names and "MMFGCN" in names
    assert register_into(Registry("model", scope="prgcn_t2"), class_names=False) == snake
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
    assert register_into(registry, class_names=False) == get_registry("modules").list()  # no-op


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

    root = Path(__file__).resolve().parents[3]
    pyproject = (root / "pyproject.toml").read_text()
    section = pyproject.split("[project.optional-dependencies]")[1].split("\n[")[0]
    extras = dict(re.findall(r"^([a-z0-9_-]+) = (\[.*\])", section, flags=re.M))
    # OpenMMLab's full mmengine, which mmdet / mmpose install (mmengine-lite ships the same
    # import package under another distribution name: the two overwrite each other)
    assert extras["mmengine"] == '["mmengine>=0.10"]'
    assert metadata.version("mmengine")
    makefile = (root / "Makefile").read_text()
    made = re.search(r"pip install --quiet -e '\.\[([a-z0-9,]+)\]'", makefile).group(1)
    assert set(extras) <= set(made.split(","))


CONFIG = """
    custom_imports = dict(imports=["prgcn_modules.integrations.mmengine"])
    prn = dict(type="PRN", num_points=30, num_refined=64)
    prn_snake = dict(type="prn", num_points=30, num_refined=64)
    fusion = dict(type="MMFGCN", rgb_channels=8, k=4, num_refined_samples=8)
    model = dict(type="PRGCN", num_objects=2, num_refined=16, num_refined_samples=8, k=4)
    baseline = dict(type="DGCNN", rgb_channels=8, k=4, num_refined_samples=8)
"""


def test_a_config_file_reaches_the_modules_through_custom_imports(tmp_path):
    from mmengine.config import Config
    from mmengine.registry import MODELS

    # as in a fresh interpreter: our module not imported, none of our names in the root registry
    ours = [name for name, obj in MODELS.module_dict.items() if obj.__module__.startswith("prgcn")]
    for name in ours:
        del MODELS._module_dict[name]
    del sys.modules["prgcn_modules.integrations.mmengine"]
    (tmp_path / "config.py").write_text(textwrap.dedent(CONFIG))
    cfg = Config.fromfile(tmp_path / "config.py")  # its custom_imports alone registers them
    assert "prgcn_modules.integrations.mmengine" in sys.modules
    # a toolbox's registry, as mmdet / mmpose declare theirs: a child of mmengine's root MODELS
    host_models = Registry("model", parent=MODELS, scope="prgcn_test_toolbox")
    built = {key: type(host_models.build(cfg[key])) for key in ("prn", "prn_snake", "fusion")}
    built.update({key: type(host_models.build(cfg[key])) for key in ("model", "baseline")})
    assert built == {
        "prn": prgcn_modules.PRN, "prn_snake": prgcn_modules.PRN, "fusion": prgcn_modules.MMFGCN,
        "model": prgcn_modules.PRGCN, "baseline": prgcn_modules.DGCNN,
    }  # fmt: skip


def test_import_registered_snake_and_class_names_into_the_root_registry():
    from mmengine.registry import MODELS
    from prgcn_modules.integrations.mmengine import REGISTERED

    for name, cls in (("prn", prgcn_modules.PRN), ("PRN", prgcn_modules.PRN),
                      ("mmf_gcn", prgcn_modules.MMFGCN), ("MMFGCN", prgcn_modules.MMFGCN),
                      ("PRGCN", prgcn_modules.PRGCN), ("DGCNN", prgcn_modules.DGCNN)):  # fmt: skip
        assert name in REGISTERED and MODELS.get(name) is cls
