"""Self-describing result files: declared once, saved and loaded without loss."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace

import numpy as np
import pytest

from pipeline.contact.model import ContactMaps
from pipeline.displacement import DisplacementField
from pipeline.errors import InputError
from pipeline.inversion import StressMap
from pipeline.io import load_npz, save_npz
from pipeline.records import column, columns, load_record, save_record


@dataclass(frozen=True)
class Track:
    x_m: np.ndarray = column("m", "positions", "x_m")
    speed_m_s: np.ndarray = column("m/s", "speed at each position", "x_m")
    flags: np.ndarray = column("", "valid samples", "x_m", kind="bool")
    note: dict = column("", "settings", kind="json", default_factory=dict)


def _equal(a, b) -> None:
    for f in fields(type(a)):
        if f.name in columns(type(a)):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y, err_msg=f.name)
                assert x.dtype.kind == np.asarray(y).dtype.kind, f.name
            else:
                assert x == y, f.name


def test_a_declared_column_round_trips_with_its_description(tmp_path):
    t = Track(np.arange(4.0), np.ones(4), np.array([1, 0, 1, 1], bool), {"rate_Hz": 10})
    save_record(t, tmp_path / "t.npz", effects=["blur"])
    back = Track(**load_record(Track, tmp_path / "t.npz"))
    _equal(t, back)
    stored = load_npz(tmp_path / "t.npz")
    assert json.loads(str(stored["columns"]))["speed_m_s"] == {
        "unit": "m/s", "description": "speed at each position", "axes": "x_m", "kind": "float"}
    assert json.loads(str(stored["effects"])) == ["blur"]
    # an optional column missing from an older file reads as its default
    save_npz(tmp_path / "old.npz", {k: stored[k] for k in ("x_m", "speed_m_s", "flags")})
    assert Track(**load_record(Track, tmp_path / "old.npz")).note == {}


@pytest.mark.parametrize("change, needle", [
    (lambda d: d.pop("speed_m_s"), "missing array(s) speed_m_s"),
    (lambda d: d.update(speed_m_s=np.ones(5)), "expected (4,) on axes (x_m)"),
    (lambda d: d.update(speed_m_s=np.array(["a"] * 4)), "expected float values"),
    (lambda d: d.update(flags=np.ones(4)), "expected bool values"),
    (lambda d: d.update(note=np.array("{not json")), "not the JSON document"),
    (lambda d: d.update(x_m=np.ones((2, 2))), "must be 1-D"),
    (lambda d: d.update(flags=np.array([0, 7, 1, 1])), "other than 0 and 1"),
    (lambda d: d.update(columns=np.array(json.dumps({"x_m": {"unit": "mm"}}))),
     "declares x_m in 'mm'"),
    (lambda d: d.update(columns=np.array("{garbled")), "not JSON"),
])
def test_a_file_that_does_not_match_its_declaration_is_refused(tmp_path, change, needle):
    d = {"x_m": np.arange(4.0), "speed_m_s": np.ones(4), "flags": np.ones(4, bool),
         "note": np.array("{}")}
    change(d)
    save_npz(tmp_path / "t.npz", d)
    with pytest.raises(InputError, match="t.npz") as e:
        load_record(Track, tmp_path / "t.npz")
    assert needle in str(e.value)


def test_the_result_types_lose_nothing_on_a_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    x, y = np.linspace(-1e-3, 1e-3, 6), np.linspace(-1e-3, 1e-3, 5)
    grid = (5, 6)
    count = rng.integers(0, 3, grid)
    u = np.where(count > 0, rng.normal(0, 1e-6, grid), np.nan)
    fld = DisplacementField(x, y, u, -u, np.where(count > 0, 1e-7, np.nan), count,
                            rng.normal(0, 1e-6, (7, 2)), rng.random(7) > 0.5,
                            ({"x": 1.1}, {"y": 0.9}))
    fld.save(tmp_path / "d.npz")
    _equal(fld, DisplacementField.load(tmp_path / "d.npz"))
    st = StressMap(x, y, *(rng.normal(0, 1e5, grid) for _ in range(5)),
                   contact_mask=count > 0, support_mask=count >= 0)
    st.save(tmp_path / "s.npz")
    _equal(st, StressMap.load(tmp_path / "s.npz"))  # no stretch (the draft's): read as None
    assert StressMap.load(tmp_path / "s.npz").surface_stretch is None
    st = replace(st, surface_stretch=rng.normal(1.0, 0.05, grid))
    st.save(tmp_path / "s.npz")
    _equal(st, StressMap.load(tmp_path / "s.npz"))
    with pytest.raises(ValueError, match="pressure_Pa is None: a required column"):
        replace(st, pressure_Pa=None).save(tmp_path / "s2.npz")
    assert not (tmp_path / "s2.npz").exists()
    for yy, shape in ((y, grid), (np.zeros(0), (6,))):  # a window and a profile
        maps = ContactMaps(x, yy, rng.random(shape), rng.random(shape), rng.random(shape),
                           rng.random(shape) > 0.5)
        maps.save(tmp_path / "c.npz")
        _equal(maps, ContactMaps.load(tmp_path / "c.npz"))
    d = dict(load_npz(tmp_path / "c.npz"))
    d["gap_m"] = np.zeros(5)
    save_npz(tmp_path / "c.npz", d)
    with pytest.raises(InputError, match="gap_m has shape"):
        ContactMaps.load(tmp_path / "c.npz")
