"""prgcn_modules.plugins: built-ins through the hooks, lazy loading, entry points, errors."""

from __future__ import annotations

import importlib
import subprocess
import sys
import textwrap

import pluggy
import pytest
import torch

import prgcn_modules
from prgcn_modules import hookimpl, hookspecs, plugins
from prgcn_modules.builtin import BUILTIN_PLUGIN
from prgcn_modules.cli import main
from prgcn_modules.errors import DuplicateModuleError, PluginError
from prgcn_modules.plugins import (
    KINDS,
    get_registry,
    load_plugins,
    loaded_plugins,
    plugin_manager,
    register_plugin,
    reset_plugins,
    unregister_plugin,
)

BUILTIN_NAMES = {
    "modules": [
        "coordinate_head",
        "dgcnn",
        "edge_conv",
        "mmf_gcn",
        "point_discriminator",
        "pose_head",
        "prgcn",
        "prn",
        "resnet18_backbone",
        "texture_encoder",
    ],
    "models": [
        "densefusion",
        "densefusion+both",
        "densefusion+mmfgcn",
        "densefusion+prn",
        "dgcnn-baseline",
        "prgcn",
        "pvn3d",
        "pvn3d+mmfgcn",
    ],
    "adapters": ["densefusion", "pvn3d"],
    "datasets": ["bop", "synthetic"],
    "tasks": ["object", "scene"],
}


@pytest.fixture(autouse=True)
def fresh_plugins():
    reset_plugins()
    yield
    reset_plugins()


def test_hookimpl_is_exported_and_every_hook_is_specified_and_documented():
    assert prgcn_modules.hookimpl is hookspecs.hookimpl
    for kind in KINDS:
        spec = getattr(hookspecs, f"prgcn_register_{kind}")
        assert spec.prgcn_modules_spec is not None and "registry" in spec.__doc__
    assert hookspecs.PROJECT_NAME == plugins.ENTRY_POINT_GROUP == "prgcn_modules"


def test_builtins_come_through_the_hooks_of_the_builtin_plugin():
    manager = plugin_manager()
    assert manager.project_name == "prgcn_modules"
    for kind in KINDS:
        impls = getattr(manager.hook, f"prgcn_register_{kind}").get_hookimpls()
        assert BUILTIN_PLUGIN in [impl.plugin for impl in impls]
        entries = get_registry(kind).entries()
        assert [e.name for e in entries] == BUILTIN_NAMES[kind]
        assert {e.plugin for e in entries} <= {"builtin"}
    assert get_registry("modules").get("mmf_gcn") is prgcn_modules.MMFGCN
    info = loaded_plugins()[0]
    assert (info.name, info.distribution, info.version) == (
        "builtin",
        "prgcn-modules",
        prgcn_modules.__version__,
    )


def test_plugins_load_on_the_first_lookup_not_before():
    assert plugins._state.manager is None
    registry = get_registry("modules")
    registry.register_module("early_block_for_test", module=torch.nn.Identity)
    try:
        assert plugins._state.manager is None  # registering does not load
        assert "prn" in registry  # a lookup does
        assert plugins._state.manager is not None
    finally:
        registry.unregister("early_block_for_test")


