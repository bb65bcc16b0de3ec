"""The shear's posterior with the smooth prior and its unpenalised trend: exact against a dense
oracle, and calibrated both ways over noise seeds (z-scores neither too small nor too large)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.inversion import ShearOperator, invert_shear, make_prior, traction_grid

CELL = 20e-6  # traction cell, m
SIGMA = 0.05e-6  # displacement noise, m


def _problem(half_cells=14, support_m=0.12e-3, region_m=0.08e-3, ell=40e-6, trend="pressure"):
    """A small disc contact: a 10 µm displacement grid, 20 µm traction cells; the smooth
    prior's trend with a Hertz-shaped pressure map where ``trend`` is "pressure"."""
    x = (np.arange(2 * half_cells) - half_cells + 0.5) * 10e-6
    X, Y = np.meshgrid(x, x)
    xc, yc = traction_grid(x, x, 2)
    Xc, Yc = np.meshgrid(xc, yc)
    r = np.hypot(Xc, Yc)
    support, region = r < support_m, r < region_m
    op = ShearOperator(x, x, support, 2, 2.4e6, 0.5, None)
    p = np.sqrt(np.clip(1 - (r / region_m) ** 2, 0, None)) * 1e6 * region
    prior = make_prior("smooth", support, region, CELL, ell, trend,
                       p if trend == "pressure" else None)
    return X, Y, Xc[support], Yc[support], region[support], op, prior, p[support]


