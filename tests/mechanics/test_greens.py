"""Green's tensors against closed forms, limits, reciprocity and an independent Fourier solve."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import integrate

from pipeline.mechanics.greens import (
    fourier_tensor,
    halfspace_cell_kernel,
    layer_modes,
)
from pipeline.mechanics.hertz import hertz_sphere
from pipeline.synth import TractionField, cell_centres, surface_displacement

E = 2.4e6


def point_kernel(x, y, nu):
    """Boussinesq–Cerruti point-force surface kernel (docs/physics.md §2), 3×3."""
    r = np.hypot(x, y)
    ct, cn, cc = (1 + nu) / (np.pi * E), (1 - nu**2) / (np.pi * E), \
        (1 + nu) * (1 - 2 * nu) / (2 * np.pi * E)
    return np.array([
        [ct * ((1 - nu) / r + nu * x * x / r**3), ct * nu * x * y / r**3, -cc * x / r**2],
        [ct * nu * x * y / r**3, ct * ((1 - nu) / r + nu * y * y / r**3), -cc * y / r**2],
        [cc * x / r**2, cc * y / r**2, cn / r],
    ])


@pytest.mark.parametrize("nu", [0.3, 0.5])
def test_cell_kernel_far_field_is_point_kernel(nu, numerics):
    c = 10e-6
    K = halfspace_cell_kernel(0.4e-3, 0.3e-3, c, E, nu)
    assert_allclose(K, point_kernel(0.4e-3, 0.3e-3, nu) * c * c, rtol=2e-3, atol=1e-30)


@pytest.mark.parametrize("offset", [(0.8, 0.3), (1.5, -1.2), (0.0, 2.0)])
def test_cell_kernel_near_field_quadrature(offset):
    nu, c = 0.3, 1.0
    ox, oy = offset
    K = halfspace_cell_kernel(ox, oy, c, E, nu)
    for i in range(3):
        for j in range(3):
            ref, _ = integrate.dblquad(
                lambda y, x, i=i, j=j: point_kernel(ox - x, oy - y, nu)[i, j],
                -0.5, 0.5, -0.5, 0.5, epsabs=1e-14, epsrel=1e-10)
            assert K[i, j] == pytest.approx(ref, rel=1e-6, abs=1e-14 / E)


def test_cell_kernel_self_term():
    # ∫∫ 1/r over a square of side c about its centre = 4 c ln(1 + √2)
    nu, c = 0.5, 2.0
    K = halfspace_cell_kernel(0.0, 0.0, c, E, nu)
    assert K[2, 2] == pytest.approx((1 - nu**2) / (np.pi * E) * 4 * c * np.log(1 + np.sqrt(2)))
    assert K[0, 1] == pytest.approx(0.0, abs=1e-20) and K[0, 2] == pytest.approx(0.0, abs=1e-20)


def test_cell_kernel_reciprocity_and_symmetry():
    rng = np.random.default_rng(0)
    dx, dy = rng.normal(size=(2, 50)) * 1e-3
    K = halfspace_cell_kernel(dx, dy, 20e-6, E, 0.3)
    Km = halfspace_cell_kernel(-dx, -dy, 20e-6, E, 0.3)
    assert_allclose(K[0, 2], Km[2, 0], rtol=1e-9)  # Betti: K_xz(d) = K_zx(−d)
    assert_allclose(K[0, 1], K[1, 0])
    assert_allclose(K[:2, :2], Km[:2, :2], rtol=1e-9)  # even in the offset


@pytest.mark.parametrize("nu", [0.3, 0.49, 0.5])
def test_halfspace_fourier_eigenvalues(nu):
    mu = E / (2 * (1 + nu))
    k = 2.0e3
    G = fourier_tensor(np.array([k]), np.array([0.0]), E, nu)[..., 0]
    assert G[0, 0].real == pytest.approx((1 - nu) / (mu * k))  # along k
    assert G[1, 1].real == pytest.approx(1 / (mu * k))  # across k
    assert G[2, 2].real == pytest.approx(2 * (1 - nu**2) / (E * k))
    assert G[0, 2] == pytest.approx(1j * (1 - 2 * nu) / (2 * mu * k), rel=1e-12, abs=1e-30)
    assert G[2, 0] == pytest.approx(-G[0, 2], rel=1e-12, abs=1e-30)


@pytest.mark.parametrize("nu", [0.3, 0.45, 0.49, 0.4999, 0.5])
def test_layer_tangential_matches_trepat(nu):
    H = np.geomspace(1e-2, 35, 200)
    g = layer_modes(H, nu)
    gamma = ((3 - 4 * nu) * np.cosh(H) ** 2 + (1 - 2 * nu) ** 2 + H**2) / (
        (3 - 4 * nu) * np.sinh(H) * np.cosh(H) + H)
    assert_allclose(g.par, (1 - nu) / gamma, rtol=1e-9)
    assert_allclose(g.perp, np.tanh(H), rtol=1e-12)
    assert_allclose(g.z_par, -g.par_z, atol=1e-12 * np.abs(g.z_par).max())  # reciprocity


def test_layer_limits_and_no_overflow(numerics):
    nu = 0.5
    g = layer_modes(np.array([1e-3, 60.0, 1e4]), nu)
    assert g.par[0] == pytest.approx(1e-3, rel=1e-4)  # G_∥ → h/μ as k → 0
    assert_allclose(g.par[1:], 1 - nu)  # half-space beyond kh ≈ 40
    for arr in (g.par, g.perp, g.zz, g.par_z.imag):
        assert np.all(np.isfinite(arr))
    G = fourier_tensor(np.array([0.0, 1e9]), np.array([0.0, 0.0]), E, nu, 15e-3)
    mu = E / 3
    assert G[0, 0, 0].real == pytest.approx(15e-3 / mu)
    assert G[2, 2, 0].real == pytest.approx(0.0)  # incompressible layer: no uniform sinking


def test_layer_coupling_survives_incompressibility():
    # docs/physics.md §2: on a finite layer, normal–tangential coupling does not vanish at ν = 0.5
    H = np.geomspace(0.05, 20, 400)
    c = layer_modes(H, 0.5).par_z.imag
    assert np.max(np.abs(c)) > 0.05
    assert 0.3 < H[np.argmax(np.abs(c))] < 3.0  # peaks near kh ≈ 1


@pytest.mark.parametrize("nu", [0.3, 0.5])
def test_layer_real_space_matches_periodic_fourier(nu):
    """Aperiodic layer displacement (cell kernel + Hankel correction) against an FFT solve on a
    domain 40 h wide, where the bonded layer's kernel has decayed."""
    h, d, a = 1.0e-3, 25e-6, 0.5e-3
    xs = cell_centres(-a, a, d)
    X, Y = np.meshgrid(xs, xs)
    R = np.hypot(X, Y)
    p = np.where(R < a, 3e5 * np.sqrt(np.clip(1 - (R / a) ** 2, 0, None)), 0.0)
    tx = np.where(R < a, -2e5, 0.0)
    tr = TractionField(xs, xs, tx, np.zeros_like(tx), p, d, hertz_sphere(1, 1, 1, 0.3))
    xo = cell_centres(-2e-3, 2e-3, d)
    u = surface_displacement(tr, xo, xo, E, nu, h).total()

    n = int(round(40 * h / d))
    xp = (np.arange(n) - n // 2 + 0.5) * d
    P, TX = np.zeros((n, n)), np.zeros((n, n))
    i0 = int(np.argmin(np.abs(xp - xs[0])))
    P[i0:i0 + xs.size, i0:i0 + xs.size] = p
    TX[i0:i0 + xs.size, i0:i0 + xs.size] = tx
    k = 2 * np.pi * np.fft.fftfreq(n, d)
    KX, KY = np.meshgrid(k, k)
    G = fourier_tensor(KX, KY, E, nu, h)
    box = np.sinc(KX * d / (2 * np.pi)) * np.sinc(KY * d / (2 * np.pi))  # cell-uniform load
    Pt, Tt = np.fft.fft2(P), np.fft.fft2(TX)
    j0 = int(np.argmin(np.abs(xp - xo[0])))
    sl = slice(j0, j0 + xo.size)
    for c in range(3):
        ref = np.real(np.fft.ifft2((G[c, 0] * Tt + G[c, 2] * Pt) * box))[sl, sl]
        scale = np.abs(u[c]).max() if c != 1 else np.abs(u[0]).max()
        assert np.abs(u[c] - ref).max() < 0.01 * scale, c
