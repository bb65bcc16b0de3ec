"""The report's figures, each a function from loaded arrays to a matplotlib figure.

SI inside; mm, µm and MPa on the axes.  The conventions a reader relies on, in every map:
signed quantities on a diverging colour map centred on zero with symmetric limits; cells where
nothing is estimated shown grey (NaN), never as a zero; the contact outlined.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

NOT_ESTIMATED = "#d9d9d9"  # the colour of cells without an estimate


def _extent_mm(x_m: NDArray, y_m: NDArray) -> list[float]:
    d = float(x_m[1] - x_m[0])
    return [1e3 * (x_m[0] - d / 2), 1e3 * (x_m[-1] + d / 2), 1e3 * (y_m[-1] + d / 2),
            1e3 * (y_m[0] - d / 2)]


def _cmap(name: str):
    return plt.get_cmap(name).with_extremes(bad=NOT_ESTIMATED)


def _signed_map(fig, ax, data: NDArray, ext: list[float], title: str, unit: str):
    """A signed quantity on RdBu_r, zero white, limits ±max|data|; NaN grey."""
    vmax = float(np.nanmax(np.abs(data))) if np.isfinite(data).any() else 1.0
    im = ax.imshow(data, extent=ext, cmap=_cmap("RdBu_r"), vmin=-vmax, vmax=vmax,
                   interpolation="nearest")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
    return im


def _plain_map(fig, ax, data: NDArray, ext: list[float], title: str, unit: str, cmap: str):
    im = ax.imshow(data, extent=ext, cmap=_cmap(cmap), interpolation="nearest",
                   vmin=0 if np.nanmin(data) >= 0 else None)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
    return im


def _outline(ax, outline) -> None:
    """The contact's edge, ``(x_m, y_m, mask)``: the contact cells of the traction grid."""
    if outline is None:
        return
    x_m, y_m, mask = outline
    if mask.any():
        ax.contour(1e3 * x_m, 1e3 * y_m, mask.astype(float), [0.5], colors="k",
                   linewidths=0.7)


def _axes_mm(ax, first: bool) -> None:
    ax.set_xlabel("x, along sliding (mm)")
    if first:
        ax.set_ylabel("y (mm)")


def detection_overlay(frame: NDArray, x_px: NDArray, y_px: NDArray, sigma_px: NDArray,
                      pixel_size_m: float | None = None):
    """A frame with its detected dots, and the localisation precision."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 4), constrained_layout=True,
                           gridspec_kw={"width_ratios": [1.3, 1]})
    ax[0].imshow(frame, cmap="gray")
    ax[0].plot(x_px, y_px, "o", mfc="none", mec="tab:red", ms=5, mew=0.8)
    ax[0].set_title(f"frame 0: {x_px.size} dots detected (red circles)", fontsize=9)
    ax[0].set_axis_off()
    ax[1].hist(sigma_px[np.isfinite(sigma_px)], bins=40, color="tab:blue")
    ax[1].set_xlabel("localisation sd σ of a dot (px)")
    ax[1].set_ylabel("dots")
    med = float(np.nanmedian(sigma_px))
    extra = f" = {1e9 * med * pixel_size_m:.0f} nm" if pixel_size_m else ""
    ax[1].set_title(f"median σ = {med:.3f} px{extra}", fontsize=9)
    return fig


def force_log(t_s: NDArray, normal_N: NDArray, tangential_N: NDArray,
              window_s: tuple[float, float] | None, tangential_mean_N: float | None = None):
    """F_T(t) and F_N(t) of the force log, the steady-sliding window shaded."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True, constrained_layout=True)
    for a, f, name in ((ax[0], tangential_N, "tangential force F_T (N)"),
                       (ax[1], normal_N, "normal force F_N (N)")):
        a.plot(t_s, f, color="tab:blue", lw=0.9)
        if window_s is not None:
            a.axvspan(*window_s, color="tab:green", alpha=0.15,
                      label=f"steady window {window_s[0]:.3g}–{window_s[1]:.3g} s")
        a.set_ylabel(name)
        a.grid(alpha=0.3)
    if tangential_mean_N is not None and window_s is not None:
        ax[0].hlines(tangential_mean_N, *window_s, colors="k", lw=0.9,
                     label=f"mean F_T = {tangential_mean_N:.4g} N")
    ax[0].legend(fontsize=7, loc="lower right")
    ax[1].set_xlabel("time (s)")
    return fig


