"""The contact located from the field: the apex and the radius from the shear map's edge."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import special

from pipeline.inversion.locate import locate_contact
from tests.conftest import MISPLACED_APEX as APEX  # the lens apex in the field's frame
from tests.test_inversion import _truth


def _off_centre_tracks(name, seed=0, sigma=0.5e-6):
    """A sample's truth seen along marker tracks (400 µm apart, turned by 0.05 rad), in a frame
    whose origin is not the apex: the apex sits at APEX."""
    t = _truth(name)
    x, y = t["x_m"] + APEX[0], t["y_m"] + APEX[1]
    X, Y = np.meshgrid(x, y)
    on = np.abs(np.mod(Y - X * np.tan(0.05) + 200e-6, 400e-6) - 200e-6) < 15e-6
    rng = np.random.default_rng(seed)
    ux = np.where(on, t["ux_m"] + rng.normal(0, sigma, X.shape), np.nan)
    uy = np.where(on, t["uy_m"] + rng.normal(0, sigma, X.shape), np.nan)
    return t, x, y, ux, uy, np.full(X.shape, sigma)


def _locate(x, y, ux, uy, sig, guess):
    return locate_contact(x, y, ux, uy, sig, radius_guess_m=guess, youngs_modulus_Pa=2.4e6,
                          poisson_ratio=0.5, correlation_length_m=100e-6)


@pytest.mark.parametrize("name", ["smooth_uniform", "rough_gradient"])
def test_apex_and_radius_of_a_shear_that_ends_in_an_edge(name):
    """Uniform and graded shear, the radius guessed 5 % large.  Measured (2 seeds each): centre
    within 2.6 µm (≤ 1.1 sd), radius within 0.6 µm (≤ 0.4 sd), sd ≈ 2 µm; before the
    estimator's bias is taken off, the centre was up to 3.4 µm and the radius 2.8 µm off."""
    t, x, y, ux, uy, sig = _off_centre_tracks(name)
    loc = _locate(x, y, ux, uy, sig, 1.05 * t["a"])
    for c in range(2):
        err = loc.center_m[c] - APEX[c]
        assert abs(err) < 6e-6 and abs(err) < 3 * loc.center_sd_m[c]
        assert 0.5e-6 < loc.center_sd_m[c] < 5e-6
    assert loc.radius_determined
    assert abs(loc.radius_m - t["a"]) < 2e-6
    assert abs(loc.radius_m - t["a"]) < 3 * loc.radius_sd_m
    if name == "rough_gradient":  # τ0 (1 + 0.25 x/a)
        assert loc.gradient == pytest.approx(0.25, abs=0.03)


def test_amontons_shear_gives_the_apex_but_not_the_radius():
    """τ ∝ p falls to zero at the edge: the fitted edge is wide and inside the contact, so the
    radius is flagged as not determined; the centre still is (measured within 0.6 µm)."""
    t, x, y, ux, uy, sig = _off_centre_tracks("hard_low_snr")
    loc = _locate(x, y, ux, uy, sig, t["a"])
    assert not loc.radius_determined and loc.edge_width_m > 0.15 * loc.radius_m
    assert np.hypot(loc.center_m[0] - APEX[0], loc.center_m[1] - APEX[1]) < 10e-6


@pytest.mark.xdist_group("misplaced_smooth_run")
def test_run_locates_a_lens_the_scene_puts_in_the_wrong_place(misplaced_smooth_run):
    """smooth_uniform's images with a scene that misplaces the image centre by (30, −20) µm:
    the stage finds the apex there from the field and expresses the maps in its frame.
    Measured with the correct scene: (−0.24, −0.22) ± (0.58, 0.40) µm; the fit alone,
    before the estimator's bias on these tracks is taken off, read (−0.46, −5.99) µm — 15 of
    its sds, and a fail here."""
    run = misplaced_smooth_run[0]
    info = json.loads((run / "invert" / "inversion.json").read_text())
    assert info["contact_center_source"] == "located from the shear map's edge"
    err = np.subtract(info["contact_center_m"], APEX)
    assert np.hypot(*err) < 2.5e-6
    assert np.all(np.abs(err) < 4 * np.array(info["contact_center_sd_m"]))
    bias = info["contact_location"]["estimator_bias"]
    assert abs(bias["center_m"][1]) > 2e-6  # the tracks' pull, measured and taken off
    assert info["contact_radius_m"] == pytest.approx(1.4556e-3, abs=10e-6)
    # the maps are centred on the located apex: the shear is centred on the origin
    from pipeline.inversion import StressMap

    st = StressMap.load(run / "invert" / "stress.npz")
    X, Y = np.meshgrid(st.x_m, st.y_m)
    w = np.where(st.contact_mask, -st.shear_x_Pa, 0.0)
    assert abs((w * Y).sum() / w.sum()) < 10e-6


