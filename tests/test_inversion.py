"""Inversion of displacement into stress: the operator, the Krylov–Tikhonov solve, recovery of
synthetic truths (uniform, amontons, gradient), force, offsets, posterior, hard cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.inversion import (
    ShearOperator,
    choose_lambda,
    contact_support,
    invert_displacement,
    invert_shear,
    krylov_tikhonov,
    surface_kernel,
    traction_grid,
)
from pipeline.io import load_npz
from pipeline.mechanics.greens import cell_kernel
from tests.conftest import SAMPLES

LENS = {"lens_radius_m": 9.4e-3, "normal_force_N": 1.4, "youngs_modulus_Pa": 2.4e6,
        "poisson_ratio": 0.5}


def _truth(name):
    t = load_npz(SAMPLES / name / "truth.npz")
    return {k: t[k] for k in ("x_m", "y_m", "ux_m", "uy_m", "shear_x_Pa", "shear_y_Pa",
                              "pressure_Pa")} | {
        "a": float(t["contact_radius_m"]), "F": -float(t["friction_force_N"])}


@pytest.fixture(scope="module")
def uniform():
    """smooth_uniform's truth: 256² cells of 20 µm (the synth used 10 µm cells and an
    independent discretisation, so this is no inverse crime)."""
    return _truth("smooth_uniform")


def _noisy(t, noise, seed=0, gaps=0.0):
    rng = np.random.default_rng(seed)
    ux = t["ux_m"] + rng.normal(0, noise, t["ux_m"].shape)
    uy = t["uy_m"] + rng.normal(0, noise, t["ux_m"].shape)
    if gaps:
        hole = rng.random(ux.shape) < gaps
        ux, uy = np.where(hole, np.nan, ux), np.where(hole, np.nan, uy)
    return ux, uy, np.full(ux.shape, noise)


def _blocks(a, f):
    ny, nx = a.shape[0] // f, a.shape[1] // f
    return a[:ny * f, :nx * f].reshape(ny, f, nx, f).mean(axis=(1, 3))


def _l2(st, t, f=2, comp="shear_x_Pa"):
    truth = _blocks(t[comp], f)
    inside = _blocks(t["pressure_Pa"], f) > 0
    return float(np.linalg.norm((getattr(st, comp) - truth)[inside])
                 / np.linalg.norm(truth[inside]))


def _invert(t, ux, uy, sig, **kw):
    return invert_displacement(t["x_m"], t["y_m"], ux, uy, sig, contact_radius_m=t["a"],
                               **(LENS | kw))


# --- the operator and the solver ------------------------------------------------------------


def test_operator_is_the_cell_kernel_and_its_adjoint_is_exact():
    x = (np.arange(48) - 23.5) * 20e-6
    xc, yc = traction_grid(x, x, 2)
    op = ShearOperator(x, x, contact_support(xc, yc, 0.2e-3, 40e-6), 2, 2.4e6, 0.45, 4e-3)
    rng = np.random.default_rng(0)
    t, u = rng.normal(size=(2, op.n)), rng.normal(size=(2, 48, 48))
    assert np.sum(op.apply(t) * u) == pytest.approx(np.sum(t * op.adjoint(u)), rel=1e-12)
    # a traction cell is 2 × 2 kernel cells: compare one output with the direct sum
    K = surface_kernel((48, 48), 20e-6, 2.4e6, 0.45, 4e-3)
    fine = np.zeros((2, 48, 48))
    for c in range(2):
        blk = np.zeros(op.support.shape)
        blk[op.support] = t[c]
        fine[c, :48, :48] = np.kron(blk, np.ones((2, 2)))
    j, i = np.nonzero(fine[0] != 0)
    r, s = 7, 30
    direct = sum(K[0, c, r - j + 47, s - i + 47] @ fine[c][j, i] for c in range(2))
    assert op.apply(t)[0, r, s] == pytest.approx(direct, rel=1e-10)


def test_the_operator_states_the_field_where_the_samples_are():
    """Data stated off the cell centres (``offsets_m``, up to half a cell): the operator adds
    the kernel's exact gradient times the offset, its adjoint stays exact, and against the
    cell kernel summed at the offset points it is right to a few 1e-3 of the field where the
    centres' values are 4 % off (measured at most 3.9e-3 and 4.3e-2 of the peak on a
    Gaussian shear of 0.15 mm width)."""
    x = (np.arange(40) - 19.5) * 20e-6
    xc, yc = traction_grid(x, x, 2)
    sup = contact_support(xc, yc, 0.3e-3, 0.0)
    rng = np.random.default_rng(1)
    off = rng.uniform(-10e-6, 10e-6, (2, 40, 40))
    op = ShearOperator(x, x, sup, 2, 2.4e6, 0.45, None, offsets_m=off)
    centred = ShearOperator(x, x, sup, 2, 2.4e6, 0.45, None)
    t, u = rng.normal(size=(2, op.n)), rng.normal(size=(2, 40, 40))
    assert np.sum(op.apply(t) * u) == pytest.approx(np.sum(t * op.adjoint(u)), rel=1e-12)
    p = rng.normal(size=op.n)
    # the coupling (ν < 0.5) is stated there too
    assert not np.allclose(op.from_pressure(p), centred.from_pressure(p), rtol=1e-3, atol=0)
    np.testing.assert_array_equal(op.apply(t, centres=True), centred.apply(t))
    X, Y = np.meshgrid(xc, yc)
    tx = 1e5 * np.exp(-(X**2 + Y**2) / (0.15e-3) ** 2)[sup]
    U, U0 = op.apply(np.stack([tx, 0 * tx])), centred.apply(np.stack([tx, 0 * tx]))
    # the direct sum: each traction cell is 2 × 2 kernel cells
    half = 10e-6
    src = np.concatenate([np.column_stack([X[sup] + a, Y[sup] + b])
                          for a in (-half, half) for b in (-half, half)])
    Xd, Yd = np.meshgrid(x, x)
    k = rng.choice(1600, 60, replace=False)
    P = np.column_stack([Xd.ravel()[k] + off[0].ravel()[k], Yd.ravel()[k] + off[1].ravel()[k]])
    K = cell_kernel(P[:, None, 0] - src[None, :, 0], P[:, None, 1] - src[None, :, 1], 20e-6,
                    2.4e6, 0.45)
    direct = K[0, 0] @ np.tile(tx, 4)
    scale = np.abs(direct).max()
    assert np.abs(U[0].ravel()[k] - direct).max() < 1e-2 * scale
    assert np.abs(U0[0].ravel()[k] - direct).max() > 2e-2 * scale  # the offsets matter
    with pytest.raises(ValueError, match="offsets_m has shape"):
        ShearOperator(x, x, sup, 2, 2.4e6, 0.45, None, offsets_m=off[:, :-1])


def test_krylov_tikhonov_matches_the_dense_solution_and_its_posterior():
    """Oracle: the normal equations solved densely; with k = n the Krylov posterior is exact."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(90, 40)) @ np.diag(np.logspace(0, -4, 40))
    x_true = rng.normal(size=40)
    b = A @ x_true + 1e-3 * rng.normal(size=90)
    r = krylov_tikhonov(lambda v: A @ v, lambda v: A.T @ v, b, 40, target=90.0 * 1e-6,
                        tol=1e-10, max_iterations=40, posterior=True)
    assert r.rule == "discrepancy"
    assert r.residual2 == pytest.approx(90e-6, rel=1e-3)
    M = A.T @ A + r.lam * np.eye(40)
    np.testing.assert_allclose(r.x, np.linalg.solve(M, A.T @ b), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(r.posterior_var, np.diag(np.linalg.inv(M)), rtol=1e-6)
    # noise larger than the whole signal: the discrepancy principle cannot hold → the
    # likelihood, which finds the noise ~1e-3 of the stated unit sd
    g = krylov_tikhonov(lambda v: A @ v, lambda v: A.T @ v, b, 40, target=1e9)
    assert g.rule == "ml" and np.isfinite(g.x).all()


# --- recovery -------------------------------------------------------------------------------


@pytest.mark.parametrize("noise, l2_bound, force_rel", [(1e-6, 0.10, 0.015), (3e-6, 0.15, 0.03)])
def test_recovers_uniform_shear_and_the_friction_force(uniform, noise, l2_bound, force_rel):
    """Targets: L2 ≤ 0.08 / 0.12 and force within 1 % / 2 % at 1 / 3 µm (measured 0.049 and
    0.079, −0.01 % and −0.07 %: analyses/bench_inversion.py)."""
    st = _invert(uniform, *_noisy(uniform, noise))
    assert 0.95 < st.info["chi2_per_datum"] < 1.05 and st.info["lambda_rule"] == "discrepancy"
    assert st.info["converged"]
    assert _l2(st, uniform) < l2_bound
    assert st.info["friction_force_N"][0] == pytest.approx(uniform["F"], rel=force_rel)
    assert abs(st.info["friction_force_N"][1]) < 0.01 * abs(uniform["F"])
    # load balance of the pressure from the lens
    d = float(st.x_m[1] - st.x_m[0])
    assert st.pressure_Pa.sum() * d * d == pytest.approx(1.4, rel=1e-6)
    # posterior: the error stays within 2 sd on ≈ 95 % of the contact
    inside = _blocks(uniform["pressure_Pa"], 2) > 0
    err = np.abs(st.shear_x_Pa - _blocks(uniform["shear_x_Pa"], 2))[inside]
    assert 0.85 < np.mean(err < 2 * st.shear_x_sd_Pa[inside]) <= 1.0


def test_data_at_the_samples_read_the_noise_level_off_the_centres(uniform):
    """The field stated where its samples lie (each cell ±10 µm off its centre) with σ 25 %
    too small: the noise level is read off the *centred* field's second differences (≈ 1.25),
    not off the offset data, whose neighbours differ by the field's gradient times their
    offsets (~3 µm on this shear, three times the noise): read there it would scale σ far
    too much.  The maps then match the centred fit's."""
    from pipeline.displacement import CellSamples

    ux, uy, sig = _noisy(uniform, 1e-6, seed=4)
    rng = np.random.default_rng(7)
    off = rng.uniform(-10e-6, 10e-6, (2, *ux.shape))
    x, y = uniform["x_m"], uniform["y_m"]
    moved = []
    for u in (uniform["ux_m"], uniform["uy_m"]):
        gy, gx = np.gradient(u, y, x)
        moved.append(u + gx * off[0] + gy * off[1])
    noise = (ux - uniform["ux_m"], uy - uniform["uy_m"])
    at = CellSamples(offset_m=off, ux_m=moved[0] + noise[0], uy_m=moved[1] + noise[1],
                     sigma_m=sig / 1.25)
    st = _invert(uniform, ux, uy, sig / 1.25, at_samples=at)
    assert st.info["data_positions"] == "the mean position of each cell's samples"
    assert st.info["lambda_rule"] == "scaled_discrepancy"
    assert st.info["noise_scale"] == pytest.approx(1.25, rel=0.05)
    assert _l2(st, uniform) < 0.10
    assert st.info["friction_force_N"][0] == pytest.approx(uniform["F"], rel=0.02)


@pytest.mark.parametrize("sample", ["rough_gradient", "hard_low_snr"])
def test_recovers_gradient_and_amontons_shear(sample):
    t = _truth(sample)
    st = _invert(t, *_noisy(t, 1e-6, seed=5))
    assert _l2(st, t) < 0.12
    assert st.info["friction_force_N"][0] == pytest.approx(t["F"], rel=0.02)


def test_a_sigma_25_percent_too_small_is_found_not_followed(uniform):
    """The field's σ is stated 25 % too small (errors the accumulation did not see): the
    discrepancy principle cannot be met; the λ rule reads the noise level off the field's own
    second differences (≈ 1.25) and meets the discrepancy with σ scaled by it: the maps and
    their sds are those of the true σ, and the run says what it did.  (GCV, the former
    fallback, picked a λ 10⁶× too small on such a field from the images; the likelihood's λ,
    which follows the prior's amplitude, one 4000× too small and an L2 of 0.11.)"""
    ux, uy, sig = _noisy(uniform, 1e-6, seed=4)
    honest = _invert(uniform, ux, uy, sig)
    small = _invert(uniform, ux, uy, sig / 1.25)
    assert honest.info["lambda_rule"] == "discrepancy"
    assert small.info["lambda_rule"] == "scaled_discrepancy" and small.info["converged"]
    assert small.info["noise_scale"] == pytest.approx(1.25, rel=0.05)
    assert _l2(small, uniform) < 0.10 and _l2(small, uniform) < 1.2 * _l2(honest, uniform)
    assert small.info["friction_force_N"][0] == pytest.approx(uniform["F"], rel=0.02)
    assert small.info["lambda"] == pytest.approx(honest.info["lambda"], rel=0.5)
    inside = small.contact_mask
    ratio = np.median(small.shear_x_sd_Pa[inside] / honest.shear_x_sd_Pa[inside])
    assert 0.8 < ratio < 1.25  # the sds are those of the true σ, not 1.25× smaller
    assert any("1.2" in w and "too small" in w for w in small.info["warnings"])


def test_errors_shared_between_cells_fall_back_on_the_likelihood_and_say_so(uniform):
    """An error field smooth over many cells (the second differences do not see it) on top
    of the stated white noise: the discrepancy cannot be met even with σ scaled; the rule
    falls back on maximum likelihood, converges, keeps the maps bounded and says why."""
    from scipy import ndimage

    ux, uy, sig = _noisy(uniform, 1e-6, seed=6)
    rng = np.random.default_rng(7)
    smooth = [ndimage.gaussian_filter(rng.normal(0, 1, ux.shape), 6) for _ in range(2)]
    smooth = [3e-6 * s / s.std() for s in smooth]
    st = _invert(uniform, ux + smooth[0], uy + smooth[1], sig)
    assert st.info["lambda_rule"] == "ml" and st.info["converged"]
    assert st.info["noise_scale"] > 1.5
    assert _l2(st, uniform) < 0.5
    assert any("maximum likelihood" in w and "model misses" in w for w in st.info["warnings"])


def test_free_offset_absorbs_a_constant(uniform):
    ux, uy, sig = _noisy(uniform, 1e-6, seed=2)
    a = _invert(uniform, ux, uy, sig)
    b = _invert(uniform, ux + 37e-6, uy - 12e-6, sig)
    # equal to the λ root's tolerance (1e-4 in ln λ moves the map by ~1e-6 of τ); an offset
    # not absorbed moves it by tens of per cent
    np.testing.assert_allclose(b.shear_x_Pa, a.shear_x_Pa, atol=1e-5 * 4e5)
    np.testing.assert_allclose(np.subtract(b.info["rigid_offset_m"], a.info["rigid_offset_m"]),
                               [37e-6, -12e-6], atol=1e-10)


def test_gaps_and_the_force_constraint(uniform):
    ux, uy, sig = _noisy(uniform, 3e-6, seed=1, gaps=0.9)  # 90 % of the cells without data
    free = _invert(uniform, ux, uy, sig)
    tied = _invert(uniform, ux, uy, sig, friction_force_N=(uniform["F"], 0.0),
                   friction_force_sd_N=0.003)
    e_free = abs(free.info["friction_force_N"][0] / uniform["F"] - 1)
    e_tied = abs(tied.info["friction_force_N"][0] / uniform["F"] - 1)
    assert e_tied < 0.005 and e_tied <= e_free
    assert tied.info["n_data"] == 2 * int(np.isfinite(ux).sum())
    assert _l2(tied, uniform) < 0.25


def test_ten_times_the_noise_stays_bounded_and_regularises_more(uniform):
    lo = _invert(uniform, *_noisy(uniform, 1e-6, seed=3))
    hi = _invert(uniform, *_noisy(uniform, 10e-6, seed=3))
    assert hi.info["lambda"] > lo.info["lambda"]
    assert np.abs(hi.shear_x_Pa).max() < 2 * np.abs(uniform["shear_x_Pa"]).max()
    assert _l2(hi, uniform) < 0.4
    assert np.all(hi.shear_x_sd_Pa[hi.contact_mask] > lo.shear_x_sd_Pa[lo.contact_mask])


def test_nearly_incompressible_rubber_is_stable(uniform):
    st = _invert(uniform, *_noisy(uniform, 1e-6), poisson_ratio=0.4999)
    assert np.isfinite(st.shear_x_Pa).all() and _l2(st, uniform) < 0.10
    assert st.info["pressure_shear_coupling"]  # ν < 0.5: the pressure's lateral part removed


def test_contact_touching_the_field_edge_warns(uniform):
    t = dict(uniform)
    # keep the left 90 cells only: the contact reaches past the field's edge
    for k in ("ux_m", "uy_m", "shear_x_Pa", "shear_y_Pa", "pressure_Pa"):
        t[k] = uniform[k][:, 40:130]
    t["x_m"] = uniform["x_m"][40:130]
    st = _invert(t, *_noisy(t, 1e-6))
    assert any("edge of the field" in w for w in st.info["warnings"])
    assert np.isfinite(st.shear_x_Pa).all()


def test_bad_fields_are_input_errors(uniform):
    nan = np.full(uniform["ux_m"].shape, np.nan)
    with pytest.raises(InputError, match="no cell with data"):
        _invert(uniform, nan, nan, nan)
    ux, uy, sig = _noisy(uniform, 1e-6)
    with pytest.raises(InputError, match="inside the contact radius"):
        invert_displacement(uniform["x_m"] + 1.0, uniform["y_m"], ux, uy, sig,
                            contact_radius_m=1e-3, **LENS)
    op = ShearOperator(uniform["x_m"], uniform["y_m"], np.zeros((128, 128), bool), 2, 2.4e6, 0.5)
    with pytest.raises(InputError, match="support is empty"):
        invert_shear(ux, uy, sig, op)


def test_draft_fourier_path(uniform):
    """Periodic: loses ≈ the contact/field area share of the force, restored by the log."""
    ux, uy, sig = _noisy(uniform, 1e-6)
    free = _invert(uniform, ux, uy, sig, method="fourier")
    assert -0.35 < free.info["friction_force_N"][0] / uniform["F"] - 1 < -0.05
    assert any("lose part of the net friction force" in w for w in free.info["warnings"])
    tied = _invert(uniform, ux, uy, sig, method="fourier", friction_force_N=(uniform["F"], 0.0))
    assert tied.info["friction_force_N"][0] == pytest.approx(uniform["F"], rel=1e-9)
    assert _l2(tied, uniform) < 0.15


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


def _periodic_layer_field(fine, x, E, nu, h, n=1024):
    """The surface displacement of a bonded layer under the tractions ``fine`` (a
    TractionField on cells finer than the field's), from the periodic
    Fourier Green's tensor (Trepat et al.'s closed form) in a box of n cells (20 mm), read
    at the field's cell centres (the mean of the four fine cells around each): an independent
    forward model — another representation of the layer, another grid — for the inversion's
    real-space operator."""
    from pipeline.mechanics.greens import fourier_tensor

    cell = float(fine.x_m[1] - fine.x_m[0])
    c = (np.arange(n) - n // 2 + 0.5) * cell
    T = np.zeros((3, n, n))
    i0 = int(round(fine.x_m[0] / cell - 0.5)) + n // 2
    j0 = int(round(fine.y_m[0] / cell - 0.5)) + n // 2
    T[0, j0:j0 + fine.y_m.size, i0:i0 + fine.x_m.size] = fine.shear_x_Pa
    T[2, j0:j0 + fine.y_m.size, i0:i0 + fine.x_m.size] = fine.pressure_Pa
    k = 2 * np.pi * np.fft.fftfreq(n, cell)
    G = fourier_tensor(*np.meshgrid(k, k), E, nu, h)
    u = np.real(np.fft.ifft2(np.einsum("ij...,j...->i...", G[:2], np.fft.fft2(T))))
    f = int(round((x[1] - x[0]) / cell))
    idx = np.searchsorted(c, x[0]) + f * np.arange(x.size)
    return [0.25 * sum(uc[np.ix_(idx - dj, idx - di)] for dj in (0, 1) for di in (0, 1))
            for uc in u]


def test_finite_layer_with_pressure_coupling():
    """A compressible 3 mm layer: the pressure drags the surface inwards, so the coupling must be
    removed and the layer's operator used; the half-space operator misreads it.  The data come
    from the periodic Fourier layer on 20 µm cells, the inversion works on 40 µm cells with its
    real-space kernel (measured: L2 0.071 and χ²/n 1.00 with the layer, 0.176 and 23 with the
    half-space; the two forward models agree to 1.0 µm of 465 µm)."""
    from pipeline.scene import scene_from_dict
    from pipeline.synth import cell_centres, surface_displacement, traction_field
    from tests.conftest import scene_dict

    sc = scene_from_dict(scene_dict(substrate={"poisson_ratio": 0.45, "thickness_m": 3e-3},
                                    scene={"effects": ["finite_thickness"]}))
    tr = traction_field(sc, 40e-6)
    x = cell_centres(-2.56e-3, 2.56e-3, 40e-6)
    fld = _periodic_layer_field(traction_field(sc, 20e-6), x, 2.4e6, 0.45, 3e-3)
    # two implementations of the layer agree (up to the periodic box's uniform offset)
    own = surface_displacement(tr, x, x, 2.4e6, 0.45, 3e-3).total()
    for c in range(2):
        diff = fld[c] - own[c]
        assert np.abs(diff - np.median(diff)).max() < 0.005 * np.abs(own[0]).max()
    X, Y = np.meshgrid(x, x)
    # the truth on the field grid: the contact box's tractions placed on it
    sx = np.zeros(X.shape)
    ix = np.searchsorted(x, tr.x_m[0] - 1e-9)
    iy = np.searchsorted(x, tr.y_m[0] - 1e-9)
    sx[iy:iy + tr.y_m.size, ix:ix + tr.x_m.size] = tr.shear_x_Pa
    p = np.zeros(X.shape)
    p[iy:iy + tr.y_m.size, ix:ix + tr.x_m.size] = tr.pressure_Pa
    t = {"x_m": x, "y_m": x, "ux_m": fld[0], "uy_m": fld[1], "shear_x_Pa": sx,
         "pressure_Pa": p, "a": tr.contact.radius_m}
    kw = LENS | {"poisson_ratio": 0.45}
    ux, uy, sig = _noisy(t, 1e-6, seed=9)
    layer = invert_displacement(x, x, ux, uy, sig, contact_radius_m=t["a"], thickness_m=3e-3,
                                factor=1, **kw)
    half = invert_displacement(x, x, ux, uy, sig, contact_radius_m=t["a"], factor=1,
                               max_iterations=150, **kw)
    assert _l2(layer, t, 1) < 0.10
    assert layer.info["chi2_per_datum"] == pytest.approx(1.0, abs=0.05)
    assert layer.info["friction_force_N"][0] == pytest.approx(sx.sum() * 40e-6**2, rel=0.01)
    assert _l2(half, t, 1) > 1.5 * _l2(layer, t, 1)


def test_one_lambda_rule_for_every_path():
    """Diagonal Tikhonov (singular values s, data g = s·x + noise of sd σ): the discrepancy
    λ makes the misfit n σ² exactly; with a target no λ reaches (σ → 0) the rule says GCV
    and its λ minimises the GCV function on the range."""
    rng = np.random.default_rng(5)
    n, sd = 200, 0.01
    s = np.logspace(0, -4, n)
    g = s * rng.normal(0, 1, n) + rng.normal(0, sd, n)

    def misfit(ll):
        lam = np.exp(ll)
        return float(np.sum((lam / (s * s + lam) * g) ** 2))

    def gcv(ll):
        lam = np.exp(ll)
        return misfit(ll) / (n - np.sum(s * s / (s * s + lam))) ** 2

    lam, rule, _ = choose_lambda(misfit, gcv, n * sd**2, np.log(1e-14), np.log(1e4))
    assert rule == "discrepancy"
    assert misfit(np.log(lam)) == pytest.approx(n * sd**2, rel=1e-3)
    lam, rule, _ = choose_lambda(misfit, gcv, 1e-30, np.log(1e-14), np.log(1e4))
    grid = np.linspace(np.log(1e-14), np.log(1e4), 2001)
    assert rule == "gcv"
    assert gcv(np.log(lam)) <= min(gcv(v) for v in grid) * (1 + 1e-3)
    assert choose_lambda(misfit, gcv, None, np.log(1e-14), np.log(1e4))[1] == "gcv"


def test_a_truth_the_trend_holds_is_not_called_a_model_that_misses_the_data():
    """An Amontons shear (τ = p) under the smooth prior with the pressure in its trend: the
    trend alone explains the field to its noise, so for about half the noise draws no λ
    reaches the discrepancy (χ²/n < 1 at every λ) and λ comes from the likelihood.  The
    warning then says so — not that the elastic model misses the data or that σ is too small
    (it said "σ is 0.998× too small ... the elastic model misses the data" on this draw) —
    and μ comes out."""
    tr, (x, y, ux, uy), _, _ = _lens_frame_field(
        {"shear_model": "amontons", "friction_coefficient": 1.0}, effects=())
    st = invert_displacement(x, y, ux, uy, np.full(ux.shape, 1e-6), **LENS,
                             contact_radius_m=tr.contact.radius_m,
                             friction_force_N=(-tr.friction_force_N, None),
                             friction_force_sd_N=0.003, prior="smooth",
                             correlation_length_m=100e-6)
    info = st.info
    assert info["lambda_rule"] == "ml" and info["noise_scale"] <= 1.0
    said = " ".join(info["warnings"])
    assert "explains the field within its noise" in said
    assert "misses the data" not in said and "too small" not in said
    assert "too large" not in said  # a noise scale of 0.998 is the stated σ
    assert info["shear_pressure_law"]["slope"] == pytest.approx(1.0, rel=0.01)


# --- the outer iterations of a model beyond the linear one (large_strain) -------------------


class _QuadraticResponse:
    """A stand-in for the finite-strain part of the response, Δ(t) = ε K[t_x |t_x| / τ0]:
    second order in the load like the neo-Hookean block's, cheap and exact on the grid (the
    loop is under test here, not the finite elements: tests/test_synth.py and
    analyses/large_strain_linear_inversion.py have those)."""

    def __init__(self, x, y, support, eps=0.05, tau0=0.4e6, fail_on_call=None, min_J=None):
        self.op = ShearOperator(x, y, support, 2, 2.4e6, 0.5)
        self.support, self.eps, self.tau0 = support, eps, tau0
        self.fail_on_call, self.calls, self.min_J = fail_on_call, 0, min_J

    def __call__(self, xc, yc, tx, ty, p):
        from pipeline.mechanics.hyperelastic import ConvergenceError

        self.calls += 1
        if self.calls == self.fail_on_call:
            raise ConvergenceError("did not converge beyond 50.0 % of the load", 0.5)
        v = self.eps * tx * np.abs(tx) / self.tau0
        return self.op.apply(np.stack([v[self.support], 0 * v[self.support]]))

    def to_dict(self):
        if self.min_J is None:
            return {"calls": self.calls}
        return {"calls": self.calls,
                "solves": [{"min_J": self.min_J[k % len(self.min_J)]} for k in range(self.calls)]}


def _coarse(t):
    """smooth_uniform's truth on 40 µm cells (block means): a quicker field."""
    out = {k: _blocks(t[k], 2) for k in ("ux_m", "uy_m", "shear_x_Pa", "shear_y_Pa",
                                         "pressure_Pa")}
    out["x_m"], out["y_m"] = traction_grid(t["x_m"], t["y_m"], 2)
    return out | {"a": t["a"], "F": t["F"]}


def test_the_outer_iterations_take_a_second_order_response_off_the_field(uniform):
    """Data with a second-order part on top of the linear response: the linear inversion
    absorbs it into the maps (τ 5 % high inside, the force constraint pulling the edge
    down), the outer iterations t ← argmin ‖K t + Δ(t_prev) − u‖ recover the truth as well
    as the linear inversion does on linear data, settle within the tolerance in a few steps
    (each moving the maps less), and record them."""
    t = _coarse(uniform)

    def invert(ux, uy, sig, model=None):
        return _invert(t, ux, uy, sig, margin_m=100e-6, large_strain=model)

    ux, uy, sig = _noisy(t, 1e-6)
    clean = invert(ux, uy, sig)
    xc, yc = traction_grid(t["x_m"], t["y_m"], 2)
    truth = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask)
    tt = _blocks(t["shear_x_Pa"], 2)
    d = truth(xc, yc, tt, 0 * tt, None)
    linear = invert(ux + d[0], uy + d[1], sig)
    model = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask)
    st = invert(ux + d[0], uy + d[1], sig, model)
    l2 = {k: _l2(s, t) for k, s in (("clean", clean), ("linear", linear), ("outer", st))}
    assert l2["linear"] > 1.3 * l2["clean"]
    assert l2["outer"] < 1.1 * l2["clean"]
    rec = st.info["large_strain"]
    assert rec["converged"] and rec["failed"] is None
    ch = rec["changes_in_sd"]
    assert ch[-1] < rec["tolerance_in_sd"] and all(b < a for a, b in zip(ch, ch[1:], strict=False))
    assert 2 <= model.calls <= 6 and not any("large_strain" in w for w in st.info["warnings"])


