"""Surface Green's tensors of an elastic half-space and of a layer bonded to a rigid base.

Conventions (docs/physics.md §2): traction components (t_x, t_y, p) act on the surface of the
rubber, p > 0 pressing into it; displacements (u_x, u_y, u_z) with u_z > 0 into the body
(indentation).  Fourier convention ũ(k) = ∫ u(x) e^{-ik·x} dx, and in Fourier space
ũ_i = G_ij(k) t̃_j.  Shear modulus μ = E / (2(1 + ν)); every formula is regular at ν = 0.5.

Three things live here:

- :func:`fourier_tensor`: G(k) of the half-space (Boussinesq–Cerruti) or of a bonded layer of
  thickness h.  The layer's in-plane/normal (plane-strain) part is solved per wavenumber on a
  basis of e^{-kz} and e^{-k(h-z)} modes, which never overflows, and the antiplane part is
  tanh(kh)/(μk); the layer reduces to the half-space for kh ≳ 40.
- :func:`halfspace_cell_kernel`: the exact real-space displacement at a point caused by a
  uniform traction on a rectangular cell (closed-form integrals of the point-force solution),
  for aperiodic convolutions.
- :func:`layer_correction_kernel`: the smooth difference between the layer's and the half-
  space's real-space point-force responses, by Hankel transforms of G_layer − G_half-space.
  Added to the half-space cell kernel, it gives the layer's aperiodic kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import integrate, interpolate, special

_HALFSPACE_KH = 40.0  # beyond this e^{-kh} < 5e-18: the layer is a half-space


@dataclass(frozen=True)
class Modes:
    """Dimensionless surface compliances g of one wavenumber: G = g / (μ k).

    ``par`` (along k̂), ``perp`` (across k̂), ``zz`` (normal), ``par_z`` (ũ_∥ from p̃, purely
    imaginary) and ``z_par`` (ũ_z from t̃_∥, purely imaginary; = −par_z by reciprocity).
    """

    par: NDArray[np.float64]
    perp: NDArray[np.float64]
    zz: NDArray[np.float64]
    par_z: NDArray[np.complex128]
    z_par: NDArray[np.complex128]


def halfspace_modes(shape: tuple[int, ...], nu: float) -> Modes:
    """Half-space compliances (Boussinesq–Cerruti), independent of k once scaled by μk."""
    one = np.ones(shape)
    c = 0.5 * (1.0 - 2.0 * nu)
    return Modes(par=(1.0 - nu) * one, perp=one.copy(), zz=(1.0 - nu) * one,
                 par_z=1j * c * one, z_par=-1j * c * one)


def layer_modes(kh: ArrayLike, nu: float) -> Modes:
    """Compliances of an elastic layer of thickness h bonded to a rigid base, at wavenumber k.

    Parameters
    ----------
    kh
        Dimensionless wavenumber k·h (≥ 0), any shape.
    nu
        Poisson's ratio, −1 < ν ≤ 0.5.

    Returns
    -------
    Modes
        g such that G = g/(μk).  At kh = 0 all g vanish (G stays finite: G_∥ = G_⊥ = h/μ).
    """
    kh = np.asarray(kh, dtype=float)
    shape = kh.shape
    H = kh.ravel()
    kappa = 3.0 - 4.0 * nu
    out = halfspace_modes(H.shape, nu)
    par, zz = out.par.copy(), out.zz.copy()
    par_z, z_par = out.par_z.copy(), out.z_par.copy()
    perp = np.tanh(H)

    sel = (H < _HALFSPACE_KH) & (H > 0)
    h = H[sel]
    E = np.exp(-h)
    n = h.size
    # Unknowns (a, β, a', β') of U = i(a + βkz)e^{-kz} + i(a' + β'kζ)e^{-kζ},
    # W = (−a − κβ − βkz)e^{-kz} + (a' + κβ' + β'kζ)e^{-kζ}, ζ = h − z, with μ = k = 1.
    M = np.zeros((n, 4, 4), dtype=complex)
    M[:, 0] = np.stack([E, h * E, np.ones(n), np.zeros(n)], axis=1)  # U(h) = 0
    M[:, 1] = np.stack([-E, -(kappa + h) * E, np.ones(n), kappa * np.ones(n)], axis=1)  # W(h)=0
    M[:, 2] = 1j * np.stack(  # σ_xz(0) = −t
        [-2.0 * np.ones(n), (1.0 - kappa) * np.ones(n), 2.0 * E, (kappa - 1.0 + 2.0 * h) * E],
        axis=1,
    )
    M[:, 3] = 2.0 * np.stack(  # σ_zz(0) = −p
        [np.ones(n), (2.0 - 2.0 * nu) * np.ones(n), E, (2.0 - 2.0 * nu + h) * E], axis=1
    )
    rhs = np.zeros((n, 4, 2), dtype=complex)
    rhs[:, 2, 0] = -1.0  # unit tangential load along k
    rhs[:, 3, 1] = -1.0  # unit pressure
    c = np.linalg.solve(M, rhs)  # (n, 4, 2)
    a, b, a2, b2 = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    U0 = 1j * (a + (a2 + b2 * h[:, None]) * E[:, None])
    W0 = -a - kappa * b + (a2 + kappa * b2 + b2 * h[:, None]) * E[:, None]
    par[sel] = U0[:, 0].real
    z_par[sel] = 1j * W0[:, 0].imag
    par_z[sel] = 1j * U0[:, 1].imag
    zz[sel] = W0[:, 1].real

    zero = H == 0
    for arr in (par, zz, perp):
        arr[zero] = 0.0
    par_z[zero] = 0.0
    z_par[zero] = 0.0
    return Modes(par=par.reshape(shape), perp=perp.reshape(shape), zz=zz.reshape(shape),
                 par_z=par_z.reshape(shape), z_par=z_par.reshape(shape))


def fourier_tensor(
    kx: ArrayLike,
    ky: ArrayLike,
    youngs_modulus_Pa: float,
    poisson_ratio: float,
    thickness_m: float | None = None,
) -> NDArray[np.complex128]:
    """Surface Green's tensor G_ij(k), m³/N, shape (3, 3, *k.shape).

    Parameters
    ----------
    kx, ky
        Wavevector components, rad/m (broadcast together).
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν of the rubber.
    thickness_m
        Thickness h of a layer bonded to a rigid base; ``None`` for a half-space.

    Returns
    -------
    ndarray
        ũ_i = G_ij t̃_j with i, j over (x, y, z).  At k = 0: the half-space entries are set to
        0 (the mean is undefined; periodic FFT inversions lose it, see docs/physics.md §2), the
        layer's are the exact limits h/μ (tangential) and h/(λ + 2μ) (normal).
    """
    kx, ky = np.broadcast_arrays(np.asarray(kx, float), np.asarray(ky, float))
    E, nu = youngs_modulus_Pa, poisson_ratio
    mu = E / (2.0 * (1.0 + nu))
    k = np.hypot(kx, ky)
    zero = k == 0
    ks = np.where(zero, 1.0, k)
    if thickness_m is None:
        g = halfspace_modes(k.shape, nu)
    else:
        g = layer_modes(k * thickness_m, nu)
    scale = 1.0 / (mu * ks)
    Gpar, Gperp, Gzz = g.par * scale, g.perp * scale, g.zz * scale
    Gpz, Gzp = g.par_z * scale, g.z_par * scale
    if thickness_m is None:
        for arr in (Gpar, Gperp, Gzz, Gpz, Gzp):
            arr[zero] = 0.0
    else:
        h = thickness_m
        Gpar[zero] = h / mu
        Gperp[zero] = h / mu
        Gzz[zero] = h * (1.0 - 2.0 * nu) / (2.0 * mu * (1.0 - nu))
        Gpz[zero] = 0.0
        Gzp[zero] = 0.0
    ux, uy = kx / ks, ky / ks  # unit vector k̂ (0 at k = 0)
    G = np.zeros((3, 3, *k.shape), dtype=complex)
    G[0, 0] = Gperp + (Gpar - Gperp) * ux * ux
    G[1, 1] = Gperp + (Gpar - Gperp) * uy * uy
    G[0, 1] = G[1, 0] = (Gpar - Gperp) * ux * uy
    G[0, 2], G[1, 2] = Gpz * ux, Gpz * uy
    G[2, 0], G[2, 1] = Gzp * ux, Gzp * uy
    G[2, 2] = Gzz
    return G


# --- real space -----------------------------------------------------------------------------


def _xasinh(x: NDArray, y: NDArray) -> NDArray:
    """x·asinh(y/|x|), → 0 at x = 0 (x ln(y + r) up to a term in x alone)."""
    ax = np.abs(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = x * np.arcsinh(y / ax)
    return np.where(ax > 0, v, 0.0)


def _xatan(x: NDArray, y: NDArray) -> NDArray:
    """x·atan(y/x), → 0 at x = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        v = x * np.arctan(y / x)
    return np.where(x != 0, v, 0.0)


