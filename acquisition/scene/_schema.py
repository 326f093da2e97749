"""A small declarative schema for TOML configs: frozen dataclasses checked key by key.

A config section is a frozen dataclass whose fields are declared with :func:`option`.
:func:`parse` turns a TOML table into that dataclass and raises :class:`ConfigError`
naming the key path, what was expected and what was given. Unknown keys are rejected
with the nearest valid key suggested. A field declared with ``variant=registry`` holds
the parameters of a registered kind (a shape, a pattern, ...): its keys sit inline in the
parent table next to the key that names the kind.

Nothing here imports anything heavy; the registries' builders import their libraries
inside the functions that need them.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

__all__ = ["ConfigError", "UsageError", "Registry", "option", "parse", "to_dict", "describe", "read_toml"]


class ConfigError(ValueError):
    """A config value is wrong. ``path`` is the TOML key path (``"mesh.fine_size"``)."""

    def __init__(self, path: str, message: str, source: str | None = None):
        self.path = path
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{path or '<top level>'}: {message}")

    def with_source(self, source: str) -> "ConfigError":
        return ConfigError(self.path, self.message, source)

    def __reduce__(self):  # pickled whole (MPI broadcasts rank 0's errors to every rank)
        return (ConfigError, (self.path, self.message, self.source))


class UsageError(ValueError):
    """A bad command-line argument (exit code 2), raised by the subcommands and by the library
    functions behind them whose arguments mirror an option (``--contact``, ``--point``). The
    message names the option, what was expected and what was given."""


class Registry:
    """Kinds of one concept (shapes, patterns, ...), each with a parameter dataclass.

    ``@registry.register("press", PressParams)`` on a function registers it as the
    builder of that kind; ``registry["press"]`` returns the entry.
    """

    @dataclasses.dataclass(frozen=True)
    class Entry:
        name: str
        params: type
        builder: Callable[..., Any] | None
        doc: str

    def __init__(self, concept: str):
        self.concept = concept
        self._entries: dict[str, Registry.Entry] = {}

    def register(self, name: str, params: type, doc: str = ""):
        def decorate(builder):
            if name in self._entries:
                raise ValueError(f"{self.concept} {name!r} is registered twice")
            text = doc or (builder.__doc__ or "").strip().split("\n")[0]
            self._entries[name] = Registry.Entry(name, params, builder, text)
            return builder

        return decorate

    def names(self) -> list[str]:
        return list(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __getitem__(self, name: str) -> "Registry.Entry":
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(
                f"unknown {self.concept} {name!r}; valid choices: {', '.join(self.names())}"
            ) from None


def option(
    default: Any = dataclasses.MISSING,
    *,
    doc: str,
    check: Callable[[Any], str | None] | None = None,
    unit: str | None = None,
    variant: Registry | None = None,
    key: str | None = None,
) -> Any:
    """Declare a config field.

    ``check(value)`` returns an error message (what was expected) or None.
    ``variant`` makes the field hold the parameters of the kind named by the sibling
    key ``key`` (its keys are inline in the same table).
    """
    meta = {"doc": doc, "check": check, "unit": unit, "variant": variant, "key": key}
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple or a default_factory-free immutable default")
    return dataclasses.field(default=default, metadata=meta)


# -- reading a config file ---------------------------------------------------------


#: The first bytes of an HDF5 file (an example database given where a config is expected).
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def read_toml(path, what: str = "scene config") -> dict:
    """The TOML document of the config file ``path`` (``what`` names its role in messages).

    The file must exist (FileNotFoundError), be a file (IsADirectoryError) and hold UTF-8
    TOML (a UTF-8 byte-order mark is skipped). Anything else raises ConfigError at the top
    level, naming the file: an HDF5 file (a database), UTF-16 text (its byte-order mark, or
    NUL bytes), a byte that is not UTF-8 (latin-1, cp1252: the line and column are given),
    invalid TOML.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{what} {str(path)!r}: expected a TOML file, got a folder")
    if not path.is_file():
        raise FileNotFoundError(f"{what} {str(path)!r} does not exist")
    data = path.read_bytes()
    source = str(path)
    if data.startswith(HDF5_SIGNATURE):
        raise ConfigError("", "expected a TOML text file, got an HDF5 file (an example database? "
                              "`ddenrich inspect` reads those)", source)
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError("", "expected UTF-8 text, got UTF-16 (it starts with a UTF-16 byte-order mark); "
                              "save the file as UTF-8", source)
    if b"\x00" in data:
        raise ConfigError("", f"expected UTF-8 text, got a NUL byte at offset {data.index(b'\x00')} (UTF-16 "
                              "without a byte-order mark, or a binary file); save the file as UTF-8", source)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        column = err.start - (data.rfind(b"\n", 0, err.start) + 1) + 1
        raise ConfigError("", f"expected UTF-8 text, got the byte 0x{data[err.start]:02x} at line {line}, "
                              f"column {column}, which is not UTF-8 (a latin-1 or cp1252 file?); save the "
                              "file as UTF-8",
                          source) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("", f"not valid TOML: {err}", source) from None