def displacement_maps(x_m, y_m, ux_m, uy_m, sigma_m, outline=None, tracks=None):
    """u_x, u_y (µm, zero-centred), the marker tracks' mean displacement as arrows, and the
    standard error; cells without data grey.

    ``tracks`` is ``(x_m, y_m, ux_m, uy_m)`` of each marker track (its mean position and
    steady displacement), ``outline`` the contact's cells ``(x_m, y_m, mask)``.
    """
    fig, ax = plt.subplots(2, 2, figsize=(11, 9), constrained_layout=True)
    ext = _extent_mm(x_m, y_m)
    _signed_map(fig, ax[0, 0], 1e6 * ux_m, ext, "u_x, along sliding", "µm")
    _signed_map(fig, ax[0, 1], 1e6 * uy_m, ext, "u_y", "µm")
    _plain_map(fig, ax[1, 1], 1e6 * sigma_m, ext, "standard error of a cell", "µm", "viridis")
    a = ax[1, 0]
    if tracks is not None and len(tracks[0]):
        tx, ty, tux, tuy = (np.asarray(v, float) for v in tracks)
        mag = np.hypot(tux, tuy)
        q = a.quiver(1e3 * tx, 1e3 * ty, 1e6 * tux, 1e6 * tuy, 1e6 * mag, cmap="viridis",
                     angles="xy", pivot="tail")
        fig.colorbar(q, ax=a, shrink=0.8, label="|u| (µm)")
        a.set_xlim(ext[0], ext[1])
        a.set_ylim(ext[2], ext[3])
        a.set_aspect("equal")
    a.set_title("marker tracks: mean steady displacement (arrows, not to the axes' scale)",
                fontsize=9)
    for k, axis in enumerate(ax.ravel()):
        _outline(axis, outline)
        _axes_mm(axis, k % 2 == 0)
    return fig


def stress_maps(x_m, y_m, shear_x_Pa, pressure_Pa, shear_x_sd_Pa, support_mask,
                outline=None, pressure_source: str = "", data_cells=None):
    """τ_x on the rubber (zero-centred), the pressure (labelled by its source) and the
    shear's posterior sd (MPa); grey where no traction was estimated; the contact outlined;
    on the sd map, the cells that hold displacement data (``data_cells``: x_m, y_m)."""
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    ext = _extent_mm(x_m, y_m)
    out = ~np.asarray(support_mask, bool)
    shear = np.where(out, np.nan, 1e-6 * shear_x_Pa)
    sd = np.where(out, np.nan, 1e-6 * shear_x_sd_Pa)
    _signed_map(fig, ax[0], shear, ext, "shear τ_x of the lens on the rubber", "MPa")
    title = "pressure p" + (f" — {pressure_source}" if pressure_source else "")
    _plain_map(fig, ax[1], 1e-6 * pressure_Pa, ext, title, "MPa", "magma")
    _plain_map(fig, ax[2], sd, ext, "posterior sd of τ_x (dots: cells with data)", "MPa",
               "viridis")
    if data_cells is not None and len(data_cells[0]):
        ax[2].plot(1e3 * np.asarray(data_cells[0]), 1e3 * np.asarray(data_cells[1]), ",",
                   color="w", alpha=0.6)
        ax[2].set_xlim(ext[0], ext[1])
        ax[2].set_ylim(ext[2], ext[3])
    for k, a in enumerate(ax):
        _outline(a, outline)
        _axes_mm(a, k == 0)
    return fig


