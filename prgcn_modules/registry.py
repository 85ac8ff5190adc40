"""The generic registry: names mapped to the classes or functions that build them.

:class:`Registry` is a strict name table in the style of mmengine's: a duplicate name raises
:class:`~prgcn_modules.errors.DuplicateModuleError` naming both definitions (registering the
very same object again under its name is a no-op); an unknown name raises
:class:`~prgcn_modules.errors.UnknownModuleError` (a ``KeyError``) listing close matches.
It knows nothing of plugins: the library's four registries (modules, models, adapters,
datasets), which load the plugins on their first lookup, live in :mod:`prgcn_modules.plugins`
with the loader.

Example::

    from prgcn_modules.registry import Registry

    blocks = Registry("blocks")

    @blocks.register_module("my_block")
    class MyBlock(torch.nn.Module): ...

    block = blocks.create("my_block", width=64)
    blocks.list("my*")               # ['my_block']

Names are non-empty and contain letters, digits and ``_ . + -`` (``dgcnn-baseline``,
``densefusion+prn``).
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

__all__ = ["Registry", "RegistryEntry", "registering_as", "snake_case"]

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

    A subclass may load its entries late by overriding :meth:`load` (called before every
    lookup) and add to the unknown-name message with :meth:`unknown_hint`: the library's
    registries (:class:`prgcn_modules.plugins.PluginRegistry`) load the plugins that way.
    """

    def __init__(self, kind: str) -> None:
        if not isinstance(kind, str) or not kind:
            raise InputError(f"kind must be a non-empty string; got {kind!r}")
        self.kind = kind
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

    def load(self) -> None:
        """Called before every lookup; nothing to load here (a subclass loads its plugins)."""

    def unknown_hint(self) -> str:
        """Text added to the unknown-name message (``""`` here; a subclass names its plugins)."""
        return ""

    def entry(self, name: str) -> RegistryEntry:
        """The :class:`RegistryEntry` of ``name``.

        Raises:
            UnknownModuleError: no such name; lists close matches and the loaded plugins.
        """
        self.load()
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
        self.load()
        return sorted(n for n in self._entries if fnmatch.fnmatchcase(n, pattern))

    def entries(self) -> list[RegistryEntry]:
        """Every entry, sorted by name."""
        self.load()
        return [self._entries[name] for name in sorted(self._entries)]

    def __contains__(self, name: object) -> bool:
        self.load()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.list())

    def __len__(self) -> int:
        self.load()
        return len(self._entries)

    def _unknown_message(self, name: object) -> str:
        known = sorted(self._entries)
        close = difflib.get_close_matches(str(name), known, n=3, cutoff=0.5) if known else []
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        registered = ", ".join(known) if known else "none"
        return f"no {self.kind} entry named {name!r}{hint}; registered: {registered}" + (
            self.unknown_hint()
        )

    # -- snapshots, for a loader's roll-back ----------------------------------------------

    def snapshot(self) -> dict[str, RegistryEntry]:
        """A copy of the entries (never loads): :meth:`restore` puts them back."""
        return dict(self._entries)

    def restore(self, snapshot: dict[str, RegistryEntry]) -> None:
        """Replace the entries with ``snapshot`` (from :meth:`snapshot`)."""
        self._entries = dict(snapshot)

    _snapshot = snapshot  # the names before snapshot/restore were public
    _restore = restore