def test_two_block_corrections_are_summed_in_one_loop_and_both_recorded(uniform):
    """``finite_block`` and ``large_strain`` given together: their Δ are added in one outer
    loop — two halves of a second-order response recover what the whole does alone — and
    each effect's record carries its own model's and the shared loop's."""
    t = _coarse(uniform)
    ux, uy, sig = _noisy(t, 1e-6)
    clean = _invert(t, ux, uy, sig, margin_m=100e-6)
    xc, yc = traction_grid(t["x_m"], t["y_m"], 2)
    tt = _blocks(t["shear_x_Pa"], 2)
    d = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask)(xc, yc, tt, 0 * tt, None)

    def half():
        return _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask, eps=0.025)

    whole = _invert(t, ux + d[0], uy + d[1], sig, margin_m=100e-6,
                    large_strain=_QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask))
    fb, ls = half(), half()
    both = _invert(t, ux + d[0], uy + d[1], sig, margin_m=100e-6, large_strain=ls,
                   finite_block=fb)
    scale = np.abs(whole.shear_x_Pa).max()
    np.testing.assert_allclose(both.shear_x_Pa, whole.shear_x_Pa, atol=1e-6 * scale)
    assert fb.calls == ls.calls >= 2
    for name in ("finite_block", "large_strain"):
        rec = both.info[name]
        assert rec["converged"] and rec["calls"] == fb.calls
        assert rec["outer_steps"] == whole.info["large_strain"]["outer_steps"]


