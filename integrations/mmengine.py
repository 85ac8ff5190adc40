"""Register the library's (and its plugins') names in an OpenMMLab ``mmengine`` Registry.

mmengine-based code bases (MMDetection3D, MMPose, ...) build everything from configs through
their registries: ``MODELS.build(dict(type="PRN", num_refined=256))``. Importing this module
registers every name of our ``modules`` registry (built-ins and plugins alike) in mmengine's
root ``mmengine.registry.MODELS``, under its snake-case name (``prn``, ``mmf_gcn``, ``prgcn``,
``dgcnn``, ...) and its class name (``PRN``, ``MMFGCN``, ``PRGCN``, ``DGCNN``, ...). Every
toolbox's ``MODELS`` is a child of that root, so its lookups find them, and a config file
reaches them with::

    custom_imports = dict(imports=["prgcn_modules.integrations.mmengine"])
    model = dict(type="PRN", num_points=500, num_refined=1024)

A name the root registry already gives to another object is left to it (a warning names it).
:func:`register_into` puts the names into any registry, with a prefix or ``force``::

    from mmengine.registry import MODELS
    from prgcn_modules.integrations.mmengine import register_into

    register_into(MODELS, prefix="prgcn_")              # prgcn_prn, prgcn_PRN, ...

Needs the ``mmengine`` extra (``pip install 'prgcn-modules[mmengine]'``: OpenMMLab's
``mmengine``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from typing import Any

from ..errors import DuplicateModuleError, InputError
from ..plugins import KINDS, get_registry
from ..registry import RegistryEntry

__all__ = ["register_into", "REGISTERED"]


def _mmengine_registry_class() -> type:
    try:
        from mmengine.registry import Registry
    except ImportError as error:
        raise ImportError(
            "prgcn_modules.integrations.mmengine needs mmengine: "
            "pip install 'prgcn-modules[mmengine]'"
        ) from error
    return Registry


def register_into(
    registry: Any,
    kind: str = "modules",
    *,
    names: Iterable[str] | None = None,
    prefix: str = "",
    force: bool = False,
    class_names: bool = True,
) -> list[str]:
    """Register our ``kind`` entries in the mmengine ``registry``; returns the names used.

    Args:
        registry: an ``mmengine.registry.Registry`` (``MODELS``, or one of your own).
        kind: which of our registries: ``"modules"`` (default), ``"models"``, ``"adapters"``
            or ``"datasets"``.
        names: only these of our names (default: all of them, plugins' included).
        prefix: put before every name in ``registry`` (``"prgcn_"`` gives ``prgcn_prn``), to
            keep clear of the host's own names; no dot (mmengine reads ``a.b`` as scope ``a``).
        force: replace names the host registry already has (mmengine's ``force``).
        class_names: also register each class under its ``__name__`` (``PRN`` beside
            ``prn``), as OpenMMLab configs name modules.

    Raises:
        DuplicateModuleError: a name is taken in ``registry`` (and ``force`` is False); the
            message names both definitions. Nothing is registered then.
        UnknownModuleError: a name of ``names`` is not registered with us.
    """
    mm_registry = _mmengine_registry_class()
    if not isinstance(registry, mm_registry):
        raise InputError(
            f"registry must be an mmengine.registry.Registry; got {type(registry).__name__}"
        )
    if kind not in KINDS:
        raise InputError(f"kind must be one of {list(KINDS)}; got {kind!r}")
    if not isinstance(prefix, str) or "." in prefix:
        raise InputError(
            f"prefix must be a string without '.' (mmengine reads 'a.b' as scope 'a'); "
            f"got {prefix!r}"
        )
    ours = get_registry(kind)
    entries = ours.entries() if names is None else [ours.entry(name) for name in names]
    pairs = [(prefix + name, entry) for entry in entries for name in _names(entry, class_names)]
    if not force:
        for name, entry in pairs:
            taken = registry.module_dict.get(name)
            if taken is not None and taken is not entry.obj:
                raise DuplicateModuleError(
                    f"{name!r} is taken in mmengine registry {registry.name!r} by "
                    f"{_where(taken)}; ours is {entry.describe()}. Pass prefix='prgcn_' (or "
                    "force=True to replace it)"
                )
    used = []
    for name, entry in pairs:
        if registry.module_dict.get(name) is not entry.obj:
            registry.register_module(name=name, force=force, module=entry.obj)
        used.append(name)
    return used


def _names(entry: RegistryEntry, class_names: bool) -> list[str]:
    names = [entry.name]
    alias = getattr(entry.obj, "__name__", None)
    if class_names and isinstance(entry.obj, type) and alias and alias != entry.name:
        names.append(alias)
    return names


def _where(obj: object) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _register_into_root() -> list[str]:
    """Our ``modules`` names (and class names) in ``mmengine.registry.MODELS``, leaving any
    name it already gives to another object (with a warning); returns the names added."""
    try:
        from mmengine.registry import MODELS
    except ImportError:  # nothing to register into; register_into explains when called
        return []
    free, taken = [], []
    for entry in get_registry("modules").entries():
        for name in _names(entry, True):
            other = MODELS.module_dict.get(name)
            (free if other is None or other is entry.obj else taken).append((name, entry, other))
    if taken:
        warnings.warn(
            "prgcn_modules.integrations.mmengine left these names of mmengine's MODELS to "
            "their owners: "
            + ", ".join(f"{name!r} ({_where(other)})" for name, _, other in taken)
            + "; register ours under a prefix with register_into(MODELS, prefix='prgcn_')",
            stacklevel=2,
        )
    for name, entry, other in free:
        if other is None:
            MODELS.register_module(name=name, module=entry.obj)
    return [name for name, _, _ in free]


REGISTERED: list[str] = _register_into_root()
"""The names this module's import put into ``mmengine.registry.MODELS``."""
