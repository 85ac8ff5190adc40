"""Feed a host framework's own pluggy manager with the library's (and its plugins') names.

A host that runs pluggy under its own project name (``pluggy.PluginManager("myhost")``) calls
one function, and its manager gets our four hooks — ``prgcn_register_modules``,
``prgcn_register_models``, ``prgcn_register_adapters``, ``prgcn_register_datasets`` — under the
host's marker, with one plugin implementing them::

    from prgcn_modules.integrations.pluggy_host import register_with_host

    register_with_host(host_manager)
    host_manager.hook.prgcn_register_modules(registry=host_registry)   # prn, mmf_gcn, ...

The host's registry needs one method, ``register_module(name)`` returning a decorator — as
:class:`prgcn_modules.registry.Registry` and mmengine's ``Registry`` both have. Each call
registers every name of our registry of that kind (the built-ins and every installed plugin's:
our plugins are loaded on that call), so the host never imports our internals.

A host that keeps the specs itself registers one object: ``host_manager.add_hookspecs(
host_hookspecs(PROJECT))`` once, then ``host_manager.register(host_plugin(PROJECT))``.
"""

from __future__ import annotations

from typing import Any

import pluggy

from .. import hookspecs
from ..errors import InputError
from ..plugins import KINDS, get_registry

__all__ = ["HOOK_NAMES", "host_hookspecs", "host_plugin", "register_with_host"]

HOOK_NAMES = tuple(f"prgcn_register_{kind}" for kind in KINDS)
"""The hooks a host manager gets, one per registry kind (:mod:`prgcn_modules.hookspecs`)."""
PLUGIN_NAME = "prgcn_modules"


def _check_project(project_name: object) -> str:
    if not isinstance(project_name, str) or not project_name:
        raise InputError(
            f"project_name must be the host's pluggy project name; got {project_name!r}"
        )
    return project_name


def host_hookspecs(project_name: str, *, names: tuple[str, ...] = HOOK_NAMES) -> type:
    """A class holding our hook specs, marked for the host's pluggy ``project_name``.

    ``host_manager.add_hookspecs(host_hookspecs("myhost"))``; each spec keeps its docstring.

    Args:
        project_name: the host manager's ``project_name``.
        names: which of :data:`HOOK_NAMES` (default: all four).
    """
    spec = pluggy.HookspecMarker(_check_project(project_name))
    namespace: dict[str, Any] = {"__doc__": f"prgcn_modules' hooks for the {project_name} host."}
    for name in names:
        if name not in HOOK_NAMES:
            raise InputError(f"names must be among {list(HOOK_NAMES)}; got {name!r}")

        def hook(registry):  # the argument names are the spec
            pass

        hook.__name__ = hook.__qualname__ = name
        hook.__doc__ = getattr(hookspecs, name).__doc__
        namespace[name] = spec(hook)
    return type("PrgcnHostHookspecs", (), namespace)


def _forwarding_hook(kind: str, name: str):
    def hook(self, registry):
        register = getattr(registry, "register_module", None)
        if not callable(register):
            raise InputError(
                f"the registry passed to {name} must have register_module(name) returning a "
                f"decorator; got {type(registry).__name__}"
            )
        for entry in get_registry(kind).entries():
            register(entry.name)(entry.obj)

    hook.__name__ = hook.__qualname__ = name
    return hook


def host_plugin(project_name: str) -> object:
    """The plugin object: a ``prgcn_register_<kind>(registry)`` hookimpl per kind.

    Each registers every name of our ``<kind>`` registry in the host's ``registry`` with
    ``registry.register_module(name)(obj)``.
    """
    impl = pluggy.HookimplMarker(_check_project(project_name))
    namespace: dict[str, Any] = {
        "__doc__": "Registers prgcn_modules' names in a host registry.",
        "__repr__": lambda self: f"<prgcn_modules host plugin for {project_name!r}>",
    }
    for kind, name in zip(KINDS, HOOK_NAMES, strict=True):
        namespace[name] = impl(_forwarding_hook(kind, name))
    return type("PrgcnHostPlugin", (), namespace)()


def register_with_host(manager: pluggy.PluginManager) -> object:
    """Add our hook specs (unless there already) and the host plugin to ``manager``.

    Args:
        manager: the host's ``pluggy.PluginManager`` (any project name).

    Returns:
        The registered plugin object (``manager.unregister(it)`` removes it).
    """
    if not isinstance(manager, pluggy.PluginManager):
        raise InputError(f"manager must be a pluggy.PluginManager; got {type(manager).__name__}")
    missing = [
        name
        for name in HOOK_NAMES
        if getattr(getattr(manager.hook, name, None), "spec", None) is None
    ]
    if missing:
        manager.add_hookspecs(host_hookspecs(manager.project_name, names=tuple(missing)))
    plugin = host_plugin(manager.project_name)
    manager.register(plugin, name=PLUGIN_NAME)
    return plugin
