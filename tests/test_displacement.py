"""Displacement stage on the committed samples: indices, rigid motion, field vs truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.displacement import DisplacementField, build_field
from pipeline.errors import InputError
from pipeline.forcelog import read_force_log
from pipeline.imaging.camera import CameraGeometry
from pipeline.imaging.markers import DetectionSettings, detect_stack
from pipeline.imaging.stack import open_stack
from pipeline.io import load_npz, save_npz
from pipeline.scene import load_scene
from tests.conftest import SAMPLES

_CACHE: dict = {}
_OFF = (0, 0)  # fit numbering vs truth numbering on the smooth sample (checked below)


def _field(name, with_log=True):
    key = (name, with_log)
    if key not in _CACHE:
        s = load_scene(SAMPLES / f"{name}.toml")
        d = SAMPLES / name
        cam = CameraGeometry.from_scene(s)
        st = DetectionSettings(s.markers.diameter_m / cam.pixel_size_m)
        mk = _CACHE.get((name, "mk"))
        if mk is None:
            mk = detect_stack(open_stack(d / "stack.tif"), st, progress=False)[0]
            ref = detect_stack(open_stack(d / "reference.tif"), st, progress=False)[0]
            _CACHE[(name, "mk")] = mk, ref
        mk, ref = _CACHE[(name, "mk")]
        times = np.arange(int(mk.frame.max()) + 1) / s.camera.frame_rate_Hz
        log = read_force_log(d / "force_log.csv") if with_log else None
        _CACHE[key] = (build_field(mk, ref, times, cam, s.markers.pitch_m,
                                   s.sliding.velocity_m_s, log), load_npz(d / "truth.npz"))
    return _CACHE[key]


@pytest.mark.parametrize("name", ["smooth_uniform", "rough_gradient", "hard_low_snr"])
def test_zero_index_errors_on_samples(name):
    res, t = _field(name)
    s = res.samples
    offset = None
    for f in np.unique(s.frame):
        sel = t["marker_frame"] == f
        ref = np.stack([t["marker_ref_x_m"][sel], t["marker_ref_y_m"][sel]], 1)
        m = s.frame == f
        d, k = cKDTree(ref).query(np.stack([s.x_m[m], s.y_m[m]], 1))
        assert d.max() < 1e-5  # at a true marker's reference position (up to stage jitter)
        di = t["marker_i"][sel][k] - s.i[m]
        dj = t["marker_j"][sel][k] - s.j[m]
        if offset is None:
            offset = (di[0], dj[0])
        assert np.all(di == offset[0]) and np.all(dj == offset[1]), f"frame {f}"


@pytest.mark.parametrize("name", ["smooth_uniform", "rough_gradient", "hard_low_snr"])
def test_field_within_its_standard_error(name):
    res, t = _field(name)
    f = res.field
    m = f.mask
    assert res.info["plateau_warning"] is None and res.info["steady_frames"] >= 20
    for comp in ("ux_m", "uy_m"):
        e = (getattr(f, comp) - t[comp])[m]
        z = np.abs(e) / f.sigma_m[m]
        assert np.mean(z < 2) >= 0.85, comp  # target 0.90, looser so noise cannot flake
        assert abs(e.mean()) < 0.5 * np.median(f.sigma_m[m]) + 0.3e-6


def test_jitter_is_recovered_as_frame_offsets():
    res, t = _field("hard_low_snr")
    steady = res.field.steady
    true = t["translation_m"][steady] - np.stack([t["stage_position_m"][steady],
                                                  np.zeros(steady.sum())], 1)
    est = res.field.frame_offsets_m[steady]
    assert res.info["frame_offsets"]["applied"] == 1.0
    true = true - true.mean(axis=0)  # gauge: mean offset zero
    assert np.corrcoef(true[:, 0], est[:, 0])[0, 1] > 0.9
    assert np.sqrt(((true - est) ** 2).mean()) < 0.5 * np.sqrt((true**2).mean())


def test_without_force_log_uses_markers():
    res, t = _field("smooth_uniform", with_log=False)
    assert res.info["translation_source"] == "markers"
    assert res.info["steady_source"] == "displacement_spread"
    # without a stage reading the block's translation is known up to a constant c (the
    # gauge): samples match the truth up to that one rigid offset
    s = res.samples
    e, fr = [], []
    for f in np.flatnonzero(res.field.steady):
        sel = t["marker_frame"] == f
        key = {(a, b): k for k, (a, b) in
               enumerate(zip(t["marker_i"][sel], t["marker_j"][sel], strict=True))}
        m = np.flatnonzero(s.frame == f)
        for q in m:
            k = key.get((s.i[q] + _OFF[0], s.j[q] + _OFF[1]))
            if k is not None:
                e.append(s.ux_m[q] - res.field.frame_offsets_m[f, 0] - t["marker_ux_m"][sel][k])
        fr.extend([f] * (len(e) - len(fr)))
    e, fr = np.array(e), np.array(fr)
    assert len(e) > 3000
    # a speed error of the marker-based step is degenerate with a uniform strain (see
    # pipeline.displacement): it leaves a drift linear in time, here 0.3 % of the speed
    trend = np.polyval(np.polyfit(fr, e, 1), fr)
    assert abs(np.polyfit(fr, e, 1)[0]) < 0.01 * 100e-6  # m/frame: < 1 % of the 100 µm step
    assert np.sqrt(np.mean((e - trend) ** 2)) < 1e-6


def test_field_save_load_and_bad_file(tmp_path):
    res, _ = _field("smooth_uniform")
    p = tmp_path / "displacement.npz"
    res.field.save(p)
    back = DisplacementField.load(p)
    np.testing.assert_array_equal(back.count, res.field.count)
    assert np.isnan(back.ux_m[~back.mask]).all()  # empty cells stay NaN, never filled
    # nothing is lost on the round trip (the error calibration once was)
    assert back.calibration == res.field.calibration and len(back.calibration) == 2
    for k in ("x_m", "y_m", "ux_m", "uy_m", "sigma_m", "frame_offsets_m", "steady"):
        np.testing.assert_array_equal(getattr(back, k), getattr(res.field, k), err_msg=k)
    for k in ("sample_offset_m", "ux_at_samples_m", "uy_at_samples_m", "sigma_at_samples_m"):
        np.testing.assert_array_equal(getattr(back, k), getattr(res.field, k), err_msg=k)
    assert back.at_samples() is not None
    save_npz(tmp_path / "bad.npz", {"x_m": np.zeros(3)})
    with pytest.raises(InputError, match="missing array"):
        DisplacementField.load(tmp_path / "bad.npz")
    # the field at the samples comes whole, with its samples inside their cells
    import dataclasses

    from pipeline.records import save_record

    save_record(dataclasses.replace(res.field, sigma_at_samples_m=None), tmp_path / "part.npz")
    with pytest.raises(InputError, match="whole or not at all"):
        DisplacementField.load(tmp_path / "part.npz")
    off = res.field.sample_offset_m.copy()
    off[0][res.field.mask] *= 3
    res.field.__class__.save(dataclasses.replace(res.field, sample_offset_m=off),
                             tmp_path / "far.npz")
    with pytest.raises(InputError, match="outside their cells"):
        DisplacementField.load(tmp_path / "far.npz")
    # a file written before the columns existed reads without them: the centres
    old = dataclasses.replace(res.field, sample_offset_m=None, ux_at_samples_m=None,
                              uy_at_samples_m=None, sigma_at_samples_m=None)
    old.save(tmp_path / "old.npz")
    assert DisplacementField.load(tmp_path / "old.npz").at_samples() is None


def test_a_field_s_shared_errors_round_trip_and_bad_ones_are_refused(tmp_path):
    """The errors markers share along their tracks survive a save and load; a file with
    part of them, a share above 1, a cell without data, or a shared part larger than the
    cell's whole σ is refused with the column named."""
    import dataclasses

    from pipeline.displacement import TrackErrors, grid_field

    s = _track_samples(1.0, seed=2, n_frames=12)
    s = dataclasses.replace(s, sigma_m=np.hypot(s.sigma_m, 0.2e-6),
                            shared_sigma_m=np.full(s.sigma_m.size, 0.2e-6))
    xc = yc = (np.arange(-62, 62) + 0.5) * 40e-6
    f = grid_field(s, xc, yc)
    f.save(tmp_path / "f.npz")
    back = DisplacementField.load(tmp_path / "f.npz").track_errors()
    te = f.track_errors()
    for k in ("cell", "track", "weight", "sd_m"):
        np.testing.assert_array_equal(getattr(back, k), getattr(te, k), err_msg=k)

    def refused(match, **change):
        bad = dataclasses.replace(f, **change)
        bad.save(tmp_path / "bad.npz")
        with pytest.raises(InputError, match=match):
            DisplacementField.load(tmp_path / "bad.npz")

    refused("whole or not at all", track_shared_sd_m=None)
    refused("shared_weight", shared_weight=te.weight * 3)
    empty = np.flatnonzero(~f.mask.ravel())[0]
    refused("without data", shared_cell=np.r_[empty, te.cell[1:]])
    refused("not larger than the error its markers share",
            track_shared_sd_m=te.sd_m * 10)
    # one marker tied to more cells than a dense factor can hold: refused, not attempted
    from pipeline.inversion.noise import MAX_GROUP_CELLS, Whitening

    m = MAX_GROUP_CELLS + 1
    with pytest.raises(InputError, match="link"):
        Whitening.of(np.ones(m), np.arange(m),
                     TrackErrors(np.arange(m), np.zeros(m, np.int64), np.ones(m),
                                 np.array([0.5])), m)


