"""YAML configuration loading with errors a person can act on.

Every configuration file of the project (vehicles, controllers, scenarios, SITL) goes through
:func:`load_yaml` and :func:`build_dataclass`, so that an unknown key, a missing key or a value of the
wrong type is reported with the file, the key path and, where possible, the key that was meant.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib.resources
import math
import os
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

#: The directory, inside the installed package, that holds the bundled configuration tree. The tree is
#: edited in the repository's top-level ``config/``; pyproject.toml maps it to ``quad_offboard/bundled`` as
#: package data, so a wheel carries every YAML file of every subdirectory of ``config/``.
BUNDLED_DIR = "bundled"


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message says where and what to change."""


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping from *path*, raising :class:`ConfigError` with the file name on failure."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level, got {type(data).__name__}")
    return data


@functools.lru_cache(maxsize=1)
def bundled_root() -> Path:
    """The bundled configuration tree: the package's own copy when installed, else the checkout's ``config/``.

    An installed wheel holds the tree as package data (``quad_offboard/bundled``, found with
    importlib.resources). A source checkout (an editable install, or ``PYTHONPATH`` pointing at it) has no
    such directory and reads the top-level ``config/`` beside the package, the files as edited, so a change
    takes effect without reinstalling. The checkout is recognised by its ``pyproject.toml`` (site-packages
    can hold an unrelated top-level ``config``).
    """
    installed = importlib.resources.files("quad_offboard").joinpath(BUNDLED_DIR)
    if isinstance(installed, Path) and installed.is_dir():
        return installed
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / "config").is_dir():
        return checkout / "config"
    # a zip import, or a wheel built without its package data
    raise ConfigError(
        f"the bundled configuration files are missing: {installed} (an installed package) is not a directory "
        f"and {checkout} is not a source checkout; reinstall quad-offboard (pip install quad-offboard, or "
        "pip install . in its source tree) or pass YAML file paths instead of names")


def config_kinds() -> list[str]:
    """The kinds of bundled configuration (``vehicles``, ``controllers``, ``scenarios``, ...)."""
    return sorted(p.name for p in bundled_root().iterdir() if p.is_dir() and not p.name.startswith(("_", ".")))


def config_names(kind: str) -> list[str]:
    """Names of the bundled configurations of *kind* (the YAML files of ``config/<kind>/``, sorted)."""
    folder = bundled_root() / kind
    if not folder.is_dir():
        raise ConfigError(f"no bundled configuration kind {kind!r}; known: {', '.join(config_kinds())}")
    return sorted(p.stem for p in folder.glob("*.yaml"))


def resolve_config(name_or_path: str | Path, kind: str) -> Path:
    """The file of a configuration given as a path or as the name of a bundled one.

    A path wins: anything that names an existing file, ends in ``.yaml``/``.yml`` or contains a directory
    separator is read from there (relative to the working directory). Any other string is the name of a
    bundled file of *kind* (``config/<kind>/NAME.yaml`` in the source, see :func:`bundled_root`); an
    unknown name is an error listing the known ones.
    """
    p = Path(name_or_path)
    text = str(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.is_file() or any(sep in text for sep in ("/", os.sep)):
        if not p.is_file():
            raise ConfigError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
        return p
    known = config_names(kind)
    if text in known:
        return bundled_root() / kind / f"{text}.yaml"
    hint = difflib.get_close_matches(text, known, n=1)
    msg = f"no {kind[:-1] if kind.endswith('s') else kind} named {text!r}; known: {', '.join(known)}"
    if hint:
        msg += f" (did you mean {hint[0]!r}?)"
    else:
        msg += " (or give the path of a YAML file)"
    raise ConfigError(msg)


def __getattr__(name: str) -> Any:
    # CONFIG_ROOT was a module constant; computed on use so that importing this module never fails
    if name == "CONFIG_ROOT":
        return bundled_root()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check and convert *value* to the annotated type *tp* (a small, strict subset of typing)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if origin is typing.Literal:
        if isinstance(value, bool) and {"on", "off"} <= set(args):
            value = "on" if value else "off"  # YAML 1.1 reads a bare on / off (yes / no) as a boolean
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping for {_type_name(tp)}, got {value!r}")
        return build_dataclass(tp, value, where)
    if origin in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        inner = args[0] if args else Any
        items = [_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if (origin is tuple or tp is tuple) else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _coerce(v, vt, f"{where}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def build_dataclass(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build dataclass *cls* from *data*, rejecting unknown keys with a did-you-mean hint.

    Missing keys take the dataclass defaults; a missing key without a default is an error.
    Nested dataclasses, lists, tuples, Literals and Optionals are checked recursively.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = [k for k in data if k not in fields]
    if unknown:
        k = unknown[0]
        hint = difflib.get_close_matches(str(k), list(fields), n=1)
        msg = f"{where + '.' if where else ''}{k}: unknown key for {cls.__name__}"
        msg += f" (did you mean {hint[0]!r}?)" if hint else f"; valid keys: {', '.join(fields)}"
        raise ConfigError(msg)
    kwargs = {}
    for name, f in fields.items():
        path = f"{where}.{name}" if where else name
        if name in data:
            kwargs[name] = _coerce(data[name], hints[name], path)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
            raise ConfigError(f"{path}: required key missing for {cls.__name__}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{where or cls.__name__}: {exc}") from exc


def results_dir() -> Path:
    """Where the benchmarks write by default: ``bench/results`` of the source checkout the package runs
    from, or ``bench/results`` under the working directory for an installed package (not site-packages)."""
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / "bench").is_dir():
        return checkout / "bench" / "results"
    return Path.cwd() / "bench" / "results"
