"""The ``draft`` path: Fourier division (FTTC-like) of a binned, hole-filled field, λ by the
shared rule; periodic, so the net force is restored from the force log when one is given."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft

from pipeline.errors import InputError
from pipeline.inversion.krylov import choose_lambda
from pipeline.inversion.operators import traction_grid
from pipeline.inversion.shear import _data_mask
from pipeline.mechanics.greens import fourier_tensor


def bin_field(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray, factor: int
              ) -> tuple[NDArray, NDArray, NDArray]:
    """Inverse-variance means of the field over ``factor`` × ``factor`` blocks (NaN where a
    block holds no data), and their standard errors."""
    data = _data_mask(ux_m, uy_m, sigma_m)
    ny, nx = ux_m.shape[0] // factor, ux_m.shape[1] // factor

    def blocks(a):
        return a[:ny * factor, :nx * factor].reshape(ny, factor, nx, factor).sum(axis=(1, 3))

    w = np.where(data, 1.0 / np.where(data, sigma_m, 1.0) ** 2, 0.0)
    ws = blocks(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        bx = np.where(ws > 0, blocks(w * np.where(data, ux_m, 0.0)) / ws, np.nan)
        by = np.where(ws > 0, blocks(w * np.where(data, uy_m, 0.0)) / ws, np.nan)
        bs = np.where(ws > 0, 1.0 / np.sqrt(ws), np.nan)
    return bx, by, bs


def _fill(x_m: NDArray, y_m: NDArray, a: NDArray) -> NDArray:
    """Fill NaN cells by linear interpolation (nearest value outside the data's hull)."""
    from scipy.interpolate import griddata

    good = np.isfinite(a)
    if good.all():
        return a
    X, Y = np.meshgrid(x_m, y_m)
    pts = np.column_stack([X[good], Y[good]])
    out = griddata(pts, a[good], (X, Y), method="linear")
    hole = ~np.isfinite(out)
    if hole.any():
        out[hole] = griddata(pts, a[good], (X[hole], Y[hole]), method="nearest")
    return out


@dataclass(frozen=True)
class FourierShear:
    """Result of :func:`fourier_shear` (the ``draft`` path), on the traction grid.

    ``shear_*_sd_Pa`` is the Bayesian posterior sd of the periodic Tikhonov problem with the
    median block noise — spatially uniform, ignoring the filled holes' lack of data."""

    x_m: NDArray
    y_m: NDArray
    shear_x_Pa: NDArray
    shear_y_Pa: NDArray
    shear_x_sd_Pa: NDArray
    shear_y_sd_Pa: NDArray
    lam: float
    lam_rule: str
    friction_force_N: NDArray
    force_correction_N: NDArray
    filled_fraction: float
    wall_time_s: float
    noise_scale: float = 1.0


def fourier_shear(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray,
                  support: NDArray[np.bool_], factor: int, youngs_modulus_Pa: float,
                  poisson_ratio: float, thickness_m: float | None = None,
                  friction_force_N: tuple[float | None, float | None] | None = None
                  ) -> FourierShear:
    """Quick-look shear by Fourier division (FTTC-like), λ by the discrepancy principle
    (maximum likelihood of λ and a noise scale where it cannot be met).

    The field is binned onto the traction grid, holes are filled by interpolation, and
    t̃ = G u / (G² + λ) per wavevector along and across k (where the Green's tensor is
    diagonal).  Periodic: the mean traction over the field is zero by construction, so the
    tractions kept on the support miss part of the friction force (by about the ratio of
    contact to field area).  With ``friction_force_N`` the missing part is spread uniformly
    over the support and reported as ``force_correction_N``.
    """
    t0 = time.perf_counter()
    if not _data_mask(ux_m, uy_m, sigma_m).any():
        raise InputError("the displacement field has no cell with data")
    xc, yc = traction_grid(x_m, y_m, factor)
    bx, by, bs = bin_field(ux_m, uy_m, sigma_m, factor)
    filled = float(np.mean(~np.isfinite(bx)))
    fx, fy = _fill(xc, yc, bx), _fill(xc, yc, by)
    fx, fy = fx - fx.mean(), fy - fy.mean()
    D = float(xc[1] - xc[0])
    ny, nx = fx.shape
    kx = 2 * np.pi * sfft.rfftfreq(nx, D)
    ky = 2 * np.pi * sfft.fftfreq(ny, D)
    KX, KY = np.meshgrid(kx, ky)
    G = fourier_tensor(KX, KY, youngs_modulus_Pa, poisson_ratio, thickness_m)
    k = np.hypot(KX, KY)
    ks = np.where(k > 0, k, 1.0)
    cx, cy = KX / ks, KY / ks
    g_par = (G[0, 0] * cx * cx + 2 * G[0, 1] * cx * cy + G[1, 1] * cy * cy).real
    g_perp = (G[0, 0] * cy * cy - 2 * G[0, 1] * cx * cy + G[1, 1] * cx * cx).real
    g_par[k == 0], g_perp[k == 0] = 0.0, 0.0  # the mean is the free offset
    Ux, Uy = sfft.rfft2(fx, norm="ortho"), sfft.rfft2(fy, norm="ortho")
    u_par, u_perp = cx * Ux + cy * Uy, -cy * Ux + cx * Uy
    # rfft holds the modes 1 ≤ kx < nx/2 twice over the full spectrum
    mult = np.full(kx.shape, 2.0)
    mult[0] = 1.0
    if nx % 2 == 0:
        mult[-1] = 1.0
    mult = np.broadcast_to(mult, KX.shape).copy()
    mult[k == 0] = 0.0  # the mean is the offset, not a datum (and would make GCV degenerate)
    g2 = np.stack([g_par**2, g_perp**2])
    e2 = np.stack([np.abs(u_par) ** 2, np.abs(u_perp) ** 2]) * mult
    m = 2 * (nx * ny - 1)

    def gcv(ll):
        lam = np.exp(ll)
        f = lam / (g2 + lam)
        return float(np.sum(f * f * e2)) / max(float(np.sum(f * mult)), 1e-300) ** 2 * m

    def misfit(ll):
        f = lam_filter(np.exp(ll))
        return float(np.sum(f * f * e2))

    def lam_filter(lam):
        return lam / (g2 + lam)

    scale = float(np.max(g2))
    s2 = float(np.nanmedian(bs**2))  # noise variance of a traction-grid cell
    def likelihood(ll):  # per mode u ~ N(0, S² (1 + g²/λ)), S² profiled out
        lam = np.exp(ll)
        S2 = float(np.sum(lam_filter(lam) * e2)) / m
        return (0.5 * (m * np.log(max(S2, 1e-300))
                       + float(np.sum(mult * np.log1p(g2 / lam)))), S2 / s2)

    # the discrepancy principle as the accurate path; maximum likelihood (coarser grid) where
    # it cannot be met
    lam, rule, noise_scale = choose_lambda(misfit, gcv, m * s2, np.log(scale) + np.log(1e-12),
                                           np.log(scale), grid_points=97, xtol=1e-3,
                                           likelihood=likelihood)
    s2 *= noise_scale**2  # the noise the data show, where the rule had to find it
    t_par, t_perp = g_par * u_par / (g_par**2 + lam), g_perp * u_perp / (g_perp**2 + lam)
    Tx, Ty = cx * t_par - cy * t_perp, cy * t_par + cx * t_perp
    tx = sfft.irfft2(Tx, (ny, nx), norm="ortho")
    ty = sfft.irfft2(Ty, (ny, nx), norm="ortho")
    # posterior: per mode σ̄²/(g² + λ), uniform in space; per cell the mean over the modes
    v_par, v_perp = s2 / (g_par**2 + lam), s2 / (g_perp**2 + lam)
    n_modes = float(mult.sum()) + 1.0
    var_x = float(np.sum(mult * (cx * cx * v_par + cy * cy * v_perp))) / n_modes
    var_y = float(np.sum(mult * (cy * cy * v_par + cx * cx * v_perp))) / n_modes
    tx, ty = np.where(support, tx, 0.0), np.where(support, ty, 0.0)
    dA = D * D
    F = np.array([tx.sum(), ty.sum()]) * dA
    corr = np.zeros(2)
    if friction_force_N is not None:
        corr = np.array([0.0 if f is None else f - F[c]
                         for c, f in enumerate(friction_force_N)])
        a = support.sum() * dA
        tx = np.where(support, tx + corr[0] / a, 0.0)
        ty = np.where(support, ty + corr[1] / a, 0.0)
        F = F + corr
    return FourierShear(x_m=xc, y_m=yc, shear_x_Pa=tx, shear_y_Pa=ty,
                        shear_x_sd_Pa=np.where(support, np.sqrt(var_x), np.nan),
                        shear_y_sd_Pa=np.where(support, np.sqrt(var_y), np.nan),
                        lam=lam / scale, lam_rule=rule, friction_force_N=F, force_correction_N=corr,
                        filled_fraction=filled, wall_time_s=time.perf_counter() - t0,
                        noise_scale=noise_scale)
