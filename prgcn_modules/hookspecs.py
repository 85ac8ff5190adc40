"""The plugin hooks: what a plugin may implement (pluggy project ``prgcn_modules``).

One name for everything: the pluggy project, the marker and the entry-point group are all
``prgcn_modules``; every hook starts with ``prgcn_``. A plugin implements any of the hooks below
with :data:`hookimpl` and is found through its distribution's entry point::

    # pyproject.toml of the plugin's distribution
    [project.entry-points.prgcn_modules]
    my_plugin = "my_package.plugin"

    # my_package/plugin.py
    from prgcn_modules import hookimpl

    @hookimpl
    def prgcn_register_modules(registry):
        @registry.register_module("my_block")
        class MyBlock(torch.nn.Module): ...

The hooks are called with keyword arguments (a hook may leave out arguments it does not use),
once per plugin, when the registries are first looked up. The library's own names come through
the same hooks, from the built-in plugin (:mod:`prgcn_modules.builtin`). docs/plugins.md has the
whole story.
"""

from __future__ import annotations

import pluggy

__all__ = [
    "PROJECT_NAME",
    "hookspec",
    "hookimpl",
    "prgcn_register_modules",
    "prgcn_register_models",
    "prgcn_register_adapters",
    "prgcn_register_datasets",
    "prgcn_register_tasks",
]

#: The pluggy project name, also the entry-point group and the marker name.
PROJECT_NAME = "prgcn_modules"
"""The pluggy project name, also the entry-point group and (with ``prgcn_``) the hook prefix."""

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
"""Marks a hook specification of this project (used in this module only)."""

hookimpl = pluggy.HookimplMarker(PROJECT_NAME)
"""Marks a plugin's hook implementation: ``@hookimpl def prgcn_register_modules(registry)``."""


@hookspec
def prgcn_register_modules(registry):
    """Register ``nn.Module`` classes that ``create_module(name, **kwargs)`` builds.

    Args:
        registry: the ``modules`` :class:`~prgcn_modules.registry.Registry`;
            ``registry.register_module(name)`` is a decorator, and
            ``registry.register_module(name, module=cls)`` registers at once.

    A module is built as ``cls(**kwargs)``: keyword arguments with defaults, outputs as
    NamedTuples, points-last tensors (docs/conventions.md). Names are snake case.
    """


@hookspec
def prgcn_register_models(registry):
    """Register pose models that a run config's ``model.type`` names (``prgcn train``).

    Args:
        registry: the ``models`` :class:`~prgcn_modules.registry.Registry`.

    An entry is a class or function called with the run's ``model`` section (less ``type``)
    as keyword arguments, plus ``num_objects`` and ``num_points`` from the data when it accepts
    them; it returns a model that keeps the engine's contract (docs/plugins.md, "The model
    contract"), checked when the engine builds it.
    """


@hookspec
def prgcn_register_adapters(registry):
    """Register adapters: host pipelines (DenseFusion-style, PVN3D-style) with PRN / MMF-GCN.

    Args:
        registry: the ``adapters`` :class:`~prgcn_modules.registry.Registry`.

    An entry is a class or function building the adapted host from keyword arguments.
    """


@hookspec
def prgcn_register_datasets(registry):
    """Register dataset readers and generators (the library's: ``bop``, ``synthetic``).

    Args:
        registry: the ``datasets`` :class:`~prgcn_modules.registry.Registry`.

    An entry is a class or function that opens (or makes) a dataset from keyword arguments.
    """


@hookspec
def prgcn_register_tasks(registry):
    """Register tasks: what the engine does differently for one kind of model (docs/plugins.md,
    "A new model kind").

    Args:
        registry: the ``tasks`` :class:`~prgcn_modules.registry.Registry`.

    An entry is a subclass of :class:`prgcn_modules.engine.task.Task` (built with no argument)
    registered under the batch kind it serves; a model (and its models-registry factory) names
    it with a ``batch_kind`` attribute (``"object"`` when it has none). The built-in tasks are
    ``object`` (one cropped object per sample) and ``scene`` (one whole frame per sample).
    """