# -- checks -------------------------------------------------------------------------


def positive(v) -> str | None:
    return None if _all(v, lambda x: x > 0) else "a value > 0"


def non_negative(v) -> str | None:
    return None if _all(v, lambda x: x >= 0) else "a value >= 0"


def in_range(lo, hi, *, lo_open=False, hi_open=False):
    def check(v):
        def ok(x):
            a = x > lo if lo_open else x >= lo
            b = x < hi if hi_open else x <= hi
            return a and b

        if _all(v, ok):
            return None
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        return f"a value in {left}{lo}, {hi}{right}"

    return check


def increasing(v) -> str | None:
    vals = list(v)
    return None if all(a < b for a, b in zip(vals, vals[1:])) else "strictly increasing values"


def non_empty(v) -> str | None:
    return None if len(v) > 0 else "at least one entry"


def both(*checks):
    def check(v):
        for c in checks:
            msg = c(v)
            if msg:
                return msg
        return None

    return check


def _all(v, pred) -> bool:
    if isinstance(v, tuple):
        return all(_all(x, pred) for x in v)
    return bool(pred(v))


# -- parsing ------------------------------------------------------------------------


def _plural(name: str) -> str:
    """'a number' -> 'numbers'; 'a list of 2 numbers' -> 'lists of 2 numbers'."""
    name = name.removeprefix("a ").removeprefix("an ")
    head, sep, rest = name.partition(" of ")
    return f"{head}s{sep}{rest}" if sep else f"{name}s"


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(_type_name(args[0]))}"
        return f"a list of {len(args)} {_plural(_type_name(args[0]))}"
    if dataclasses.is_dataclass(tp):
        return "a table"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp) if a is not type(None))
    return str(tp)


