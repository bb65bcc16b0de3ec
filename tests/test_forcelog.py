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


def _buildup_log(rate_Hz, *, offset_s=0.0, seed=0, correlated=False, duration_s=9.0,
                 steady_from_s=1.87, level_N=4.0, sd_N=0.003):
    """A friction force log of the synthesis's start-up (Cattaneo–Mindlin build-up over
    ``steady_from_s``), sampled at ``rate_Hz`` from ``offset_s`` before the sliding starts."""
    from scipy import signal

    from pipeline.synth import shear_buildup

    t = np.arange(int(round((duration_s + offset_s) * rate_Hz)) + 1) / rate_Hz
    y = level_N * shear_buildup(np.clip(t - offset_s, 0, None), steady_from_s)
    rng = np.random.default_rng(seed)
    e = rng.normal(0, sd_N, t.size)
    if correlated:  # an anti-aliasing filter at 5 Hz: neighbouring samples share noise
        b, a = signal.butter(2, min(0.99, 10 / rate_Hz))
        e = signal.filtfilt(b, a, e) * np.sqrt(rate_Hz / 10)
    return t, y + e


@pytest.mark.parametrize("correlated", [False, True])
def test_steady_window_does_not_depend_on_the_log_rate_or_its_start(correlated):
    """One experiment logged at 10 Hz, at 50 Hz, and at 50 Hz from 0.37 s before the sliding:
    the same steady frames (10 fps camera), within one frame of the truth (1.87 s), for every
    noise draw.  Before the finder looked at the noise of its window means, one draw in a few
    started seconds late on the denser logs (a single noise excursion near the end)."""
    frames = np.arange(90) / 10.0
    for seed in range(8):
        first = []
        for rate, offset in ((10, 0.0), (50, 0.0), (50, 0.37)):
            t, y = _buildup_log(rate, offset_s=offset, seed=seed, correlated=correlated)
            p = find_plateau(t - offset, y, rel_tolerance=0.002)
            assert p.warning is None, (rate, offset, seed, p.warning)
            first.append(int(np.flatnonzero(p.contains(frames))[0]))
        assert max(first) - min(first) <= 1, (seed, first)
        assert all(abs(f - 18.7) <= 1.5 for f in first), (seed, first)  # truth: frame 18.7


def test_plateau_margin_follows_the_noise_of_the_window_means():
    """Noise correlated over many samples widens the band (the sample-to-sample noise does not
    see it); white noise of the same marginal size leaves it at the relative band."""
    t, y = _buildup_log(50, seed=3, correlated=True, sd_N=0.01)
    p_corr = find_plateau(t, y, rel_tolerance=0.002)
    t, y = _buildup_log(50, seed=3, correlated=False, sd_N=0.01)
    p_white = find_plateau(t, y, rel_tolerance=0.002)
    assert p_corr.window_noise > 2 * p_white.window_noise
    assert p_white.window_noise == pytest.approx(0.01 / np.sqrt(0.45 * 50), rel=0.5)


def test_a_brief_large_dip_after_the_transient_moves_the_start_past_it():
    """A 0.2 s dip of 5 % at 20 s (a stick event): the longest window averages it to 0.5 %,
    inside the 1 % band, so only the shorter windows of the ladder see it; steady sliding
    starts after it."""
    rng = np.random.default_rng(1)
    t = np.linspace(0, 40, 4000)
    y = 10 * (1 - np.exp(-t / 2)) + 0.005 * rng.standard_normal(t.size)
    y[2000:2020] -= 0.5
    assert find_plateau(t, y).start_s > 20.2