def _functionals(xs, inside):
    """Mean τ_x over the contact, its x-gradient (least-squares slope, Pa/m), three cells."""
    n = xs.size
    L = np.zeros((5, n))
    L[0] = inside / inside.sum()
    dx = np.where(inside, xs - xs[inside].mean(), 0.0)
    L[1] = dx / np.sum(dx * dx)
    idx = np.flatnonzero(inside)
    for k, j in enumerate(idx[[0, idx.size // 2, -1]]):
        L[2 + k, j] = 1.0
    return L


def test_trend_and_offsets_eliminated_exactly_match_the_dense_oracle():
    """t = S z + T β, β (the trend, the offsets) unpenalised: the solve's map, its sd map and
    the covariances of functionals (posterior and noise-only) against the dense Gaussian
    posterior (JᵀJ + diag(λ, 0))⁻¹, with a force row."""
    X, Y, xs, ys, inside, op, pr, _ = _problem(trend="linear")
    n = pr.n
    rng = np.random.default_rng(1)
    t_true = np.zeros((2, n))
    t_true[0] = np.where(inside, 0.4e6 * (1 + 0.3 * xs / 0.08e-3), 0) + 2e4 * pr.apply(
        rng.normal(size=n))
    U = op.apply(t_true)
    mask = rng.random(X.shape) < 0.4  # sparse data
    ux = np.where(mask, U[0] + 3e-6 + rng.normal(0, SIGMA, X.shape), np.nan)
    uy = np.where(mask, U[1] - 1e-6 + rng.normal(0, SIGMA, X.shape), np.nan)
    F, sdF = float(t_true[0].sum() * CELL**2), 1e-4
    sh = invert_shear(ux, uy, np.full(X.shape, SIGMA), op, prior=pr, tol=1e-12,
                      max_iterations=2 * n, friction_force_N=(F, None), friction_force_sd_N=sdF)
    lam = sh.krylov.lam
    # the dense model in whitened units: θ = (z, β_trend, offsets)
    S2 = np.kron(np.eye(2), pr.apply(np.eye(n)).T)

    def forward(t):
        V = op.apply(t.reshape(2, n))
        return np.concatenate([V[0][mask], V[1][mask], [t.reshape(2, n)[0].sum() * CELL**2
                                                        * SIGMA / sdF]]) / SIGMA

    A = np.stack([forward(e) for e in np.eye(2 * n)], axis=1)
    T = pr.trend()
    k = T.shape[0]
    assert k == 3
    Tf = np.kron(np.eye(2), T.T)
    nd = int(mask.sum())
    off = np.zeros((2 * nd + 1, 2))
    off[:nd, 0] = off[nd:2 * nd, 1] = 1 / SIGMA
    J = np.hstack([A @ S2, A @ Tf, off])
    b = np.concatenate([ux[mask], uy[mask], [F * SIGMA / sdF]]) / SIGMA
    Sig = np.linalg.inv(J.T @ J + np.diag(np.r_[np.full(2 * n, lam), np.zeros(2 * k + 2)]))
    B = np.hstack([S2, Tf, np.zeros((2 * n, 2))])
    estimator = B @ Sig @ J.T
    C_post, C_noise = B @ Sig @ B.T, estimator @ estimator.T
    est = np.concatenate([sh.shear_x_Pa[op.support], sh.shear_y_Pa[op.support]])
    np.testing.assert_allclose(est, estimator @ b, rtol=0, atol=1e-6 * np.abs(est).max())
    # the same linear estimator on another field (noise-free, another force): what the
    # location's bias correction runs
    b2 = np.concatenate([U[0][mask], U[1][mask], [1.1 * F * SIGMA / sdF]]) / SIGMA
    np.testing.assert_allclose(sh.estimate(U[0], U[1], (1.1 * F, None), rtol=1e-10).ravel(),
                               estimator @ b2, rtol=0, atol=1e-6 * np.abs(est).max())
    with pytest.raises(ValueError, match="force"):
        sh.estimate(U[0], U[1])
    sd = np.concatenate([sh.shear_x_sd_Pa[op.support], sh.shear_y_sd_Pa[op.support]])
    np.testing.assert_allclose(sd, np.sqrt(np.diag(C_post)), rtol=1e-6)
    np.testing.assert_allclose(sh.offset_m, [3e-6, -1e-6], atol=0.05e-6)
    L = np.hstack([_functionals(xs, inside), np.zeros((5, n))])
    np.testing.assert_allclose(sh.covariance(L[:, :n]), L @ C_post @ L.T, rtol=1e-5)
    np.testing.assert_allclose(sh.covariance(L[:, :n], kind="noise"), L @ C_noise @ L.T,
                               rtol=1e-5)
    # the noise-only variance is the posterior's less the prior's allowance: the smaller;
    # the paired functions share one solve and give the same numbers
    post, noise = sh.covariance_functions()
    np.testing.assert_allclose(post(L[:, :n]), L @ C_post @ L.T, rtol=1e-5)
    np.testing.assert_allclose(noise(L[:, :n]), L @ C_noise @ L.T, rtol=1e-5)
    assert np.all(np.diag(noise(L[:, :n])) <= np.diag(post(L[:, :n])) * (1 + 1e-9))


def _z_scores(draw_truth, kind, seeds=20, lam=1e-3, coverage=0.15, trend="linear"):
    """z = (estimate − truth) / sd of the five functionals over noise seeds at a fixed λ, the
    field seen on a fixed random ``coverage`` of its cells (sparse: the prior matters)."""
    X, Y, xs, ys, inside, op, pr, p = _problem(trend=trend)
    n = pr.n
    L = _functionals(xs, inside)
    seen = np.random.default_rng(99).random(X.shape) < coverage
    z = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        t = draw_truth(rng, pr, xs, inside, p)
        U = op.apply(np.stack([t, np.zeros(n)]))
        ux, uy = (np.where(seen, U[c] + rng.normal(0, SIGMA, X.shape), np.nan)
                  for c in range(2))
        sh = invert_shear(ux, uy, np.full(X.shape, SIGMA), op, prior=pr, lam=lam, tol=1e-8,
                          max_iterations=2 * n)
        C = sh.covariance(L, kind=kind)
        z.append((L @ sh.shear_x_Pa[op.support] - L @ t) / np.sqrt(np.diag(C)))
    return np.array(z), sh.krylov.lam


def _trend_truth(rng, pr, xs, inside, p):
    """A graded shear, τ0 (1 + 0.25 x/a) inside the contact: wholly in the trend."""
    return np.where(inside, 0.4e6 * (1 + 0.25 * xs / 0.08e-3), 0.0)


def test_noise_only_error_bars_are_calibrated_on_a_truth_the_trend_holds():
    """A truth in the trend has no regularisation bias: over 20 noise seeds the noise-only
    z-scores of the mean, the gradient and single cells have rms 1 (200 seeds: 0.97–1.07;
    pooled band 0.75–1.33, each 0.55–1.6: sds scaled by 2 or by 0.5 fail); the posterior's
    are about half (it also allows for the departures the data did not see: 0.46–0.60)."""
    z, _ = _z_scores(_trend_truth, "noise")
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.55) & (rms < 1.6)), rms
    assert 0.75 < np.sqrt(np.mean(z**2)) < 1.33, rms
    zp, _ = _z_scores(_trend_truth, "posterior")
    assert np.sqrt(np.mean(zp**2)) < 0.8


def test_posterior_error_bars_are_calibrated_on_truths_drawn_from_the_prior():
    """Truths drawn from the model itself — the trend plus the smooth prior's field at the
    amplitude λ says — and the noise: the posterior z-scores are standard normal (200 seeds:
    rms 0.94–1.01).  Over 20 seeds (a fresh truth each) the pooled rms lies in 0.75–1.33 (sds
    scaled by 2 or by 0.5 fail), each functional's in 0.55–1.6; the noise-only sds, which
    leave out what the data did not see, come out too narrow (200 seeds: 1.7–2.0)."""
    _, lam_abs = _z_scores(_trend_truth, "posterior", seeds=1)

    def drawn(rng, pr, xs, inside, p):
        # the whitened prior z ~ N(0, I/λ); the data are whitened by σ
        return _trend_truth(rng, pr, xs, inside, p) + pr.apply(rng.normal(size=pr.n)) / np.sqrt(
            lam_abs)

    z, lam_used = _z_scores(drawn, "posterior")
    assert lam_used == pytest.approx(lam_abs, rel=1e-6)  # the same absolute λ every seed
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.55) & (rms < 1.6)), rms
    assert 0.75 < np.sqrt(np.mean(z**2)) < 1.33, rms
    zn, _ = _z_scores(drawn, "noise")
    assert np.sqrt(np.mean(zn**2)) > 1.33


