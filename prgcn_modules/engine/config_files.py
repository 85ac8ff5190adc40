"""Reading configuration files: YAML or JSON, ``base:`` inheritance, and the shipped recipes.

A configuration file may start from other files::

    # my-demo.yaml: the demo's recipe with a longer budget
    base: demo.yaml
    train:
      time_budget_s: 900

``base`` (a path, or a list of paths merged in order) is read first and the rest of the file is
merged over it, nested mappings key by key. A relative path is taken from the folder of the file
that names it; a bare name that is no file there is looked up among the recipes the package
ships (:func:`shipped_recipe`: ``demo``, ``demo-quick``, ``lmo``, ``studies/generalization``,
...). ``base`` may also stand inside a section: there it takes the same section of the named
file (``model: {base: demo.yaml, k: 8}`` is the demo's ``model`` section with ``k: 8``).

The shipped recipes are the files of the repository's ``configs/`` folder, installed as the
package ``prgcn_modules.configs``: ``prgcn train --config demo`` reads the same file that
``prgcn demo`` trains from, with or without a checkout.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = [
    "BASE_KEY",
    "merge_into",
    "read_config_file",
    "resolve_bases",
    "shipped_recipe",
    "shipped_recipes",
    "shipped_recipes_dir",
]

BASE_KEY = "base"
"""The key that names the file(s) a mapping starts from."""

_SUFFIXES = (".yaml", ".yml", ".json")


def shipped_recipes_dir() -> Path:
    """The folder of the recipes the package ships (``configs/`` of the repository)."""
    return Path(str(resources.files("prgcn_modules.configs")))


def shipped_recipes() -> list[str]:
    """The shipped recipes by name (``demo``, ``lmo``, ``studies/ablation``, ...), sorted."""
    root = shipped_recipes_dir()
    return sorted(
        path.relative_to(root).with_suffix("").as_posix()
        for path in root.rglob("*")
        if path.suffix in _SUFFIXES and path.is_file()
    )


def shipped_recipe(name: str | os.PathLike[str]) -> Path | None:
    """The shipped recipe called ``name`` (with or without ``.yaml``), or None."""
    text = Path(name).as_posix()
    if Path(text).is_absolute() or text.startswith(".."):
        return None
    root = shipped_recipes_dir()
    for candidate in (root / text, *(root / (text + s) for s in _SUFFIXES)):
        if candidate.is_file():
            return candidate
    return None


def _locate(name: Any, here: Path | None, named_by: str) -> Path:
    if not isinstance(name, str | os.PathLike) or not str(name):
        raise ConfigError(
            f"{named_by}: {BASE_KEY!r} must be a file path or a list of them; got {name!r}"
        )
    path = Path(name)
    if not path.is_absolute() and here is not None:
        path = here / path
    if path.is_file():
        return path
    shipped = shipped_recipe(name)
    if shipped is not None:
        return shipped
    raise ConfigError(
        f"{named_by}: config file {name} does not exist"
        + (f" (looked in {here})" if here is not None and not Path(name).is_absolute() else "")
        + f"; the shipped recipes: {', '.join(shipped_recipes())}"
    )


_PARSED: dict[tuple[str, int, int], dict[str, Any]] = {}
"""Files already parsed, by (path, mtime, size): a study's variants name the same ``base``
files again and again (the four shipped studies parse 6 files, not 19)."""


def _parse(path: Path) -> dict[str, Any]:
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _PARSED:
        _PARSED[key] = _parse_text(path)
    return copy.deepcopy(_PARSED[key])  # callers may change what they get


def _parse_text(path: Path) -> dict[str, Any]:
    text = path.read_text(encoding="utf-8")
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = json.loads(text)
        elif suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError as error:  # pragma: no cover - PyYAML is normally installed
                try:  # JSON is YAML: what save_config writes without PyYAML
                    data = json.loads(text)
                except json.JSONDecodeError:
                    raise ConfigError(
                        f"reading {path} needs PyYAML (pip install pyyaml)"
                    ) from error
            else:  # libyaml's parser where PyYAML has it: the same result, several times faster
                data = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        else:
            raise ConfigError(f"config file {path} must end in .yaml, .yml or .json")
    except ConfigError:
        raise
    except Exception as error:  # json.JSONDecodeError, yaml.YAMLError
        raise ConfigError(
            f"config file {path} is not valid {suffix[1:].upper()}: {error}"
        ) from error
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping; got {type(data).__name__}")
    return data


def merge_into(into: dict[str, Any], update: Mapping[str, Any]) -> None:
    """Merge ``update`` into ``into`` in place, nested mappings key by key."""
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            merge_into(into[key], value)
        else:
            into[key] = value


def resolve_bases(
    node: Mapping[str, Any],
    *,
    here: str | os.PathLike[str] | None,
    where: Sequence[str] = (),
    named_by: str = "config",
    _reading: tuple[Path, ...] = (),
) -> dict[str, Any]:
    """``node`` with every ``base`` key replaced by what it names (see the module docstring).

    Args:
        node: a mapping read from a file (not changed).
        here: the folder relative paths are taken from (the file's folder); None: the
            working directory.
        where: the keys from the file's top to ``node`` (a ``base`` there takes that section of
            the named file).
        named_by: the file or place ``node`` comes from, for error messages.

    Raises:
        ConfigError: a named file that does not exist (the message lists the shipped recipes),
            a file that names itself through its bases, or a section that is no mapping.
    """
    folder = Path(here) if here is not None else None
    out: dict[str, Any] = {}
    refs = node.get(BASE_KEY)
    if refs is not None:
        for ref in refs if isinstance(refs, list) else [refs]:
            path = _locate(ref, folder, named_by).resolve()
            if path in _reading:
                chain = " -> ".join(str(p) for p in (*_reading, path))
                raise ConfigError(f"{named_by}: {BASE_KEY!r} files name each other: {chain}")
            section: Any = _read(path, _reading=(*_reading, path))
            for key in where:
                section = section.get(key, {}) if isinstance(section, Mapping) else None
            if not isinstance(section, Mapping):
                place = ".".join(where) or "the top level"
                raise ConfigError(f"{named_by}: {path} holds no mapping at {place}")
            merge_into(out, json.loads(json.dumps(section)))
    for key, value in node.items():
        if key == BASE_KEY:
            continue
        if isinstance(value, Mapping):
            value = resolve_bases(
                value, here=folder, where=(*where, key), named_by=named_by, _reading=_reading
            )
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            merge_into(out[key], value)
        else:
            out[key] = value
    return out


def _read(path: Path, *, _reading: tuple[Path, ...]) -> dict[str, Any]:
    return resolve_bases(_parse(path), here=path.parent, named_by=str(path), _reading=_reading)


def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a YAML (``.yaml``/``.yml``) or JSON (``.json``) file into a mapping, its ``base``
    files merged in; a name that is no file is looked up among the shipped recipes
    (``demo``, ``lmo``)."""
    where = Path(path)
    if not where.is_file():
        shipped = shipped_recipe(path) if not where.exists() else None
        if shipped is None:
            raise ConfigError(
                f"config file {path} does not exist (the shipped recipes, readable by name: "
                f"{', '.join(shipped_recipes())})"
            )
        where = shipped
    if where.suffix.lower() not in _SUFFIXES:
        raise ConfigError(f"config file {where} must end in .yaml, .yml or .json")
    resolved = where.resolve()
    return _read(resolved, _reading=(resolved,))
