"""The library's own plugin, above the engine: the factories behind the built-in
``model.type`` names (:mod:`.factories`), the ``scene`` task of the PVN3D-style hosts
(:mod:`.scene`), and the plugin that registers them with the engine's ``object`` task and the
library's modules, adapters and datasets (:mod:`.plugin`).

:data:`BUILTIN_PLUGIN` is the ``builtin`` entry point of the ``prgcn_modules`` group
(``prgcn_modules.builtin:BUILTIN_PLUGIN``); the loader (:mod:`prgcn_modules.plugins`) imports
it by that name, as it does any plugin, and never imports this package itself.
"""

from __future__ import annotations

from .factories import build_dgcnn_baseline, build_prgcn, densefusion_factory, pvn3d_factory
from .plugin import BUILTIN_PLUGIN, BuiltinPlugin
from .scene import SceneTask

__all__ = [
    "build_prgcn",
    "build_dgcnn_baseline",
    "densefusion_factory",
    "pvn3d_factory",
    "SceneTask",
    "BuiltinPlugin",
    "BUILTIN_PLUGIN",
]