def stress_profiles(x_m, y_m, shear_x_Pa, shear_x_sd_Pa, pressure_Pa, support_mask,
                    truth=None, truth_origin_m=(0.0, 0.0)):
    """Profiles through the contact centre, along and across sliding: τ = −τ_x with ±2
    posterior sd where it was estimated, p, and the truth on a synthetic scene (``truth``:
    ``x_m``, ``y_m``, ``shear_x_Pa``, ``pressure_Pa`` on its own grid, in the field's frame,
    whose point ``truth_origin_m`` is the maps' origin)."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
    iy, ix = int(np.argmin(np.abs(y_m))), int(np.argmin(np.abs(x_m)))
    keep = np.asarray(support_mask, bool)
    for k, (a, coord, sl, name) in enumerate((
            (ax[0], x_m, np.s_[iy, :], "x, along sliding, through the centre (mm)"),
            (ax[1], y_m, np.s_[:, ix], "y, across sliding, through the centre (mm)"))):
        c = 1e3 * coord
        tau = np.where(keep[sl], -1e-6 * shear_x_Pa[sl], np.nan)
        sd = 1e-6 * shear_x_sd_Pa[sl]
        a.plot(c, tau, color="tab:blue", label="τ = −τ_x, inverted")
        a.fill_between(c, tau - 2 * sd, tau + 2 * sd, color="tab:blue", alpha=0.25,
                       label="±2 posterior sd")
        a.plot(c, 1e-6 * pressure_Pa[sl], color="tab:red", label="p")
        if truth is not None:
            tx = np.asarray(truth["x_m"]) - truth_origin_m[0]
            ty = np.asarray(truth["y_m"]) - truth_origin_m[1]
            tsl = (np.s_[int(np.argmin(np.abs(ty))), :] if k == 0
                   else np.s_[:, int(np.argmin(np.abs(tx)))])
            tc = 1e3 * (tx if k == 0 else ty)
            a.plot(tc, -1e-6 * np.asarray(truth["shear_x_Pa"])[tsl], "k--", lw=0.9,
                   label="τ, truth")
            a.plot(tc, 1e-6 * np.asarray(truth["pressure_Pa"])[tsl], ":", color="tab:red",
                   lw=0.9, label="p, truth")
        a.set_xlabel(name)
        a.set_ylabel("stress (MPa)")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    return fig


def shear_pressure_scatter(shear_x_Pa, pressure_Pa, mask, law: dict | None):
    """τ against p over the fit region, with the fitted line and its 95 % confidence band
    over the fitted pressures only (no extrapolation)."""
    fig, ax = plt.subplots(figsize=(5.5, 4.2), constrained_layout=True)
    p_fit = pressure_Pa[mask]
    ax.plot(1e-6 * p_fit, -1e-6 * shear_x_Pa[mask], ".", ms=2, alpha=0.5,
            label="cells of the fit region")
    if law and p_fit.size:
        p = np.linspace(float(p_fit.min()), float(p_fit.max()), 60)
        t0, s0, b, sb = law["tau0_Pa"], law["tau0_sd_Pa"], law["slope"], law["slope_sd"]
        rho = law.get("correlation") or 0.0
        sd = np.sqrt(np.maximum(s0**2 + (p * sb) ** 2 + 2 * rho * p * s0 * sb, 0.0))
        line = t0 + b * p
        ax.plot(1e-6 * p, 1e-6 * line, "k-",
                label=f"τ = τ0 + α p: τ0 = {t0 / 1e6:.4f} ± {s0 / 1e6:.4f} MPa, "
                      f"α = {b:.3f} ± {sb:.3f}")
        ax.fill_between(1e-6 * p, 1e-6 * (line - 1.96 * sd), 1e-6 * (line + 1.96 * sd),
                        color="k", alpha=0.2, label="95 % band of the line")
        ax.legend(fontsize=7)
    ax.set_xlabel("local pressure p (MPa)")
    ax.set_ylabel("local shear τ (MPa)")
    ax.grid(alpha=0.3)
    return fig


def stretch_law(x_m, y_m, stretch, shear_x_Pa, contact_mask, law: dict, outline=None):
    """The rubber surface's area stretch J_s over the contact (grey outside it), and τ
    against J_s over the law's fit region with the fitted line τ = τ1 + β (J_s − 1)."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    ext = _extent_mm(x_m, y_m)
    inside = np.asarray(contact_mask, bool)
    js = np.where(inside, stretch, np.nan)
    # about 1 (unstretched, white), the limits ±max|J_s − 1|; outside the contact grey
    half = float(np.nanmax(np.abs(js - 1))) if np.isfinite(js).any() else 0.1
    im = ax[0].imshow(js, extent=ext, cmap=_cmap("RdBu_r"), vmin=1 - half, vmax=1 + half,
                      interpolation="nearest")
    fig.colorbar(im, ax=ax[0], shrink=0.8, label="J_s (1: unstretched)")
    ax[0].set_title("area stretch J_s of the rubber surface", fontsize=9)
    _outline(ax[0], outline)
    _axes_mm(ax[0], True)
    X, Y = np.meshgrid(x_m, y_m)
    fit = inside & (np.hypot(X, Y) <= law["region_radius_m"])
    j = stretch[fit]
    ax[1].plot(j, -1e-6 * shear_x_Pa[fit], ".", ms=2, alpha=0.5, label="cells of the fit region")
    if j.size:
        jj = np.linspace(float(j.min()), float(j.max()), 40)
        ax[1].plot(jj, 1e-6 * (law["tau1_Pa"] + law["slope_Pa"] * (jj - 1)), "k-",
                   label=f"τ = τ1 + β (J_s − 1): τ1 = {law['tau1_Pa'] / 1e6:.4f} ± "
                         f"{law['tau1_sd_Pa'] / 1e6:.4f} MPa, β = {law['slope_Pa'] / 1e6:.3f} "
                         f"± {law['slope_sd_Pa'] / 1e6:.3f} MPa")
        ax[1].legend(fontsize=7)
    ax[1].set_xlabel("local area stretch J_s")
    ax[1].set_ylabel("local shear τ (MPa)")
    ax[1].grid(alpha=0.3)
    return fig


