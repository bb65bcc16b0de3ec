"""Force logs: validation errors and the plateau finder on transients, noise, stick-slip."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.forcelog import find_plateau, read_force_log


def _write(path, rows, header="time_s,normal_force_N,tangential_force_N,stage_position_m"):
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


def test_read_and_interpolate(tmp_path):
    t = np.arange(20) * 0.1
    p = _write(tmp_path / "log.csv", [(a, 1.4, 0.5, 1e-3 * a) for a in t])
    log = read_force_log(p)
    assert log.stage_at([0.55])[0] == pytest.approx(0.55e-3)
    with pytest.raises(InputError, match="frames span"):
        log.stage_at([5.0])


@pytest.mark.parametrize(("rows", "header", "match"), [
    ([(0, 1, 1, 0)] * 3, "time_s,normal_force_N,tangential_force_N", "missing column"),
    ([(0, 1, 1, 0), (1, 1, "x", 0), (2, 1, 1, 0)], None, r"data row 2: 'x'"),
    ([(0, 1, 1, 0), (1, 1, 1, 0), (1, 1, 1, 0)], None, "increase strictly"),
    ([(0, 1, 1, 0)], None, "at least 3"),
])
def test_bad_logs(tmp_path, rows, header, match):
    kw = {} if header is None else {"header": header}
    with pytest.raises(InputError, match=match):
        read_force_log(_write(tmp_path / "bad.csv", rows, **kw))
    with pytest.raises(InputError, match="not found"):
        read_force_log(tmp_path / "nope.csv")


def test_plateau_after_transient_with_noise():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 10, 1001)
    y = 2.0 * (1 - np.clip(1 - t / 3.0, 0, 1) ** 1.5) + rng.normal(0, 0.003, t.size)
    p = find_plateau(t, y, rel_tolerance=0.005)
    assert 2.6 < p.start_s < 3.3  # the build-up ends at t = 3 s
    assert p.level == pytest.approx(2.0, abs=2e-3)
    assert p.noise == pytest.approx(0.003, rel=0.3)
    assert p.warning is None


def test_stick_slip_is_flagged():
    t = np.linspace(0, 10, 2001)
    saw = 0.3 * ((t * 2.0) % 1.0)  # sawtooth stick-slip on top of the plateau
    y = np.where(t < 2, t / 2, 1.0) * (2.0 + saw)
    p = find_plateau(t, y)
    assert p.warning is not None and ("stick-slip" in p.warning or "no steady" in p.warning)


def test_record_ending_before_steady_state_is_flagged():
    t = np.linspace(0, 5, 501)
    y = 1 - np.exp(-t / 3.0)
    p = find_plateau(t, y)
    assert p.warning is not None
