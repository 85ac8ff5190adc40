"""A host framework's own pluggy manager gets our hooks and our names through one call."""

from __future__ import annotations

import pluggy
import pytest
import torch
from mmengine.registry import Registry as MMRegistry
from prgcn_modules.integrations.pluggy_host import (
    HOOK_NAMES,
    host_hookspecs,
    host_plugin,
    register_with_host,
)

import prgcn_modules
from prgcn_modules import hookimpl, hookspecs
from prgcn_modules.errors import InputError
from prgcn_modules.plugins import KINDS, get_registry, register_plugin, reset_plugins
from prgcn_modules.registry import Registry


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


class HostRegistry:
    """A host's own minimal registry: register_module(name) returns a decorator."""

    def __init__(self):
        self.items = {}

    def register_module(self, name):
        def decorator(obj):
            self.items[name] = obj
            return obj

        return decorator


def test_one_call_gives_a_host_manager_every_kind():
    manager = pluggy.PluginManager("myhost")
    plugin = register_with_host(manager)
    assert manager.get_plugin("prgcn_modules") is plugin
    for kind, hook_name in zip(KINDS, HOOK_NAMES, strict=True):
        caller = getattr(manager.hook, hook_name)
        assert caller.spec.function.__doc__ == getattr(hookspecs, hook_name).__doc__
        host_registry = HostRegistry()
        caller(registry=host_registry)
        assert sorted(host_registry.items) == get_registry(kind).list()
    modules = HostRegistry()
    manager.hook.prgcn_register_modules(registry=modules)
    assert modules.items["prn"] is prgcn_modules.PRN


def test_a_host_filling_an_mmengine_registry_and_ours():
    manager = pluggy.PluginManager("myhost")
    register_with_host(manager)
    mm = MMRegistry("model", scope="myhost")
    manager.hook.prgcn_register_modules(registry=mm)
    assert (
        type(mm.build(dict(type="edge_conv", in_channels=3, out_channels=4))).__name__ == "EdgeConv"
    )
    ours = Registry("host-modules")
    manager.hook.prgcn_register_modules(registry=ours)
    assert ours.list() == get_registry("modules").list()


def test_plugins_of_ours_reach_the_host():
    class Plugin:
        @hookimpl
        def prgcn_register_adapters(self, registry):
            registry.register_module("host_adapter", module=torch.nn.Identity)

    register_plugin(Plugin(), name="adapter-plugin")
    manager = pluggy.PluginManager("myhost")
    register_with_host(manager)
    adapters = HostRegistry()
    manager.hook.prgcn_register_adapters(registry=adapters)
    assert adapters.items["host_adapter"] is torch.nn.Identity
    assert sorted(adapters.items) == ["densefusion", "host_adapter", "pvn3d"]  # + the built-ins


def test_a_host_with_the_specs_registers_one_object():
    manager = pluggy.PluginManager("otherhost")
    manager.add_hookspecs(host_hookspecs("otherhost"))
    manager.register(host_plugin("otherhost"))
    manager.check_pending()
    datasets = HostRegistry()
    manager.hook.prgcn_register_datasets(registry=datasets)
    assert sorted(datasets.items) == ["bop", "synthetic"]
    register_with_host(manager)  # the specs are there: only the plugin is added
    assert len(manager.hook.prgcn_register_datasets.get_hookimpls()) == 2


def test_the_hosts_own_hooks_live_beside_ours():
    host_spec = pluggy.HookspecMarker("myhost")
    host_impl = pluggy.HookimplMarker("myhost")

    class HostSpecs:
        @host_spec
        def myhost_startup(self):
            """the host's own hook"""

    class HostPlugin:
        @host_impl
        def myhost_startup(self):
            return "started"

    manager = pluggy.PluginManager("myhost")
    manager.add_hookspecs(HostSpecs)
    manager.register(HostPlugin())
    register_with_host(manager)
    assert manager.hook.myhost_startup() == ["started"]


def test_bad_arguments():
    with pytest.raises(InputError, match="manager must be a pluggy.PluginManager; got str"):
        register_with_host("myhost")
    with pytest.raises(InputError, match="project_name must be the host's pluggy project name"):
        host_plugin("")
    with pytest.raises(InputError, match="names must be among"):
        host_hookspecs("myhost", names=("prgcn_register_things",))
    manager = pluggy.PluginManager("myhost")
    register_with_host(manager)
    with pytest.raises(InputError, match=r"must have register_module\(name\).*got dict"):
        manager.hook.prgcn_register_models(registry={})
