"""Named registries of modules, models, adapters and datasets, filled by plugins.

Four registries, one per kind (:data:`KINDS`), each a :class:`Registry`:

- ``modules`` — ``nn.Module`` classes built from keyword arguments (``create_module("prn",
  num_refined=256)``): ``prn``, ``mmf_gcn``, ``prgcn``, ``edge_conv``, ...;
- ``models`` — what ``model.type`` of a run config names: factories called with the ``model``
  section (plus ``num_objects`` / ``num_points`` from the data) that return a model keeping
  the engine's contract (:func:`prgcn_modules.engine.build.check_trainable_model`);
- ``adapters`` — host pipelines with PRN / MMF-GCN put in;
- ``datasets`` — dataset readers and generators (``bop``, ``synthetic``).

The library's own entries and every plugin's come through the same pluggy hooks
(:mod:`prgcn_modules.hookspecs`); plugins are loaded on the first *lookup* (``get``,
``create``, ``list``, ``in``, ...), never on import (:mod:`prgcn_modules.plugins`).

Example::

    from prgcn_modules import create_module, list_modules, register_module

    @register_module("my_block")
    class MyBlock(torch.nn.Module): ...

    block = create_module("my_block", width=64)
    list_modules("edge*")            # ['edge_conv']

Names are non-empty and contain letters, digits and ``_ . + -`` (``dgcnn-baseline``,
``densefusion+prn``). A name defined twice raises :class:`DuplicateModuleError` naming both
definitions (registering the very same object again under its name is a no-op); an unknown
name raises :class:`UnknownModuleError` (a ``KeyError``) listing close matches and the loaded
plugins.
"""

from __future__ import annotations

import contextlib
import contextvars
import difflib
import fnmatch
import inspect
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from .errors import DuplicateModuleError, InputError, UnknownModuleError

__all__ = [
    "KINDS",
    "Registry",
    "RegistryEntry",
    "MODULES",
    "MODELS",
    "ADAPTERS",
    "DATASETS",
    "get_registry",
    "register_module",
    "create_module",
    "list_modules",
]

#: The registry kinds, in the order plugins fill them.
KINDS = ("modules", "models", "adapters", "datasets")
"""The four kinds of registry: modules, models (``model.type``), adapters, datasets."""

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+\-]*$")

# The plugin whose hook is running ("builtin", an entry-point name) while it registers.
_current_origin: contextvars.ContextVar[tuple[str, str] | None] = contextvars.ContextVar(
    "prgcn_registry_origin", default=None
)


@dataclass(frozen=True)
class RegistryEntry:
    """One registered name.

    Attributes:
        name: the registered name.
        kind: the registry's kind (``"modules"``, ...).
        obj: the class or function ``create`` calls.
        plugin: the plugin whose hook registered it, or None for a direct call.
        origin: who registered it, for messages (``plugin 'builtin' (prgcn-modules 0.1.0)``).
        where: where ``obj`` is defined (``package.module.Name (file.py:12)``).
    """

    name: str
    kind: str
    obj: Callable[..., Any]
    plugin: str | None
    origin: str
    where: str

    def describe(self) -> str:
        return f"{self.where}, registered by {self.origin}"


def _where(obj: Any) -> str:
    module = getattr(obj, "__module__", None) or "?"
    qualname = getattr(obj, "__qualname__", None) or type(obj).__qualname__
    try:
        target = inspect.unwrap(obj)
        path = inspect.getsourcefile(target) or inspect.getfile(target)
        line = inspect.getsourcelines(target)[1]
        return f"{module}.{qualname} ({path}:{line})"
    except (OSError, TypeError):
        return f"{module}.{qualname}"


def snake_case(name: str) -> str:
    """``EdgeConv`` -> ``edge_conv``, ``PointDiscriminator`` -> ``point_discriminator``."""
    name = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1_\2", name)
    return re.sub(r"([a-z0-9])([A-Z])", r"\1_\2", name).lower()


@contextlib.contextmanager
def registering_as(plugin: str, origin: str) -> Iterator[None]:
    """Attribute the registrations made inside the block to ``plugin`` (used by the loader)."""
    token = _current_origin.set((plugin, origin))
    try:
        yield
    finally:
        _current_origin.reset(token)