def test_finite_block_inverts_a_small_block_s_field_from_a_finer_mesh():
    """The seed's contact on a 6 × 6 × 2 mm block (the sides 1.5 mm beyond the contact's
    edge), uniform 0.4 MPa, the synthesis's free sides on a mesh 1.25× finer than the
    inversion's, a dense field (30 µm nodes) with 1 µm of noise.  The bonded layer alone
    misreads it — χ²/n 27, the force 1.2 % high (the free sides' extra compliance read as
    traction); with ``finite_block`` taken off in the outer loop: χ²/n 1.5, the force
    within 0.12 %, L2 0.048 against 0.099, settled in two steps (measured)."""
    from scipy.interpolate import RectBivariateSpline

    from pipeline.inversion.finite_block import FiniteBlockModel
    from pipeline.mechanics.layer import Block
    from pipeline.scene import scene_from_dict
    from pipeline.synth import simulate_field, traction_field

    scene = scene_from_dict({
        "scene": {"name": "fb_round_trip", "seed": 1,
                  "effects": ["finite_thickness", "finite_block"]},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5, "thickness_m": 2e-3,
                      "length_m": 6e-3, "width_m": 6e-3},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 384, "height_px": 384,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": 0.4e6},
        "effect": {"finite_block": {"synth_refinement": 1.25}}})
    tr, field, cam, _ = simulate_field(scene)
    truth = traction_field(scene, scene.synth.truth_grid_m, cam.field_m())
    x, y = truth.x_m[::3], truth.y_m[::3]
    rng = np.random.default_rng(0)
    ux, uy = (RectBivariateSpline(field.y_m, field.x_m, u)(y, x)
              + rng.normal(0, 1e-6, (y.size, x.size)) for u in field.total()[:2])
    a, F = tr.contact.radius_m, -tr.friction_force_N
    model = FiniteBlockModel(Block.of_substrate(scene.substrate),
                             scene.params("finite_block").mesh(a, "invert"), x, y)
    t = {"shear_x_Pa": truth.shear_x_Pa[::3, ::3], "pressure_Pa": truth.pressure_Pa[::3, ::3]}
    runs = {use: invert_displacement(
        x, y, ux, uy, np.full(ux.shape, 1e-6), **LENS, thickness_m=2e-3, contact_radius_m=a,
        friction_force_N=(F, None), friction_force_sd_N=0.003, prior="smooth",
        correlation_length_m=100e-6, finite_block=model if use else None)
        for use in (False, True)}

    def force(st):
        xc, yc = np.meshgrid(st.x_m, st.y_m)
        inside = np.hypot(xc, yc) <= a + 100e-6
        return st.shear_x_Pa[inside].sum() * float(st.x_m[1] - st.x_m[0]) ** 2

    syn, rec = field.finite_block, runs[True].info["finite_block"]
    assert syn["dofs_block"] > 1.5 * rec["dofs_block"] and rec["converged"]
    assert syn["max_abs_delta_from_shear_m"] > 50e-6  # the sides are far above the noise
    assert runs[False].info["chi2_per_datum"] > 10 and abs(force(runs[False]) / F - 1) > 0.008
    assert runs[True].info["chi2_per_datum"] < 2.5
    assert force(runs[True]) == pytest.approx(F, rel=0.005)
    assert _l2(runs[True], t) < 0.06 < _l2(runs[False], t)
    assert abs(runs[True].info["shear_pressure_law"]["z_uniform"]) < 3