def test_importing_the_registry_loads_neither_plugins_nor_torch(tmp_path):
    code = (
        "import sys; from prgcn_modules import registry, plugins, hookimpl;"
        "print(plugins._state.manager is None, 'torch' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["True", "False"]


class ToyAdapter:
    """A test-local adapter: a host with PRN put in (here: a record of its arguments)."""

    def __init__(self, host="densefusion", use_prn=True):
        self.host, self.use_prn = host, use_prn


class RuntimePlugin:
    @hookimpl
    def prgcn_register_modules(self, registry):
        @registry.register_module("runtime_block")
        class RuntimeBlock(torch.nn.Linear):
            pass

    @hookimpl
    def prgcn_register_adapters(self, registry):
        registry.register_module("toy_adapter", module=ToyAdapter)

    @hookimpl
    def prgcn_register_datasets(self):  # a hook may leave out arguments it does not use
        return None


def test_a_runtime_plugin_registers_a_module_and_an_adapter():
    info = register_plugin(RuntimePlugin(), name="runtime")
    assert info.distribution is None and "RuntimePlugin" in info.value
    adapter = get_registry("adapters").create("toy_adapter", host="pvn3d", use_prn=False)
    assert (adapter.host, adapter.use_prn) == ("pvn3d", False)
    assert get_registry("adapters").entry("toy_adapter").plugin == "runtime"
    block = get_registry("modules").create("runtime_block", in_features=3, out_features=2)
    assert block(torch.zeros(1, 3)).shape == (1, 2)
    assert [i.name for i in loaded_plugins()] == ["builtin", "runtime"]
    with pytest.raises(PluginError, match="a plugin named 'runtime' is loaded already"):
        register_plugin(RuntimePlugin(), name="runtime")
    unregister_plugin("runtime")
    assert "toy_adapter" not in get_registry("adapters")
    assert "runtime_block" not in get_registry("modules") and "prn" in get_registry("modules")


def test_a_misspelt_hook_is_named_with_the_right_one():
    class Misspelt:
        @hookimpl
        def prgcn_register_model(self, registry):
            pass

    with pytest.raises(
        PluginError,
        match=r"plugin 'misspelt' .* implements hooks that do not exist: 'prgcn_register_model' "
        r"\(did you mean 'prgcn_register_models'\?\)",
    ):
        register_plugin(Misspelt(), name="misspelt")
    assert [i.name for i in loaded_plugins()] == ["builtin"]


def test_a_hook_with_an_unknown_argument_is_refused():
    class WrongArgument:
        @hookimpl
        def prgcn_register_modules(self, reg):
            pass

    with pytest.raises(
        PluginError, match=r"(?s)plugin 'wrong' .* cannot be registered: .*{'reg'} are declared"
    ):
        register_plugin(WrongArgument(), name="wrong")


def test_a_hook_that_raises_names_the_plugin_and_leaves_the_registries_as_they_were():
    class Failing:
        @hookimpl
        def prgcn_register_modules(self, registry):
            registry.register_module("half_done", module=torch.nn.Identity)
            raise RuntimeError("weights file missing")

    before = get_registry("modules").list()
    with pytest.raises(
        PluginError,
        match=r"plugin 'failing' \(registered at run time.*\) failed in its "
        r"prgcn_register_modules hook: RuntimeError: weights file missing",
    ):
        register_plugin(Failing(), name="failing")
    assert get_registry("modules").list() == before
    assert "failing" not in [i.name for i in loaded_plugins()]


def test_two_plugins_with_one_name_name_both():
    class Clash:
        @hookimpl
        def prgcn_register_modules(self, registry):
            registry.register_module("prn", module=torch.nn.Identity)

    with pytest.raises(DuplicateModuleError) as caught:
        register_plugin(Clash(), name="clash")
    text = str(caught.value)
    assert "modules name 'prn' is defined twice" in text
    assert (
        "prgcn_modules.nn.prn.PRN" in text
        and "plugin 'builtin' (distribution prgcn-modules" in text
    )
    assert "torch.nn.modules.linear.Identity" in text and "plugin 'clash'" in text
    assert get_registry("modules").get("prn") is prgcn_modules.PRN


def _fake_distribution(site, dist, version, entry_points, modules):
    """An installed distribution as importlib.metadata sees it: a .dist-info on sys.path."""
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    lines = "".join(f"{name} = {value}\n" for name, value in entry_points.items())
    (info / "entry_points.txt").write_text(f"[prgcn_modules]\n{lines}")
    for name, source in modules.items():
        (site / f"{name}.py").write_text(textwrap.dedent(source))


@pytest.fixture
def site(tmp_path, monkeypatch):
    folder = tmp_path / "site"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.delenv(plugins.DISABLE_AUTOLOAD_ENV, raising=False)
    names = set(sys.modules)
    yield folder
    for name in set(sys.modules) - names:
        if name.startswith("_test_plugin_"):
            del sys.modules[name]
    importlib.invalidate_caches()


def test_a_plugin_that_fails_to_import_names_itself_and_its_distribution(site, monkeypatch):
    _fake_distribution(
        site,
        "broken-dist",
        "1.2",
        {"broken": "_test_plugin_broken"},
        {"_test_plugin_broken": "import a_module_that_is_not_installed\n"},
    )
    importlib.invalidate_caches()
    for _ in range(2):  # the registries stay empty and the next lookup tries again
        with pytest.raises(
            PluginError,
            match=r"plugin 'broken' \(distribution broken-dist 1\.2\) failed to import: entry "
            r"point 'broken = _test_plugin_broken' raised ModuleNotFoundError: .*"
            r"a_module_that_is_not_installed.*PRGCN_DISABLE_PLUGIN_AUTOLOAD=1",
        ):
            get_registry("modules").list()
        assert get_registry("modules")._snapshot() == {}
    monkeypatch.setenv(plugins.DISABLE_AUTOLOAD_ENV, "1")
    assert [i.name for i in load_plugins()] == ["builtin"]


def test_an_entry_point_plugin_loads_once_and_may_look_names_up_in_its_hooks(site):
    _fake_distribution(
        site,
        "good-dist",
        "0.9",
        {"good": "_test_plugin_good"},
        {
            "_test_plugin_good": """
            from prgcn_modules import create_module, hookimpl

            CALLS = []

            @hookimpl
            def prgcn_register_modules(registry):
                CALLS.append(1)
                edge = create_module("edge_conv", in_channels=3, out_channels=4)  # mid-load
                registry.register_module("edge_wrapper", module=lambda: edge)
            """
        },
    )
    importlib.invalidate_caches()
    assert [(i.name, i.distribution, i.version) for i in load_plugins()] == [
        ("builtin", "prgcn-modules", prgcn_modules.__version__),
        ("good", "good-dist", "0.9"),
    ]
    load_plugins()
    assert sys.modules["_test_plugin_good"].CALLS == [1]
    assert type(get_registry("modules").create("edge_wrapper")) is prgcn_modules.EdgeConv


def test_two_distributions_with_one_entry_point_name_are_refused(site):
    for dist in ("first-dist", "second-dist"):
        _fake_distribution(site, dist, "1.0", {"same": "_test_plugin_same"}, {})
    (site / "_test_plugin_same.py").write_text("")
    importlib.invalidate_caches()
    with pytest.raises(PluginError, match=r"two plugins are named 'same'.*first-dist.*second-dist"):
        load_plugins()


def test_prgcn_plugins_lists_plugins_and_names(capsys):
    register_plugin(RuntimePlugin(), name="runtime")
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("plugins (entry-point group 'prgcn_modules', autoload on):\n")
    assert "  builtin  prgcn-modules" in out and "\n  runtime  run time  " in out
    assert "\nadapters (3):\n" in out
    assert f"\n  toy_adapter  runtime  {ToyAdapter.__module__}.ToyAdapter\n" in out
    assert "\nmodels (8):\n  densefusion " in out
    assert "builtin  prgcn_modules.builtin.factories.build_dgcnn_baseline\n" in out
    for kind in KINDS:
        for name in BUILTIN_NAMES[kind]:
            assert f"\n  {name} " in out


def test_prgcn_plugins_reports_a_broken_plugin(site, capsys):
    _fake_distribution(site, "broken-dist", "1.2", {"broken": "_test_plugin_gone"}, {})
    importlib.invalidate_caches()
    assert main(["plugins"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("prgcn plugins: error: plugin 'broken' (distribution broken-dist 1.2)")


def test_the_builtin_entry_point_is_declared_and_not_loaded_twice():
    from importlib import metadata

    eps = metadata.entry_points(group="prgcn_modules")
    assert [(ep.name, ep.value) for ep in eps if ep.name == "builtin"] == [
        ("builtin", plugins.BUILTIN_VALUE)
    ]
    assert eps["builtin"].load() is BUILTIN_PLUGIN
    assert [i.name for i in load_plugins()].count("builtin") == 1
    assert isinstance(plugin_manager(), pluggy.PluginManager)