def contact_maps(x_m, y_m, height_m, pressure_Pa):
    """Height and pressure of a contact-model solution (2-D or a 1-D profile)."""
    if height_m.ndim == 1:
        fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
        ax.plot(1e6 * x_m, 1e9 * height_m, label="height (nm)")
        ax2 = ax.twinx()
        ax2.plot(1e6 * x_m, 1e-6 * pressure_Pa, color="tab:red", label="p (MPa)")
        ax.set_xlabel("x, along sliding (µm)")
        ax.set_ylabel("height of the rigid surface (nm)")
        ax2.set_ylabel("contact pressure p (MPa)")
        return fig
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    d = float(x_m[1] - x_m[0])
    ext = [1e6 * (x_m[0] - d / 2), 1e6 * (x_m[-1] + d / 2), 1e6 * (y_m[-1] + d / 2),
           1e6 * (y_m[0] - d / 2)]
    for a, data, title, unit, cmap in (
            (ax[0], 1e9 * height_m, "height of the rigid surface", "nm", "gray"),
            (ax[1], 1e-6 * pressure_Pa, "contact pressure", "MPa", "magma")):
        im = a.imshow(data, extent=ext, cmap=cmap)
        a.set_title(title, fontsize=9)
        a.set_xlabel("x, along sliding (µm)")
        fig.colorbar(im, ax=a, shrink=0.8, label=unit)
    ax[0].set_ylabel("y (µm)")
    return fig


__all__ = ["NOT_ESTIMATED", "contact_maps", "detection_overlay", "displacement_maps",
           "force_log", "shear_pressure_scatter", "stress_maps", "stress_profiles"]