def _ylogr2(x: NDArray, y: NDArray) -> NDArray:
    """½ y ln(x² + y²), → 0 at the origin."""
    r2 = x * x + y * y
    with np.errstate(divide="ignore", invalid="ignore"):
        v = 0.5 * y * np.log(r2)
    return np.where(r2 > 0, v, 0.0)


def _corners(F, dx: NDArray, dy: NDArray, cx: float, cy: float) -> NDArray:
    """∫∫ f over [dx − cx/2, dx + cx/2] × [dy − cy/2, dy + cy/2] from antiderivative F."""
    x1, x2 = dx - 0.5 * cx, dx + 0.5 * cx
    y1, y2 = dy - 0.5 * cy, dy + 0.5 * cy
    return F(x2, y2) - F(x1, y2) - F(x2, y1) + F(x1, y1)


def halfspace_cell_kernel(
    dx_m: ArrayLike,
    dy_m: ArrayLike,
    cell_m: float | tuple[float, float],
    youngs_modulus_Pa: float,
    poisson_ratio: float,
) -> NDArray[np.float64]:
    """Displacement at offset (dx, dy) from the centre of a uniformly loaded rectangular cell.

    Exact integrals over the cell of the Boussinesq–Cerruti point-force solution
    K_xx = (1+ν)/(πE)[(1−ν)/r + νx²/r³], K_xy = (1+ν)/(πE) νxy/r³,
    K_zz = (1−ν²)/(πE r), K_xz = −K_zx = −(1+ν)(1−2ν)/(2πE) x/r² (x = observer − source).

    Parameters
    ----------
    dx_m, dy_m
        Offsets of the observation points from the cell centre, m (broadcast).
    cell_m
        Cell side, m, or (side along x, side along y).
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν.

    Returns
    -------
    ndarray, shape (3, 3, *offsets.shape)
        u_i (m) per unit traction j (Pa) on the cell.
    """
    dx, dy = np.broadcast_arrays(np.asarray(dx_m, float), np.asarray(dy_m, float))
    cx, cy = (cell_m, cell_m) if np.isscalar(cell_m) else cell_m
    E, nu = youngs_modulus_Pa, poisson_ratio
    inv_r = _corners(lambda x, y: _xasinh(x, y) + _xasinh(y, x), dx, dy, cx, cy)
    x2_r3 = _corners(lambda x, y: _xasinh(y, x), dx, dy, cx, cy)
    y2_r3 = inv_r - x2_r3
    xy_r3 = _corners(lambda x, y: -np.hypot(x, y), dx, dy, cx, cy)
    x_r2 = _corners(lambda x, y: _ylogr2(x, y) + _xatan(x, y), dx, dy, cx, cy)
    y_r2 = _corners(lambda x, y: _ylogr2(y, x) + _xatan(y, x), dx, dy, cx, cy)

    c_t = (1.0 + nu) / (np.pi * E)
    c_n = (1.0 - nu**2) / (np.pi * E)
    c_c = (1.0 + nu) * (1.0 - 2.0 * nu) / (2.0 * np.pi * E)
    K = np.empty((3, 3, *dx.shape))
    K[0, 0] = c_t * ((1.0 - nu) * inv_r + nu * x2_r3)
    K[1, 1] = c_t * ((1.0 - nu) * inv_r + nu * y2_r3)
    K[0, 1] = K[1, 0] = c_t * nu * xy_r3
    K[2, 2] = c_n * inv_r
    K[0, 2], K[1, 2] = -c_c * x_r2, -c_c * y_r2
    K[2, 0], K[2, 1] = c_c * x_r2, c_c * y_r2
    return K


