"""The contact solvers against the oracles of docs/physics.md §4."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pipeline.contact import active_set as contact_active_set
from pipeline.contact import linalg, newton, operators
from pipeline.contact import solver as contact_solver
from pipeline.contact.dissipation import friction
from pipeline.contact.options import DEFAULT_OPTIONS
from pipeline.contact.solver import Kernel, active_set, loss_dominance, polonsky_keer, solve_contact
from pipeline.contact.surfaces import asperities, sinusoid, sphere
from pipeline.errors import InputError
from pipeline.materials import Prony, elastic
from pipeline.mechanics.hertz import hertz_sphere

E, NU = 3e6, 0.5
ES = E / (1 - NU**2)
G0, TAU = 1e6, 1e-3  # standard linear solid: G(t) = G0 + G1 e^{-t/τ}


def sls(ratio):
    return Prony(G0, (G0 * (ratio - 1),), (TAU,))


def _sls_sphere(n, v_tau_over_a, ratio=1000):
    """A sphere on an SLS: relaxed contact radius a = L/6, sliding at v = (vτ/a)·a/τ."""
    L, R = 1e-3, 10e-3
    a = L / 6
    return (sphere(L, n, R), 4 * 4 * G0 * a**3 / (3 * R) / L**2, sls(ratio),
            v_tau_over_a * a / TAU)


def _hertz_case(n=128):
    L, R = 1e-3, 10e-3
    a = L / 6
    W = 4 * ES * a**3 / (3 * R)
    return sphere(L, n, R), W, W / L**2, R


def test_hertz_sphere_and_complementarity():
    s, W, pbar, R = _hertz_case()
    sol = solve_contact(s, elastic(E, NU), pbar, tol=1e-10, method="polonsky-keer")
    assert sol.converged and sol.solver == "polonsky-keer"
    hz = hertz_sphere(W, R, E, NU)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    r = np.hypot(X, Y)
    inner = r < 0.8 * hz.radius_m
    # a/dx = 21 here: the interior within 1 % of p0, the radius within 2 %
    assert np.max(np.abs(sol.pressure_Pa - hz.pressure(r))[inner]) < 0.01 * hz.peak_pressure_Pa
    assert math.sqrt(sol.contact_fraction * 1e-6 / math.pi) == pytest.approx(hz.radius_m,
                                                                           rel=0.02)
    assert sol.pressure_Pa.mean() == pytest.approx(pbar, rel=1e-12)  # load balance
    assert np.all(sol.pressure_Pa >= 0)
    assert sol.gap_m.min() > -1e-6 * np.ptp(s.height_m)  # no penetration
    assert np.max(np.abs(sol.gap_m[sol.contact])) < 1e-6 * np.ptp(s.height_m)
    # the non-symmetric solver on the same (symmetric) problem gives the same answer
    other = active_set(s, Kernel(s, elastic(E, NU), 0.0), pbar, tol=1e-10)
    assert other.converged
    assert np.max(np.abs(other.pressure_Pa - sol.pressure_Pa)) < 1e-6 * hz.peak_pressure_Pa


def test_large_hertz_settles_in_the_active_set():
    """1024², tol 1e-10: the full-tolerance confirmation moves a few edge points (16, 8, 0
    wrong) after the loose phase had settled; that is convergence, not a cycle (it once
    counted against the loose phase's best and handed the solve to Polonsky–Keer)."""
    s, W, pbar, R = _hertz_case(1024)
    sol = solve_contact(s, elastic(E, NU), pbar, tol=1e-10)
    assert sol.converged and sol.solver == "active-set gmres" and not sol.warnings
    hz = hertz_sphere(W, R, E, NU)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    r = np.hypot(X, Y)
    inner = r < 0.8 * hz.radius_m
    err = np.max(np.abs(sol.pressure_Pa - hz.pressure(r))[inner]) / hz.peak_pressure_Pa
    assert err < 0.01


def test_hertz_cylinder_plane_strain():
    L, R, n = 1e-3, 20e-3, 2048
    a = L / 16  # 1-D periodic images press harder than in 2-D: 1.3 % at L = 8a, 0.3 % here
    Wl = math.pi * a * a * ES / (4 * R)  # a² = 4W'R/(πE*)
    s = sphere(L, n, R, ndim=1)
    sol = solve_contact(s, elastic(E, NU), Wl / L, tol=1e-10)
    p0 = 2 * Wl / (math.pi * a)
    x = s.x_m
    inner = np.abs(x) < 0.8 * a
    exact = p0 * np.sqrt(np.clip(1 - (x / a) ** 2, 0, None))
    assert np.max(np.abs(sol.pressure_Pa - exact)[inner]) < 0.01 * p0
    assert sol.contact_fraction * L / 2 == pytest.approx(a, rel=0.02)


def test_westergaard_partial_and_full_contact():
    lam, delta, n = 1e-3, 1e-6, 512
    s = sinusoid(lam, n, delta, lam, ndim=1)
    pstar = math.pi * ES * delta / lam
    sol = solve_contact(s, elastic(E, NU), 0.3 * pstar, tol=1e-10)
    a = lam / math.pi * math.asin(math.sqrt(0.3))  # half-width: sin²(πa/λ) = p̄/p*
    assert sol.contact_fraction * lam / 2 == pytest.approx(a, rel=0.01)
    full = solve_contact(s, elastic(E, NU), 1.5 * pstar, tol=1e-10)
    assert full.contact_fraction == 1.0 and full.converged


@pytest.mark.parametrize("ndim, n", [(1, 256), (2, 64)])
@pytest.mark.parametrize("ratio", [10, 1000])
def test_viscoelastic_sinusoid_is_exact_at_every_speed(ndim, n, ratio):
    """Full contact: τ_v = ¼ Δ² k² Im E*(kv), from vτ/λ = 1e-4 to 1e4 (measured ≤ 1e-10)."""
    m = sls(ratio)
    lam, delta = 1e-3, 2e-6
    k = 2 * math.pi / lam
    s = sinusoid(lam, n, delta, lam, ndim=ndim)
    for vr in (1e-4, 1e-2, 1.0, 1e2, 1e4):
        v = vr * lam / TAU
        Es = m.contact_modulus(k * v)
        sol = solve_contact(s, m, 3 * abs(Es) * math.pi * delta / lam, v, tol=1e-10)
        assert sol.converged and sol.contact_fraction == 1.0
        f = friction(sol, s, Kernel(s, m, v))
        exact = 0.25 * delta**2 * k**2 * Es.imag
        for got in (f.tau_slope_Pa, f.tau_displacement_Pa, f.tau_fourier_Pa):
            assert got == pytest.approx(exact, rel=5e-3)


@pytest.fixture(scope="module")
def visco_sphere():
    L, R, n = 1e-3, 10e-3, 64
    a = L / 6
    W = 4 * 4 * G0 * a**3 / (3 * R)
    return sphere(L, n, R), W / L**2, a


@pytest.mark.parametrize("ratio", [10, 1000])
def test_viscoelastic_sphere_converges_at_every_speed(visco_sphere, ratio):
    """Active set + GMRES converges from vτ/a = 1e-4 to 1e4; friction vanishes at both ends
    and peaks between; the three routes agree where the contact is resolved."""
    s, pbar, a = visco_sphere
    m = sls(ratio)
    taus = []
    for vr in (1e-4, 1e-2, 1.0, 1e2, 1e4):
        v = vr * a / TAU
        sol = solve_contact(s, m, pbar, v, tol=1e-8)
        assert sol.converged, sol.warnings
        assert sol.pressure_Pa.mean() == pytest.approx(pbar, rel=1e-6)
        taus.append(friction(sol, s, Kernel(s, m, v)).tau_v_Pa)
    assert all(t > 0 for t in taus)
    # far below the loss peak (which moves to lower speed for the stiffer glass) and above it
    v_low = 1e-4 * a / TAU / ratio**1.5
    low = friction(solve_contact(s, m, pbar, v_low, tol=1e-8), s, Kernel(s, m, v_low)).tau_v_Pa
    assert max(taus) > 20 * low and max(taus) > 20 * taus[-1]


def test_elastic_limits_symmetry_and_real_modulus(visco_sphere):
    s, pbar, a = visco_sphere
    m = sls(10)
    slow = solve_contact(s, m, pbar, 1e-6 * a / TAU, tol=1e-10)
    el0 = solve_contact(s, elastic(3 * G0, 0.5), pbar, tol=1e-10)
    assert np.max(np.abs(slow.pressure_Pa - el0.pressure_Pa)) < 1e-3 * el0.pressure_Pa.max()
    # v → ∞: glassy Hertz.  Checked on a cylinder: in 2-D the modes with q_x = 0 (uniform
    # along x, hence static) keep the rubbery modulus in a periodic window at any speed
    cyl = sphere(1e-3, 512, 20e-3, ndim=1)
    fast = solve_contact(cyl, m, 20.0, 1e6 * a / TAU, tol=1e-10)
    elinf = solve_contact(cyl, elastic(3 * G0 * 10, 0.5), 20.0, tol=1e-10)
    assert np.max(np.abs(fast.pressure_Pa - elinf.pressure_Pa)) < 1e-3 * elinf.pressure_Pa.max()
    # v → −v mirrors the pressure and the friction
    v = a / TAU
    fwd = solve_contact(s, m, pbar, v, tol=1e-10)
    back = solve_contact(s, m, pbar, -v, tol=1e-10)
    mirrored = back.pressure_Pa[:, ::-1]  # the cell-centred grid is symmetric about x = 0
    assert np.max(np.abs(fwd.pressure_Pa - mirrored)) < 1e-6 * fwd.pressure_Pa.max()
    f1 = friction(fwd, s, Kernel(s, m, v)).tau_v_Pa
    f2 = friction(back, s, Kernel(s, m, -v)).tau_v_Pa
    assert f2 == pytest.approx(-f1, rel=1e-6)
    # the rubber leads: the contact shifts towards −x (the side the rubber comes from)
    X, _ = np.meshgrid(s.x_m, s.y_m)
    assert np.sum(X * fwd.pressure_Pa) < 0
    # a real modulus dissipates nothing
    assert abs(friction(el0, s, Kernel(s, elastic(3 * G0, 0.5), 0.0)).tau_v_Pa) < 1e-9 * pbar


def test_hard_cases_have_a_clear_diagnosis():
    s, _, pbar, _ = _hertz_case(64)
    with pytest.raises(InputError, match="mean pressure must be > 0"):
        solve_contact(s, elastic(E, NU), 0.0)
    # hemispherical caps (h/R = 1) on a plane, contact on the caps only: stable, converged
    surf = asperities(1e-6, 128, 20e12, 40e-9, 40e-9, 0.0, seed=2)
    sol = solve_contact(surf, sls(10), 0.2e6, 1e-3, tol=1e-8)
    assert sol.converged and np.all(sol.pressure_Pa[~surf.contact_allowed] == 0)
    assert np.isfinite(friction(sol, surf, Kernel(surf, sls(10), 1e-3)).tau_v_Pa)
    # an iteration cap reached is reported, never silent
    capped = polonsky_keer(s, Kernel(s, elastic(E, NU), 0.0), pbar, tol=1e-14, max_iterations=3)
    assert not capped.converged and "did not reach" in capped.warnings[0]


@pytest.mark.parametrize("v_tau_over_a", [1.0, 1e3])
def test_a_stripe_contact_on_a_glassy_solid_stays_stable(v_tau_over_a):
    """A y-invariant sinusoid on the stiff SLS sliding fast (nearly glassy, E∞ = 1000 E0):
    the contact is a two-column stripe on which the Polonsky–Keer gradient vanishes to
    rounding — its step must stop there, not divide by that rounding (it emptied the set and
    the active set then failed on an empty system).  The pressure is y-invariant like the
    surface and carries the load."""
    s = sinusoid(1e-3, 128, 2e-6, 1e-3, ndim=2)
    m, v, pbar = sls(1000), v_tau_over_a * 0.25e-3 / TAU, 3e3
    pk = polonsky_keer(s, Kernel(s, m, v).symmetric(), pbar, tol=1e-8)
    assert pk.converged and pk.contact.sum() > 0
    sol = solve_contact(s, m, pbar, v, tol=1e-8)
    assert sol.converged, sol.warnings
    assert sol.pressure_Pa.mean() == pytest.approx(pbar, rel=1e-6)
    assert np.max(np.ptp(sol.pressure_Pa, axis=0)) < 1e-6 * sol.pressure_Pa.max()


def test_coarse_grid_start_near_the_loss_peak():
    """Where the loss dominates at the contact's scale (E∞/E0 = 1000, vτ/a = 1e-2) the Re E*
    start is several times too large; the start from the half grid reaches the same contact
    in fewer set updates."""
    opt = DEFAULT_OPTIONS
    s, pbar, m, v = _sls_sphere(128, 1e-2)
    k = Kernel(s, m, v)
    start = polonsky_keer(s, k.symmetric(), pbar, tol=1e-3).pressure_Pa
    assert loss_dominance(k, start) > opt.loss_dominance
    # the test is made on the half grid's Re E* contact: the measure is the fine grid's
    half = contact_solver._coarsened(s)
    kh = Kernel(half, m, v)
    half_start = polonsky_keer(half, kh.symmetric(), pbar, tol=1e-3).pressure_Pa
    assert loss_dominance(kh, half_start) == pytest.approx(loss_dominance(k, start), rel=0.01)
    coarse = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    opt = replace(opt, loss_dominance=np.inf)  # force the Re E* start
    opt = replace(opt, loss_shift=np.inf)  # and the active set on it
    fine = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert coarse.converged and fine.converged
    assert np.max(np.abs(coarse.pressure_Pa - fine.pressure_Pa)) < 1e-6 * fine.pressure_Pa.max()
    assert coarse.outer_iterations < fine.outer_iterations
    # the half grid keeps the window and puts its points at the 2 × 2 blocks' centres
    assert half.window_m == pytest.approx(s.window_m)
    assert np.allclose(half.x_m, s.x_m.reshape(-1, 2).mean(axis=1))
    assert contact_solver._prolonged(half.height_m).shape == s.height_m.shape


def test_loss_dominated_band_is_rescued_by_newton():
    """E∞/E0 = 1000 at vτ/a = 1e-3: the trial sets' pressures swing to large tension and the
    active set cycles; the Fischer–Burmeister Newton finds the set and the active set
    finishes: load balance and complementarity hold exactly."""
    s, pbar, m, v = _sls_sphere(128, 1e-3)
    k = Kernel(s, m, v)
    plain = active_set(s, k, pbar, tol=1e-8, rescue=False)
    assert not plain.converged and "cycles" in plain.warnings[0]
    assert "|E*|/E'" in plain.warnings[0]
    sol = solve_contact(s, m, pbar, v, tol=1e-8)
    assert sol.converged and "fischer-burmeister" in sol.solver, sol.warnings
    # the half grid cycled too, so the Newton ran at once; its settled set was exact
    assert sol.outer_iterations <= 2
    assert sol.pressure_Pa.mean() == pytest.approx(pbar, rel=1e-6)
    assert np.all(sol.pressure_Pa >= 0)
    assert np.all(sol.gap_m[~sol.contact] > -1e-8 * np.ptp(s.height_m))
    assert np.max(np.abs(sol.gap_m[sol.contact])) < 1e-6 * np.ptp(s.height_m)


def test_a_misplaced_start_goes_to_newton_at_once():
    """E∞/E0 = 1000 at vτ/a = 3e-3 on 64² (without a half grid): shrinking the Re E*
    start's set raises the penetrating points from 2 to 28, so the set is misplaced; the
    Newton rescue takes over after 2 updates instead of after the active set has cycled
    through 17, and finds the same contact.  A speed where the set settles keeps to the
    active set."""
    opt = DEFAULT_OPTIONS
    opt = replace(opt, coarse_min=64)  # no half grid for 64²
    s, pbar, m, v = _sls_sphere(64, 3e-3)
    sol = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert sol.converged and "fischer-burmeister" in sol.solver, sol.warnings
    assert sol.outer_iterations <= 5  # measured 3; an edge point may flip on another CPU
    # the search itself only reports it: the status says what the strategy does next
    k = Kernel(s, m, v)
    start = polonsky_keer(s, k.symmetric(), pbar, tol=1e-3).pressure_Pa
    search = contact_active_set.search_set(s, k, pbar, 1e-8, start, options=opt)
    assert search.status == "misplaced start" and not search.converged
    assert search.outer_iterations == 2 and "misplaced" in search.diagnosis
    opt = replace(opt, misplaced=np.inf)
    slow = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert slow.converged and slow.outer_iterations > max(10, 2 * sol.outer_iterations)
    assert np.max(np.abs(sol.pressure_Pa - slow.pressure_Pa)) < 1e-6 * slow.pressure_Pa.max()
    opt = DEFAULT_OPTIONS
    s, pbar, m, v = _sls_sphere(128, 1.0)
    settles = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert settles.converged and settles.solver == "active-set gmres"


def test_a_displaced_start_goes_up_the_newton_ladder():
    """E∞/E0 = 1000 at vτ/a = 3e-4 on 128²: the loss measure of the Re E* start lies between
    LOSS_SHIFT and LOSS_DOMINANCE (a set displaced by the loss, not far too large).  The
    Newton ladder (64² then 128²) finds the contact with no trial set updates, where the
    active set shrinks the start a fringe per update and cycles (measured: 6 updates)
    before its rescue; the same pressures, load balance and complementarity."""
    opt = DEFAULT_OPTIONS
    s, pbar, m, v = _sls_sphere(128, 3e-4)
    k = Kernel(s, m, v)
    start = polonsky_keer(s, k.symmetric(), pbar, tol=1e-3).pressure_Pa
    assert opt.loss_shift < loss_dominance(k, start) <= opt.loss_dominance
    sol = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert sol.converged and "fischer-burmeister" in sol.solver, sol.warnings
    assert sol.outer_iterations <= 2  # the finish only
    assert sol.pressure_Pa.mean() == pytest.approx(pbar, rel=1e-6)
    assert np.all(sol.gap_m[~sol.contact] > -1e-8 * np.ptp(s.height_m))
    assert np.max(np.abs(sol.gap_m[sol.contact])) < 1e-6 * np.ptp(s.height_m)
    opt = replace(opt, loss_shift=np.inf)  # the active set first
    slow = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert slow.converged and slow.outer_iterations >= 4  # measured 6; the ladder needs ≤ 2
    assert np.max(np.abs(sol.pressure_Pa - slow.pressure_Pa)) < 1e-6 * slow.pressure_Pa.max()


def test_set_inverse_is_the_block_inverse_identity():
    """(K_CC)⁻¹ = H_CC − H_CO (H_OO)⁻¹ H_OC with H = K⁻¹ the whole window's inverse: with the
    band grown over the whole exterior the set's inverse is exact (up to the mean, which the
    load row fixes), on a stiff non-symmetric kernel; an elastic kernel gets no band."""
    opt = DEFAULT_OPTIONS
    s = sphere(1e-3, 32, 10e-3)
    k = Kernel(s, sls(1000), 1e-3 * (1e-3 / 6) / TAU)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    C = np.hypot(X, Y) < 0.25e-3
    g = np.random.default_rng(0).normal(size=C.sum())
    g -= g.mean()
    opt = replace(opt, band_width=40)
    opt = replace(opt, band_max=10**9)
    f = np.zeros(C.shape)
    for single, bound in ((False, 1e-10), (True, 1e-4)):  # the LU in double, single precision
        inverse = operators.SetInverse(k, C, single=single, options=opt)
        assert inverse.bidx.size == (~C).sum()
        f[C] = inverse(g)
        u = k(f)[C]
        assert np.max(np.abs(u - u.mean() - g)) < bound * np.max(np.abs(g)), single
    # without the band the restriction of H is far from the inverse on such a set
    f[C] = operators.SetInverse(k, C, band=False, options=opt)(g)
    u = k(f)[C]
    assert np.max(np.abs(u - u.mean() - g)) > 0.3 * np.max(np.abs(g))
    assert operators.SetInverse(Kernel(s, elastic(E, NU), 0.0), C, options=opt).lu is None


def test_set_inverse_with_soft_points_inverts_k_plus_their_compliance():
    """Soft points carry a compliance λ on the diagonal (the edge rows of a Newton system):
    with the band grown over the whole exterior, the set's inverse is exactly that of
    (K + diag λ) on the set and the soft points (up to the mean), on a stiff non-symmetric
    kernel; λ from K(0) to the cut-off SOFT_MAX K(0)."""
    opt = DEFAULT_OPTIONS
    s = sphere(1e-3, 32, 10e-3)
    k = Kernel(s, sls(1000), 1e-3 * (1e-3 / 6) / TAU)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    r = np.hypot(X, Y)
    C, soft = r < 0.2e-3, (r >= 0.2e-3) & (r < 0.26e-3)
    lam = float(k.real_space.flat[0]) * np.geomspace(1.0, opt.soft_max, soft.sum())
    opt = replace(opt, band_width=40)
    opt = replace(opt, band_max=10**9)
    inverse = operators.SetInverse(k, C, soft=(soft, lam), options=opt)
    core = C | soft
    assert inverse.bidx.size == (~C).sum()  # the exterior and the soft points
    g = np.random.default_rng(1).normal(size=core.sum())
    g -= g.mean()
    f = np.zeros(C.shape)
    f[core] = inverse(g)
    lam_map = np.zeros(C.shape)
    lam_map[soft] = lam
    u = (k(f) + lam_map * f)[core]
    assert np.max(np.abs(u - u.mean() - g)) < 1e-9 * np.max(np.abs(g))
    # the soft points counted as contact (λ = 0) give a different, worse inverse
    f[core] = operators.SetInverse(k, core, options=opt)(g)
    u = (k(f) + lam_map * f)[core]
    assert np.max(np.abs(u - u.mean() - g)) > 0.05 * np.max(np.abs(g))


def test_dense_solves_only_where_cheaper_than_the_krylov_iterations():
    """The dense LU costs ~n³, a GMRES iteration ~N log N: a mild kernel's 1400-point set on
    128² (about 10 iterations; the LU costs as much as 200) goes to GMRES, a small set on 64²
    to the LU, and a 1000-point set whose last solve crawled through 300 iterations to the
    LU too; nothing beyond DENSE_MAX."""
    opt = DEFAULT_OPTIONS
    assert not contact_active_set._dense_is_cheaper(1400, 128**2, 10, opt)
    assert contact_active_set._dense_is_cheaper(250, 64**2, opt.first_iterations, opt)
    assert contact_active_set._dense_is_cheaper(1000, 64**2, 300, opt)
    assert not contact_active_set._dense_is_cheaper(opt.dense_max + 1, 512**2, 10**6, opt)


def test_band_pieces_precondition_a_many_spot_contact():
    """Caps on a plane, the rubber reaching the plane, E∞/E0 = 1000 at 0.1 µm/s: the set is
    some forty spots whose trial pressures the plain inverse cannot precondition (GMRES does
    not converge in 900 iterations); the band, one dense LU per spot's ring, converges in
    ≤ 300 (measured 80).  Even where the whole band exceeds BAND_MAX its pieces are kept."""
    opt = DEFAULT_OPTIONS
    s = asperities(1e-6, 128, 30e12, 40e-9, 30e-9, 5e-9, seed=1, caps_only=False)
    m, v, pbar = sls(1000), 1e-7, 0.3e6
    ref = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    assert ref.converged
    k = Kernel(s, m, v)
    inverse = operators.SetInverse(k, ref.contact, options=opt)
    assert len(inverse.pieces) > 20 and inverse.bidx.size > 1000
    opt = replace(opt, band_max=1000)  # smaller than the whole band
    assert operators.SetInverse(k, ref.contact, options=opt).bidx.size > 1000
    opt = replace(opt, dense_max=0)
    start = ref.contact.astype(float)
    banded = active_set(s, k, pbar, tol=1e-8, max_krylov=300, p0=start, rescue=False, options=opt)
    assert banded.converged and banded.iterations <= 300
    # GMRES stopped at rtol 1e-8 against the reference solve: measured 0.5e-6, a wrong set
    # moves p by 1e-2
    assert np.max(np.abs(banded.pressure_Pa - ref.pressure_Pa)) < 1e-5 * ref.pressure_Pa.max()
    opt = replace(opt, band_width=0)
    plain = active_set(s, k, pbar, tol=1e-8, max_krylov=300, p0=start, rescue=False, options=opt)
    assert not plain.converged and plain.warnings


def test_a_long_band_is_cut_into_arcs_that_keep_it_whole():
    """A band beyond BAND_MAX (a long contact edge: 512² at the loss peak, whose first Newton
    system without a band took 246 GMRES iterations, 32 with its arcs) is cut along tiles
    into arcs that each fit, none dropped; those arcs precondition the stiff set's solve
    nearly as well as the whole band's LU (E∞/E0 = 1000 at vτ/a = 1e-3, 128²)."""
    opt = DEFAULT_OPTIONS
    X, Y = np.meshgrid(np.arange(512), np.arange(512))
    r = np.hypot(X - 256, Y - 256)
    ring = (r > 100) & (r < 103)
    labels, count = operators._periodic_label(ring)
    cut = operators._tiled(labels, 500)
    sizes = np.bincount(cut.ravel())[1:]
    assert count == 1 and sizes.size == 4 and sizes.max() <= 500
    assert np.array_equal(cut > 0, ring)  # every point kept, the outside left at 0
    assert operators._tiled(labels, 5000) is labels  # a piece that fits stays whole
    s, pbar, m, v = _sls_sphere(128, 1e-3)
    ref = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    k = Kernel(s, m, v)
    opt = replace(opt, dense_max=0)  # GMRES on the whole set
    start = ref.contact.astype(float)
    whole = active_set(s, k, pbar, tol=1e-8, p0=start, rescue=False, options=opt)
    opt = replace(opt, band_max=100)
    inverse = operators.SetInverse(k, ref.contact, options=opt)
    assert len(inverse.pieces) >= 3 and max(i.size for i in inverse.pieces) <= 100
    band = sum(i.size for i in inverse.pieces)
    opt = replace(opt, band_max=10**9)
    assert band == operators.SetInverse(k, ref.contact, options=opt).bidx.size
    opt = replace(opt, band_max=100)
    arcs = active_set(s, k, pbar, tol=1e-8, p0=start, rescue=False, options=opt)
    opt = replace(opt, band_width=0)
    plain = active_set(s, k, pbar, tol=1e-8, p0=start, rescue=False, options=opt)
    assert whole.converged and arcs.converged and plain.converged
    # measured: 38, 54 and 166 iterations
    assert arcs.iterations < 2 * whole.iterations and 2 * arcs.iterations < plain.iterations, \
        (whole.iterations, arcs.iterations, plain.iterations)
    assert np.max(np.abs(arcs.pressure_Pa - ref.pressure_Pa)) < 1e-6 * ref.pressure_Pa.max()


def test_flexible_gmres_stops_at_the_true_residual():
    """Right-preconditioned flexible GMRES on a non-normal system: the true residual meets the
    tolerance (not merely the preconditioned one), also with restarts and with a
    preconditioner applied in single precision (not a fixed linear map); an iteration cap
    is reported as not converged."""
    rng = np.random.default_rng(3)
    n = 400
    A = np.diag(np.linspace(1.0, 100.0, n)) + 0.5 * rng.normal(size=(n, n))  # 50 iterations
    b = rng.normal(size=n)
    exact = np.linalg.solve(A, b)
    Af = np.linalg.inv(A).astype(np.float32)
    # the diagonal's inverse without and with restarts (187 iterations), a single-precision
    # inverse
    for psolve, restart in ((lambda r: r / np.diag(A), 300), (lambda r: r / np.diag(A), 20),
                            (lambda r: (Af @ r.astype(np.float32)).astype(float), 50)):
        x, its, ok = linalg._gmres(lambda z: A @ z, psolve, b, rtol=1e-10,
                                           restart=restart, maxiter=3000)
        assert ok and np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b), its
        assert np.max(np.abs(x - exact)) < 1e-6 * np.max(np.abs(exact))
    x, its, ok = linalg._gmres(lambda z: A @ z, lambda r: r, b, rtol=1e-10,
                                       restart=20, maxiter=7)
    assert not ok and its == 7


