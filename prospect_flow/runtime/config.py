"""Config files: TOML reading and typed-table checking shared by the rig, planning and sim configs.

Every error names the file and the key path (`servo.baudrate: expected an integer, got 'fast'`).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path

from prospect_flow.errors import ConfigError


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; a missing or malformed file is a ConfigError naming it."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: rig config not found") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e


def config_from_mapping(cls: type, mapping: Mapping[str, object], *, section: str):
    """Build the frozen config dataclass `cls` from a mapping (shared by the planning configs).

    Unknown keys and wrongly typed values raise ConfigError naming "section.key". Accepted:
    bool, int, float (ints too), str, enums (by value), fixed-length tuples (from lists), `| None`,
    and config dataclasses (from sub-tables).
    """
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{section}: expected a table of options, got {type(mapping).__name__}")
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - names)
    if unknown:
        raise ConfigError(f"{section}.{unknown[0]}: unknown option (known: {', '.join(sorted(names))})")
    values = {key: _coerce(value, hints[key], f"{section}.{key}") for key, value in mapping.items()}
    try:
        return cls(**values)
    except ConfigError as e:
        raise ConfigError(f"{section}.{e}") from e


@functools.cache
def _hints(cls: type) -> dict:
    return typing.get_type_hints(cls)  # evaluates every annotation: once per config class


def _coerce(value: object, hint: object, path: str) -> object:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, path)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{path}: expected {hint}, got {value!r}")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{path}: expected a list of {len(args)} numbers, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return config_from_mapping(hint, value, section=path)  # a sub-table
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        if isinstance(value, hint):
            return value
        try:
            return hint(value)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in hint)
            raise ConfigError(f"{path}: expected one of {allowed}, got {value!r}") from None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported option type {hint}")




def config_to_mapping(config: object, *, exclude: tuple[str, ...] = ()) -> dict:
    """The inverse of config_from_mapping for a config dataclass: every field, TOML-ready.

    Enums become their values, tuples lists, nested config dataclasses sub-tables; None (TOML has
    no null) is left out, so reading the mapping back gives the default None again."""
    out: dict = {}
    for f in dataclasses.fields(config):
        if f.name in exclude:
            continue
        value = _plain(getattr(config, f.name))
        if value is not None:
            out[f.name] = value
    return out


def _plain(value: object) -> object:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_mapping(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value