def _given(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _convert(tp, value, path: str):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, path)
            except ConfigError as err:
                errors.append(err)
        raise ConfigError(path, f"expected {_type_name(tp)}, got {_given(value)}")
    if tp is Any:
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, f"expected a number, got {_given(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(path, f"expected a finite number, got {value}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(path, f"expected an integer, got {_given(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"expected true or false, got {_given(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"expected a string, got {_given(value)}")
        return value
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            hint = _nearest(value, [str(c) for c in choices]) if isinstance(value, str) else ""
            raise ConfigError(
                path,
                f"expected one of {', '.join(repr(c) for c in choices)}, got {_given(value)}{hint}",
            )
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, f"expected {_type_name(tp)}, got {_given(value)}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(path, f"expected {_type_name(tp)}, got {len(value)} entries")
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        return parse(tp, value, path)
    raise TypeError(f"schema: unsupported annotation {tp!r} at {path}")


def _nearest(key: str, valid: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def parse(cls: type, table: Any, path: str = ""):
    """Build the dataclass ``cls`` from a TOML table, checking every key."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, f"expected a table, got {_given(table)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and not f.metadata.get("internal")}
    variant_fields = {n: f for n, f in fields.items() if f.metadata.get("variant") is not None}
    plain = {n: f for n, f in fields.items() if n not in variant_fields}

    # 1. Which kind each variant field holds, so that the full set of valid keys is known
    #    and a misspelt key is reported as such (not as a missing one).
    variant_params: dict[str, type] = {}
    for name, f in variant_fields.items():
        registry: Registry = f.metadata["variant"]
        kind_key = f.metadata["key"]
        kind = table.get(kind_key, fields[kind_key].default)
        if kind not in registry:
            raise ConfigError(
                _join(path, kind_key),
                f"expected one of {', '.join(map(repr, registry.names()))}, got {_given(kind)}"
                + (_nearest(kind, registry.names()) if isinstance(kind, str) else ""),
            )
        variant_params[name] = registry[kind].params
    owner = {n: None for n in plain}
    for name, pcls in variant_params.items():
        owner.update({pf.name: name for pf in dataclasses.fields(pcls)})
    unknown = sorted(k for k in table if k not in owner)
    if unknown:
        key = unknown[0]
        raise ConfigError(
            _join(path, key),
            f"unknown key{_nearest(key, owner)}; valid keys here: {', '.join(sorted(owner))}",
        )

    # 2. Convert and check every plain key.
    values: dict[str, Any] = {}
    for name, f in plain.items():
        key_path = _join(path, name)
        if name in table:
            v = _convert(hints[name], table[name], key_path)
            check = f.metadata.get("check")
            if check is not None and v is not None:
                msg = check(v)
                if msg:
                    raise ConfigError(key_path, f"expected {msg}, got {_given(table[name])}")
            values[name] = v
        elif f.default is dataclasses.MISSING:
            raise ConfigError(key_path, f"missing required key ({f.metadata.get('doc', '')})")

    # 3. The variants' own keys.
    for name, pcls in variant_params.items():
        mine = {k: v for k, v in table.items() if owner.get(k) == name}
        values[name] = parse(pcls, mine, path)

    obj = cls(**values)
    validate = getattr(obj, "_validate", None)
    if validate is not None:
        for sub, msg in validate() or ():
            raise ConfigError(_join(path, sub), msg)
    return obj


def to_dict(obj) -> Any:
    """The plain (TOML/JSON-able) form of a parsed config; variants are inlined."""
    if dataclasses.is_dataclass(obj):
        out: dict[str, Any] = {}
        for f in dataclasses.fields(obj):
            if f.metadata.get("internal"):
                continue
            v = getattr(obj, f.name)
            if f.metadata.get("variant") is not None:
                out.update(to_dict(v))
            elif v is not None:
                out[f.name] = to_dict(v)
        return out
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def describe(cls: type, path: str = "") -> list[tuple[str, str, str, str]]:
    """Rows (key path, type, default, doc) documenting a section, for the docs."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get("internal"):
            continue
        key_path = _join(path, f.name)
        tp = hints[f.name]
        registry = f.metadata.get("variant")
        if registry is not None:
            for name in registry.names():
                rows += describe(registry[name].params, f"{path}[{f.metadata['key']}={name}]")
            continue
        default = "required" if f.default is dataclasses.MISSING else repr(to_dict(f.default))
        unit = f.metadata.get("unit")
        doc = f.metadata.get("doc", "") + (f" [{unit}]" if unit else "")
        inner = tp
        if (typing.get_origin(tp) is tuple and len(typing.get_args(tp)) == 2
            and typing.get_args(tp)[1] is Ellipsis):
            inner = typing.get_args(tp)[0]
        if dataclasses.is_dataclass(inner):
            rows.append((key_path, _type_name(tp), default, doc))
            rows += describe(inner, key_path + ("[]" if inner is not tp else ""))
        else:
            rows.append((key_path, _type_name(tp), default, doc))
    return rows