def _with_second_order_part(uniform, eps):
    """The coarse uniform field with noise, its linear inversion, the second-order part Δ
    of the stand-in at steepness ``eps`` for the truth (to add to the field), and a
    stand-in model of it for the loop."""
    t = _coarse(uniform)
    ux, uy, sig = _noisy(t, 1e-6)
    clean = _invert(t, ux, uy, sig, margin_m=100e-6)
    xc, yc = traction_grid(t["x_m"], t["y_m"], 2)
    tt = _blocks(t["shear_x_Pa"], 2)
    d = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask, eps=eps)(
        xc, yc, tt, 0 * tt, None)
    model = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask, eps=eps)
    return t, ux, uy, sig, clean, d, model


def test_the_outer_iterations_damp_a_correction_too_steep_to_contract(uniform):
    """A second-order part steep enough (ε = 0.6: the plain fixed point's slope about −1.2)
    that t ← argmin ‖K t + Δ(t) − u‖ oscillates and grows: the loop halves its relaxation
    when a change grows, settles within the tolerance, and recovers the truth as well as
    the linear inversion does on linear data (a loop held at θ = 1 runs out its steps)."""
    t, ux, uy, sig, clean, d, model = _with_second_order_part(uniform, 0.6)
    st = _invert(t, ux + d[0], uy + d[1], sig, margin_m=100e-6, large_strain=model,
                 max_outer=12)
    rec = st.info["large_strain"]
    assert rec["converged"] and min(rec["relaxation"]) < 1
    xc, yc = traction_grid(t["x_m"], t["y_m"], 2)
    assert _l2(st, t) < 1.1 * _l2(clean, t)
    # a fixed point, not a stall of the damped steps: one plain step from the final maps
    # moves them by a tenth of the tolerance (measured 0.0016 sd; 0.015 when the loop reads
    # the damped change as the distance to the fixed point and stops a step early)
    d_end = model(xc, yc, st.shear_x_Pa, st.shear_y_Pa, None)
    again = _invert(t, ux + d[0] - d_end[0], uy + d[1] - d_end[1], sig, margin_m=100e-6)
    moved = np.hypot(again.shear_x_Pa - st.shear_x_Pa, again.shear_y_Pa - st.shear_y_Pa)
    sd = np.hypot(st.shear_x_sd_Pa, st.shear_y_sd_Pa)
    assert np.sqrt(np.mean((moved / sd)[st.contact_mask] ** 2)) < 0.1 * rec["tolerance_in_sd"]


