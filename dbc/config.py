"""Typed parameter files: TOML entries that carry a value, its unit and its source.

Every physical parameter of the project lives in a TOML file as an inline table::

    J_ef = { value = 0.20, unit = "kg*m^2", source = "[V:B] Glielmo-Vasca I_e = 0.2" }

A frozen dataclass declares what a file must hold: each field carries, in its
``metadata``, the expected ``unit`` and an optional physical range ``min``/``max``.
:func:`load_section` checks a TOML table against such a dataclass and raises
:class:`ConfigError` naming the file, the key and what was expected. Fields whose
type is a ``tuple`` hold arrays (a curve); their elements are range-checked.
Fields of type ``str`` hold plain TOML strings (no unit). A numeric entry may carry the standard
deviation of its value, ``sigma``, in the same unit (a parameter's uncertainty, e.g. of an
identified coefficient); :func:`load_sigmas` reads them for campaigns that sample the truth.

This module is the one place that reads parameter files; ``tcu`` and
``ecu_emulators`` both build on it and never parse TOML themselves. Every file a program reads
(parameter, scenario, campaign and key files, the DBC, the TCU's ``--state``) goes through
:func:`read_text`: a regular file of at most :data:`MAX_FILE_BYTES`, decoded, or one line naming the
file and what was wrong (a FIFO or a device is refused before it is opened: it would block, or never end).
"""
from __future__ import annotations

import dataclasses
import math
import os
import stat
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, get_type_hints

__all__ = ["ConfigError", "MissingFile", "MAX_FILE_BYTES", "param", "text", "read_text", "read_toml", "load_section",
           "load_sigmas", "shown"]

#: the largest file a program reads, bytes (the shipped ones are 2-40 kB): a larger one is refused, not read
#: until memory runs out
MAX_FILE_BYTES = 1 << 20

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


class ConfigError(ValueError):
    """A parameter or scenario file is missing, malformed or out of range.

    The message names the file, the key and what was expected. Command-line
    front ends turn it into exit status 2 without a traceback.
    """


def param(unit: str, min: float | None = None, max: float | None = None, doc: str = "",
          default: Any = dataclasses.MISSING) -> Any:
    """Declare a dataclass field read from a ``{value, unit, source}`` entry (``default``: the value of a file
    that leaves the key out)."""
    return dataclasses.field(default=default, metadata={"unit": unit, "min": min, "max": max, "doc": doc})


def text(doc: str = "") -> Any:
    """Declare a dataclass field read from a plain TOML string."""
    return dataclasses.field(metadata={"unit": None, "doc": doc})


class MissingFile(ConfigError):
    """The file does not exist (:func:`read_text`), for a reader to which that is no error."""


def _kind(mode: int) -> str:
    """What a file that is not a regular one is, for an error message."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_text(path: str | Path, encoding: str = "utf-8", limit: int = MAX_FILE_BYTES) -> str:
    """The text of the regular file ``path``, of at most ``limit`` bytes, decoded from ``encoding``.

    A FIFO, a device, a socket or a directory is refused from its ``stat``, before it is opened (a FIFO
    would block the program until a writer came, ``/dev/zero`` never ends); the file is then opened
    without blocking and checked again (it may have been replaced meanwhile) and read up to ``limit``.

    :raises MissingFile: (a :class:`ConfigError`) it does not exist.
    :raises ConfigError: naming the file: not a regular file, larger than ``limit``, unreadable, or not
        ``encoding`` text (the offset of the first bad byte).
    """
    path = Path(path)
    try:
        st = os.stat(path)
        if stat.S_ISREG(st.st_mode):
            fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
            with os.fdopen(fd, "rb") as f:
                st = os.fstat(f.fileno())
                data = f.read(limit + 1) if stat.S_ISREG(st.st_mode) else b""
    except FileNotFoundError:
        raise MissingFile(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{path}: {_kind(st.st_mode)}, expected a regular file")
    if len(data) > limit:
        raise ConfigError(f"{path}: larger than {limit} bytes, expected a file of at most {limit} bytes")
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: byte {exc.start} (0x{data[exc.start]:02x}) is not {encoding.upper()}, expected a "
                          f"{encoding.upper()} text file") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file (:func:`read_text`: UTF-8, as TOML must be), turning I/O and syntax errors into
    :class:`ConfigError`."""
    try:
        return tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{Path(path)}: not valid TOML ({exc})") from None