@pytest.mark.xdist_group("misplaced_smooth_run")
def test_the_radius_is_within_its_sd_where_the_field_is_fitted_at_its_samples(
        misplaced_smooth_run, tmp_path):
    """The same images' field fitted where each cell's samples lie (``[inversion]
    data_positions = "samples"``, the default): the contact radius within its sd of the
    truth's.  Fitted
    at the cell centres, the edge's cells err by ~1 µm of one sign (each sample moved up to
    10 µm with a gradient read off neighbours 20–100 µm away, where the strain is
    log-singular) and the radius reads ~2 µm short at 5.5 of its sds (the correct scene:
    −2.05 ± 0.37 µm, at the samples −0.20 ± 0.37 µm); the maps' sds against the truth, rms z
    3.5 at the centres, 1.0 at the samples."""
    import dataclasses

    from pipeline.displacement import DisplacementField
    from pipeline.inversion.stage import invert_scene
    from tests.conftest import as_experiment

    run = misplaced_smooth_run[0]
    sc = as_experiment("smooth_uniform", tmp_path)
    field = DisplacementField.load(run / "displacement" / "displacement.npz")
    assert sc.inversion.data_positions == "samples"  # the default
    # the centres: a file written before the samples' positions (the stage says so)
    old = dataclasses.replace(field, sample_offset_m=None, ux_at_samples_m=None,
                              uy_at_samples_m=None, sigma_at_samples_m=None)
    errors = {}
    for where, fld in (("samples", field), ("centres", old)):
        st = invert_scene(sc, fld)
        loc = st.info["contact_location"]
        errors[where] = (st.info["contact_radius_m"] - 1.45565e-3, loc["radius_sd_m"])
        assert st.info["data_positions"] == ("the mean position of each cell's samples"
                                             if where == "samples" else "cell centres")
        assert any("does not say where its samples lie" in w
                   for w in st.info["warnings"]) == (where == "centres")
    err, sd = errors["samples"]
    assert abs(err) < 1.5e-6 and abs(err) < 3 * sd
    err, sd = errors["centres"]
    assert err < -1.2e-6 and abs(err) > 3 * sd  # what the samples' positions put right


def test_a_field_that_does_not_show_the_edge_is_not_searched():
    """A field inside the contact, or one that cuts it on one side, cannot place the edge."""
    from pipeline.inversion.locate import edge_visible

    t, x, y, ux, uy, _ = _off_centre_tracks("smooth_uniform")
    a = t["a"]
    assert edge_visible(x, y, ux, uy, a)
    X, _ = np.meshgrid(x, y)
    assert not edge_visible(x, y, np.where(X < 0.5 * a, ux, np.nan), uy, a)  # cut on one side
    inside = (np.abs(x) < 0.8 * a)[None, :] & (np.abs(y) < 0.8 * a)[:, None]
    assert not edge_visible(x, y, np.where(inside, ux, np.nan), uy, a)