def test_an_outer_loop_that_diverges_stops_and_says_so(uniform):
    """A second-order part too steep for any relaxation (ε = 0.9: its changes grow 22 → 30 →
    85 → 333 sd as θ halves, then 12×): the loop stops as diverged instead of overflowing
    into a linear-algebra error, the maps are those of its smallest change, finite, and the
    record and a warning say what happened."""
    t, ux, uy, sig, _, d, model = _with_second_order_part(uniform, 0.9)
    st = _invert(t, ux + d[0], uy + d[1], sig, margin_m=100e-6, large_strain=model,
                 max_outer=12)
    rec = st.info["large_strain"]
    assert not rec["converged"] and "diverged" in rec["failed"]
    assert len(rec["changes_in_sd"]) < 12
    assert any("correction failed" in w and "diverged" in w for w in st.info["warnings"])
    assert np.all(np.isfinite(st.shear_x_Pa))
    assert np.all(np.isfinite(st.shear_x_sd_Pa[st.support_mask]))


def test_a_squeezed_finite_strain_block_is_a_warning(uniform):
    """A finite-strain solve whose incompressible block reached J = 0.2 somewhere (strains
    its mesh does not resolve) is said, with the step; J = 0.7 is not."""
    t = _coarse(uniform)
    ux, uy, sig = _noisy(t, 1e-6)
    clean = _invert(t, ux, uy, sig, margin_m=100e-6)
    for j, said in (([0.4, 0.2, 0.7], True), ([0.7], False)):
        model = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask, min_J=j)
        st = _invert(t, ux, uy, sig, margin_m=100e-6, large_strain=model)
        hit = [w for w in st.info["warnings"] if "volume ratio J fell to" in w]
        assert bool(hit) is said
        if said:  # the smallest J met, and its step
            assert model.calls >= 2 and "0.2 in outer step 2" in hit[0]


def test_large_strain_inverts_a_neo_hookean_field_from_a_finer_mesh():
    """The finite-element round trip at the seed's contact (R = 9.4 mm, 1.4 N, E = 2.4 MPa,
    ν = 0.5, uniform 0.4 MPa) on an 8 × 8 × 2 mm block: the synthesis adds the neo-Hookean
    block's Δ = u_NL − u_lin on its own mesh (a/2.25 halved twice about the edge), the
    inversion takes Δ off on a coarser one (a/1.5 halved twice; no inverse crime) and must
    meet issue 17's targets on the dense field with 1 µm of noise: L2 ≤ 0.06 in the contact,
    the force within 1 %, no pressure dependence invented (|z| < 3 for the slope of
    τ = τ0 + α p, truth 0).  Measured: L2 0.045, force −0.02 %, z −1.7, where the linear
    inversion of the same field gives 0.062, −1.7 % and z −3.3 (a loop that does not take
    Δ off fails the force)."""
    from scipy.interpolate import RectBivariateSpline

    from pipeline.inversion.large_strain import LargeStrainModel
    from pipeline.mechanics.layer import Block
    from pipeline.scene import scene_from_dict
    from pipeline.synth import simulate_field, traction_field

    a = 1.4556e-3  # the Hertz radius of these loads
    scene = scene_from_dict({
        "scene": {"name": "ls_round_trip", "seed": 1, "effects": ["large_strain"]},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5, "thickness_m": 2e-3,
                      "length_m": 8e-3, "width_m": 8e-3},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 384, "height_px": 384,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": 0.4e6},
        "effect": {"large_strain": {"fine_cell_m": a / 1.5, "edge_halvings": 2}}})
    tr, field, cam, _ = simulate_field(scene)
    truth = traction_field(scene, scene.synth.truth_grid_m, cam.field_m())
    x, y = truth.x_m, truth.y_m
    rng = np.random.default_rng(0)
    ux, uy = (RectBivariateSpline(field.y_m, field.x_m, u)(y, x) + rng.normal(0, 1e-6,
                                                                              (y.size, x.size))
              for u in field.total()[:2])
    mesh = scene.params("large_strain").mesh(tr.contact.radius_m, "invert")
    sub = scene.substrate
    model = LargeStrainModel(Block(sub.length_m, sub.width_m, sub.thickness_m,
                                   sub.youngs_modulus_Pa, sub.poisson_ratio), mesh, x, y)
    F = -tr.friction_force_N
    st = invert_displacement(x, y, ux, uy, np.full(ux.shape, 1e-6), **LENS,
                             contact_radius_m=tr.contact.radius_m, friction_force_N=(F, None),
                             friction_force_sd_N=0.003, prior="smooth",
                             correlation_length_m=100e-6, large_strain=model)
    syn, rec = field.large_strain, st.info["large_strain"]
    assert syn["max_abs_delta_m"] > 5e-6  # finite strain is well above the noise here
    assert syn["dofs"] > 1.4 * rec["dofs"] and rec["converged"]
    t = {"shear_x_Pa": truth.shear_x_Pa, "pressure_Pa": truth.pressure_Pa}
    assert _l2(st, t) < 0.06
    xc, yc = np.meshgrid(st.x_m, st.y_m)
    cell = float(st.x_m[1] - st.x_m[0])
    inside = np.hypot(xc, yc) <= tr.contact.radius_m + 100e-6
    assert st.shear_x_Pa[inside].sum() * cell**2 == pytest.approx(F, rel=0.01)
    assert abs(st.info["shear_pressure_law"]["z_uniform"]) < 3


def test_large_strain_with_the_loads_where_the_rubber_is():
    """``large_strain`` with ``lens_frame_loads``: the seed's loads on an 8 × 8 × 2 mm
    block, uniform 0.4 MPa in the lens frame, synthesised with Δ at the loads placed by the
    whole field (the material contact's edge centred 0.34 mm downstream) on a mesh a/2.25
    halved twice, and inverted on a coarser one (a/1.5 halved twice, 1.5× fewer unknowns;
    the dense field, 1 µm noise, centred on that edge's centre as the located stage
    centres it).  The block's loads are the material cells' — the lens's pressure placed
    where the rubber is, J_s p(ξ) — and the lens frame's law reads no pressure dependence
    (|z| < 3) and no gradient (|g| < 0.008), the force within 1 %.  Measured: z +1.0,
    g −0.0026 ± 0.0009, force −0.24 %; the mutant that gives the block the pressure at X
    reads z −4.0 and g −0.0136 ± 0.0009, the linear inversion z −2.4, g +0.087 and the
    force −2.7 %."""
    from scipy.interpolate import RectBivariateSpline

    from pipeline.inversion.large_strain import LargeStrainModel
    from pipeline.mechanics.layer import Block
    from pipeline.scene import scene_from_dict
    from pipeline.synth import Deformation, simulate_field

    a = 1.4556e-3  # the Hertz radius of these loads
    scene = scene_from_dict({
        "scene": {"name": "ls_lens_frame", "seed": 1,
                  "effects": ["large_strain", "lens_frame_loads"]},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5, "thickness_m": 2e-3,
                      "length_m": 8e-3, "width_m": 8e-3},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 448, "height_px": 384,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": 0.4e6,
                  "grid_m": 30e-6, "truth_grid_m": 30e-6},
        "effect": {"large_strain": {"fine_cell_m": a / 1.5, "edge_halvings": 2}}})
    tr, field, cam, _ = simulate_field(scene)
    sx, sy = (RectBivariateSpline(field.y_m, field.x_m, u) for u in field.total()[:2])
    th = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    edge = Deformation.of(field.x_m, field.y_m, field.total()[:2]).material_points(
        a * np.cos(th), a * np.sin(th))
    o = np.mean(edge, axis=1)
    x0, x1, y0, y1 = cam.field_m()
    x, y = np.arange(x0 + 15e-6, x1, 30e-6), np.arange(y0 + 15e-6, y1, 30e-6)
    rng = np.random.default_rng(2)
    ux, uy = (s(y, x) + rng.normal(0, 1e-6, (y.size, x.size)) for s in (sx, sy))
    sub = scene.substrate
    model = LargeStrainModel(Block(sub.length_m, sub.width_m, sub.thickness_m,
                                   sub.youngs_modulus_Pa, sub.poisson_ratio),
                             scene.params("large_strain").mesh(tr.contact.radius_m, "invert"),
                             x - o[0], y - o[1])
    st = invert_displacement(x - o[0], y - o[1], ux, uy, np.full(ux.shape, 1e-6), **LENS,
                             contact_radius_m=tr.contact.radius_m,
                             friction_force_N=(-tr.friction_force_N, None),
                             friction_force_sd_N=0.003, prior="smooth",
                             correlation_length_m=100e-6, lens_frame_loads=True,
                             large_strain=model)
    rec, lf = st.info["large_strain"], st.info["lens_frame"]
    assert 250e-6 < o[0] < 500e-6 and rec["converged"]
    assert field.large_strain["dofs"] > 1.4 * rec["dofs"]
    law, grad = lf["shear_pressure_law"], lf["sliding_gradient"]
    assert abs(law["z_uniform"]) < 3 and abs(grad["gradient"]) < 0.008
    assert law["tau0_Pa"] == pytest.approx(0.4e6, rel=0.02)
    cell = float(st.x_m[1] - st.x_m[0])
    force = st.shear_x_Pa[st.support_mask].sum() * cell**2
    assert force == pytest.approx(-tr.friction_force_N, rel=0.01)


