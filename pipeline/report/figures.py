"""The report's figures, each a function from loaded arrays to a matplotlib figure (SI inside,
µm, mm and MPa on the axes)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402


def _extent_mm(x_m: NDArray, y_m: NDArray) -> list[float]:
    d = float(x_m[1] - x_m[0])
    return [1e3 * (x_m[0] - d / 2), 1e3 * (x_m[-1] + d / 2), 1e3 * (y_m[-1] + d / 2),
            1e3 * (y_m[0] - d / 2)]


def detection_overlay(frame: NDArray, x_px: NDArray, y_px: NDArray, sigma_px: NDArray):
    """A frame with its detected dots, and the localisation precision."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 4), constrained_layout=True,
                           gridspec_kw={"width_ratios": [1.3, 1]})
    ax[0].imshow(frame, cmap="gray")
    ax[0].plot(x_px, y_px, "o", mfc="none", mec="tab:red", ms=5, mew=0.8)
    ax[0].set_title(f"frame 0: {x_px.size} dots detected", fontsize=9)
    ax[0].set_axis_off()
    ax[1].hist(sigma_px[np.isfinite(sigma_px)], bins=40, color="tab:blue")
    ax[1].set_xlabel("localisation sd σ (px)")
    ax[1].set_ylabel("dots")
    ax[1].set_title(f"median σ = {np.nanmedian(sigma_px):.3f} px", fontsize=9)
    return fig


def displacement_maps(x_m, y_m, ux_m, uy_m, sigma_m):
    """u_x, u_y and the standard error (µm) of the displacement field; empty cells white."""
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    ext = _extent_mm(x_m, y_m)
    for a, data, title, cmap in ((ax[0], ux_m, "u_x (µm)", "RdBu_r"),
                                 (ax[1], uy_m, "u_y (µm)", "RdBu_r"),
                                 (ax[2], sigma_m, "standard error (µm)", "viridis")):
        im = a.imshow(1e6 * data, extent=ext, cmap=cmap, interpolation="nearest")
        a.set_title(title, fontsize=9)
        a.set_xlabel("x (mm)")
        fig.colorbar(im, ax=a, shrink=0.8)
    ax[0].set_ylabel("y (mm)")
    return fig


def stress_maps(x_m, y_m, shear_x_Pa, pressure_Pa, shear_x_sd_Pa, contact_mask):
    """τ_x, p and sd(τ_x) maps (MPa), with the contact outline."""
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    ext = _extent_mm(x_m, y_m)
    for a, data, title, cmap in ((ax[0], shear_x_Pa, "shear τ_x on the rubber (MPa)", "RdBu_r"),
                                 (ax[1], pressure_Pa, "pressure p (MPa)", "magma"),
                                 (ax[2], shear_x_sd_Pa, "posterior sd of τ_x (MPa)", "viridis")):
        im = a.imshow(1e-6 * data, extent=ext, cmap=cmap, interpolation="nearest")
        a.contour(1e3 * x_m, 1e3 * y_m, contact_mask.astype(float), [0.5], colors="k",
                  linewidths=0.6)
        a.set_title(title, fontsize=9)
        a.set_xlabel("x (mm)")
        fig.colorbar(im, ax=a, shrink=0.8)
    ax[0].set_ylabel("y (mm)")
    return fig


def stress_profiles(x_m, y_m, shear_x_Pa, shear_x_sd_Pa, pressure_Pa):
    """Profiles through the contact centre, along and across sliding, with ±2 sd."""
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    iy, ix = int(np.argmin(np.abs(y_m))), int(np.argmin(np.abs(x_m)))
    for a, coord, tau, sd, p, name in (
            (ax[0], x_m, shear_x_Pa[iy], shear_x_sd_Pa[iy], pressure_Pa[iy], "x (along sliding)"),
            (ax[1], y_m, shear_x_Pa[:, ix], shear_x_sd_Pa[:, ix], pressure_Pa[:, ix],
             "y (across sliding)")):
        c = 1e3 * coord
        a.plot(c, -1e-6 * tau, color="tab:blue", label="τ = −τ_x")
        a.fill_between(c, -1e-6 * (tau + 2 * sd), -1e-6 * (tau - 2 * sd), color="tab:blue",
                       alpha=0.25, label="±2 sd")
        a.plot(c, 1e-6 * p, color="tab:red", label="p")
        a.set_xlabel(f"{name} (mm)")
        a.set_ylabel("MPa")
        a.legend(fontsize=7)
    return fig


def shear_pressure_scatter(shear_x_Pa, pressure_Pa, mask, law: dict | None):
    """τ against p over the fit region, with the fitted line."""
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    ax.plot(1e-6 * pressure_Pa[mask], -1e-6 * shear_x_Pa[mask], ".", ms=2, alpha=0.5)
    if law:
        p = np.linspace(0, float(pressure_Pa[mask].max()), 50)
        ax.plot(1e-6 * p, 1e-6 * (law["tau0_Pa"] + law["slope"] * p), "k-",
                label=f"τ0 = {law['tau0_Pa'] / 1e6:.3f} ± {law['tau0_sd_Pa'] / 1e6:.3f} MPa, "
                      f"dτ/dp = {law['slope']:.3f} ± {law['slope_sd']:.3f}")
        ax.legend(fontsize=7)
    ax.set_xlabel("local pressure p (MPa)")
    ax.set_ylabel("local shear τ (MPa)")
    return fig


def contact_maps(x_m, y_m, height_m, pressure_Pa):
    """Height and pressure of a contact-model solution (2-D or a 1-D profile)."""
    if height_m.ndim == 1:
        fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
        ax.plot(1e6 * x_m, 1e9 * height_m, label="height (nm)")
        ax2 = ax.twinx()
        ax2.plot(1e6 * x_m, 1e-6 * pressure_Pa, color="tab:red", label="p (MPa)")
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("height (nm)")
        ax2.set_ylabel("p (MPa)")
        return fig
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    d = float(x_m[1] - x_m[0])
    ext = [1e6 * (x_m[0] - d / 2), 1e6 * (x_m[-1] + d / 2), 1e6 * (y_m[-1] + d / 2),
           1e6 * (y_m[0] - d / 2)]
    for a, data, title, cmap in ((ax[0], 1e9 * height_m, "height (nm)", "gray"),
                                 (ax[1], 1e-6 * pressure_Pa, "pressure (MPa)", "magma")):
        im = a.imshow(data, extent=ext, cmap=cmap)
        a.set_title(title, fontsize=9)
        a.set_xlabel("x (µm)")
        fig.colorbar(im, ax=a, shrink=0.8)
    return fig


__all__ = ["contact_maps", "detection_overlay", "displacement_maps", "shear_pressure_scatter",
           "stress_maps", "stress_profiles"]