def test_the_pressure_trend_holds_an_amontons_shear_without_bias():
    """τ = μ p lies wholly in the default trend (a + b x + c y + d p): the prior names four
    unpenalised functions, and over 20 noise seeds the noise-only z-scores are calibrated
    (pooled band 0.75–1.33), where the linear trend (no p) leaves the Amontons shape to the
    Gaussian process and its bias shows (pooled rms z > 2)."""
    *_, pr, _ = _problem(trend="pressure")
    assert pr.trend().shape[0] == 4 and pr.to_dict()["trend"] == "pressure"
    *_, lin, _ = _problem(trend="linear")
    assert lin.trend().shape[0] == 3 and lin.to_dict()["trend"] == "linear"

    def amontons(rng, pr, xs, inside, p):
        return 1.2 * p

    z, _ = _z_scores(amontons, "noise", trend="pressure")
    assert 0.75 < np.sqrt(np.mean(z**2)) < 1.33, np.sqrt(np.mean(z**2, axis=0))
    zl, _ = _z_scores(amontons, "noise", trend="linear")
    assert np.sqrt(np.mean(zl**2)) > 2


def _tracks(shape, row_step=3, length=7):
    """Marker tracks on the displacement grid: every ``row_step``-th row seen, cut into
    markers ``length`` cells long (a marker's samples fall in those cells, one per cell).
    Returns the cells seen and each seen cell's marker (−1 elsewhere)."""
    marker = np.full(shape, -1)
    k = 0
    for r in range(1, shape[0], row_step):
        for c0 in range(0, shape[1], length):
            marker[r, c0:c0 + length] = k
            k += 1
    return marker >= 0, marker


def test_errors_shared_along_a_track_are_in_the_error_bars():
    """Each cell on a track holds its own frame's error and its marker's (a measured
    reference position's, here twice a frame's), shared by the 7 cells the marker crosses.
    Weighed with that correlation (``shared``), the noise-only z-scores of the mean, the
    gradient and single cells are calibrated over 30 seeds (pooled 0.75–1.33; measured
    0.92); weighed as independent cells of the same whole σ, the error bars are too narrow
    (measured: pooled 1.41, the mean's 1.50, the gradient's 1.30)."""
    from pipeline.displacement import TrackErrors

    X, Y, xs, ys, inside, op, pr, p = _problem(trend="linear")
    n = pr.n
    L = _functionals(xs, inside)
    seen, marker = _tracks(X.shape)
    cells = np.flatnonzero(seen.ravel())
    s_f = SIGMA / np.sqrt(5.0)  # a frame's; the marker's twice it; a cell's whole σ SIGMA
    s_m = 2 * s_f
    shared = TrackErrors(cell=cells, track=marker.ravel()[cells],
                         weight=np.ones(cells.size), sd_m=np.full(marker.max() + 1, s_m))
    t = _trend_truth(None, pr, xs, inside, p)
    U = op.apply(np.stack([t, np.zeros(n)]))
    sigma = np.full(X.shape, SIGMA)
    z = {True: [], False: []}
    for seed in range(30):
        rng = np.random.default_rng(seed)
        field = []
        for c in range(2):
            eps = rng.normal(0, s_m, marker.max() + 1)
            field.append(np.where(seen, U[c] + rng.normal(0, s_f, X.shape)
                                  + eps[np.maximum(marker, 0)], np.nan))
        for correlated in (True, False):
            sh = invert_shear(*field, sigma, op, prior=pr, lam=1e-3, tol=1e-8,
                              max_iterations=2 * n, shared=shared if correlated else None)
            C = sh.covariance(L, kind="noise")
            z[correlated].append((L @ sh.shear_x_Pa[op.support] - L @ t) / np.sqrt(np.diag(C)))
    rms = {k: np.sqrt(np.mean(np.array(v) ** 2, axis=0)) for k, v in z.items()}
    assert 0.75 < np.sqrt(np.mean(rms[True] ** 2)) < 1.33, rms[True]
    assert np.all((rms[True] > 0.55) & (rms[True] < 1.6)), rms[True]
    assert np.sqrt(np.mean(rms[False] ** 2)) > 1.25, rms[False]