def shown(x: Any, limit: int = 80) -> str:
    """``repr(x)`` for an error message, bounded: a huge TOML integer (``repr`` refuses more than
    4300 digits) as its number of digits, anything else cut at ``limit`` characters."""
    if isinstance(x, int) and not isinstance(x, bool) and x.bit_length() > 64:
        return f"an integer of about {int(x.bit_length() * 0.30103) + 1} digits"
    try:
        text = repr(x)
    except ValueError:  # an integer too long to print inside a list or table
        return f"a {type(x).__name__} holding an integer too long to print"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _check_number(where: str, x: Any, meta: dict[str, Any]) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {shown(x)}")
    try:
        x = float(x)
    except OverflowError:  # a TOML integer beyond the float range, e.g. 10^400
        raise ConfigError(f"{where}: expected a finite number, got {shown(x)}") from None
    if not math.isfinite(x):
        raise ConfigError(f"{where}: expected a finite number, got {x!r}")
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ConfigError(
            f"{where}: {x:g} {meta['unit']} is outside the physical range "
            f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"
        )
    return x


def _check_sigma(where: str, sigma: Any, meta: dict[str, Any]) -> float:
    try:
        ok = not isinstance(sigma, bool) and isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma >= 0
    except OverflowError:  # an integer beyond the float range
        ok = False
    if not ok:
        raise ConfigError(f"{where}.sigma: expected a finite standard deviation >= 0 in {meta['unit']}, "
                          f"got {shown(sigma)}")
    return float(sigma)


def load_sigmas(cls: type, table: Any, where: str) -> dict[str, float]:
    """The ``sigma`` of each entry of a TOML table that has one, checked (call after :func:`load_section`).

    :raises ConfigError: for a sigma that is not a finite number >= 0.
    """
    out = {}
    for f in dataclasses.fields(cls):
        entry = table.get(f.name) if isinstance(table, dict) else None
        if isinstance(entry, dict) and "sigma" in entry:
            out[f.name] = _check_sigma(f"{where}.{f.name}", entry["sigma"], dict(f.metadata))
    return out


def load_section(cls: type[T], table: Any, where: str) -> T:
    """Build the frozen dataclass ``cls`` from a TOML table.

    :param where: ``"<file>: [<section>]"``, used as the prefix of every error.
    :raises ConfigError: on a missing or unknown key, a wrong unit, a value that
        is not a finite number or lies outside the field's declared range.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (expected one of {', '.join(fields)})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{where}.{name}"
        meta = dict(f.metadata)
        if name not in table:
            if f.default is not dataclasses.MISSING:
                continue
            expect = "a string" if meta.get("unit") is None else f"{{ value = ..., unit = \"{meta['unit']}\", source = \"...\" }}"
            raise ConfigError(f"{key}: missing (expected {expect})")
        entry = table[name]
        if meta.get("unit") is None:
            if not isinstance(entry, str):
                raise ConfigError(f"{key}: expected a string, got {shown(entry)}")
            values[name] = entry
            continue
        if not isinstance(entry, dict) or not {"value", "unit", "source"} <= set(entry):
            raise ConfigError(f"{key}: expected {{ value = ..., unit = \"{meta['unit']}\", source = \"...\" }}, "
                              f"got {shown(entry)}")
        extra = sorted(set(entry) - {"value", "unit", "source", "sigma"})
        if extra:
            raise ConfigError(f"{key}: unknown key {extra[0]!r} (expected value, unit, source and optionally sigma)")
        if "sigma" in entry:
            _check_sigma(key, entry["sigma"], meta)
        if entry["unit"] != meta["unit"]:
            raise ConfigError(f"{key}: unit {shown(entry['unit'])} where {meta['unit']!r} was expected")
        if not isinstance(entry["source"], str) or not entry["source"].strip():
            raise ConfigError(f"{key}: the source must be a non-empty string")
        value = entry["value"]
        if getattr(hints[name], "__origin__", None) is tuple or hints[name] is tuple:
            if not isinstance(value, list) or not value:
                raise ConfigError(f"{key}: expected a non-empty array, got {shown(value)}")
            values[name] = tuple(_check_number(f"{key}[{i}]", v, meta) for i, v in enumerate(value))
        else:
            values[name] = _check_number(key, value, meta)
    return cls(**values)
