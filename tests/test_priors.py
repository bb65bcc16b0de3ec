"""Priors of the shear inversion: the smooth prior's covariance, the posterior in standard form
against dense oracles, and the maps it gives on a field sampled along marker tracks."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.inversion import (
    IdentityPrior,
    SmoothPrior,
    invert_displacement,
    krylov_tikhonov,
    make_prior,
)
from pipeline.inversion.krylov import quadratic_forms
from pipeline.inversion.shear import posterior_variance
from tests.test_inversion import LENS, _blocks, _truth

CELL = 20e-6


def _disc_prior(ell=60e-6):
    x = (np.arange(24) - 11.5) * CELL
    X, Y = np.meshgrid(x, x)
    r = np.hypot(X, Y)
    support, region = r < 0.22e-3, r < 0.16e-3
    return SmoothPrior(support, region, CELL, ell), support, region, X, Y


def _dense(prior):
    """S as a matrix: column j is S applied to the j-th unit coefficient."""
    return prior.apply(np.eye(prior.n)).T


def test_smooth_prior_is_a_normalised_gaussian_restricted_to_the_contact():
    pr, support, region, X, Y = _disc_prior()
    S = _dense(pr)
    # the adjoint is the transpose, batched rows included
    x = np.random.default_rng(0).normal(size=(3, pr.n))
    np.testing.assert_allclose(pr.adjoint(x), x @ S, rtol=1e-12, atol=1e-12)
    C = S @ S.T
    # every cell keeps the prior variance 1/λ; nothing correlates across the contact's edge;
    # the margin's cells stay independent
    np.testing.assert_allclose(np.diag(C), 1.0, rtol=1e-12)
    inside = region[support]
    assert np.abs(C[np.ix_(inside, ~inside)]).max() == 0.0
    np.testing.assert_allclose(C[np.ix_(~inside, ~inside)], np.eye(int((~inside).sum())))
    # deep inside, the correlation is exp(−r²/2ℓ²) (ℓ = 60 µm = 3 cells)
    xs, ys = X[support], Y[support]
    i = int(np.argmin(np.hypot(xs, ys)))
    for k in (1, 2, 3, 5):
        j = int(np.argmin(np.hypot(xs - xs[i] - k * CELL, ys - ys[i])))
        assert C[i, j] == pytest.approx(np.exp(-(k * CELL) ** 2 / (2 * 60e-6**2)), abs=0.02)
    assert pr.to_dict() == {"prior": "smooth", "correlation_length_m": 60e-6, "trend": "linear"}


def test_make_prior_names_and_refusals():
    _, support, region, _, _ = _disc_prior()
    assert isinstance(make_prior("identity", support, region, CELL), IdentityPrior)
    assert make_prior("smooth", support, region, CELL, 50e-6).correlation_length_m == 50e-6
    with pytest.raises(ValueError, match="correlation_length_m"):
        make_prior("smooth", support, region, CELL)
    with pytest.raises(ValueError, match="prior must be one of"):
        make_prior("laplace", support, region, CELL)
    with pytest.raises(ValueError, match="inside the support"):
        SmoothPrior(region, support, CELL, 50e-6)


def test_posterior_in_standard_form_matches_the_dense_oracle():
    """t = S z: the posterior of the tractions is S (SᵀAᵀAS + λI)⁻¹ Sᵀ; the Krylov basis gives
    it exactly when it spans the space, and conjugate gradients give any functional's exactly
    from a truncated basis (which only bounds it from above)."""
    pr, *_ = _disc_prior(50e-6)
    n = pr.n
    S = _dense(pr)
    S2 = np.kron(np.eye(2), S)  # (t_x, t_y), one prior each
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3 * n, 2 * n)) @ np.diag(np.logspace(0, -3, 2 * n))
    b = A @ S2 @ rng.normal(size=2 * n) + 1e-3 * rng.normal(size=3 * n)
    AS = A @ S2
    H = AS.T @ AS

    def solve(k, lam=None):
        return krylov_tikhonov(lambda z: AS @ z, lambda r: AS.T @ r, b, 2 * n,
                               target=3 * n * 1e-6, tol=1e-12, max_iterations=k,
                               posterior=True, lam=lam)

    full = solve(2 * n)
    lam = full.lam
    Cz = np.linalg.inv(H + lam * np.eye(2 * n))
    np.testing.assert_allclose(posterior_variance(full, pr), np.diag(S2 @ Cz @ S2.T),
                               rtol=1e-6)
    # a few functionals of t (a mean, a contrast), from a basis of a fifth of the space
    L = np.zeros((2, 2 * n))
    L[0, :n] = 1.0 / n
    L[1, :n // 2], L[1, n // 2:n] = 1.0, -1.0
    G = L @ S2  # the functionals on the coefficients
    exact = G @ Cz @ G.T
    short = solve(2 * n // 5, lam / full.s_max**2)  # the full solve's λ, on a short basis
    C, _, ok = quadratic_forms(lambda z: H @ z, short.lam, G, rtol=1e-10,
                            precondition=short.preconditioner())
    exact_short = G @ np.linalg.inv(H + short.lam * np.eye(2 * n)) @ G.T
    assert ok
    np.testing.assert_allclose(C, exact_short, rtol=1e-4)
    upper = np.diag(short.covariance(G))
    assert np.all(upper >= np.diag(exact_short) * (1 - 1e-9))
    assert upper[1] > 1.5 * exact_short[1, 1]  # the truncated basis alone is far off
    # plain CG creeps up to it from below (a lower bound at every step)
    C0, _, _ = quadratic_forms(lambda z: H @ z, lam, G, rtol=1e-6)
    assert np.all(np.diag(C0) <= np.diag(exact) * (1 + 1e-9))
    assert np.diag(C0) == pytest.approx(np.diag(exact), rel=0.05)


# --- a field sampled along marker tracks ----------------------------------------------------

PITCH, TILT, HALF_WIDTH = 400e-6, 0.05, 15e-6  # the samples' marker lattice, slightly turned


def _across(X, Y):
    """Signed distance across the nearest marker track (tracks along x, a pitch apart), m."""
    return np.mod(Y - X * np.tan(TILT) + PITCH / 2, PITCH) - PITCH / 2


@pytest.fixture(scope="module")
def tracks():
    """smooth_uniform's truth seen only along marker tracks (7.7 % of the cells, as in the
    field the pipeline measures from the sample's images), σ = 0.5 µm, both priors."""
    t = _truth("smooth_uniform")
    X, Y = np.meshgrid(t["x_m"], t["y_m"])
    on = np.abs(_across(X, Y)) < HALF_WIDTH
    rng = np.random.default_rng(7)
    sig = 0.5e-6
    ux = np.where(on, t["ux_m"] + rng.normal(0, sig, X.shape), np.nan)
    uy = np.where(on, t["uy_m"] + rng.normal(0, sig, X.shape), np.nan)
    maps = {prior: invert_displacement(t["x_m"], t["y_m"], ux, uy, np.full(X.shape, sig),
                                       contact_radius_m=t["a"], prior=prior,
                                       correlation_length_m=100e-6, **LENS)
            for prior in ("identity", "smooth")}
    return t, maps


