"""Stand-in modules for a host's compiled extensions, found by the import system itself.

A host imports its CUDA extensions under its own names (DenseFusion's ``lib.knn``, PVN3D's
``lib.pointnet2_utils.pointnet2_utils``). :func:`install_stand_ins` puts a finder at the front
of ``sys.meta_path`` that answers those names with our modules, so every import form works
unchanged (``import lib.knn``, ``from lib.knn.__init__ import X``, ``from . import x``) and
the parent package gets its attribute the usual way; a name already imported is replaced in
``sys.modules`` and in its parent. :func:`run_with_stand_ins` runs a host's script or module
(``python -m prgcn_modules.integrations.densefusion_knn tools/eval_linemod.py ...``).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import runpy
import sys
import types
from collections.abc import Callable, Mapping, Sequence

from ..errors import InputError

__all__ = ["install_stand_ins", "remove_stand_ins", "installed_stand_ins", "run_with_stand_ins"]


class _StandInFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Answers each name of ``modules`` with its module object (nothing is executed)."""

    def __init__(self) -> None:
        self.modules: dict[str, types.ModuleType] = {}

    def find_spec(self, fullname, path=None, target=None):
        module = self.modules.get(fullname)
        if module is None:
            return None
        return importlib.machinery.ModuleSpec(
            fullname, self, is_package=hasattr(module, "__path__")
        )

    def create_module(self, spec):
        return self.modules[spec.name]

    def exec_module(self, module) -> None:
        return None


_FINDER = _StandInFinder()


def check_module_name(name: object, argument: str = "module_name") -> str:
    """``name`` if it is an absolute module name, else an InputError naming ``argument``."""
    if not isinstance(name, str) or not name or name.startswith(".") or name.endswith("."):
        raise InputError(f"{argument} must be an absolute module name; got {name!r}")
    return name


def install_stand_ins(modules: Mapping[str, types.ModuleType]) -> None:
    """Make each ``name`` of ``modules`` import as its module, from now on and where imported.

    Replaces an earlier stand-in of the same name. A module with ``__path__`` is a package
    (its own submodules must be stand-ins too, or found on that path).
    """
    for name, module in modules.items():
        check_module_name(name)
        if not isinstance(module, types.ModuleType):
            raise InputError(f"the stand-in for {name!r} must be a module; got {module!r}")
    _FINDER.modules.update(modules)
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
    for name, module in modules.items():
        if name in sys.modules:
            sys.modules[name] = module
            parent, _, child = name.rpartition(".")
            if parent in sys.modules:
                setattr(sys.modules[parent], child, module)


def remove_stand_ins(prefix: str | None = None) -> list[str]:
    """Forget the stand-ins (all, or those named ``prefix`` or under it); returns their names.

    Modules already imported stay in ``sys.modules``: remove those (and what imported them) to
    import the host's own again.
    """
    names = [
        name
        for name in _FINDER.modules
        if prefix is None or name == prefix or name.startswith(prefix + ".")
    ]
    for name in names:
        del _FINDER.modules[name]
    if not _FINDER.modules and _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)
    return names


def installed_stand_ins() -> dict[str, types.ModuleType]:
    """The names answered by a stand-in now, and their modules."""
    return dict(_FINDER.modules)


def run_with_stand_ins(install: Callable[[], object], argv: Sequence[str], program: str) -> None:
    """Call ``install()``, then run a host's script (``path.py args...``) or module
    (``-m package.module args...``) as ``python`` would run it, as ``__main__``."""
    argv = list(argv)
    usage = f"usage: python -m {program} (SCRIPT.py | -m MODULE) [ARGS...]"
    if not argv or argv[0] in ("-h", "--help") or argv == ["-m"]:
        raise SystemExit(usage)
    if argv[0] != "-m" and not os.path.isfile(argv[0]):
        raise SystemExit(f"{program}: {argv[0]!r} is not a script file\n{usage}")
    install()
    if argv[0] == "-m":
        sys.argv = argv[1:]
        sys.path.insert(0, "")  # as `python -m`: the working directory first
        runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
    else:
        sys.argv = argv
        sys.path.insert(0, os.path.dirname(os.path.abspath(argv[0])))  # as `python script.py`
        runpy.run_path(argv[0], run_name="__main__")
