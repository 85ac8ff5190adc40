"""prgcn_modules.registry: registration forms, strict duplicates, helpful unknown names."""

from __future__ import annotations

import pytest
import torch

import prgcn_modules
from prgcn_modules.errors import DuplicateModuleError, InputError, UnknownModuleError
from prgcn_modules.plugins import (
    KINDS,
    MODULES,
    create_module,
    get_registry,
    list_modules,
    register_module,
    reset_plugins,
)
from prgcn_modules.registry import Registry, snake_case


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


class Widget:
    def __init__(self, size=1):
        self.size = size


def make_gadget(size=2):
    return Widget(size)


def test_every_registration_form():
    registry = Registry("things")

    @registry.register_module("widget")
    class Named(Widget):
        pass

    @registry.register_module()
    class EdgeConvLike(Widget):
        pass

    @registry.register_module
    class PointDiscriminatorLike(Widget):
        pass

    assert registry.register_module("gadget", module=make_gadget) is make_gadget
    assert registry.list() == ["edge_conv_like", "gadget", "point_discriminator_like", "widget"]
    assert registry.get("widget") is Named
    assert registry.create("gadget", size=5).size == 5
    assert "widget" in registry and "nope" not in registry and len(registry) == 4
    assert list(registry) == registry.list()


def test_snake_case_names():
    assert [snake_case(n) for n in ("PRN", "EdgeConv", "MMFGCN", "PoseHead", "DGCNNBlock")] == [
        "prn",
        "edge_conv",
        "mmfgcn",
        "pose_head",
        "dgcnn_block",
    ]


def test_list_matches_shell_patterns():
    registry = Registry("things")
    for name in ("edge_conv", "edge_pool", "prn", "dgcnn-baseline"):
        registry.register_module(name, module=make_gadget)
    assert registry.list("edge*") == ["edge_conv", "edge_pool"]
    assert registry.list("*-*") == ["dgcnn-baseline"]
    assert registry.list("x*") == []
    with pytest.raises(InputError, match="pattern must be a string"):
        registry.list(3)


def test_a_duplicate_names_both_definitions():
    registry = Registry("things")
    registry.register_module("widget", module=Widget)
    with pytest.raises(DuplicateModuleError) as caught:
        registry.register_module("widget", module=make_gadget)
    text = str(caught.value)
    assert "things name 'widget' is defined twice" in text
    assert f"{__name__}.Widget (" in text and "test_registry.py:" in text  # first, with its line
    assert f"{__name__}.make_gadget (" in text  # then the second
    assert "a direct register_module call" in text and "override=True" in text
    assert registry.get("widget") is Widget  # unchanged


def test_the_same_object_again_is_a_no_op_and_override_replaces():
    registry = Registry("things")
    registry.register_module("widget", module=Widget)
    registry.register_module("widget", module=Widget)
    registry.register_module("widget", module=make_gadget, override=True)
    assert registry.get("widget") is make_gadget


def test_an_unknown_name_lists_close_matches():
    registry = Registry("things")
    for name in ("prn", "prgcn", "mmf_gcn"):
        registry.register_module(name, module=make_gadget)
    with pytest.raises(UnknownModuleError) as caught:
        registry.get("pnr")
    assert isinstance(caught.value, KeyError)
    assert str(caught.value) == (
        "no things entry named 'pnr'; did you mean 'prn' or 'prgcn'?; "
        "registered: mmf_gcn, prgcn, prn"
    )


def test_library_unknown_names_also_list_the_loaded_plugins():
    with pytest.raises(
        UnknownModuleError,
        match=r"did you mean 'mmf_gcn'.*plugins loaded: "
        r"builtin \(prgcn-modules .*'prgcn_modules' entry-point group",
    ):
        create_module("mmfgcn")


@pytest.mark.parametrize("name", ["", "has space", "-lead", "a/b", 3])
def test_malformed_names_are_refused(name):
    with pytest.raises(InputError, match="name must be a non-empty string"):
        Registry("things").register_module(name, module=make_gadget)


def test_only_callables_are_registered():
    with pytest.raises(InputError, match="must be a class or a function; got int"):
        Registry("things").register_module("x", module=3)


def test_unregister():
    registry = Registry("things")
    registry.register_module("widget", module=Widget)
    assert registry.unregister("widget").obj is Widget
    with pytest.raises(UnknownModuleError):
        registry.unregister("widget")


def test_library_registries_and_top_level_functions():
    assert [get_registry(kind).kind for kind in KINDS] == list(KINDS)
    with pytest.raises(InputError, match="kind must be one of"):
        get_registry("model")
    assert prgcn_modules.create_module is create_module
    assert prgcn_modules.list_modules is list_modules
    assert prgcn_modules.register_module is register_module
    prn = create_module("prn", num_points=20, num_refined=64)
    assert type(prn) is prgcn_modules.PRN and prn(torch.rand(1, 20, 3)).fine.shape == (1, 64, 3)


def test_a_direct_registration_survives_plugin_reloads():
    @register_module("my_block_for_test")
    class MyBlock(torch.nn.Module):
        pass

    try:
        assert "my_block_for_test" in list_modules("my_*")
        reset_plugins()
        assert create_module("my_block_for_test").__class__ is MyBlock
        assert MODULES.entry("my_block_for_test").plugin is None
    finally:
        MODULES.unregister("my_block_for_test")
