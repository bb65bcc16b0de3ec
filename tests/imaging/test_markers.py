"""Marker detection: accuracy against the Cramér–Rao bound, no bias, hard imaging cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.errors import InputError
from pipeline.imaging.crlb import crlb_px
from pipeline.imaging.markers import DetectionSettings, detect_frame, detect_stack
from pipeline.imaging.render import SpotModel, add_noise, quantize, render_spots


def _grid_dots(n, spacing, rng, offset=20):
    xs, ys = np.meshgrid(np.arange(n) * spacing + offset, np.arange(n) * spacing + offset)
    return np.stack([xs.ravel(), ys.ravel()], 1) + rng.random((n * n, 2))


def _match(table, true, radius=1.0):
    xy = table[["x_px", "y_px"]].to_numpy()
    d, k = cKDTree(true).query(xy)
    ok = d < radius
    return xy[ok] - true[k[ok]], int((~ok).sum()), len(np.unique(k[ok]))


@pytest.mark.parametrize(("contrast", "full_well", "read"), [(0.6, 20000, 1.5), (0.3, 4000, 3)])
def test_rms_error_near_cramer_rao_bound(contrast, full_well, read):
    rng = np.random.default_rng(11)
    m = SpotModel(2.0, 0.7, contrast)
    true = _grid_dots(10, 45, rng)
    bg = 0.75 * 255
    clean = render_spots(np.full((480, 480), bg), true, m)
    bound = np.sqrt((crlb_px(m, bg, 255, full_well, read) ** 2).mean())
    errs = []
    for _ in range(4):
        img = quantize(add_noise(clean, rng, 255, full_well, read), 8)
        table, _ = detect_frame(img, DetectionSettings(2.0))
        e, false, found = _match(table, true)
        assert found >= 95 and false == 0
        errs.append(e)
    rms = np.sqrt((np.concatenate(errs) ** 2).mean())
    assert rms <= 1.2 * bound
    # the per-dot uncertainty the fit reports is honest
    assert 0.7 < table["sigma_px"].median() / rms < 1.4


def test_no_bias_noise_free_random_offsets():
    rng = np.random.default_rng(5)
    m = SpotModel(2.5, 0.6, 0.5)
    true = _grid_dots(12, 30, rng)
    img = render_spots(np.full((400, 400), 40000.0), true, m)
    table, _ = detect_frame(quantize(img, 16), DetectionSettings(2.5))
    e, false, found = _match(table, true)
    assert found == 144 and false == 0
    assert np.abs(e.mean(axis=0)).max() < 0.005  # no pixel locking
    assert np.abs(e).max() < 0.02


def test_8_and_16_bit_give_the_same_positions():
    rng = np.random.default_rng(6)
    m = SpotModel(2.0, 0.7, 0.6)
    true = _grid_dots(8, 40, rng)
    clean = render_spots(np.full((340, 340), 0.75), true, m)
    noisy = add_noise(clean * 255, rng, 255, 20000, 1.0) / 255  # one noise draw for both
    t8, _ = detect_frame(quantize(noisy * 255, 8), DetectionSettings(2.0))
    t16, _ = detect_frame(quantize(noisy * 65535, 16), DetectionSettings(2.0))
    assert len(t8) == len(t16) == 64
    a, b = t8[["x_px", "y_px"]].to_numpy(), t16[["x_px", "y_px"]].to_numpy()
    d = a - b[cKDTree(b).query(a)[1]]
    assert np.abs(d).max() < 0.05 and np.sqrt((d**2).mean()) < 0.02


def test_illumination_gradient_and_vignetting():
    rng = np.random.default_rng(7)
    m = SpotModel(2.0, 0.7, 0.5)
    true = _grid_dots(10, 45, rng)
    yy, xx = np.mgrid[0:480, 0:480]
    light = 200 * (1 + 0.6 * (xx - 240) / 480) * (1 - 0.3 * ((xx - 240) ** 2 + (yy - 240) ** 2)
                                                  / (2 * 240**2))
    img = quantize(add_noise(render_spots(light, true, m), rng, 255, 20000, 1.5), 8)
    table, _ = detect_frame(img, DetectionSettings(2.0))
    e, false, found = _match(table, true)
    assert found == 100 and false == 0 and np.sqrt((e**2).mean()) < 0.1


def test_defocus_is_measured_from_the_first_frame():
    rng = np.random.default_rng(8)
    m = SpotModel(2.0, 1.6, 0.8)  # strongly defocused dots
    true = _grid_dots(8, 45, rng)
    clean = render_spots(np.full((400, 400), 190.0), true, m)
    frames = [quantize(add_noise(clean, rng, 255, 20000, 1.0), 8) for _ in range(2)]
    table, per_frame = detect_stack(frames, DetectionSettings(2.0), progress=False)
    e, false, found = _match(table[table.frame == 1], true)
    assert found == 64 and false == 0
    assert np.abs(e.mean(axis=0)).max() < 0.03
    assert table["width_px"].median() > 1.4  # the fit saw the blur


def test_dust_and_saturated_dots_are_rejected():
    rng = np.random.default_rng(9)
    m = SpotModel(2.0, 0.7, 0.5)
    true = _grid_dots(8, 45, rng)
    bg = np.full((400, 400), 180.0)
    img = render_spots(bg, true, m)
    dust = np.array([[42.0, 40.0], [150.5, 222.0], [300.0, 100.0]])
    for c, d in zip(dust, (9.0, 7.0, 12.0), strict=True):  # large dust spots
        img = render_spots(img, c[None], SpotModel(d, 0.8, 0.5))
    sat = np.array([200.3, 130.6])  # a black blot between markers: clips at 0
    img = render_spots(img, sat[None], SpotModel(7.0, 0.7, 1.0))
    table, rejected = detect_frame(quantize(add_noise(img, rng, 255, 20000, 1.0), 8),
                                   DetectionSettings(2.0))
    xy = table[["x_px", "y_px"]].to_numpy()
    assert cKDTree(dust).query(xy)[0].min() > 5  # no dust accepted as a marker
    assert np.linalg.norm(xy - sat, axis=1).min() > 1  # the saturated dot is rejected
    assert rejected["saturated"] >= 1
    # dust wider than the fit window returns a plausible width: its residuals betray it
    assert (rejected["width_outlier"] + rejected["contrast_outlier"] + rejected["merged"]
            + rejected["shape_outlier"] + rejected["not_converged"]) >= 2


def test_missing_markers_leave_no_false_dot():
    rng = np.random.default_rng(10)
    m = SpotModel(2.0, 0.7, 0.4)
    true = _grid_dots(10, 40, rng)
    keep = rng.random(100) > 0.2
    img = render_spots(np.full((440, 440), 190.0), true[keep], m)
    table, _ = detect_frame(quantize(add_noise(img, rng, 255, 20000, 2.0), 8),
                            DetectionSettings(2.0))
    e, false, found = _match(table, true[keep])
    assert found == keep.sum() and false == 0


def test_frame_without_dots_is_an_input_error():
    flat = np.full((100, 100), 128, np.uint8)
    with pytest.raises(InputError, match="frame 1: no marker dot found"):
        img = quantize(render_spots(np.full((100, 100), 180.0), [[50.3, 50.6]],
                                    SpotModel(2.0, 0.7, 0.6)), 8)
        detect_stack([img, flat], DetectionSettings(2.0), progress=False, source="s.tif")


def test_bright_dots_are_found_where_they_are_and_a_wrong_polarity_is_named():
    rng = np.random.default_rng(8)
    true = _grid_dots(6, 40, rng)
    clean = render_spots(np.full((280, 280), 0.7 * 255), true, SpotModel(2.0, 0.7, 0.6))
    dark = quantize(add_noise(clean, rng, 255, 20000, 1.0), 8)
    bright = (255 - dark).astype(np.uint8)  # the same dots, brighter than the block
    td, _ = detect_frame(dark, DetectionSettings(2.0))
    tb, _ = detect_frame(bright, DetectionSettings(2.0, polarity="bright"))
    assert len(td) == len(tb) == 36
    e, false, found = _match(tb, true, radius=0.5)
    assert found == 36 and false == 0 and np.sqrt((e**2).mean()) < 0.1
    assert np.abs(tb[["x_px", "y_px"]].to_numpy() - td[["x_px", "y_px"]].to_numpy()).max() < 1e-3
    with pytest.raises(InputError, match='polarity = "bright"'):
        detect_stack([bright], DetectionSettings(2.0), progress=False, source="s.tif")
    with pytest.raises(InputError, match="'dark' or 'bright'"):
        DetectionSettings(2.0, polarity="black")


def test_trackpy_shaped_verbs_and_tables_round_trip(tmp_path):
    from pipeline import batch, from_trackpy, locate, read_markers, to_trackpy

    rng = np.random.default_rng(9)
    true = _grid_dots(5, 40, rng)
    img = quantize(add_noise(render_spots(np.full((240, 240), 180.0), true,
                                          SpotModel(2.0, 0.7, 0.6)), rng, 255, 20000, 1.0), 8)
    t = locate(img, 2.0)
    assert len(t) == 25 and set(t.attrs["rejected"]) >= {"edge", "merged"}
    tp = to_trackpy(t)
    assert list(tp.columns[:7]) == ["x", "y", "mass", "size", "signal", "ep", "frame"]
    e, false, found = _match(tp.rename(columns={"x": "x_px", "y": "y_px"}), true, 0.5)
    assert found == 25 and false == 0
    # a Gaussian of σ: radius of gyration √2 σ, peak N/(2πσ²)
    assert np.allclose(tp["size"], np.sqrt(2) * t["width_px"])
    assert np.allclose(tp["signal"] * 2 * np.pi * t["width_px"] ** 2, t["amplitude"])
    back = from_trackpy(tp)
    assert np.array_equal(back[["frame", "x_px", "y_px", "sigma_px"]].to_numpy(),
                          t[["frame", "x_px", "y_px", "sigma_px"]].to_numpy())
    back.to_csv(tmp_path / "m.csv", index=False)
    assert len(read_markers(tmp_path / "m.csv")) == 25  # the displacement stage reads it
    with pytest.raises(InputError, match="ep .* not a positive number in 1 of 25"):
        from_trackpy(tp.assign(ep=np.r_[np.nan, tp["ep"].to_numpy()[1:]]))
    with pytest.raises(InputError, match="missing trackpy column"):
        from_trackpy(tp.drop(columns="ep"))
    both = batch([img, img], 2.0, progress=False)
    assert len(both) == 50 and [f["dots"] for f in both.attrs["frames"]] == [25, 25]


def test_run_and_detect_read_the_same_settings_from_a_scene(tmp_path):
    """One home for the detection settings: `detect --scene` once took only the threshold."""
    from pipeline.imaging.markers import DetectionSettings
    from pipeline.scene import load_scene
    from tests.conftest import scene_dict, write_toml

    sc = load_scene(write_toml(tmp_path / "s.toml", scene_dict(
        detection={"threshold_snr": 7.0, "width_tolerance": 0.2, "contrast_tolerance": 0.9})))
    s = DetectionSettings.from_scene(sc)
    assert (s.threshold_snr, s.width_tolerance, s.contrast_tolerance) == (7.0, 0.2, 0.9)
    assert s.dot_diameter_px == pytest.approx(20e-6 / 10e-6)
    default = DetectionSettings(2.0)
    scene_default = load_scene(write_toml(tmp_path / "d.toml", scene_dict())).detection
    assert (default.threshold_snr, default.width_tolerance, default.contrast_tolerance) == (
        scene_default.threshold_snr, scene_default.width_tolerance,
        scene_default.contrast_tolerance)


def test_a_marker_table_describes_itself_and_is_checked_on_the_way_in(tmp_path):
    """Every column the detector writes has a unit and a meaning; a table missing one the
    analysis needs, or holding text or NaN where numbers belong, is refused naming the file,
    the column and the row."""
    import pandas as pd

    from pipeline.errors import InputError
    from pipeline.imaging.markers import COLUMNS, MARKER_COLUMNS, REQUIRED_COLUMNS, read_markers

    assert set(REQUIRED_COLUMNS) <= set(COLUMNS) == set(MARKER_COLUMNS)
    assert all(unit and text for unit, text in MARKER_COLUMNS.values())
    good = pd.DataFrame({"frame": [0, 0, 1], "x_px": [1.0, 2.0, 3.0], "y_px": [1.0, 1.0, 1.0],
                         "sigma_px": [0.01, 0.02, 0.01]})
    good.to_csv(tmp_path / "m.csv", index=False)
    assert read_markers(tmp_path / "m.csv").equals(good)
    for change, needle in ((lambda d: d.drop(columns="sigma_px"), "missing column(s) sigma_px"),
                           (lambda d: d.assign(x_px=["1", "a", "3"]), "column x_px"),
                           (lambda d: d.assign(y_px=[1.0, float("nan"), 1.0]), "in row 3"),
                           (lambda d: d.assign(sigma_px=[0.01, -1.0, 0.01]), "≤ 0"),
                           (lambda d: d.assign(frame=[0, 0.5, 1]), "whole numbers"),
                           (lambda d: d.iloc[0:0], "no rows")):
        change(good).to_csv(tmp_path / "bad.csv", index=False)
        with pytest.raises(InputError, match="bad.csv") as e:
            read_markers(tmp_path / "bad.csv")
        assert needle in str(e.value)


def test_the_marker_csv_is_written_as_before_integers_as_integers():
    """write_markers (NumPy's formatting) writes the bytes pandas' float_format did: run
    folders' content-keyed caches hold across the change; frames stay whole numbers."""
    import io

    import pandas as pd

    from pipeline.imaging.markers import write_markers

    rng = np.random.default_rng(3)
    t = pd.DataFrame({"frame": np.repeat(np.arange(3), 4).astype(np.int64),
                      "x_px": rng.uniform(0, 1000, 12), "y_px": rng.uniform(0, 1000, 12),
                      "sigma_px": rng.uniform(0.01, 0.1, 12)})
    ours = io.StringIO()
    write_markers(t, ours)
    theirs = t.to_csv(index=False, float_format="%.6f", lineterminator="\n")
    assert ours.getvalue() == theirs
    assert ours.getvalue().splitlines()[1].split(",")[0] == "0"
    empty = io.StringIO()
    write_markers(t.iloc[:0], empty)
    assert empty.getvalue() == "frame,x_px,y_px,sigma_px\n"


def test_separable_normal_equations_match_a_finite_difference_jacobian():
    """The fit's JᵀJ, Jᵀr and Σr², built from 1-D sums without forming the residual, against
    the model evaluated pixel by pixel and differentiated numerically."""
    from scipy import special

    from pipeline.imaging.markers import _normal_equations

    rng = np.random.default_rng(3)
    n, half = 6, 4
    w = 2 * half + 1
    cx, cy = rng.integers(10, 50, n), rng.integers(10, 50, n)
    th = np.stack([rng.normal(0, 3, n), rng.uniform(200, 900, n), cx + rng.uniform(-.6, .6, n),
                   cy + rng.uniform(-.6, .6, n), rng.uniform(0.7, 1.8, n),
                   rng.normal(0, 2, n), rng.normal(0, 2, n)])
    edges = np.stack([cx, cy])[:, :, None] + (np.arange(-half, half + 2) - 0.5)
    ell = np.arange(-half, half + 1.0)

    def model(t):  # b + β·ℓ − N ∫∫ Gaussian over each pixel, directly
        b, N, x0, y0, s, bx, by = t
        g = [0.5 * np.diff(special.erf((edges[k] - c[:, None]) / (np.sqrt(2) * s[:, None])))
             for k, c in ((0, x0), (1, y0))]
        plane = (b[:, None, None] + bx[:, None, None] * ell[None, None, :]
                 + by[:, None, None] * ell[None, :, None])
        return plane - N[:, None, None] * g[1][:, :, None] * g[0][:, None, :]

    win = model(th) + rng.normal(0, 2.0, (n, w, w))
    r = (win - model(th)).reshape(n, -1)
    J = np.empty((n, 7, w * w))
    for p in range(7):
        h = np.zeros((7, 1))
        h[p] = 1e-6 * max(1.0, np.abs(th[p]).max())
        J[:, p] = ((model(th + h) - model(th - h)) / (2 * h[p])).reshape(n, -1)
    ssq, JtJ, Jtr = _normal_equations(th, win, ((win**2).sum((1, 2)), win.sum((1, 2))), edges)
    np.testing.assert_allclose(ssq, (r**2).sum(1), rtol=1e-8)
    np.testing.assert_allclose(np.moveaxis(JtJ, 2, 0), np.einsum("npk,nqk->npq", J, J),
                               rtol=1e-5, atol=1e-6 * np.abs(JtJ).max())
    np.testing.assert_allclose(Jtr.T, np.einsum("npk,nk->np", J, r), rtol=1e-5,
                               atol=1e-6 * np.abs(Jtr).max())


def test_a_window_without_a_dot_is_not_a_converged_fit():
    """A flat window (a blank frame region, a decoder's block) has no centre: the fit reports
    it as not converged, without a floating-point warning (the suite makes those errors)."""
    from pipeline.imaging.markers import fit_spots

    img = np.full((40, 40), 120.0)
    img[20:, :] = 80.0  # an edge, no dot
    fit = fit_spots(img, np.array([[10, 10], [20, 20], [30, 30]]), 3, 1.0, 1.0)
    assert not fit.converged.any()


def test_the_fit_starts_from_the_least_squares_offset_and_amplitude():
    """``linear=True`` replaces b and N by the exact linear least-squares solution at the given
    centre and width (checked against numpy's lstsq on the pixel-by-pixel model)."""
    from scipy import special

    from pipeline.imaging.markers import _normal_equations

    rng = np.random.default_rng(4)
    n, half = 5, 3
    cx, cy = rng.integers(10, 50, n), rng.integers(10, 50, n)
    th = np.stack([np.zeros(n), np.full(n, 100.0), cx + rng.uniform(-.4, .4, n),
                   cy + rng.uniform(-.4, .4, n), rng.uniform(0.8, 1.5, n), np.zeros(n),
                   np.zeros(n)])
    edges = np.stack([cx, cy])[:, :, None] + (np.arange(-half, half + 2) - 0.5)
    g = [0.5 * np.diff(special.erf((edges[k] - th[2 + k][:, None]) / (np.sqrt(2) * th[4][:, None])))
         for k in (0, 1)]
    G = g[1][:, :, None] * g[0][:, None, :]
    win = 3.0 - 700.0 * G + rng.normal(0, 1.0, G.shape)
    _normal_equations(th, win, ((win**2).sum((1, 2)), win.sum((1, 2))), edges, linear=True)
    for k in range(n):
        A = np.stack([np.ones(G[k].size), -G[k].ravel()], axis=1)
        b, N = np.linalg.lstsq(A, win[k].ravel(), rcond=None)[0]
        np.testing.assert_allclose(th[:2, k], [b, N], rtol=1e-9, atol=1e-9)


def test_the_fit_converges_to_scipy_s_least_squares_answer():
    """The vectorised fit, which stops at a tenth of each parameter's sd, against SciPy's
    trust-region least squares driven to 1e-12 on the same windows and model: the centres agree
    to a small fraction of their sd (a looser stopping rule, or a wrong gradient, moves them)."""
    from scipy import optimize, special

    from pipeline.imaging.markers import fit_spots

    rng = np.random.default_rng(12)
    m = SpotModel(2.8, 0.7, 0.4)
    true = _grid_dots(5, 30, rng)
    img = quantize(add_noise(render_spots(np.full((180, 180), 180.0), true, m), rng, 255,
                             20000, 1.5), 8).astype(float)
    xy0 = np.round(true).astype(int)
    half, w0 = 3, 1.0
    fit = fit_spots(img, xy0, half, w0, 2.0)
    offs = np.arange(-half, half + 1)
    dx, dy, dw = [], [], []
    for k, (cx, cy) in enumerate(xy0):
        win = img[cy - half:cy + half + 1, cx - half:cx + half + 1]

        def resid(p, cx=cx, cy=cy, win=win):
            b, N, x0, y0, s, bx, by = p
            gx, gy = (0.5 * (special.erf((c + offs + 0.5 - c0) / (np.sqrt(2) * s))
                             - special.erf((c + offs - 0.5 - c0) / (np.sqrt(2) * s)))
                      for c, c0 in ((cx, x0), (cy, y0)))
            plane = b + bx * offs[None, :] + by * offs[:, None]
            return (win - (plane - N * np.outer(gy, gx))).ravel()

        p0 = [fit.offset[k], fit.amplitude[k], cx + 0.1, cy - 0.1, w0, 0.0, 0.0]
        ref = optimize.least_squares(resid, p0, xtol=1e-12, ftol=1e-12, gtol=1e-12).x
        dx.append((fit.x[k] - ref[2]) / fit.sigma_x[k])
        dy.append((fit.y[k] - ref[3]) / fit.sigma_y[k])
        dw.append((fit.width[k] - ref[4]) / fit.sigma_width[k])
    # measured 0.004 sd (centres) and 0.009 sd (width); stopping at one sd instead of a
    # tenth leaves 0.024 and 0.047
    assert max(np.abs(dx).max(), np.abs(dy).max()) < 0.015 and np.abs(dw).max() < 0.03


def test_a_shaded_contact_edge_does_not_pull_the_dots():
    """The contact zone seen through the rubber is 6 % darker inside a 40 µm edge (5 px at the
    seed's 8 µm/px); a dot (20 µm, blurred) on that edge sits on a background that changes
    across its window.  Fitted on a level background its centre is pulled toward the dark
    side, radially inward by 0.12 px at the edge (measured, 8-bit, 5000 e⁻ full well): the
    same way for every marker crossing it, a systematic error where the contact is located.
    The background plane fitted with each dot leaves < 0.04 px (measured +0.006 ± 0.008 px
    over the 136 dots within 4 px of the edge; the level fit −0.106)."""
    from scipy import special

    rng = np.random.default_rng(1)
    m = SpotModel(2.5, 0.9, 0.4)
    yy, xx = np.mgrid[0:600, 0:600].astype(float)
    R = 200.0
    bg = 0.55 * 255 * (1 - 0.06 * 0.5 * special.erfc((np.hypot(xx - 300, yy - 300) - R) / 5.0))
    radial, at, spurious = [], [], 0
    for _ in range(8):  # 48 dots round the edge, within 12 px of it, 26 px or more apart
        a = (np.arange(48) + rng.uniform(0, 1)) * 2 * np.pi / 48
        r = R + rng.uniform(-12, 12, a.size)
        true = np.stack([300 + r * np.cos(a), 300 + r * np.sin(a)], axis=1)
        img = quantize(add_noise(render_spots(bg, true, m), rng, 255, 5000, 3.0), 8)
        table, _ = detect_frame(img, DetectionSettings(2.5))
        e, false, found = _match(table, true)
        # the edge hides no dot; the coarse background, smoother than the edge, leaves a
        # faint dark band inside it where a noise peak can pass for a dot (1 in 8 frames
        # here: the lattice indexing drops it)
        assert found == 48 and false <= 1
        spurious += false
        xy = table[["x_px", "y_px"]].to_numpy()
        d, k = cKDTree(true).query(xy)
        centre = true[k[d < 1]] - 300.0  # the matched dots' true positions, about the zone
        rho = np.hypot(*centre.T)
        radial.append(np.sum(e * centre, axis=1) / rho)
        at.append(rho - R)
    radial, at = np.concatenate(radial), np.concatenate(at)
    on_edge = np.abs(at) < 4
    assert on_edge.sum() > 100 and spurious <= 2
    assert abs(radial[on_edge].mean()) < 0.04