def test_a_cell_seen_once_is_stated_at_its_sample():
    """The field where the samples are: a cell seen once holds its sample, unmoved, at the
    sample's own offset from the centre; a cell seen more often holds the samples' mean
    position, within the cell, and its value there."""
    res, _ = _field("smooth_uniform")
    f, s = res.field, res.samples
    used = res.used
    from pipeline.displacement import _cell_index

    ix, iy, inside = _cell_index(s.x_m[used], s.y_m[used], f.x_m, f.y_m)
    ix, iy = ix[inside], iy[inside]
    one = f.count[iy, ix] == 1
    assert one.sum() > 1000
    ux = (s.ux_m[used] - f.frame_offsets_m[s.frame[used], 0])[inside]
    np.testing.assert_allclose(f.ux_at_samples_m[iy[one], ix[one]], ux[one], rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose(f.sample_offset_m[0][iy[one], ix[one]],
                               s.x_m[used][inside][one] - f.x_m[ix[one]], rtol=0, atol=1e-15)
    cell = f.x_m[1] - f.x_m[0]
    assert np.all(np.abs(f.sample_offset_m[:, f.mask]) <= 0.5 * cell)
    assert np.isnan(f.sample_offset_m[:, ~f.mask]).all()
    assert (f.count > 1).sum() > 10  # the other kind is there too


def _track_samples(scale_first: float, seed: int = 0, n_frames: int = 10):
    """Samples of a smooth bump field (400 µm peak, 1.5 mm sd) seen by markers on a
    rotated 400 µm lattice sliding 100 µm a frame, σ = 0.3 µm; frame 0's field × scale."""
    from pipeline.displacement import Samples

    rng = np.random.default_rng(seed)
    i, j = np.meshgrid(np.arange(-12, 13), np.arange(-8, 9))
    i, j = i.ravel(), j.ravel()
    c, s = np.cos(0.05), np.sin(0.05)
    base = np.column_stack([400e-6 * (c * i - s * j), 400e-6 * (s * i + c * j)])
    parts = []
    for f in range(n_frames):
        X = base + np.array([100e-6 * f - 2e-3, 0.0])
        keep = (np.abs(X[:, 0]) < 2.5e-3) & (np.abs(X[:, 1]) < 2.5e-3)
        X = X[keep]
        bump = np.exp(-(X**2).sum(1) / (2 * 1.5e-3**2))
        ux = -400e-6 * bump * (scale_first if f == 0 else 1.0)
        uy = 40e-6 * bump * X[:, 1] / 1e-3
        sd = 0.3e-6
        parts.append((np.full(keep.sum(), f), i[keep], j[keep], X[:, 0], X[:, 1],
                      ux + rng.normal(0, sd, ux.size), uy + rng.normal(0, sd, uy.size),
                      np.full(keep.sum(), sd)))
    f, ii, jj, x, y, ux, uy, sg = (np.concatenate(p) for p in zip(*parts, strict=True))
    return Samples(frame=f.astype(np.int64), i=ii, j=jj, x_m=x, y_m=y, ux_m=ux, uy_m=uy,
                   sigma_m=sg)


def test_the_start_up_s_last_frame_is_dropped_from_the_steady_window():
    """Frame 0 holds the field 0.65 % short (rough_gradient's last start-up frame, which the
    force log's plateau admitted; 2.6 µm at the peak = 9 σ): it is dropped; a steady first
    frame is kept, over several noise draws."""
    from pipeline.displacement import leading_unsteady_frames

    steady = np.ones(10, bool)
    for seed in range(4):
        short = _track_samples(0.9935, seed)
        assert leading_unsteady_frames(short, np.zeros((10, 2)), steady)[0] == [0], seed
        ok = _track_samples(1.0, seed)
        assert leading_unsteady_frames(ok, np.zeros((10, 2)), steady)[0] == [], seed


def test_the_error_calibration_is_one_robust_factor():
    """Cells seen twice (one degree of freedom each) whose scatter is 1.5× the a priori
    sd, a correction variance ~0 that a two-factor fit could not identify, and a few cells
    across the contact's edge with a hundred times the scatter: the factor is 1.5² within
    15 %, the same for both parts, and never below 1."""
    from pipeline.displacement import _calibrate

    rng = np.random.default_rng(3)
    n = np.full(600, 2)
    loc = rng.uniform(0.5, 2.0, 600) * 1e-13
    cor = 1e-6 * loc
    var = 2.25 * (loc + cor) * rng.chisquare(1, 600)
    var[:12] *= 100.0  # the edge's cells
    a, b = _calibrate(var, loc, cor, n)
    assert a == b == pytest.approx(2.25, rel=0.15)
    assert _calibrate(0.25 * var, loc, cor, n) == (1.0, 1.0)  # the a priori model is a floor


def _plant(s, tracks, bias_m, spikes, spike_m):
    """``s`` with ``bias_m`` (x, y) added to every sample of ``tracks`` and ``spike_m`` to
    the samples ``spikes``."""
    from dataclasses import replace

    ux, uy = s.ux_m.copy(), s.uy_m.copy()
    for i, j in tracks:
        on = (s.i == i) & (s.j == j)
        ux[on] += bias_m[0]
        uy[on] += bias_m[1]
    ux[spikes] += spike_m
    return replace(s, ux_m=ux, uy_m=uy)


def test_the_outlier_screen_removes_dust_hit_tracks_and_spikes_and_nothing_sound():
    """Four marker tracks biased by (1.5, −0.6) µm in every frame (σ = 0.3 µm: a dust grain
    riding on the marker) and five single samples off by 8 µm are removed; on the sound
    samples of the same draws the screen removes next to nothing (its false-alarm rate is
    1 % per recording), over three noise draws."""
    from pipeline.displacement import screen_outliers
    from pipeline.imaging.lattice import site_key

    extra_tracks = extra_samples = 0
    for seed in range(3):
        s = _track_samples(1.0, seed, n_frames=20)
        keys, counts = np.unique(site_key(s.i, s.j), return_counts=True)
        rng = np.random.default_rng(10 + seed)
        key = site_key(s.i, s.j)
        # tracks well inside the field (a border track has neighbours on one side only and
        # is not tested)
        long_tracks = [(int(s.i[key == k][0]), int(s.j[key == k][0]))
                       for k in keys[counts >= 12] if np.abs(s.y_m[key == k]).max() < 2e-3]
        bad = [long_tracks[q] for q in rng.choice(len(long_tracks), 4, replace=False)]
        on_bad = np.isin(site_key(s.i, s.j), [site_key(np.array([i]), np.array([j]))[0]
                                             for i, j in bad])
        spikes = rng.choice(np.flatnonzero(~on_bad), 5, replace=False)
        keep, sc = screen_outliers(_plant(s, bad, (1.5e-6, -0.6e-6), spikes, 8e-6),
                                   np.zeros((20, 2)))
        dropped = set(sc.tracks_dropped.tolist())
        planted = {int(site_key(np.array([i]), np.array([j]))[0]) for i, j in bad}
        assert planted <= dropped, seed
        assert not keep[spikes].any(), seed
        extra_tracks += len(dropped - planted)
        extra_samples += int((~keep & ~on_bad).sum()) - 5
        keep0, sc0 = screen_outliers(s, np.zeros((20, 2)))
        extra_tracks += sc0.tracks_dropped.size
        extra_samples += int((~keep0).sum())
    assert extra_tracks <= 2
    assert extra_samples <= 0.002 * 6 * s.frame.size


def test_the_tracks_shared_error_is_measured():
    """Every track offset by its own N(0, 0.15 µm) draw (σ = 0.3 µm a sample): the spread of
    the tracks' departures beyond their scatter comes out near 0.15 µm (a neighbour
    prediction carries a share of its neighbours' offsets: expected ~1.05×); without the
    offsets, well below."""
    from dataclasses import replace

    from pipeline.displacement import screen_outliers
    from pipeline.imaging.lattice import site_key

    s = _track_samples(1.0, 4, n_frames=20)
    keys, inv = np.unique(site_key(s.i, s.j), return_inverse=True)
    b = np.random.default_rng(5).normal(0, 0.15e-6, (keys.size, 2))
    shared = replace(s, ux_m=s.ux_m + b[inv, 0], uy_m=s.uy_m + b[inv, 1])
    _, sc = screen_outliers(shared, np.zeros((20, 2)))
    assert 0.75 * 0.15e-6 < np.mean(sc.track_departure_sd_m) < 1.5 * 0.15e-6
    _, sc0 = screen_outliers(s, np.zeros((20, 2)))
    assert np.mean(sc0.track_departure_sd_m) < 0.5 * 0.15e-6


def test_a_marker_s_shared_error_is_stated_apart_and_not_calibrated_away():
    """Each marker carries one error through all its frames (a measured reference
    position's, s = 0.3 µm, as large as a frame's): the field states each cell's share of
    it (every sample's marker, in shares of the cell), the cells' σ is the frame's and the
    marker's together, and the calibration, which reads the scatter of the cells several
    markers cross (40 µm cells: ~1200 of them), takes the markers' differences as known: its
    factor stays ~1 (read as the frames' own scatter it is ~2, the frame's σ inflated by
    the shared part), in cells seen twice as well as once.  Without shared errors nothing is
    stated."""
    from dataclasses import replace

    from pipeline.displacement import grid_field

    s = _track_samples(1.0, seed=5, n_frames=20)
    rng = np.random.default_rng(8)
    key = s.i * 1000 + s.j
    keys, inv = np.unique(key, return_inverse=True)
    eps = rng.normal(0, 0.3e-6, (keys.size, 2))
    shared = replace(s, ux_m=s.ux_m + eps[inv, 0], uy_m=s.uy_m + eps[inv, 1],
                     sigma_m=np.hypot(s.sigma_m, 0.3e-6),
                     shared_sigma_m=np.full(s.sigma_m.size, 0.3e-6))
    xc = yc = (np.arange(-62, 62) + 0.5) * 40e-6
    f = grid_field(shared, xc, yc)
    assert (f.count > 1).sum() > 500
    te = f.track_errors()
    assert te is not None and 0.9 * keys.size < te.sd_m.size <= keys.size  # a few off the grid
    np.testing.assert_allclose(te.sd_m, 0.3e-6)
    per_cell = np.bincount(te.cell, te.weight, f.count.size).reshape(f.count.shape)
    np.testing.assert_allclose(per_cell[f.mask], 1.0)
    scales = [c["localisation_scale"] for c in f.calibration]
    assert max(scales) < 1.3, scales
    once = f.count == 1
    # (plus the move to the cell centre's own error, a few % at most cells)
    ratio = f.sigma_m[once] / np.hypot(0.3e-6, 0.3e-6)
    assert ratio.min() > 0.99 and np.median(ratio) < 1.1, np.percentile(ratio, [0, 50, 100])
    # a cell seen twice holds two markers' samples (a marker's frames are 100 µm apart):
    # σ² = (f² + s²)/2, each marker's share w = ½ entering its shared part as w² s²
    twice = f.count == 2
    ratio = np.median(f.sigma_m[twice] / np.sqrt((0.3e-6**2 + 0.3e-6**2) / 2))
    assert twice.sum() > 500 and 0.92 < ratio < 1.12, ratio
    assert grid_field(s, xc, yc).track_errors() is None