def test_a_failed_bias_run_leaves_the_fit_uncorrected_and_says_so(monkeypatch):
    """The bias runs' solve failing does not lose the location: the fit stands, uncorrected,
    and the record says why (the report repeats it)."""
    from pipeline.inversion import ShearOperator, contact_support, traction_grid
    from pipeline.inversion.shear import ShearInversion

    x = (np.arange(48) - 23.5) * 20e-6
    xc, yc = traction_grid(x, x, 2)
    support = contact_support(xc, yc, 0.4e-3, 0.0)
    op = ShearOperator(x, x, support, 2, 2.4e6, 0.5, None)
    Xc, Yc = np.meshgrid(xc, yc)
    tx = np.where(np.hypot(Xc, Yc)[support] < 0.25e-3, -0.4e6, 0.0)
    U = op.apply(np.stack([tx, np.zeros_like(tx)]))
    rng = np.random.default_rng(0)
    sig = np.full(U[0].shape, 0.05e-6)
    ux, uy = (U[c] + rng.normal(0, 0.05e-6, sig.shape) for c in range(2))
    kw = {"radius_guess_m": 0.25e-3, "youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5,
          "correlation_length_m": 40e-6}
    good = locate_contact(x, x, ux, uy, sig, **kw)
    assert "center_m" in good.estimator_bias and np.hypot(*good.center_m) < 5e-6

    def fail(self, *args, **kwargs):
        raise RuntimeError("the normal equations did not converge")

    monkeypatch.setattr(ShearInversion, "estimate", fail)
    loc = locate_contact(x, x, ux, uy, sig, **kw)
    assert "did not converge" in loc.estimator_bias["failed"]
    assert loc.center_m == tuple(good.estimator_bias["fitted_center_m"])


def test_the_lens_frame_centre_moves_with_the_fitted_field_that_places_the_cells():
    """With ``lens_frame_loads`` the edge is fitted at the cells' positions X + u, u = K t the
    search's fitted field, whose own error then moves the fitted disc: the centre's and the
    radius's linear functionals of t through the positions (``_position_functionals``)
    against refitting the same map with the cells moved by K δt (a finite difference; the
    stretch held, as the functionals leave its change out)."""
    from pipeline.inversion.lens_frame import FittedMotion
    from pipeline.inversion.locate import _fit_edge, _position_functionals
    from pipeline.inversion.operators import ShearOperator, contact_support, traction_grid

    x = np.arange(-1.2e-3, 1.2e-3, 40e-6)
    xc, yc = traction_grid(x, x, 2)
    support = contact_support(xc, yc, 0.8e-3, 0.0)
    op = ShearOperator(x, x, support, 2, 2.4e6, 0.5, None)
    X, Y = np.meshgrid(xc, yc)
    r = np.hypot(X[support], Y[support])
    t0 = np.stack([-0.3e6 * (r < 0.6e-3), np.zeros(r.size)])  # a disc of shear

    def positions(t):
        u, js = FittedMotion(x, x, op.apply(t, centres=True)).on_cells(X.shape, 2)
        return (X[support] + u[0][support], Y[support] + u[1][support]), js[support]

    pos0, js = positions(t0)
    # a map: the disc where the cells are, shifted off the origin
    tau = js * 0.3e6 * 0.5 * special.erfc((np.hypot(pos0[0] - 20e-6, pos0[1] + 10e-6)
                                           - 0.6e-3) / 30e-6)
    sd = np.full(r.size, 1e4)
    start = np.array([0.0, 0.0, 0.6e-3, 30e-6, 0.3e6, 0.0, 0.0])
    p0, J, _ = _fit_edge(tau, sd, *pos0, start, 1.0e-3, stretch=js)
    Lx, Ly = _position_functionals(J, J.T @ J, op, support)
    rng = np.random.default_rng(3)
    for scale in (1e3, 3e3):
        dt = np.stack([rng.normal(0, scale, r.size), rng.normal(0, scale, r.size)])
        pos1, _ = positions(t0 + dt)
        p1, _, _ = _fit_edge(tau, sd, *pos1, p0, 1.0e-3, stretch=js)
        predicted = Lx @ dt[0] + Ly @ dt[1]
        assert np.abs(predicted[:2]).max() > 2e-8  # the field's error does move the disc
        np.testing.assert_allclose(p1[:3] - p0[:3], predicted, rtol=0.05,
                                   atol=0.02 * np.abs(predicted).max())