@pytest.mark.parametrize("shape", [(96,), (64, 64), (48, 80)])
def test_dense_block_is_the_periodic_kernel_between_the_points(shape):
    """_block's extended-grid gather equals k((x_i − x_j) mod n) entry by entry, for a compact
    set across the window's edge, a scattered one, and rows ≠ columns."""
    rng = np.random.default_rng(7)
    k = rng.normal(size=shape)
    N = k.size
    coords = np.array(np.unravel_index(np.arange(N), shape))
    near_corner = np.all(np.minimum(coords, np.array(shape)[:, None] - coords) < 7, axis=0)
    for rows in (np.flatnonzero(near_corner), np.sort(rng.choice(N, 60, replace=False))):
        cols = rows[::2]
        ri, ci = np.unravel_index(rows, shape), np.unravel_index(cols, shape)
        offset = tuple(np.subtract.outer(r, c) % m for r, c, m in zip(ri, ci, shape, strict=True))
        np.testing.assert_array_equal(operators._block(k, rows, cols), k[offset])


def test_set_kernel_on_a_sub_window_is_exact():
    """K between the points of a compact set by FFT on a zero-padded sub-window (≥ 2 × the
    set's extent) equals the whole periodic window's, also for a set across the edge."""
    n = 128
    s = sphere(1e-3, n, 10e-3)
    k = Kernel(s, sls(1000), 1e-3 * (1e-3 / 6) / TAU)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    for shift in (0, n // 3, n // 2):
        C = np.roll(np.hypot(X, Y) < 0.15e-3, shift, axis=(0, 1))
        K_C = operators.SetKernel(k, C)
        assert K_C.sub is not None and K_C.sub[0] < n
        p = np.random.default_rng(shift).normal(size=C.sum())
        f = np.zeros(C.shape)
        f[C] = p
        u = k(f)[C]
        assert np.max(np.abs(K_C(p) - u)) < 1e-12 * np.max(np.abs(u))


def test_cropped_set_inverse_is_translation_invariant():
    """H's sub-window follows the set across the periodic window's edge: the same set shifted
    by half the window (so that it wraps) gets the same preconditioned pressures."""
    opt = DEFAULT_OPTIONS
    assert operators._circular_extent(np.array([1, 0, 0, 0, 1, 1], bool)) == (4, 3)
    labels, count = operators._periodic_label(np.array([1, 1, 0, 0, 1, 0, 1], bool))
    assert count == 2 and labels[0] == labels[1] == labels[6] != labels[4]
    n = 64
    s = sphere(1e-3, n, 10e-3)
    k = Kernel(s, sls(1000), 1e-3 * (1e-3 / 6) / TAU)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    C = np.hypot(X, Y) < 0.12e-3
    opt = replace(opt, crop_margin=4)
    g = np.zeros(C.shape)
    g[C] = np.random.default_rng(1).normal(size=C.sum())
    out = []
    for shift in (0, n // 2):
        Cs, gs = np.roll(C, shift, axis=(0, 1)), np.roll(g, shift, axis=(0, 1))
        inverse = operators.SetInverse(k, Cs, options=opt)
        assert inverse.sub_shape[0] < n
        f = np.zeros(C.shape)
        f[Cs] = inverse(gs[Cs])
        out.append(np.roll(f, -shift, axis=(0, 1)))
    assert np.max(np.abs(out[1] - out[0])) < 1e-9 * np.max(np.abs(out[0]))


def test_band_cuts_the_krylov_work_on_a_loss_dominated_set():
    """E∞/E0 = 1000 at vτ/a = 1e-3, the converged contact set solved by GMRES from a uniform
    pressure: the exterior band takes the iterations down more than 2.5× (measured 166 → 44)
    to the same pressure, also with H on a cropped sub-window."""
    opt = DEFAULT_OPTIONS
    n = 128
    s, pbar, m, v = _sls_sphere(n, 1e-3)
    ref = solve_contact(s, m, pbar, v, tol=1e-8, options=opt)
    k = Kernel(s, m, v)
    opt = replace(opt, dense_max=0)  # GMRES on the whole set
    start = ref.contact.astype(float)
    opt = replace(opt, crop_margin=n)  # H on the whole window
    assert operators.SetInverse(k, ref.contact, options=opt).sub_shape == [n, n]
    banded = active_set(s, k, pbar, tol=1e-8, p0=start, rescue=False, options=opt)
    # H on a sub-window 4 cells beyond the band: as good a preconditioner
    opt = replace(opt, crop_margin=4)
    assert operators.SetInverse(k, ref.contact, options=opt).sub_shape[0] <= n // 2
    cropped = active_set(s, k, pbar, tol=1e-8, p0=start, rescue=False, options=opt)
    opt = replace(opt, band_width=0)  # no band
    plain = active_set(s, k, pbar, tol=1e-8, p0=start, rescue=False, options=opt)
    assert banded.converged and plain.converged and cropped.converged
    # started on the converged set, each confirms it at once (≤ 2 updates: a point on the
    # set's edge may flip in the last bits on another CPU)
    assert max(banded.outer_iterations, plain.outer_iterations,
               cropped.outer_iterations) <= 2
    assert 2.5 * banded.iterations < plain.iterations, (banded.iterations, plain.iterations)
    assert cropped.iterations < 1.3 * banded.iterations, (cropped.iterations, banded.iterations)
    for sol in (banded, plain, cropped):
        assert np.max(np.abs(sol.pressure_Pa - ref.pressure_Pa)) < 1e-6 * ref.pressure_Pa.max()


@pytest.mark.parametrize("dense_max", [DEFAULT_OPTIONS.newton_dense_max, 0])  # dense, GMRES
def test_fischer_burmeister_newton_solves_hertz(dense_max):
    """On a symmetric (elastic) problem the Newton iteration reaches the active set's contact
    (to its line search's floor) from a uniform pressure on a disc 1.5 × (too large) or
    0.6 × (too small) the Hertz radius."""
    opt = DEFAULT_OPTIONS
    s, W, pbar, R = _hertz_case(64)
    k = Kernel(s, elastic(E, NU), 0.0)
    ref = active_set(s, k, pbar, tol=1e-10, options=opt)
    opt = replace(opt, newton_dense_max=dense_max)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    a = hertz_sphere(W, R, E, NU).radius_m
    for f in (1.5, 0.6):
        p, steps, _, res, why = newton.fischer_burmeister(
            s, k, pbar, (np.hypot(X, Y) < f * a).astype(float), tol=1e-9, options=opt)
        assert why in ("converged", "line search") and res < 1e-4 and steps < 60, (why, res)
        assert np.max(np.abs(p - ref.pressure_Pa)) < 1e-3 * ref.pressure_Pa.max()
        # its support is the contact set: the active set confirms it in one or two updates
        fin = active_set(s, k, pbar, tol=1e-10, p0=np.where(p > 1e-6 * p.max(), p, 0.0),
                         options=opt)
        assert fin.converged and fin.outer_iterations <= 2
        assert np.max(np.abs(fin.pressure_Pa - ref.pressure_Pa)) < 1e-8 * ref.pressure_Pa.max()


def test_prescribed_hertz_pressure_dissipation_matches_the_quadrature():
    """No contact iteration: the Hertz pressure put on the grid, its dissipation by the Fourier
    route against the continuous quadrature ∫ d²q/(2π)² |p̃(q)|² (2q_x/|q|)(−Im 1/E*) with the
    analytic transform p̃(q) = 2π p0 a² (sin qa − qa cos qa)/(qa)³ (Persson's structure).
    The periodic window misses the wavelengths longer than itself: −24 % at L = 10a, −1.4 %
    at L = 40a (docs/physics.md §3: −12 % at 16a)."""
    from pipeline.contact.solver import ContactSolution

    a, p0 = 1e-4, 1e5
    m, v = sls(10), a / TAU
    q = np.linspace(1e-4, 400, 8000) / a
    th = np.linspace(0, 2 * np.pi, 1441)[:-1]
    Q, T = np.meshgrid(q, th)
    qa = Q * a
    pq = 2 * np.pi * p0 * a * a * (np.sin(qa) - qa * np.cos(qa)) / qa**3
    integrand = np.abs(pq) ** 2 * 2 * np.cos(T) * (-np.imag(1 / m.contact_modulus(
        Q * np.cos(T) * v)))
    dissipation = np.sum(integrand * Q) * (q[1] - q[0]) * (th[1] - th[0]) / (2 * np.pi) ** 2

    def on_grid(L, n):
        s = sphere(L, n, 10 * L)
        X, Y = np.meshgrid(s.x_m, s.y_m)
        p = p0 * np.sqrt(np.clip(1 - (X**2 + Y**2) / a**2, 0, None))
        sol = ContactSolution(p, p * 0, p * 0, p > 0, float(p.mean()), 0.0, 0.0, True, 0, 0,
                              0.0, "given", 0.0)
        f = friction(sol, s, Kernel(s, m, v))
        assert f.tau_fourier_Pa == pytest.approx(f.tau_displacement_Pa, rel=1e-10)  # Parseval
        return f.tau_fourier_Pa * L * L  # the force, independent of the window

    assert on_grid(40 * a, 1024) == pytest.approx(dissipation, rel=0.03)
    assert on_grid(10 * a, 256) < 0.9 * dissipation


def test_three_friction_routes_agree_on_a_resolved_sphere(visco_sphere):
    s, pbar, a = visco_sphere
    m = sls(10)
    sol = solve_contact(s, m, pbar, a / TAU, tol=1e-10)
    f = friction(sol, s, Kernel(s, m, a / TAU))
    assert f.spread < 0.02  # measured 0.7 % at 64² (a/dx = 11), 0.06 % at 128²


def test_window_too_small_for_slow_relaxations_warns(tmp_path):
    from pipeline.contact.model import run_contact
    from pipeline.scene import scene_from_dict

    d = {"scene": {"name": "w", "seed": 0, "effects": ["viscoelastic"], "preset": "draft"},
         "sliding": {"velocity_m_s": 1e-3},
         "substrate": {"youngs_modulus_Pa": 3e6, "poisson_ratio": 0.5},
         "material": {"equilibrium_shear_modulus_Pa": 1e6, "shear_moduli_Pa": [1e6, 1e6],
                      "relaxation_times_s": [1.0, 1e-7]},
         "surface": {"kind": "sphere", "radius_m": 1e-5},
         "contact": {"mean_pressure_Pa": 1e4, "window_m": 1e-6}}
    res = run_contact(scene_from_dict(d, tmp_path / "w.toml"))
    assert any("too small for the slowest relaxations" in w for w in res.record["warnings"])
    d["material"]["relaxation_times_s"] = [1e-9, 1e-7]  # all fast: no warning
    res = run_contact(scene_from_dict(d, tmp_path / "w.toml"))
    assert not any("slowest relaxations" in w for w in res.record["warnings"])
