"""Register the library's (and its plugins') names in an OpenMMLab ``mmengine`` Registry.

mmengine-based code bases (MMDetection3D, MMPose, ...) build everything from configs through
their registries: ``MODELS.build(dict(type="prn", num_refined=256))``. :func:`register_into`
puts every name of one of our registries (:mod:`prgcn_modules.registry`, built-ins and
plugins alike) into such a registry, so those configs can name PRN, MMF-GCN or PR-GCN::

    from mmengine.registry import MODELS
    from prgcn_modules.integrations.mmengine import register_into

    register_into(MODELS)                               # prn, mmf_gcn, prgcn, ...
    prn = MODELS.build(dict(type="prn", num_refined=256))

Needs the ``mmengine`` extra (``pip install 'prgcn-modules[mmengine]'``: OpenMMLab's
``mmengine-lite``; a full ``mmengine`` install works the same).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ..errors import DuplicateModuleError, InputError
from ..registry import KINDS, get_registry

__all__ = ["register_into"]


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
    if not force:
        for entry in entries:
            taken = registry.module_dict.get(prefix + entry.name)
            if taken is not None and taken is not entry.obj:
                raise DuplicateModuleError(
                    f"{prefix + entry.name!r} is taken in mmengine registry "
                    f"{registry.name!r} by {taken.__module__}.{taken.__qualname__}; ours is "
                    f"{entry.describe()}. Pass prefix='prgcn_' (or force=True to replace it)"
                )
    used = []
    for entry in entries:
        name = prefix + entry.name
        if registry.module_dict.get(name) is not entry.obj:
            registry.register_module(name=name, force=force, module=entry.obj)
        used.append(name)
    return used
