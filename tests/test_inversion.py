"""Shear inversion (half-space path): recovery on synthetic truth, offsets, force, hard cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.inversion import HalfspaceShearOperator, contact_support, invert_shear
from pipeline.io import load_npz
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def coarse():
    """smooth_uniform's truth averaged onto 40 µm cells (the synth used 10 µm cells and an
    independent discretisation)."""
    t = load_npz(SAMPLES / "smooth_uniform" / "truth.npz")

    def block(a):
        return a.reshape(128, 2, 128, 2).mean(axis=(1, 3))

    x, y = t["x_m"][::2] + 10e-6, t["y_m"][::2] + 10e-6
    a = float(t["contact_radius_m"])
    op = HalfspaceShearOperator(x, y, contact_support(x, y, a, 100e-6), 2.4e6, 0.5)
    return {"x": x, "y": y, "ux": block(t["ux_m"]), "uy": block(t["uy_m"]),
            "sx": block(t["shear_x_Pa"]), "inside": block(t["pressure_Pa"]) > 0, "op": op,
            "F": -float(t["friction_force_N"])}


def _l2(r, c):
    m = c["inside"]
    return np.linalg.norm((r.shear_x_Pa - c["sx"])[m]) / np.linalg.norm(c["sx"][m])


def test_recovers_uniform_shear_at_1um_noise(coarse):
    rng = np.random.default_rng(0)
    n = 1e-6
    c = coarse
    r = invert_shear(c["ux"] + rng.normal(0, n, c["ux"].shape),
                     c["uy"] + rng.normal(0, n, c["ux"].shape), np.full(c["ux"].shape, n), c["op"])
    assert 0.9 < r.chi2 / r.n_data < 1.1  # discrepancy principle
    assert _l2(r, c) < 0.12  # target 0.08
    assert r.friction_force_N[0] == pytest.approx(c["F"], rel=0.02)  # target 1 %
    assert abs(r.friction_force_N[1]) < 0.01 * abs(c["F"])


def test_free_offset_absorbs_a_constant(coarse):
    c = coarse
    sig = np.full(c["ux"].shape, 1e-6)
    a = invert_shear(c["ux"], c["uy"], sig, c["op"], lam=0.3)
    b = invert_shear(c["ux"] + 37e-6, c["uy"] - 12e-6, sig, c["op"], lam=0.3)
    # identical up to the CG tolerance (the problem is linear in the offset)
    np.testing.assert_allclose(b.shear_x_Pa, a.shear_x_Pa, atol=3e-3 * np.abs(a.shear_x_Pa).max())
    np.testing.assert_allclose(b.offset_m - a.offset_m, [37e-6, -12e-6], atol=1e-8)


def test_gaps_and_the_force_constraint(coarse):
    c = coarse
    rng = np.random.default_rng(1)
    n = 1e-6
    gaps = rng.random(c["ux"].shape) < 0.6  # 60 % of the cells without data
    ux = np.where(gaps, np.nan, c["ux"] + rng.normal(0, n, c["ux"].shape))
    uy = np.where(gaps, np.nan, c["uy"] + rng.normal(0, n, c["ux"].shape))
    sig = np.full(ux.shape, n)
    r = invert_shear(ux, uy, sig, c["op"], friction_force_N=(c["F"], 0.0),
                     friction_force_sd_N=0.003)
    assert r.n_data == 2 * int((~gaps).sum())
    assert r.friction_force_N[0] == pytest.approx(c["F"], rel=0.005)
    assert _l2(r, c) < 0.2


def test_ten_times_the_noise_stays_bounded(coarse):
    c = coarse
    rng = np.random.default_rng(2)
    fits = []
    for n in (1e-6, 10e-6):
        fits.append(invert_shear(c["ux"] + rng.normal(0, n, c["ux"].shape),
                                 c["uy"] + rng.normal(0, n, c["ux"].shape),
                                 np.full(c["ux"].shape, n), c["op"]))
    assert fits[1].lam > fits[0].lam  # more noise, more regularisation
    assert np.abs(fits[1].shear_x_Pa).max() < 3 * np.abs(c["sx"]).max()
    assert _l2(fits[1], c) < 0.5


def test_no_data_or_no_support_is_an_input_error(coarse):
    c = coarse
    nan = np.full(c["ux"].shape, np.nan)
    with pytest.raises(InputError, match="no cell with data"):
        invert_shear(nan, nan, nan, c["op"])
    empty = HalfspaceShearOperator(c["x"], c["y"], np.zeros(c["ux"].shape, bool), 2.4e6, 0.5)
    with pytest.raises(InputError, match="support is empty"):
        invert_shear(c["ux"], c["uy"], np.full(c["ux"].shape, 1e-6), empty)


def test_pressure_from_lens_is_hertz_inside_the_hertz_contact():
    from pipeline.inversion import pressure_from_lens
    from pipeline.mechanics.hertz import hertz_sphere
    from pipeline.synth import cell_centres

    hz = hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5)
    d = 40e-6
    x = cell_centres(-2.5e-3, 2.5e-3, d)
    c = contact_support(x, x, hz.radius_m, 0.0)
    r = pressure_from_lens(x, x, c, 9.4e-3, 1.4, 2.4e6, 0.5)
    assert r.pressure_Pa.sum() * d * d == pytest.approx(1.4, rel=1e-9)  # load balance
    assert r.indentation_m == pytest.approx(hz.indentation_m, rel=1e-3)
    X, Y = np.meshgrid(x, x)
    R = np.hypot(X, Y)
    inner = R < 0.9 * hz.radius_m
    assert np.abs(r.pressure_Pa - hz.pressure(R))[inner].max() < 0.01 * hz.peak_pressure_Pa
    assert r.min_pressure_Pa > 0
    # a contact region drawn 10 % too large cannot be pressed by this lens: tension at the edge
    big = pressure_from_lens(x, x, contact_support(x, x, 1.1 * hz.radius_m, 0.0), 9.4e-3,
                             1.4, 2.4e6, 0.5)
    assert big.min_pressure_Pa < -0.5 * hz.peak_pressure_Pa
    with pytest.raises(InputError, match="contact region is empty"):
        pressure_from_lens(x, x, np.zeros_like(c), 9.4e-3, 1.4, 2.4e6, 0.5)
    with pytest.raises(InputError, match="normal force must be > 0"):
        pressure_from_lens(x, x, c, 9.4e-3, 0.0, 2.4e6, 0.5)


def test_posterior_sd_and_the_whole_inversion(coarse):
    """invert_displacement: pressure from the lens, shear with its posterior standard
    deviation, which covers the true error (≈ 95 % within 2 sd)."""
    from pipeline.inversion import invert_displacement
    from pipeline.mechanics.hertz import hertz_sphere

    c = coarse
    rng = np.random.default_rng(3)
    n = 1e-6
    hz = hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5)
    st = invert_displacement(
        c["x"], c["y"], c["ux"] + rng.normal(0, n, c["ux"].shape),
        c["uy"] + rng.normal(0, n, c["ux"].shape), np.full(c["ux"].shape, n),
        lens_radius_m=9.4e-3, normal_force_N=1.4, youngs_modulus_Pa=2.4e6, poisson_ratio=0.5,
        contact_radius_m=hz.radius_m, n_probes=6)
    m = c["inside"]
    err = np.abs(st.shear_x_Pa - c["sx"])[m]
    assert 0.8 < np.mean(err < 2 * st.shear_x_sd_Pa[m]) <= 1.0
    assert st.pressure_Pa.sum() * (c["x"][1] - c["x"][0]) ** 2 == pytest.approx(1.4, rel=1e-6)
    assert st.info["warnings"] == [] and st.info["indentation_m"] > 0
    assert _l2(st, c) < 0.12