def test_the_whitening_undoes_the_shared_errors_covariance():
    """W C Wᵀ = I for C = diag(own) + B S Bᵀ with cells shared by two markers (shares below
    1), markers of unequal sd and cells no marker reaches."""
    from pipeline.displacement import TrackErrors
    from pipeline.inversion.noise import Whitening

    rng = np.random.default_rng(3)
    size, n = 40, 30
    cells = np.sort(rng.choice(size, n, replace=False))
    loads = [(c, k % 5, 1.0) for k, c in enumerate(cells[:20])]  # five markers, one each
    loads += [(c, 5 + k % 2, 0.5) for k, c in enumerate(cells[20:26])]  # shared by two:
    loads += [(c, 6 - k % 2, 0.5) for k, c in enumerate(cells[20:26])]  # half each
    cell, track, w = (np.array(v) for v in zip(*loads, strict=True))
    sd = rng.uniform(0.5, 2.0, 7)
    shared = TrackErrors(cell=cell, track=track, weight=w, sd_m=sd)
    own = rng.uniform(0.5, 1.5, n)
    pos = np.searchsorted(cells, cell)
    B = np.zeros((n, 7))
    np.add.at(B, (pos, track), w)
    C = np.diag(own) + (B * sd**2) @ B.T
    wh = Whitening.of(np.sqrt(np.diag(C)), cells, shared, size)
    W = wh.matrix.toarray()
    np.testing.assert_allclose(W @ C @ W.T, np.eye(n), atol=1e-10)
    v = rng.normal(size=n)
    np.testing.assert_allclose(wh.adjoint(v), W.T @ v)
    assert wh.groups >= 5 and wh.largest_group >= 6


def test_correlated_errors_keep_the_rigid_offset_free_and_the_noise_level_read_right():
    """With the markers' shared errors in the weighting a rigid translation of the field is
    still no traction: adding (3, −1) µm leaves the map and χ² unchanged and moves the fitted
    offsets by exactly that; and the field's noise level read off its second differences is
    its stated one (~1), the shared part cancelling along a marker's track (read as
    independent cells it is ~0.5, and σ underestimated 2× would pass unseen)."""
    from pipeline.displacement import TrackErrors
    from pipeline.inversion.noise import second_difference_scale

    X, Y, xs, ys, inside, op, pr, p = _problem(trend="linear")
    n = pr.n
    seen, marker = _tracks(X.shape)
    cells = np.flatnonzero(seen.ravel())
    s_f = SIGMA / np.sqrt(5.0)
    s_m = 2 * s_f
    shared = TrackErrors(cell=cells, track=marker.ravel()[cells],
                         weight=np.ones(cells.size), sd_m=np.full(marker.max() + 1, s_m))
    t = _trend_truth(None, pr, xs, inside, p)
    U = op.apply(np.stack([t, np.zeros(n)]))
    rng = np.random.default_rng(4)
    field = []
    for c in range(2):
        eps = rng.normal(0, s_m, marker.max() + 1)
        field.append(np.where(seen, U[c] + rng.normal(0, s_f, X.shape)
                              + eps[np.maximum(marker, 0)], np.nan))
    sigma = np.full(X.shape, SIGMA)
    kw = {"prior": pr, "lam": 1e-3, "tol": 1e-10, "max_iterations": 2 * n, "shared": shared}
    a = invert_shear(*field, sigma, op, **kw)
    b = invert_shear(field[0] + 3e-6, field[1] - 1e-6, sigma, op, **kw)
    np.testing.assert_allclose(b.shear_x_Pa, a.shear_x_Pa, rtol=0,
                               atol=1e-6 * np.abs(a.shear_x_Pa).max())
    np.testing.assert_allclose(b.offset_m - a.offset_m, [3e-6, -1e-6], rtol=0, atol=1e-12)
    assert b.chi2 == pytest.approx(a.chi2, rel=1e-6)
    # many seeds for a stable median: the second differences along and across the tracks
    zs = []
    for seed in range(6):
        rng = np.random.default_rng(10 + seed)
        f = []
        for _ in range(2):
            eps = rng.normal(0, s_m, marker.max() + 1)
            f.append(np.where(seen, rng.normal(0, s_f, X.shape) + eps[np.maximum(marker, 0)],
                              np.nan))
        zs.append((second_difference_scale(*f, sigma, shared=shared),
                   second_difference_scale(*f, sigma)))
    with_shared, without = np.median(zs, axis=0)
    assert 0.85 < with_shared < 1.15, zs
    assert without < 0.7, zs
