"""The library's registries and the plugins that fill them: ``prgcn_modules`` entry points,
the built-in plugin, ``prgcn plugins``.

Five registries, one per kind (:data:`KINDS`), each a :class:`PluginRegistry` (a
:class:`~prgcn_modules.registry.Registry` that loads the plugins on its first lookup):

- ``modules`` — ``nn.Module`` classes built from keyword arguments (``create_module("prn",
  num_refined=256)``): ``prn``, ``mmf_gcn``, ``prgcn``, ``edge_conv``, ...;
- ``models`` — what ``model.type`` of a run config names: factories called with the ``model``
  section (plus ``num_objects`` / ``num_points`` from the data) that return a model keeping
  the engine's contract (:func:`prgcn_modules.engine.models.check_trainable_model`);
- ``adapters`` — host pipelines with PRN / MMF-GCN put in;
- ``datasets`` — dataset readers and generators (``bop``, ``synthetic``);
- ``tasks`` — what differs between kinds of model (one cropped object per sample, one whole
  frame per sample, ...): a :class:`~prgcn_modules.engine.task.Task` class per batch kind that
  a model's ``batch_kind`` names (``object``, ``scene``).

Example::

    from prgcn_modules import create_module, list_modules, register_module

    @register_module("my_block")
    class MyBlock(torch.nn.Module): ...

    block = create_module("my_block", width=64)
    list_modules("edge*")            # ['edge_conv']

On the first *lookup* (``get``, ``create``, ``list``, ``in``, ...), never on import,
:func:`load_plugins` builds one pluggy manager (project ``prgcn_modules``, hooks of
:mod:`prgcn_modules.hookspecs`), registers the built-in plugin (the object at
:data:`BUILTIN_VALUE`: the library's own modules, models and datasets, through the same hooks
as any plugin), then every entry point of the group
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
import importlib
import importlib.metadata
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pluggy

from . import hookspecs
from .errors import DuplicateModuleError, InputError, PluginError
from .hookspecs import PROJECT_NAME
from .registry import Registry, registering_as

__all__ = [
    "KINDS",
    "PluginRegistry",
    "MODULES",
    "MODELS",
    "ADAPTERS",
    "DATASETS",
    "TASKS",
    "get_registry",
    "register_module",
    "create_module",
    "list_modules",
    "ENTRY_POINT_GROUP",
    "DISABLE_AUTOLOAD_ENV",
    "BUILTIN_VALUE",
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
BUILTIN_VALUE = "prgcn_modules.builtin:BUILTIN_PLUGIN"
"""Where the built-in plugin object is (``module:attribute``, its entry point's value)."""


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


#: The registry kinds, in the order plugins fill them.
KINDS = ("modules", "models", "adapters", "datasets", "tasks")
"""The five kinds of registry: modules, models (``model.type``), adapters, datasets, tasks."""


class PluginRegistry(Registry):
    """A :class:`~prgcn_modules.registry.Registry` that loads the plugins
    (:func:`load_plugins`) before its first lookup; the five library registries are these."""

    def load(self) -> None:
        """Load the plugins (once; :func:`load_plugins`)."""
        load_plugins()

    def unknown_hint(self) -> str:
        """The loaded plugins and where a plugin's names come from, for the message."""
        return (
            f"; {describe_loaded_plugins()}; a plugin adds names through the "
            "'prgcn_modules' entry-point group (docs/plugins.md)"
        )


MODULES = PluginRegistry("modules")
"""The modules registry (``register_module`` / ``create_module`` / ``list_modules``)."""
MODELS = PluginRegistry("models")
"""The models registry: what a run config's ``model.type`` names."""
ADAPTERS = PluginRegistry("adapters")
"""The adapters registry: host wrappers (``attach`` functions)."""
DATASETS = PluginRegistry("datasets")
"""The datasets registry: readers and generators."""
TASKS = PluginRegistry("tasks")
"""The tasks registry: one :class:`~prgcn_modules.engine.task.Task` class per batch kind."""
_REGISTRIES = {
    "modules": MODULES,
    "models": MODELS,
    "adapters": ADAPTERS,
    "datasets": DATASETS,
    "tasks": TASKS,
}


def get_registry(kind: str) -> Registry:
    """The library registry of ``kind``: one of :data:`KINDS`."""
    registry = _REGISTRIES.get(kind)
    if registry is None:
        raise InputError(f"kind must be one of {list(KINDS)}; got {kind!r}")
    return registry


def register_module(
    name: str | Callable[..., Any] | None = None,
    *,
    override: bool = False,
    module: Callable[..., Any] | None = None,
) -> Any:
    """Register a module class in the ``modules`` registry (:meth:`Registry.register_module`)."""
    return MODULES.register_module(name, override=override, module=module)


def create_module(name: str, /, **kwargs: Any) -> Any:
    """Build the module registered as ``name`` from keyword arguments (loads plugins first).

    Raises:
        UnknownModuleError: no module of that name; the message lists close matches.
    """
    return MODULES.create(name, **kwargs)


def list_modules(pattern: str = "*") -> list[str]:
    """The registered module names matching ``pattern`` (shell-style), sorted."""
    return MODULES.list(pattern)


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
    return {kind: get_registry(kind).snapshot() for kind in KINDS}


def _restore(snapshots: dict[str, Any]) -> None:
    for kind, snapshot in snapshots.items():
        get_registry(kind).restore(snapshot)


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


def _builtin_plugin(info: PluginInfo) -> object:
    """The built-in plugin object, imported from :data:`BUILTIN_VALUE` as an entry point is
    (it sits above the engine, whose factories it registers: this module never imports it).

    Raises:
        PluginError: the import failed (a broken install), naming the plugin and the error.
    """
    module, _, attribute = BUILTIN_VALUE.partition(":")
    try:
        return getattr(importlib.import_module(module), attribute)
    except Exception as error:
        raise PluginError(
            f"{info.describe()} failed to import: {BUILTIN_VALUE} raised "
            f"{type(error).__name__}: {error}"
        ) from error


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
            _add(manager, _builtin_plugin(infos[0]), infos[0])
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
            registry.restore({n: e for n, e in registry.snapshot().items() if e.plugin != name})


def reset_plugins() -> None:
    """Forget every plugin and the names plugins registered; the next lookup loads again.

    Names registered by direct ``register_module`` calls are kept.
    """
    with _state.lock:
        for kind in KINDS:
            registry = get_registry(kind)
            registry.restore({n: e for n, e in registry.snapshot().items() if e.plugin is None})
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
