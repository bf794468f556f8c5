"""Config files: TOML reading and typed-table checking shared by the rig, planning and sim configs.

Every error names the file and the key path (`servo.baudrate: expected an integer, got 'fast'`).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import stat
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path

from prospect_flow.errors import ConfigError

MAX_CONFIG_BYTES = 16 * 1024 * 1024  # a resolved scan document is ~10 kB; more is no config file


def read_config_text(path: str | Path, *, what: str = "config file") -> str:
    """A config file's text; anything that is not a readable regular file of UTF-8 text (missing, a
    directory, a FIFO or device, unreadable, larger than MAX_CONFIG_BYTES, not UTF-8) is a one-line
    ConfigError naming the file. A leading UTF-8 byte-order mark is dropped."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: {what} not found") from e
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the {what}: {e.strerror or e}") from e
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{path}: is a directory, not a {what}")
    if not stat.S_ISREG(st.st_mode):  # opening a FIFO blocks, a device never ends
        raise ConfigError(f"{path}: not a regular file ({_file_kind(st.st_mode)}), so not a {what}")
    try:
        with path.open("rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the {what}: {e.strerror or e}") from e
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_CONFIG_BYTES // (1024 * 1024)} MiB, not a {what}")
    return decode_config_text(data, source=str(path))


def decode_config_text(data: bytes, *, source: str) -> str:
    """UTF-8 bytes as text (a leading byte-order mark dropped); otherwise a ConfigError naming the
    first bad byte, its offset and line."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise ConfigError(f"{source}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}, "
                          f"line {line}): save it as UTF-8") from None


def parse_toml(text: str, *, source: str) -> dict:
    """TOML text as a dict; malformed (or absurdly nested) TOML is a ConfigError naming `source`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from e
    except RecursionError:
        raise ConfigError(f"{source}: not valid TOML: arrays or tables nested too deeply") from None


def read_toml(path: str | Path, *, what: str = "config file") -> dict:
    """A TOML file as a dict; a file that is missing, unreadable, not UTF-8 or malformed is a
    ConfigError naming it (see read_config_text)."""
    return parse_toml(read_config_text(path, what=what), source=str(path))


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
             (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), "an unknown file type")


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
        if isinstance(value, float) and value.is_integer():
            value = int(value)  # 4e5 is 400000; 1.5, inf and nan stay refused
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        if not -(2**63) <= value < 2**63:  # TOML integers are 64-bit (tomllib reads any size)
            raise ConfigError(f"{path}: expected a 64-bit integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        if "\x00" in value:  # no path, host or name holds one; open() and the bus would fail on it later
            raise ConfigError(f"{path}: must not contain a NUL character, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported option type {hint}")


@dataclasses.dataclass(frozen=True, slots=True)
class Bound:
    """The values a numeric setting may take: ``lo <= value <= hi`` (None: no such bound), and
    ``value > 0`` as well when ``positive``. ``why`` says where the upper bound comes from."""

    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    why: str = ""

    def check(self, name: str, value: float) -> None:
        """A ConfigError "name: ..." stating the bound the value breaks."""
        why = f" ({self.why})" if self.why else ""
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{name}: expected a finite number, got {value!r}")
        if self.positive and not value > 0:
            raise ConfigError(f"{name}: must be positive, got {value!r}")
        if self.lo is not None and value < self.lo:
            least = "must not be negative" if self.lo == 0 else f"must be at least {self.lo!r}"
            raise ConfigError(f"{name}: {least}, got {value!r}")
        if self.hi is not None and value > self.hi:
            raise ConfigError(f"{name}: must be at most {self.hi!r}{why}, got {value!r}")

    def describe(self) -> str:
        """The bound as an interval: "[0, 0.1]", "(0, 0.5]", "> 0"."""
        lo = 0 if self.positive and (self.lo is None or self.lo <= 0) else self.lo
        if lo is None and self.hi is None:
            return "> 0" if self.positive else ""
        if self.hi is None:
            return f"> {_number(lo)}" if lo == 0 and self.positive else f">= {_number(lo)}"
        if lo is None:
            return f"<= {_number(self.hi)}"
        opening = "(" if lo == 0 and self.positive else "["
        return f"{opening}{_number(lo)}, {_number(self.hi)}]"


def _number(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def check_bounds(config: object, bounds: Mapping[str, Bound]) -> None:
    """Check each named field of a config dataclass against its Bound (from its __post_init__)."""
    for name, bound in bounds.items():
        bound.check(name, getattr(config, name))


@dataclasses.dataclass(frozen=True, slots=True)
class Setting:
    """What one config field means: a line of description, its unit (empty: the name's suffix says it,
    or it has none), the values it may take. Attached to a field by `setting`, checked by
    `check_settings`, shown by `prospect node NAME --help` and docs/nodes.md."""

    doc: str
    unit: str = ""
    bound: Bound | None = None
    choices: tuple[str, ...] = ()

    def check(self, name: str, value: object) -> None:
        if self.choices and value not in self.choices:
            raise ConfigError(f"{name}: expected {one_of(self.choices)}, got {value!r}")
        if self.bound is not None:
            self.bound.check(name, value)


_SETTING = "prospect_flow.setting"
T = typing.TypeVar("T")


def setting(default: T, doc: str, *, unit: str = "", bound: Bound | None = None,
            choices: tuple[str, ...] = ()) -> T:
    """A config dataclass field with its default and its `Setting` (call check_settings in __post_init__)."""
    return dataclasses.field(default=default, metadata={_SETTING: Setting(doc, unit, bound, choices)})


def setting_of(f: dataclasses.Field) -> Setting | None:
    """The Setting a field was declared with (None: a plain field)."""
    return f.metadata.get(_SETTING)


def check_settings(config: object) -> None:
    """Check every field declared with `setting` against its choices and bound (from __post_init__)."""
    for f in dataclasses.fields(config):
        s = setting_of(f)
        if s is not None:
            s.check(f.name, getattr(config, f.name))


def one_of(choices: Sequence[str]) -> str:
    """"'a' or 'b'", "one of 'a', 'b', 'c'"."""
    quoted = [repr(c) for c in choices]
    return " or ".join(quoted) if len(quoted) == 2 else "one of " + ", ".join(quoted)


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