def test_a_failing_outer_step_leaves_the_last_maps_and_says_why(uniform):
    t = _coarse(uniform)
    ux, uy, sig = _noisy(t, 1e-6)
    clean = _invert(t, ux, uy, sig, margin_m=100e-6)
    model = _QuadraticResponse(t["x_m"], t["y_m"], clean.support_mask, fail_on_call=2)
    st = _invert(t, ux, uy, sig, margin_m=100e-6, large_strain=model)
    rec = st.info["large_strain"]
    assert not rec["converged"] and "50.0 %" in rec["failed"]
    assert any("large_strain: the block's correction failed after 1 outer steps" in w
               for w in st.info["warnings"])
    assert np.all(np.isfinite(st.shear_x_Pa))


def test_a_block_correction_is_carried_to_where_the_samples_lie():
    """Fitted at the samples, the outer loop's Δ (given on the cell centres) is moved to each
    cell's samples by its grid gradient: exact for a plane, off by the curvature's δ²/2 term
    for a parabola (δ ≤ 10 µm: the first-order remainder), itself without offsets."""
    from pipeline.inversion.maps import _moved

    x = (np.arange(30) - 14.5) * 20e-6
    y = (np.arange(24) - 11.5) * 20e-6
    X, Y = np.meshgrid(x, y)
    off = np.random.default_rng(3).uniform(-10e-6, 10e-6, (2, *X.shape))
    plane = np.stack([1e-6 + 0.02 * X - 0.05 * Y, -2e-6 + 0.03 * X + 0.01 * Y])
    moved = _moved(plane, off, x, y)
    exact = np.stack([1e-6 + 0.02 * (X + off[0]) - 0.05 * (Y + off[1]),
                      -2e-6 + 0.03 * (X + off[0]) + 0.01 * (Y + off[1])])
    np.testing.assert_allclose(moved, exact, rtol=0, atol=1e-15)
    c = 40.0  # 1/m: Δ = c x², its second-order term c δx² ≤ 4e-9 m
    par = np.stack([c * X**2, 0 * X])
    err = _moved(par, off, x, y)[0][:, 1:-1] - (c * (X + off[0]) ** 2)[:, 1:-1]
    np.testing.assert_allclose(err, -c * off[0][:, 1:-1] ** 2, rtol=1e-9, atol=1e-18)
    assert _moved(plane, None, x, y) is plane


