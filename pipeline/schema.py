"""Declarative validation of TOML tables into frozen dataclasses.

A section of a scene (``[lens]``, ``[camera]`` ...) or an effect's parameter table is a frozen
dataclass whose fields carry their check in ``metadata``.  :func:`build` turns a TOML table into
that dataclass, raising :class:`~pipeline.errors.InputError` with the file, the key, the TOML line
and what was expected.  Keeping the rules next to the fields means a newcomer reads one class to
know what a section accepts.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.errors import InputError

Check = Callable[[Any], str | None]


@dataclass(frozen=True)
class Where:
    """Where a table sits: the file, its text (to find line numbers) and its TOML path."""

    file: Path
    text: str
    table: tuple[str, ...]

    def child(self, name: str) -> Where:
        return Where(self.file, self.text, (*self.table, name))

    @property
    def name(self) -> str:
        return ".".join(self.table)

    def line_of(self, key: str | None = None) -> int | None:
        """1-based line of ``key`` inside this table (or of the table header), if found."""
        return locate(self.text, self.table, key)

    def error(self, key: str | None, message: str) -> InputError:
        line = self.line_of(key)
        at = f"{self.file}" + (f":{line}" if line else "")
        what = f"[{self.name}]" + (f" {key}" if key else "")
        return InputError(f"{at}: {what}: {message}")


def locate(text: str, table: Sequence[str], key: str | None) -> int | None:
    """Find the 1-based line of ``key`` in TOML ``table`` by a light scan of the text.

    Handles ``[a.b]`` headers and ``key = value`` lines; a key given as a dotted or inline
    value is not found (``None``), which only costs the line number in the message.
    """
    lines = text.splitlines()
    header = re.compile(r"^\s*\[\s*" + r"\s*\.\s*".join(map(re.escape, table)) + r"\s*\]\s*(#.*)?$")
    any_header = re.compile(r"^\s*\[")
    start = None
    for i, line in enumerate(lines):
        if header.match(line):
            start = i
            break
    if start is None:
        return None
    if key is None:
        return start + 1
    key_re = re.compile(r"^\s*[\"']?" + re.escape(key) + r"[\"']?\s*=")
    for j in range(start + 1, len(lines)):
        if any_header.match(lines[j]):
            break
        if key_re.match(lines[j]):
            return j + 1
    return start + 1


# --- field helpers -------------------------------------------------------------------------


def spec(
    doc: str,
    check: Check | None = None,
    unit: str = "",
    default: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with a docstring, a unit and a check; required unless ``default``."""
    meta = {"doc": doc, "check": check, "unit": unit}
    if isinstance(default, list | dict):
        raise TypeError("use tuples for sequence defaults (frozen dataclasses)")
    return field(default=default, metadata=meta)


def positive(v: Any) -> str | None:
    return None if v > 0 else "must be > 0"


def non_negative(v: Any) -> str | None:
    return None if v >= 0 else "must be >= 0"


def fraction(v: Any) -> str | None:
    return None if 0 <= v <= 1 else "must be between 0 and 1"


def one_of(*choices: str) -> Check:
    def check(v: Any) -> str | None:
        if v in choices:
            return None
        close = difflib.get_close_matches(str(v), choices, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return f"must be one of {', '.join(map(repr, choices))}{hint}"

    return check


def between(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> Check:
    def check(v: Any) -> str | None:
        ok_lo = v > lo if lo_open else v >= lo
        ok_hi = v < hi if hi_open else v <= hi
        if ok_lo and ok_hi:
            return None
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        return f"must be in {lb}{lo}, {hi}{rb}"

    return check


def all_of(*checks: Check) -> Check:
    def check(v: Any) -> str | None:
        for c in checks:
            msg = c(v)
            if msg:
                return msg
        return None

    return check


# --- conversion ----------------------------------------------------------------------------

_TYPE_NAMES = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        plural = {float: "numbers", int: "integers", str: "strings", bool: "booleans"}
        n = "" if (len(args) == 2 and args[1] is Ellipsis) else f"{len(args)} "
        return f"a list of {n}{plural.get(args[0], 'values')}"
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in typing.get_args(tp) if a is not type(None))
    return _TYPE_NAMES.get(tp, getattr(tp, "__name__", str(tp)))


def _convert(value: Any, tp: Any) -> tuple[bool, Any]:
    """Convert a TOML value to ``tp``; return (ok, converted)."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        for arg in typing.get_args(tp):
            if arg is type(None):
                continue
            ok, out = _convert(value, arg)
            if ok:
                return True, out
        return False, None
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            return False, None
        if len(args) == 2 and args[1] is Ellipsis:
            inner = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                return False, None
            inner = list(args)
        out = []
        for v, t in zip(value, inner, strict=True):
            ok, c = _convert(v, t)
            if not ok:
                return False, None
            out.append(c)
        return True, tuple(out)
    if tp is bool:
        return (True, value) if isinstance(value, bool) else (False, None)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return False, None
        return True, value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False, None
        if not math.isfinite(value):
            return False, None
        return True, float(value)
    if tp is str:
        return (True, value) if isinstance(value, str) else (False, None)
    raise TypeError(f"unsupported field type {tp!r}")


def build(cls: type, table: Mapping[str, Any], where: Where) -> Any:
    """Validate ``table`` against dataclass ``cls`` and return an instance.

    Raises
    ------
    InputError
        Unknown key (with the closest valid key), missing required key, wrong type, or a value
        that fails the field's check; the message names the file, line, table and key.
    """
    if not isinstance(table, Mapping):
        raise where.error(None, "must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in table:
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            valid = ", ".join(sorted(fields))
            raise where.error(key, f"unknown key{hint} (valid keys: {valid})")
    kwargs = {}
    for name, f in fields.items():
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                unit = f.metadata.get("unit", "")
                doc = f.metadata.get("doc", "")
                raise where.error(
                    None, f"missing required key {name!r} ({doc}{', in ' + unit if unit else ''})"
                )
            continue
        if table[name] is None and type(None) in typing.get_args(hints[name]):
            kwargs[name] = None  # an optional value left unset (TOML itself has no null)
            continue
        ok, value = _convert(table[name], hints[name])
        if not ok:
            raise where.error(name, f"expected {_describe(hints[name])}, got {table[name]!r}")
        check = f.metadata.get("check")
        if check is not None and value is not None:
            msg = check(value)
            if msg:
                raise where.error(name, f"{msg}, got {table[name]!r}")
        kwargs[name] = value
    try:
        obj = cls(**kwargs)
    except ValueError as exc:  # cross-field checks in __post_init__
        raise where.error(None, str(exc)) from None
    return obj


def to_dict(obj: Any) -> Any:
    """A plain, JSON-ready dict of a (nested) dataclass."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj
