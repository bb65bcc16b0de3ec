"""Self-describing results: result files declare their columns once, with their units, and
stage summaries declare the numbers their readers rely on.

A result dataclass (:class:`~pipeline.displacement.DisplacementField`,
:class:`~pipeline.inversion.StressMap`, :class:`~pipeline.contact.model.ContactMaps`) marks
each array it stores with :func:`column` — unit, meaning, axes, kind.  :func:`save_record`
writes those arrays and, under ``columns``, a JSON table of what each one is, so a reader
needs no code to know that ``sigma_m`` is a standard error in metres on the [y, x] grid;
:func:`load_record` reads them back from the same declarations, checking presence, kind and
shape.  A new column is one line in the dataclass; nothing is lost on a round trip.

A stage's summary (what run.json records of it) is a :class:`StageSummary` subclass in the
stage's module (``SUMMARY``): its fields are the numbers the report, the command line and
the sweeps read — checked when the stage writes them and when a reader loads them — and
``details`` keeps the rest of the record as written.

Axes are named by the 1-D coordinate columns that give their lengths (``"y_m,x_m"``: a map on
the grid), by a number (``"frame,2"``: one row per frame, two components), or by a free name
that every column using it must agree on (``frame``).  Kinds: ``float``, ``int``, ``bool``
and ``json`` (a JSON document stored as a string: lists of dicts, settings).
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

from pipeline.errors import InputError, InternalError
from pipeline.io import json_safe, load_npz, save_npz

KINDS = ("float", "int", "bool", "json")


@dataclass(frozen=True)
class Column:
    """What one stored array is.

    Attributes
    ----------
    unit
        SI unit ("m", "Pa", "1" for a pure number, "" for flags and JSON).
    description
        Its meaning, one line.
    axes
        Comma-separated axes (see the module docstring); "" for a scalar or JSON.
    kind
        One of :data:`KINDS`.
    required
        Whether a file without it is refused (else the field's default is used).
    """

    unit: str
    description: str
    axes: str = ""
    kind: str = "float"
    required: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"column kind {self.kind!r} is not one of {KINDS}")


def column(unit: str, description: str, axes: str = "", kind: str = "float",
           **default: Any) -> Any:
    """A dataclass field stored as one array of a result file.

    ``default=`` or ``default_factory=`` make the column optional on load (files written
    before it existed read with the default).
    """
    meta = {"column": Column(unit, description, axes, kind, required=not default)}
    return field(metadata=meta, **default)


def columns(cls: type) -> dict[str, Column]:
    """The declared columns of a result dataclass, in declaration order."""
    return {f.name: f.metadata["column"] for f in dataclasses.fields(cls)
            if "column" in f.metadata}


def describe(cls: type) -> dict[str, dict[str, str]]:
    """The columns as plain data (what a file stores under ``columns``)."""
    return {name: {"unit": c.unit, "description": c.description, "axes": c.axes,
                   "kind": c.kind} for name, c in columns(cls).items()}


def save_record(obj: Any, path: str | Path, **extra: Any) -> None:
    """Write a result's columns, their description and ``extra`` JSON documents (e.g. the
    scene's resolved effects) to a deterministic ``.npz``, atomically."""
    arrays: dict[str, Any] = {}
    for name, c in columns(type(obj)).items():
        value = getattr(obj, name)
        if value is None:
            if c.required:
                raise ValueError(f"{type(obj).__name__}.{name} is None: a required column "
                                 f"({c.description})")
            continue  # an optional column not computed: absent, read back as its default
        arrays[name] = (np.array(json.dumps(json_safe(value), allow_nan=False))
                        if c.kind == "json" else np.asarray(value))
    for name, value in extra.items():
        arrays[name] = np.array(json.dumps(json_safe(value), allow_nan=False))
    arrays["columns"] = np.array(json.dumps(describe(type(obj))))
    save_npz(path, arrays)


_DTYPES = {"float": (np.floating, np.integer), "int": (np.integer,), "bool": (np.bool_,
                                                                             np.integer)}


def load_record(cls: type, path: str | Path) -> dict[str, Any]:
    """Read the columns of ``cls`` from ``path``, checked against their declarations.

    Returns the field values (missing optional columns left out, so the dataclass's default
    applies).  Raises :class:`~pipeline.errors.InputError` naming the file and column for a
    missing column, a wrong kind (text where numbers belong, a float mask), a shape that
    does not match its axes, or a JSON column that does not parse.
    """
    cols = columns(cls)
    d = load_npz(path, required=tuple(n for n, c in cols.items() if c.required))
    if "columns" in d:  # the file's own description must be this version's (units above all)
        try:
            stored = json.loads(str(d["columns"]))
        except ValueError:
            raise InputError(f"{path}: its columns description is not JSON") from None
        if not isinstance(stored, dict):
            raise InputError(f"{path}: its columns description is not a table")
        for name, c in cols.items():
            unit = stored.get(name, {}).get("unit", c.unit) if isinstance(
                stored.get(name), dict) else c.unit
            if unit != c.unit:
                raise InputError(f"{path}: declares {name} in {unit!r}; this version reads "
                                 f"it in {c.unit!r} ({c.description}): convert the file")
    out: dict[str, Any] = {}
    for name, c in cols.items():
        if name not in d:
            continue
        a = d[name]
        if c.kind == "json":
            try:
                out[name] = json.loads(str(a))
            except ValueError:
                raise InputError(f"{path}: {name} is not the JSON document it should be "
                                 f"({c.description})") from None
            continue
        if not any(np.issubdtype(a.dtype, t) for t in _DTYPES[c.kind]):
            raise InputError(f"{path}: {name} has dtype {a.dtype}; expected {c.kind} values "
                             f"({c.description}, {c.unit or 'no unit'})")
        if c.kind == "bool" and a.dtype != np.bool_ and not np.isin(a, (0, 1)).all():
            raise InputError(f"{path}: {name} holds values other than 0 and 1; it is a mask "
                             f"({c.description})")
        out[name] = a.astype(bool) if c.kind == "bool" else \
            a.astype(np.int64) if c.kind == "int" else a
    _check_axes(cols, out, path)
    return out


def _check_axes(cols: dict[str, Column], values: dict[str, Any], path: str | Path) -> None:
    sizes: dict[str, int] = {}
    for name, c in cols.items():  # coordinate axes first: their lengths name the others'
        if name in values and c.axes == name:
            if values[name].ndim != 1:
                raise InputError(f"{path}: {name} must be 1-D ({c.description})")
            sizes[name] = values[name].size
    for name, c in cols.items():
        if name not in values or c.kind == "json" or not c.axes or c.axes == name:
            continue
        axes = c.axes.split(",")
        a = values[name]
        if a.ndim != len(axes):
            raise InputError(f"{path}: {name} has {a.ndim} dimension(s), expected "
                             f"{len(axes)} ({c.axes})")
        for axis, n in zip(axes, a.shape, strict=True):
            want = int(axis) if axis.isdigit() else sizes.setdefault(axis, n)
            if n != want:
                expected = tuple(int(x) if x.isdigit() else sizes[x] for x in axes)
                raise InputError(f"{path}: {name} has shape {a.shape}, expected {expected} "
                                 f"on axes ({c.axes})")


S = TypeVar("S", bound="StageSummary")


def _is_a(value: Any, hint: Any) -> bool:
    """Whether a JSON value fits a summary field's annotation (float takes an int, not a
    bool; X | None takes None)."""
    args = typing.get_args(hint)
    if args and type(None) in args:
        return value is None or any(_is_a(value, a) for a in args if a is not type(None))
    origin = typing.get_origin(hint) or hint
    if origin is float:
        return isinstance(value, int | float) and not isinstance(value, bool) and \
            math.isfinite(value)
    if origin is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is bool:
        return isinstance(value, bool)
    if origin in (list, tuple):
        return isinstance(value, list | tuple)
    if isinstance(origin, type):
        return isinstance(value, origin)
    return True


@dataclass(frozen=True, kw_only=True)
class StageSummary:
    """What a stage tells run.json: typed fields its readers use, and the whole record.

    Attributes
    ----------
    details
        Every key the stage recorded (the declared fields included), as JSON-ready data.
    """

    stage: ClassVar[str] = ""
    details: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls: type[S], d: dict[str, Any], where: str = "run.json") -> S:
        """The typed summary of a recorded one; InputError naming a missing field or one
        whose value is not of its declared type (a record of another version, or edited)."""
        problem = cls._problem(d)
        if problem:
            raise InputError(f"{where}: the {cls.stage} stage's summary {problem} (a record "
                             "of another version, or edited: rerun the scene with "
                             "`friction-pipeline run SCENE --out DIR --force`)")
        return cls._build(d)

    @classmethod
    def produced(cls: type[S], d: dict[str, Any]) -> S:
        """The typed summary a stage has just computed; a missing or mistyped field is a bug
        of that stage (InternalError), not the user's."""
        problem = cls._problem(d)
        if problem:
            raise InternalError(f"the {cls.stage} stage produced a summary that {problem}")
        return cls._build(d)

    @classmethod
    def _build(cls: type[S], d: dict[str, Any]) -> S:
        names = [f.name for f in dataclasses.fields(cls) if f.name != "details"]
        return cls(**{n: d[n] for n in names if n in d}, details=dict(d))

    @classmethod
    def _problem(cls, d: Any) -> str:
        """What is wrong with a recorded summary, "" when nothing."""
        if not isinstance(d, dict):
            return "is not a table"
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name == "details":
                continue
            if f.name not in d:
                if f.default is dataclasses.MISSING and \
                        f.default_factory is dataclasses.MISSING:
                    return f"lacks {f.name}"
                continue
            if not _is_a(d[f.name], hints[f.name]):
                return (f"has {f.name} = {d[f.name]!r}, not a "
                        f"{getattr(hints[f.name], '__name__', hints[f.name])}")
        return ""

    def to_dict(self) -> dict[str, Any]:
        """The record for run.json: the details with the declared fields over them."""
        out = dict(self.details)
        out.update({f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                    if f.name != "details"})
        return out

    @property
    def warnings(self) -> list[str]:
        """Every warning the stage raised (its own and its inputs')."""
        return list(self.details.get("warnings") or [])

    @property
    def error(self) -> Any:
        """The stage's own error estimate of its headline number, "" where it has none."""
        return ""


__all__ = ["Column", "StageSummary", "column", "columns", "describe", "load_record",
           "save_record"]
