"""Plugin loading: the built-in plugin, the ``prgcn_modules`` entry points, ``prgcn plugins``.

On the first lookup in a library registry (:mod:`prgcn_modules.registry`), :func:`load_plugins`
builds one pluggy manager (project ``prgcn_modules``, hooks of :mod:`prgcn_modules.hookspecs`),
registers the built-in plugin (:data:`BUILTIN_PLUGIN`: the library's own modules, models and
datasets, through the same hooks as any plugin), then every entry point of the group
``prgcn_modules`` in name order, and calls each plugin's hooks with the registries, one plugin
at a time, so every name remembers the plugin that registered it.

- ``PRGCN_DISABLE_PLUGIN_AUTOLOAD=1`` (any value but empty or ``0``) turns entry-point loading
  off; the built-in plugin always loads. :func:`register_plugin` adds a plugin object at run
  time (a test, a notebook, a host).
- A plugin that fails to import, implements a hook that does not exist, or raises in a hook
  raises :class:`~prgcn_modules.errors.PluginError` naming the plugin and its distribution;
  the registries are left as they were and the next lookup tries again.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import threading
from dataclasses import dataclass
from typing import Any

import pluggy

from . import hookspecs
from .errors import DuplicateModuleError, PluginError
from .hookspecs import PROJECT_NAME, hookimpl
from .registry import KINDS, get_registry, registering_as

__all__ = [
    "ENTRY_POINT_GROUP",
    "DISABLE_AUTOLOAD_ENV",
    "BUILTIN_PLUGIN",
    "BuiltinPlugin",
    "PluginInfo",
    "autoload_enabled",
    "load_plugins",
    "loaded_plugins",
    "plugin_manager",
    "register_plugin",
    "unregister_plugin",
    "reset_plugins",
    "describe_loaded_plugins",
    "format_plugins",
    "PLUGINS_COMMAND",
]

#: The entry-point group plugins are found through (the pluggy project name).
ENTRY_POINT_GROUP = PROJECT_NAME
"""The entry-point group plugins declare (``[project.entry-points.prgcn_modules]``)."""
DISABLE_AUTOLOAD_ENV = "PRGCN_DISABLE_PLUGIN_AUTOLOAD"
"""Set to ``1`` to load no entry-point plugin (the built-ins still load)."""
BUILTIN_NAME = "builtin"
BUILTIN_VALUE = "prgcn_modules.plugins:BUILTIN_PLUGIN"


@dataclass(frozen=True)
class PluginInfo:
    """A loaded plugin.

    Attributes:
        name: the entry point's name (``builtin`` for the library's own plugin).
        distribution: the installed distribution that declares it, or None (run time).
        version: that distribution's version, or None.
        value: what was loaded (``package.module:attr``, or the object's module and name).
    """

    name: str
    distribution: str | None
    version: str | None
    value: str

    def describe(self) -> str:
        if self.distribution is None:
            return f"plugin {self.name!r} (registered at run time, {self.value})"
        return f"plugin {self.name!r} (distribution {self.distribution} {self.version})"


class BuiltinPlugin:
    """The library's own registrations, made through the public hooks like any plugin's."""

    @hookimpl
    def prgcn_register_modules(self, registry):
        from .nn import (
            DGCNN,
            MMFGCN,
            PRGCN,
            PRN,
            CoordinateHead,
            EdgeConv,
            PointDiscriminator,
            PoseHead,
            ResNet18Backbone,
            TextureEncoder,
        )

        for name, cls in (
            ("prn", PRN),
            ("mmf_gcn", MMFGCN),
            ("prgcn", PRGCN),
            ("edge_conv", EdgeConv),
            ("texture_encoder", TextureEncoder),
            ("resnet18_backbone", ResNet18Backbone),
            ("pose_head", PoseHead),
            ("coordinate_head", CoordinateHead),
            ("point_discriminator", PointDiscriminator),
            ("dgcnn", DGCNN),
        ):
            registry.register_module(name, module=cls)

    @hookimpl
    def prgcn_register_models(self, registry):
        from .adapters.densefusion import VARIANTS
        from .engine.build import build_dgcnn_baseline, build_prgcn, densefusion_factory

        registry.register_module("prgcn", module=build_prgcn)
        registry.register_module("dgcnn-baseline", module=build_dgcnn_baseline)
        for variant in VARIANTS:  # the DenseFusion-style host and its Table 6 variants
            registry.register_module(variant, module=densefusion_factory(variant))
        from .adapters.pvn3d import VARIANTS as PVN3D_VARIANTS
        from .engine.build import pvn3d_factory

        for variant in PVN3D_VARIANTS:  # the PVN3D-style host (scene models), Table 6
            registry.register_module(variant, module=pvn3d_factory(variant))

    @hookimpl
    def prgcn_register_adapters(self, registry):
        # The built-in adapters: each name builds the wrapped host (``attach(host, ...)``).
        from .adapters import densefusion, pvn3d

        registry.register_module("densefusion", module=densefusion.attach)
        registry.register_module("pvn3d", module=pvn3d.attach)

    @hookimpl
    def prgcn_register_datasets(self, registry):
        from .data.bop import BopDataset
        from .data.synth import generate_dataset

        registry.register_module("bop", module=BopDataset)
        registry.register_module("synthetic", module=generate_dataset)


BUILTIN_PLUGIN = BuiltinPlugin()
"""The built-in plugin object (also declared as the ``builtin`` entry point)."""


class _State:
    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.manager: pluggy.PluginManager | None = None
        self.infos: list[PluginInfo] = []
        self.loading = False


_state = _State()


def autoload_enabled() -> bool:
    """False when ``PRGCN_DISABLE_PLUGIN_AUTOLOAD`` is set (to anything but empty or 0)."""
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "").strip() in ("", "0")


def _new_manager() -> pluggy.PluginManager:
    manager = pluggy.PluginManager(PROJECT_NAME)
    manager.add_hookspecs(hookspecs)
    return manager


def _snapshots() -> dict[str, Any]:
    return {kind: get_registry(kind)._snapshot() for kind in KINDS}


def _restore(snapshots: dict[str, Any]) -> None:
    for kind, snapshot in snapshots.items():
        get_registry(kind)._restore(snapshot)


def _unknown_hooks(manager: pluggy.PluginManager, plugin: object) -> list[str]:
    callers = manager.get_hookcallers(plugin) or []
    return sorted(caller.name for caller in callers if caller.spec is None)


def _add(manager: pluggy.PluginManager, plugin: object, info: PluginInfo) -> None:
    """Register ``plugin`` in ``manager`` and run its hooks, attributed to ``info.name``."""
    try:
        manager.register(plugin, name=info.name)
    except (pluggy.PluginValidationError, ValueError) as error:
        raise PluginError(f"{info.describe()} cannot be registered: {error}") from error
    unknown = _unknown_hooks(manager, plugin)
    if unknown:
        import difflib

        known = [f"prgcn_register_{kind}" for kind in KINDS]
        hints = []
        for name in unknown:
            close = difflib.get_close_matches(name, known, n=1)
            hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise PluginError(
            f"{info.describe()} implements hooks that do not exist: {', '.join(hints)}; "
            f"the hooks are {', '.join(known)} (prgcn_modules.hookspecs)"
        )
    others = [p for p in manager.get_plugins() if p is not plugin]
    for kind in KINDS:
        hook_name = f"prgcn_register_{kind}"
        caller = manager.subset_hook_caller(hook_name, remove_plugins=others)
        with registering_as(info.name, info.describe()):
            try:
                caller(registry=get_registry(kind))
            except (DuplicateModuleError, PluginError):
                raise
            except Exception as error:
                raise PluginError(
                    f"{info.describe()} failed in its {hook_name} hook: "
                    f"{type(error).__name__}: {error}"
                ) from error


def _distribution(entry_point: importlib.metadata.EntryPoint) -> tuple[str | None, str | None]:
    dist = getattr(entry_point, "dist", None)
    if dist is None:
        return None, None
    return dist.metadata["Name"], dist.version


def _builtin_info() -> PluginInfo:
    from . import __version__

    return PluginInfo(BUILTIN_NAME, "prgcn-modules", __version__, BUILTIN_VALUE)


def load_plugins() -> tuple[PluginInfo, ...]:
    """Load the built-in plugin and (unless disabled) every entry-point plugin, once.

    Later calls return the loaded plugins at once. The registries call this on their first
    lookup; calling it yourself only makes a broken plugin fail earlier.

    Raises:
        PluginError: a plugin failed to import, to register or in a hook (the registries are
            restored; the next call tries again).
        DuplicateModuleError: two plugins register the same name.
    """
    with _state.lock:
        if _state.manager is not None or _state.loading:
            return tuple(_state.infos)
        _state.loading = True
        snapshots = _snapshots()
        manager = _new_manager()
        infos = [_builtin_info()]
        try:
            _add(manager, BUILTIN_PLUGIN, infos[0])
            if autoload_enabled():
                entry_points = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
                for entry_point in sorted(entry_points, key=lambda ep: ep.name):
                    if entry_point.value.replace(" ", "") == BUILTIN_VALUE:
                        continue
                    dist, version = _distribution(entry_point)
                    info = PluginInfo(entry_point.name, dist, version, entry_point.value)
                    owner = next((i for i in infos if i.name == info.name), None)
                    if owner is not None:
                        raise PluginError(
                            f"two plugins are named {info.name!r}: {owner.describe()} and "
                            f"{info.describe()}; rename one entry point"
                        )
                    try:
                        plugin = entry_point.load()
                    except Exception as error:
                        raise PluginError(
                            f"{info.describe()} failed to import: entry point "
                            f"'{entry_point.name} = {entry_point.value}' raised "
                            f"{type(error).__name__}: {error}. Fix or uninstall that "
                            f"distribution, or set {DISABLE_AUTOLOAD_ENV}=1 to load no plugin"
                        ) from error
                    _add(manager, plugin, info)
                    infos.append(info)
        except BaseException:
            _restore(snapshots)
            raise
        finally:
            _state.loading = False
        _state.manager = manager
        _state.infos = infos
        return tuple(infos)


def loaded_plugins() -> tuple[PluginInfo, ...]:
    """The loaded plugins (loading them first), the built-in one first."""
    return load_plugins()


def plugin_manager() -> pluggy.PluginManager:
    """The loaded pluggy manager (``plugin_manager().hook.prgcn_register_modules``, ...)."""
    load_plugins()
    assert _state.manager is not None
    return _state.manager


def register_plugin(plugin: object, *, name: str | None = None) -> PluginInfo:
    """Register a plugin object (a module, a class instance) now and run its hooks.

    For plugins that are not installed: tests, notebooks, a host that builds one. An
    installed plugin needs no call: its entry point is found.

    Args:
        plugin: an object with :data:`~prgcn_modules.hookspecs.hookimpl` functions/methods.
        name: its name (default: the module's ``__name__`` or the class name).

    Raises:
        PluginError: the name is taken, the object is registered already, it implements an
            unknown hook, or a hook raised (its registrations are undone).
    """
    load_plugins()
    value = getattr(plugin, "__name__", None) or (
        f"{type(plugin).__module__}.{type(plugin).__qualname__}"
    )
    name = name or getattr(plugin, "__name__", None) or type(plugin).__name__
    info = PluginInfo(name, None, None, value)
    with _state.lock:
        manager = plugin_manager()
        if any(i.name == name for i in _state.infos):
            raise PluginError(f"a plugin named {name!r} is loaded already; pick another name")
        snapshots = _snapshots()
        try:
            _add(manager, plugin, info)
        except BaseException:
            _restore(snapshots)
            if manager.is_registered(plugin):
                manager.unregister(plugin)
            raise
        _state.infos.append(info)
    return info


def unregister_plugin(name: str) -> None:
    """Remove the plugin ``name`` and every name it registered."""
    with _state.lock:
        manager = plugin_manager()
        info = next((i for i in _state.infos if i.name == name), None)
        if info is None:
            loaded = ", ".join(i.name for i in _state.infos)
            raise PluginError(f"no plugin named {name!r} is loaded (loaded: {loaded})")
        manager.unregister(name=name)
        _state.infos.remove(info)
        for kind in KINDS:
            registry = get_registry(kind)
            registry._restore({n: e for n, e in registry._snapshot().items() if e.plugin != name})


def reset_plugins() -> None:
    """Forget every plugin and the names plugins registered; the next lookup loads again.

    Names registered by direct ``register_module`` calls are kept.
    """
    with _state.lock:
        for kind in KINDS:
            registry = get_registry(kind)
            registry._restore({n: e for n, e in registry._snapshot().items() if e.plugin is None})
        _state.manager = None
        _state.infos = []


def describe_loaded_plugins() -> str:
    """One sentence for messages: the loaded plugins and whether autoload is off."""
    infos = _state.infos
    if _state.manager is None and not infos:
        text = "no plugin loaded yet"
    else:
        names = ", ".join(
            f"{i.name} ({i.distribution} {i.version})" if i.distribution else i.name for i in infos
        )
        text = f"plugins loaded: {names or 'none'}"
    if not autoload_enabled():
        text += f"; entry-point loading is off ({DISABLE_AUTOLOAD_ENV} is set)"
    return text


def format_plugins() -> str:
    """The text ``prgcn plugins`` prints: the plugins, then every registry's names."""
    infos = load_plugins()
    state = "on" if autoload_enabled() else f"off ({DISABLE_AUTOLOAD_ENV} is set)"
    lines = [f"plugins (entry-point group {ENTRY_POINT_GROUP!r}, autoload {state}):"]
    width = max(len(i.name) for i in infos)
    for info in infos:
        where = f"{info.distribution} {info.version}" if info.distribution else "run time"
        lines.append(f"  {info.name:<{width}}  {where}  {info.value}")
    for kind in KINDS:
        entries = get_registry(kind).entries()
        lines.append("")
        lines.append(f"{kind} ({len(entries)}):")
        if not entries:
            lines.append("  (none)")
        width = max((len(e.name) for e in entries), default=0)
        plugin_width = max((len(e.plugin or "-") for e in entries), default=0)
        for entry in entries:
            defined = f"{entry.obj.__module__}.{entry.obj.__qualname__}"
            lines.append(
                f"  {entry.name:<{width}}  {entry.plugin or '-':<{plugin_width}}  {defined}"
            )
    return "\n".join(lines)


def _configure_plugins(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        f"Entry-point plugins load from the group {ENTRY_POINT_GROUP!r}; "
        f"{DISABLE_AUTOLOAD_ENV}=1 loads only the built-ins. docs/plugins.md."
    )


def _run_plugins(args: argparse.Namespace) -> int:
    print(format_plugins())
    return 0


#: ``(name, help, configure, run)`` of the ``prgcn plugins`` subcommand (prgcn_modules.cli).
PLUGINS_COMMAND = (
    "plugins",
    "list the loaded plugins and every registered module, model, adapter and dataset",
    _configure_plugins,
    _run_plugins,
)
"""The ``prgcn plugins`` subcommand: (name, help, configure, run)."""