class Registry:
    """Names of one kind mapped to the classes or functions that build them.

    Args:
        kind: what it holds (``"modules"``, ``"models"``, ``"adapters"``, ``"datasets"``, or
            any word for a registry of your own); used in messages.
        autoload: load the plugins (:func:`prgcn_modules.plugins.load_plugins`) before the
            first lookup. The four library registries do; a registry of your own does not.
    """

    def __init__(self, kind: str, *, autoload: bool = False) -> None:
        if not isinstance(kind, str) or not kind:
            raise InputError(f"kind must be a non-empty string; got {kind!r}")
        self.kind = kind
        self.autoload = autoload
        self._entries: dict[str, RegistryEntry] = {}

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {len(self._entries)} names)"

    # -- registration (never loads plugins: hooks register while plugins load) --------------

    def register_module(
        self,
        name: str | Callable[..., Any] | None = None,
        *,
        override: bool = False,
        module: Callable[..., Any] | None = None,
    ) -> Any:
        """Register a class or function under ``name``; a decorator or a call.

        ``@registry.register_module("prn")``, ``@registry.register_module()`` and
        ``@registry.register_module`` (the name is the object's snake-cased ``__name__``),
        or ``registry.register_module("prn", module=PRN)``. The same call form as
        mmengine's ``Registry.register_module``, so a hook can fill either.

        Args:
            name: the name, or None for the snake-cased ``__name__``.
            override: replace an existing entry instead of raising.
            module: the object to register now (else a decorator is returned).

        Returns:
            The decorator, or ``module`` itself when it was given.

        Raises:
            DuplicateModuleError: ``name`` is taken by another object (unless ``override``).
            InputError: a malformed name or an object that is not callable.
        """
        if callable(name) and module is None and not isinstance(name, str):
            return self._add(None, name, override)  # bare @register_module
        if module is not None:
            return self._add(name, module, override)

        def decorator(obj: Callable[..., Any]) -> Callable[..., Any]:
            return self._add(name, obj, override)

        return decorator

    def _add(self, name: str | None, obj: Any, override: bool) -> Any:
        if not callable(obj):
            raise InputError(
                f"a {self.kind} entry must be a class or a function; got {type(obj).__name__}"
            )
        if name is None:
            name = snake_case(getattr(obj, "__name__", ""))
        if not isinstance(name, str) or not _NAME.match(name):
            raise InputError(
                f"a {self.kind} name must be a non-empty string of letters, digits and "
                f"'_.+-'; got {name!r}"
            )
        plugin, origin = _current_origin.get() or (None, "a direct register_module call")
        entry = RegistryEntry(name, self.kind, obj, plugin, origin, _where(obj))
        old = self._entries.get(name)
        if old is not None and not override and old.obj is not obj:
            raise DuplicateModuleError(
                f"{self.kind} name {name!r} is defined twice: first {old.describe()}; then "
                f"{entry.describe()}. Rename one, or pass override=True to replace it"
            )
        self._entries[name] = entry
        return obj

    def unregister(self, name: str) -> RegistryEntry:
        """Remove ``name`` and return its entry (raises UnknownModuleError if absent)."""
        entry = self.entry(name)
        del self._entries[name]
        return entry

    # -- lookups (load the plugins first) ---------------------------------------------------

    def _load(self) -> None:
        if self.autoload:
            from .plugins import load_plugins

            load_plugins()

    def entry(self, name: str) -> RegistryEntry:
        """The :class:`RegistryEntry` of ``name``.

        Raises:
            UnknownModuleError: no such name; lists close matches and the loaded plugins.
        """
        self._load()
        entry = self._entries.get(name) if isinstance(name, str) else None
        if entry is None:
            raise UnknownModuleError(self._unknown_message(name))
        return entry

    def get(self, name: str) -> Callable[..., Any]:
        """The class or function registered as ``name``."""
        return self.entry(name).obj

    def create(self, name: str, /, **kwargs: Any) -> Any:
        """``get(name)(**kwargs)``: build the entry from keyword arguments."""
        return self.get(name)(**kwargs)

    def list(self, pattern: str = "*") -> list[str]:
        """The registered names matching the shell-style ``pattern`` (``"edge*"``), sorted."""
        if not isinstance(pattern, str):
            raise InputError(f"pattern must be a string such as 'edge*'; got {pattern!r}")
        self._load()
        return sorted(n for n in self._entries if fnmatch.fnmatchcase(n, pattern))

    def entries(self) -> list[RegistryEntry]:
        """Every entry, sorted by name."""
        self._load()
        return [self._entries[name] for name in sorted(self._entries)]

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.list())

    def __len__(self) -> int:
        self._load()
        return len(self._entries)

    def _unknown_message(self, name: object) -> str:
        known = sorted(self._entries)
        close = difflib.get_close_matches(str(name), known, n=3, cutoff=0.5) if known else []
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        registered = ", ".join(known) if known else "none"
        text = f"no {self.kind} entry named {name!r}{hint}; registered: {registered}"
        if self.autoload:
            from .plugins import describe_loaded_plugins

            text += (
                f"; {describe_loaded_plugins()}; a plugin adds names through the "
                "'prgcn_modules' entry-point group (docs/plugins.md)"
            )
        return text

    # -- snapshots, for the loader's roll-back --------------------------------------------

    def _snapshot(self) -> dict[str, RegistryEntry]:
        return dict(self._entries)

    def _restore(self, snapshot: dict[str, RegistryEntry]) -> None:
        self._entries = dict(snapshot)


MODULES = Registry("modules", autoload=True)
"""The modules registry (``register_module`` / ``create_module`` / ``list_modules``)."""
MODELS = Registry("models", autoload=True)
"""The models registry: what a run config's ``model.type`` names."""
ADAPTERS = Registry("adapters", autoload=True)
"""The adapters registry: host wrappers (``attach`` functions)."""
DATASETS = Registry("datasets", autoload=True)
"""The datasets registry: readers and generators."""
_REGISTRIES = {"modules": MODULES, "models": MODELS, "adapters": ADAPTERS, "datasets": DATASETS}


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