def _measures(st, t):
    """Ripple (on- minus off-track mean τ over r < 0.7a, relative), L2 in the contact, the
    radial 90 → 10 % edge width (m), the force error, and the median sd on / off the tracks."""
    Xc, Yc = np.meshgrid(st.x_m, st.y_m)
    r = np.hypot(Xc, Yc)
    core = r < 0.7 * t["a"]
    tau = -st.shear_x_Pa
    d = np.abs(_across(Xc, Yc))
    on, off = core & (d < 40e-6), core & (d > 150e-6)
    level = np.median(tau[core])
    truth = _blocks(t["shear_x_Pa"], 2)
    inside = _blocks(t["pressure_Pa"], 2) > 0
    l2 = np.linalg.norm((st.shear_x_Pa - truth)[inside]) / np.linalg.norm(truth[inside])
    radii = np.linspace(0.5, 1.3, 81) * t["a"]
    profile = np.array([np.median(tau[np.abs(r - r0) < 10e-6]) for r0 in radii])
    edge = radii[np.argmax(profile < 0.1 * level)] - radii[np.argmax(profile < 0.9 * level)]
    force = st.info["friction_force_N"][0] / t["F"] - 1
    sd = st.shear_x_sd_Pa
    return {"ripple": (tau[on].mean() - tau[off].mean()) / level, "l2": l2, "edge": edge,
            "force": force, "sd_on": np.median(sd[on]), "sd_off": np.median(sd[off])}


def test_the_smooth_prior_removes_the_stripes_between_tracks(tracks):
    """Measured (the smooth prior with its default trend): ripple 25 % → 0.7 %, L2 0.18 →
    0.063, edge 277 µm → within one 10 µm step, force −0.98 % → −0.01 % (zero-mean: 1.6 %,
    58 µm, −0.11 %).  Bounds: ripple ≤ 3 %, edge no wider than the identity's plus a cell."""
    t, maps = tracks
    ident, smooth = _measures(maps["identity"], t), _measures(maps["smooth"], t)
    assert ident["ripple"] > 0.10  # the identity prior puts the traction where the data are
    assert abs(smooth["ripple"]) < 0.03
    assert smooth["l2"] < 0.10 and smooth["l2"] < ident["l2"]
    assert smooth["edge"] <= ident["edge"] + 2 * CELL
    assert abs(smooth["force"]) < 0.01
    assert maps["smooth"].info["prior"] == "smooth"
    assert maps["smooth"].info["correlation_length_m"] == 100e-6


def test_sd_grows_away_from_the_data_and_is_nan_where_nothing_is_estimated(tracks):
    """Measured: smooth prior 15.9 kPa on the tracks, 19.4 kPa between them (the identity's
    50.9 / 51.4 kPa barely tells them apart)."""
    t, maps = tracks
    for st in maps.values():
        sd = st.shear_x_sd_Pa
        assert np.isfinite(sd[st.support_mask]).all() and (sd[st.support_mask] > 0).all()
        assert np.isnan(sd[~st.support_mask]).all()
    m = _measures(maps["smooth"], t)
    assert m["sd_off"] > 1.1 * m["sd_on"]