def _lens_frame_field(synth: dict, poisson_ratio: float = 0.5,
                      effects: tuple[str, ...] = ("lens_frame_loads",)):
    """The seed's contact with ``lens_frame_loads`` and the [synth] shear ``synth``: a dense
    field (30 µm nodes, 1 µm noise) in material coordinates, about the synthesis's lens
    frame's origin (the apex where the lens is).  Returns the truth, the field (x, y, u_x,
    u_y), the apex's material point and the material contact's centre (the mean of its
    edge's material points)."""
    from scipy.interpolate import RectBivariateSpline

    from pipeline.scene import scene_from_dict
    from pipeline.synth import simulate_field

    scene = scene_from_dict({
        "scene": {"name": "lens_frame", "seed": 1, "effects": list(effects)},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": poisson_ratio},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 512, "height_px": 384,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "grid_m": 30e-6, "truth_grid_m": 30e-6, **synth}})
    tr, field, cam, _ = simulate_field(scene)
    a = tr.contact.radius_m
    sx, sy = (RectBivariateSpline(field.y_m, field.x_m, u) for u in field.total()[:2])

    def material(x):  # the material point now at lens-frame x: X + u(X) = x
        if "lens_frame_loads" not in effects:  # the loads act at X: the frames are one
            return np.array(x, float)
        X = np.array(x, float)
        for _ in range(80):
            X = np.asarray(x) - np.array([sx.ev(X[1], X[0]), sy.ev(X[1], X[0])])
        return X

    apex = material([0.0, 0.0])
    th = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    centre = np.mean([material([a * np.cos(t), a * np.sin(t)]) for t in th], axis=0)
    x0, x1, y0, y1 = cam.field_m()
    x, y = np.arange(x0 + 15e-6, x1, 30e-6), np.arange(y0 + 15e-6, y1, 30e-6)
    rng = np.random.default_rng(2)
    ux, uy = (s(y, x) + rng.normal(0, 1e-6, (y.size, x.size)) for s in (sx, sy))
    return tr, (x, y, ux, uy), apex, centre


def _lens_frame_run(synth: dict, apex_m=None, origin_m=None):
    """:func:`_lens_frame_field`'s field inverted with the lens frame, centred on
    ``origin_m`` (default: the material contact's true centre, where the location centres
    it) with the apex at ``apex_m`` (field frame; default: from the contact's edge).
    Returns the maps, the apex's material point and the material centre."""
    tr, (x, y, ux, uy), apex, centre = _lens_frame_field(synth)
    o = centre if origin_m is None else np.asarray(origin_m)
    st = invert_displacement(x - o[0], y - o[1], ux, uy, np.full(ux.shape, 1e-6),
                             **LENS, contact_radius_m=tr.contact.radius_m,
                             friction_force_N=(-tr.friction_force_N, None),
                             friction_force_sd_N=0.003, prior="smooth",
                             correlation_length_m=100e-6, lens_frame_loads=True,
                             lens_frame_apex_m=None if apex_m is None else
                             (apex_m[0] - o[0], apex_m[1] - o[1]))
    return st, apex, centre


@pytest.mark.parametrize("synth", [{"shear_model": "uniform", "shear_stress_Pa": 0.4e6},
                                   {"shear_model": "amontons", "friction_coefficient": 1.0},
                                   {"shear_model": "gradient", "shear_stress_Pa": 0.6e6,
                                    "shear_gradient": 0.25}],
                         ids=["uniform", "amontons", "gradient"])
def test_the_contact_is_located_where_the_rubber_is(synth):
    """With its loads where the rubber is, the seed's contact is a disc in the lens frame
    and an egg in material coordinates (its edge 1.44–1.52 mm from its centre, a = 1.46
    mm).  Located as a disc where the cells now are (X + u of the search's fitted field,
    times J_s), the apex comes out where the lens is (the synthesis's origin) within 5 µm,
    the material contact's centre and the apex's material point within 5 µm of the truth's
    — a disc fitted in material coordinates sits 30–50 µm off that centre (the mutant that
    ignores the lens frame).  Measured: apex (0.4 ± 0.3, 0.1 ± 0.2) µm uniform, (2.6 ±
    0.5, 0.5 ± 0.2) µm Amontons; the material fit 49 and 31 µm off.

    rough_gradient's shear, 0.6 MPa (1 + 0.25 x/a), carries the material contact 0.51 mm
    downstream of the lens and its far edge past the disc searched about the lens;
    searched again about the material contact: apex (0.7 ± 0.2, −0.1 ± 0.2) µm, g 0.244;
    searched about the lens only (the mutant): the cut's garbage reads g 0.364 and puts
    the apex's material point 5.7 µm off (the seed's camera: the apex 21 µm off)."""
    from pipeline.inversion.locate import locate_contact

    tr, (x, y, ux, uy), apex, centre = _lens_frame_field(synth)
    a = tr.contact.radius_m
    kw = dict(radius_guess_m=a, youngs_modulus_Pa=LENS["youngs_modulus_Pa"],
              poisson_ratio=LENS["poisson_ratio"], correlation_length_m=100e-6)
    loc = locate_contact(x, y, ux, uy, np.full(ux.shape, 1e-6), lens_frame_loads=True, **kw)
    lf = loc.lens_frame
    assert np.hypot(*loc.center_m) < 5e-6
    np.testing.assert_allclose(lf["material_center_m"], centre, atol=5e-6)
    np.testing.assert_allclose(lf["apex_material_position_m"], apex, atol=5e-6)
    lo, hi = lf["material_edge_radius_m"]
    assert lo < a < hi and hi - lo > 40e-6
    assert lf["edge_map_miss_m"] < 1e-8  # every edge place is reached on this contact
    # the edge model describes the map where the rubber is (J_s times a lens-frame disc):
    # the bias runs take off only the prior's pull, not the stretch's +0.15 gradient
    assert abs(loc.estimator_bias["gradient"]) < 0.02
    if synth["shear_model"] != "amontons":  # a step edge: the radius is determined
        assert loc.radius_determined and abs(loc.radius_m - a) < 3e-6
        # flat in the lens frame (+0.19 in material terms), or the truth's gradient
        assert abs(loc.gradient - synth.get("shear_gradient", 0.0)) < 0.02
    plain = locate_contact(x, y, ux, uy, np.full(ux.shape, 1e-6), **kw)
    assert plain.lens_frame is None
    assert abs(plain.center_m[0] - centre[0]) > 20e-6


def test_the_stage_locates_the_contact_where_the_rubber_is_and_centres_the_maps():
    """The invert stage under ``lens_frame_loads`` and ``lens_normal_pressure`` (standard,
    the contact located): the apex it reports is where the lens is (within 2 µm of the
    synthesis's origin, the field's frame), the maps are centred on the material contact
    (``maps_origin_m`` within 5 µm of its true centre, 0.35 mm downstream), the lens
    frame's gauge is the located apex, and a uniform lens-frame shear reads flat there
    (|g| < 0.01, within 3 sd; τ0 = 0.4 MPa), the apex's material point within 10 µm."""
    from pipeline.displacement import DisplacementField
    from pipeline.inversion.stage import invert_scene
    from pipeline.scene import scene_from_dict

    tr, (x, y, ux, uy), apex, centre = _lens_frame_field(
        {"shear_model": "uniform", "shear_stress_Pa": 0.4e6},
        effects=("lens_frame_loads", "lens_normal_pressure"))
    field = DisplacementField(x_m=x, y_m=y, ux_m=ux, uy_m=uy,
                              sigma_m=np.full(ux.shape, 1e-6),
                              count=np.full(ux.shape, 4, dtype=np.int64))
    scene = scene_from_dict({
        "scene": {"name": "lens_frame", "seed": 1,
                  "effects": ["lens_frame_loads", "lens_normal_pressure"],
                  "preset": "standard"},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 512, "height_px": 384,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40},
        "inversion": {"correlation_length_m": 100e-6, "data_positions": "centres"}})
    st = invert_scene(scene, field)
    info = st.info
    assert info["contact_center_source"].endswith("where the rubber is (lens_frame_loads)")
    # (measured 0.6 µm; 3.0 µm when the location reads the pressure's lateral part as shear)
    assert np.hypot(*info["contact_center_m"]) < 2e-6
    assert info["lens_normal_pressure"]["placed"].startswith("where the rubber is")
    o = info["maps_origin_m"]
    np.testing.assert_allclose(o, centre, atol=5e-6)
    lens = info["lens_frame"]
    np.testing.assert_allclose(lens["apex_m"], np.subtract(info["contact_center_m"], o),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.add(lens["apex_material_position_m"], o), apex, atol=10e-6)
    g = lens["sliding_gradient"]
    assert abs(g["gradient"]) < 0.01 and abs(g["gradient"]) < 3 * g["gradient_sd"]
    assert g["tau0_Pa"] == pytest.approx(0.4e6, rel=0.02)


@pytest.mark.parametrize("effects", [("lens_normal_pressure",),
                                     ("lens_frame_loads", "lens_normal_pressure")],
                         ids=["at_X", "where_the_rubber_is"])
def test_the_pressure_along_the_lens_normal_is_not_read_as_friction(effects):
    """``lens_normal_pressure``: the lens's pressure has the lateral part p ξ/R (radially
    outward, 24 kPa at most at the seed's contact).  Read as shear it is a gradient along
    sliding of −0.09 (many sds: the mutant, a pipeline not told); taken off as a known load,
    a uniform friction reads flat (|g| < 0.01, within 3 sd — in the lens frame where the
    rubber is) and τ0 = 0.4 MPa.  Measured: g −0.0012 ± 0.0008 at X, −0.0007 ± 0.0008 in
    the lens frame; not told −0.093 and −0.092."""
    lf = "lens_frame_loads" in effects
    tr, (x, y, ux, uy), apex, centre = _lens_frame_field(
        {"shear_model": "uniform", "shear_stress_Pa": 0.4e6}, effects=effects)
    o = centre if lf else np.zeros(2)

    def invert(told: bool):
        return invert_displacement(x - o[0], y - o[1], ux, uy, np.full(ux.shape, 1e-6),
                                   **LENS, contact_radius_m=tr.contact.radius_m,
                                   friction_force_N=(-tr.friction_force_N, None),
                                   friction_force_sd_N=0.003, prior="smooth",
                                   correlation_length_m=100e-6, lens_frame_loads=lf,
                                   lens_frame_apex_m=(-o[0], -o[1]) if lf else None,
                                   lens_normal_pressure=told)

    def gradient(st):
        return (st.info["lens_frame"] if lf else st.info)["sliding_gradient"]

    st = invert(True)
    g = gradient(st)
    assert abs(g["gradient"]) < 0.01 and abs(g["gradient"]) < 3 * g["gradient_sd"]
    assert g["tau0_Pa"] == pytest.approx(0.4e6, rel=0.02)
    rec = st.info["lens_normal_pressure"]
    hz = tr.contact
    assert rec["max_lateral_traction_Pa"] == pytest.approx(
        hz.peak_pressure_Pa * hz.radius_m / (2 * 9.4e-3), rel=0.2)  # J_s raises it
    assert gradient(invert(False))["gradient"] < -0.07


def test_the_draft_path_takes_the_lens_normal_part_off_too():
    """The Fourier draft takes the lateral part of the lens's pressure off with its own
    kernel: a uniform friction's gradient comes out flat where, not told, it reads the
    pressure's part as a gradient.  Measured: told −0.0009, not told −0.092."""
    tr, (x, y, ux, uy), _, _ = _lens_frame_field(
        {"shear_model": "uniform", "shear_stress_Pa": 0.4e6}, effects=("lens_normal_pressure",))

    def gradient(told: bool) -> float:
        st = invert_displacement(x, y, ux, uy, np.full(ux.shape, 1e-6), **LENS,
                                 contact_radius_m=tr.contact.radius_m, method="fourier",
                                 friction_force_N=(-tr.friction_force_N, None),
                                 lens_normal_pressure=told)
        assert ("lens_normal_pressure" in st.info) == told
        if told:  # p0 a/(2R), Hertz's at r = a/√2
            hz = tr.contact
            assert st.info["lens_normal_pressure"]["max_lateral_traction_Pa"] == pytest.approx(
                hz.peak_pressure_Pa * hz.radius_m / (2 * 9.4e-3), rel=0.05)
        return st.info["sliding_gradient"]["gradient"]

    told, not_told = gradient(True), gradient(False)
    assert abs(told) < 0.02 and not_told < -0.06


def test_the_contact_is_located_with_the_lens_pressing_along_its_normal():
    """The location takes the lateral part of the lens's pressure off the search's map
    before fitting the edge, radial about the fitted apex (here 350 µm off the field's
    origin): the apex within 1.5 µm (measured 0.15 µm with the apex at the origin; read as
    shear the pressure's part puts it 2.7 µm off, 9 sds, with an edge gradient of −0.07;
    taken about the origin, 2.9 µm)."""
    from pipeline.inversion.locate import locate_contact

    tr, (x, y, ux, uy), _, _ = _lens_frame_field(
        {"shear_model": "uniform", "shear_stress_Pa": 0.4e6}, effects=("lens_normal_pressure",))
    d = 350e-6  # the apex off the field's origin: the lens's normal is radial about it
    loc = locate_contact(x + d, y, ux, uy, np.full(ux.shape, 1e-6),
                         radius_guess_m=tr.contact.radius_m,
                         youngs_modulus_Pa=LENS["youngs_modulus_Pa"],
                         poisson_ratio=LENS["poisson_ratio"], correlation_length_m=100e-6,
                         lens_normal=(LENS["lens_radius_m"], LENS["normal_force_N"]))
    assert np.hypot(loc.center_m[0] - d, loc.center_m[1]) < 1.5e-6
    assert abs(loc.gradient) < 0.02 and abs(loc.radius_m - tr.contact.radius_m) < 3e-6


def test_the_lens_normal_load_is_placed_about_the_apex_and_scaled_by_the_stretch():
    """The pieces of the lens's lateral pressure load: its known field is taken off where
    the data are stated (at the samples' offsets, not the cell centres: ∇u is large there);
    the pressure where the rubber is sits about the located apex; the location's correction
    is linear in the stretch (a load per reference area is J_s times the lens frame's)."""
    from pipeline.inversion.lens_frame import FittedMotion
    from pipeline.inversion.locate import _lens_normal_shear
    from pipeline.inversion.maps import _known_loads_field, _pressure_where_the_rubber_is
    from pipeline.inversion.pressure import pressure_from_lens

    x = (np.arange(48) - 23.5) * 40e-6
    xc, yc = traction_grid(x, x, 2)
    sup = contact_support(xc, yc, 0.5e-3, 80e-6)
    rng = np.random.default_rng(3)
    off = rng.uniform(-15e-6, 15e-6, (2, 48, 48))
    op = ShearOperator(x, x, sup, 2, 2.4e6, 0.5, None, offsets_m=off)
    p = pressure_from_lens(xc, yc, contact_support(xc, yc, 0.5e-3, 0.0), 9.4e-3, 0.05,
                           2.4e6, 0.5).pressure_Pa
    XI = np.meshgrid(xc, yc)
    at, centres = _known_loads_field(op, sup, p, XI, 9.4e-3, False, True)
    q = np.stack([p * XI[0], p * XI[1]])[:, sup] / 9.4e-3
    np.testing.assert_allclose(at, op.apply(q), rtol=0, atol=1e-18)
    np.testing.assert_allclose(centres, op.apply(q, centres=True), rtol=0, atol=1e-18)
    assert np.abs(at - centres).max() > 0.05 * np.abs(centres).max()
    still = FittedMotion(x, x, np.zeros((2, 48, 48)))
    pm, (xi, _) = _pressure_where_the_rubber_is(xc, yc, still, 2, p, 0.5e-3, (100e-6, 0.0))
    X = np.meshgrid(xc, yc)[0]
    assert float((pm * X).sum() / pm.sum()) == pytest.approx(100e-6, rel=0.05)
    np.testing.assert_allclose(xi, X - 100e-6, rtol=0, atol=1e-12)
    ux, uy = op.apply(np.stack([np.full(sup.sum(), -2e5), np.zeros(sup.sum())]))
    sh = invert_shear(ux, uy, np.full(ux.shape, 1e-7), op)
    Xs, Ys = np.meshgrid(xc, yc)
    pos = (Xs[sup], Ys[sup])
    kw = dict(op=op, inversion=sh, grid=(xc, yc), positions=pos, radius_m=0.5e-3,
              youngs_modulus_Pa=2.4e6, poisson_ratio=0.5, thickness_m=None)
    fit = np.array([30e-6, 0.0, 0.5e-3, 20e-6, 2e5, 0.0, 0.0])
    one = _lens_normal_shear(fit, (9.4e-3, 0.05), stretch=None, **kw)
    two = _lens_normal_shear(fit, (9.4e-3, 0.05), stretch=np.full(sup.sum(), 2.0), **kw)
    np.testing.assert_allclose(two, 2 * one, rtol=1e-3, atol=1e-6 * np.abs(one).max())


def test_a_compressible_rubber_s_pressure_pushes_it_where_it_is():
    """ν = 0.45: the lens's pressure moves the surface sideways (∝ 1 − 2ν), and with the
    loads where the rubber is it acts there, J_s p(ξ) on a material cell, 0.46 mm from
    where p(X) would put it.  The inversion takes that part off with the pressure placed by
    its first pass's fitted field: a uniform lens-frame shear reads a flat τ–p law (|z| <
    2) and gradient (|g| < 0.002).  Measured: z 0.2, g −0.0010 ± 0.0008; with p at X (the
    mutant) z −3.4, g −0.0027 ± 0.0008."""
    tr, (x, y, ux, uy), apex, centre = _lens_frame_field(
        {"shear_model": "uniform", "shear_stress_Pa": 0.4e6}, poisson_ratio=0.45)
    st = invert_displacement(x - centre[0], y - centre[1], ux, uy, np.full(ux.shape, 1e-6),
                             **{**LENS, "poisson_ratio": 0.45},
                             contact_radius_m=tr.contact.radius_m,
                             friction_force_N=(-tr.friction_force_N, None),
                             friction_force_sd_N=0.003, prior="smooth",
                             correlation_length_m=100e-6, lens_frame_loads=True,
                             lens_frame_apex_m=(-centre[0], -centre[1]))
    assert st.info["pressure_shear_coupling"]
    lens = st.info["lens_frame"]
    assert abs(lens["shear_pressure_law"]["z_uniform"]) < 2
    assert abs(lens["sliding_gradient"]["gradient"]) < 0.002


def test_a_uniform_lens_frame_shear_reads_flat_in_the_lens_frame():
    """The seed's contact with its loads where the rubber is (``lens_frame_loads``: uniform
    0.4 MPa in the lens frame, on a material point t(X + u) J_s).  Stated per reference
    area, as the markers feel it, the shear grows along sliding with the area stretch
    (g ≈ +0.15, many sds); in the lens frame (τ / J_s at X + u − u_apex) it is flat (|g| <
    0.01, within 3 sd), τ0 is the lens-frame 0.4 MPa, and the pressure law is flat too; the
    apex's material point, 0.2 mm beyond the material contact's centre, is found from the
    contact's edge (measured: g +0.150 ± 0.001 per reference area, −0.0006 ± 0.0008 in the
    lens frame, the apex within 4 µm; at 80 µm traction cells the lens frame's g errs by
    +0.005: the mapping's discretisation)."""
    st, apex, centre = _lens_frame_run({"shear_model": "uniform", "shear_stress_Pa": 0.4e6})
    assert 300e-6 < centre[0] < 700e-6 and abs(centre[1]) < 1e-6
    assert apex[0] - centre[0] > 50e-6  # u is larger at the centre than at the edge
    mat, lens = st.info["sliding_gradient"], st.info["lens_frame"]
    np.testing.assert_allclose(lens["apex_material_position_m"], apex - centre, atol=20e-6)
    g = lens["sliding_gradient"]
    assert mat["gradient"] > 0.1 and mat["gradient"] > 5 * mat["gradient_sd"]
    assert abs(g["gradient"]) < 0.01 and abs(g["gradient"]) < 3 * g["gradient_sd"]
    assert abs(lens["shear_pressure_law"]["z_uniform"]) < 3
    assert g["tau0_Pa"] == pytest.approx(0.4e6, rel=0.02)


def test_the_seed_s_gradient_along_sliding_reads_in_the_lens_frame():
    """rough_gradient's shear, 0.6 MPa (1 + 0.25 ξ/a) in the lens frame, its loads where the
    rubber is: per reference area, as the markers feel it, the stretch adds to the gradient
    (g 0.41); in the lens frame it is the truth's 0.25 within 0.01 and τ0 its 0.6 MPa
    within 1 %.  Measured: 0.2539 ± 0.0011, τ0 598.1 kPa (from the seed camera's images,
    where the field is sparse: 0.271 ± 0.004)."""
    st, _, _ = _lens_frame_run({"shear_model": "gradient", "shear_stress_Pa": 0.6e6,
                                "shear_gradient": 0.25})
    mat, g = st.info["sliding_gradient"], st.info["lens_frame"]["sliding_gradient"]
    assert mat["gradient"] > 0.35
    assert g["gradient"] == pytest.approx(0.25, abs=0.01)
    assert g["tau0_Pa"] == pytest.approx(0.6e6, rel=0.01)


def test_an_amontons_shear_reads_its_coefficient_in_the_lens_frame():
    """τ = p in the lens frame (μ = 1), its loads where the rubber is: the lens-frame law
    reads the lens's pressure where each material cell now is, so its slope is μ (within
    2 %) with τ0 ≈ 0 (|z_amontons| < 3), and its gradient along sliding is that of a
    pressure symmetric about the apex (|g| < 0.01, within 3 sd: the fits weigh each cell by
    its lens-frame area J_s — unweighted, the cells crowd where the rubber is compressed and
    the curved law tilts, g +0.012 at 18 sd).  Measured: slope 0.9995, z_amontons 0.1, g
    −0.0003 ± 0.0007; the material frame reads slope 0.91, z_amontons 20, g +0.25."""
    st, _, _ = _lens_frame_run({"shear_model": "amontons", "friction_coefficient": 1.0})
    lens = st.info["lens_frame"]
    law, g = lens["shear_pressure_law"], lens["sliding_gradient"]
    assert law["slope"] == pytest.approx(1.0, rel=0.02)
    assert abs(law["z_amontons"]) < 3
    assert abs(g["gradient"]) < 0.01 and abs(g["gradient"]) < 3 * g["gradient_sd"]


def test_a_field_no_material_point_maps_is_refused_and_a_steep_one_mapped_back():
    """The material point under a lens-frame place solves X + u(X) = ξ.  A field under which
    no material point reaches ξ (u = −X: every point at the origin — no contact's, a field
    in the wrong units) is refused as such; a steep stretch (∂u/∂X = 1.5, where the plain
    iteration X ← ξ − u(X) diverges — rough_gradient's edge at the seed's camera cycled so)
    and a fold (∂u/∂X = −3, where Newton's determinant changes sign) are mapped back."""
    from pipeline.inversion.lens_frame import FittedMotion

    x = np.linspace(-1e-3, 1e-3, 21)
    X, Y = np.meshgrid(x, x)
    with pytest.raises(InputError, match="no material point reaches"):
        FittedMotion(x, x, np.stack([-X, 0 * X])).material_points(np.array(1e-4),
                                                                   np.array(0.0))
    for k in (0.3, 1.5, -3.0):
        X0 = FittedMotion(x, x, np.stack([k * X, 0.2 * Y])).material_points(
            np.array([(1 + k) * 1e-4, 0.0]), np.array([0.0, 1.2e-4]))
        np.testing.assert_allclose(X0, [[1e-4, 0.0], [0.0, 1e-4]], rtol=0, atol=1e-9)