def layer_correction_kernel(
    dx_m: ArrayLike,
    dy_m: ArrayLike,
    youngs_modulus_Pa: float,
    poisson_ratio: float,
    thickness_m: float,
    n_radii: int = 1500,
) -> NDArray[np.float64]:
    """Point-force response of a bonded layer minus that of the half-space, in real space.

    D(k) = G_layer(k) − G_half-space(k) decays like (kh)² e^{-2kh}, so its real-space form is
    smooth on the scale h and is obtained by Hankel transforms
    H_n[f](r) = (1/2π) ∫ f(k) J_n(kr) k dk on a radial table, then interpolated.

    Parameters
    ----------
    dx_m, dy_m
        Offsets observer − source, m (broadcast).
    youngs_modulus_Pa, poisson_ratio, thickness_m
        E (Pa), ν and layer thickness h (m).
    n_radii
        Points of the radial table.

    Returns
    -------
    ndarray, shape (3, 3, *offsets.shape)
        m/N: displacement per unit point force.  Multiply by a cell area for a cell kernel.
    """
    dx, dy = np.broadcast_arrays(np.asarray(dx_m, float), np.asarray(dy_m, float))
    E, nu, h = youngs_modulus_Pa, poisson_ratio, thickness_m
    mu = E / (2.0 * (1.0 + nu))
    r = np.hypot(dx, dy)
    r_max = max(float(r.max()), h) * 1.001
    radii = np.linspace(0.0, r_max, n_radii)

    s_max = 30.0  # kh beyond which D is below 1e-23 of its scale
    n_k = int(max(2001, 200.0 * r_max / h)) | 1  # resolve J_n(kr) oscillations; odd for Simpson
    kh = np.linspace(0.0, s_max, n_k)
    k = kh / h
    lay, hs = layer_modes(kh, nu), halfspace_modes(kh.shape, nu)
    # f(k)·k with G = g/(μk): the k cancels, so the integrands are finite at k = 0.
    fk_perp = (lay.perp - hs.perp) / mu
    fk_delta = ((lay.par - hs.par) - (lay.perp - hs.perp)) / mu
    fk_zz = (lay.zz - hs.zz) / mu
    fk_c = (lay.par_z - hs.par_z).imag / mu  # G_∥z = i c(k), G_z∥ = −i c(k)

    kr = np.outer(radii, k)
    j0, j1, j2 = special.j0(kr), special.j1(kr), special.jv(2, kr)

    def hankel(fk: NDArray, jn: NDArray) -> NDArray:
        return integrate.simpson(jn * fk, x=k, axis=1) / (2.0 * np.pi)

    table = {
        "h0_perp": hankel(fk_perp, j0),
        "h0_delta": hankel(fk_delta, j0),
        "h2_delta": hankel(fk_delta, j2),
        "h0_zz": hankel(fk_zz, j0),
        "h1_c": hankel(fk_c, j1),
    }
    at = {n: interpolate.CubicSpline(radii, v)(r) for n, v in table.items()}
    with np.errstate(invalid="ignore", divide="ignore"):
        cphi = np.where(r > 0, dx / r, 0.0)
        sphi = np.where(r > 0, dy / r, 0.0)
    cos2, sin2 = cphi**2 - sphi**2, 2.0 * cphi * sphi
    iso = at["h0_perp"] + 0.5 * at["h0_delta"]
    D = np.empty((3, 3, *dx.shape))
    D[0, 0] = iso - 0.5 * at["h2_delta"] * cos2
    D[1, 1] = iso + 0.5 * at["h2_delta"] * cos2
    D[0, 1] = D[1, 0] = -0.5 * at["h2_delta"] * sin2
    D[2, 2] = at["h0_zz"]
    D[0, 2], D[1, 2] = -cphi * at["h1_c"], -sphi * at["h1_c"]
    D[2, 0], D[2, 1] = cphi * at["h1_c"], sphi * at["h1_c"]
    return D


def cell_kernel(
    dx_m: ArrayLike,
    dy_m: ArrayLike,
    cell_m: float,
    youngs_modulus_Pa: float,
    poisson_ratio: float,
    thickness_m: float | None = None,
) -> NDArray[np.float64]:
    """The block's response to a uniformly loaded square cell: the exact half-space cell
    integrals (:func:`halfspace_cell_kernel`) plus, for a bonded layer of ``thickness_m``, its
    smooth correction (:func:`layer_correction_kernel`) times the cell's area.  The one kernel
    of the synthesis, the inversion and the layer model's analytic reference.

    Returns
    -------
    ndarray, shape (3, 3, *offsets.shape)
        u_i (m) per unit traction j (Pa) on the cell.
    """
    K = halfspace_cell_kernel(dx_m, dy_m, cell_m, youngs_modulus_Pa, poisson_ratio)
    if thickness_m is not None:
        K += layer_correction_kernel(dx_m, dy_m, youngs_modulus_Pa, poisson_ratio,
                                     thickness_m) * cell_m**2
    return K
