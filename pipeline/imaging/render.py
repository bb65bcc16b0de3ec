"""Image formation of marker dots: the spot model, pixel integration, noise and quantisation.

A marker is a dark disk of diameter d seen in transmitted light; the optics blur it with a
Gaussian PSF of sigma σ.  The fraction of the PSF that falls inside a disk of radius R at
distance r from its centre is exact: P(r) = F_χ²'(R²/σ²; 2, r²/σ²), the CDF of a
non-central chi-square with two degrees of freedom.  A pixel's grey level is the average over
its area (supersampled) of ``background · (1 − contrast · P)``; several dots multiply their
transmissions.  The same spot model serves the detection stage's Cramér–Rao bound.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats


@dataclass(frozen=True)
class SpotModel:
    """A blurred dark disk.

    Parameters
    ----------
    diameter_px
        Disk diameter, px.
    sigma_px
        Total Gaussian blur sigma (optics PSF and any defocus), px.
    contrast
        Relative darkening at the centre of the unblurred disk, 0–1.
    """

    diameter_px: float
    sigma_px: float
    contrast: float
    _r: NDArray = field(init=False, repr=False, compare=False)
    _p: NDArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.diameter_px <= 0 or self.sigma_px <= 0 or not 0 < self.contrast <= 1:
            raise ValueError("SpotModel needs diameter > 0, sigma > 0 and 0 < contrast <= 1")
        R, s = 0.5 * self.diameter_px, self.sigma_px
        r = np.linspace(0.0, self.support_px, 4097)
        with np.errstate(all="ignore"):
            p = stats.ncx2.cdf((R / s) ** 2, 2, (np.maximum(r, 1e-12) / s) ** 2)
        object.__setattr__(self, "_r", r)
        object.__setattr__(self, "_p", np.nan_to_num(p, nan=0.0))

    @property
    def support_px(self) -> float:
        """Radius beyond which the dot's absorption is below 1e-9 of its peak, px."""
        return 0.5 * self.diameter_px + 6.5 * self.sigma_px

    def fraction(self, r_px: ArrayLike) -> NDArray[np.float64]:
        """Fraction of the PSF inside the disk at distance ``r_px`` from its centre."""
        return np.interp(np.asarray(r_px, float), self._r, self._p, right=0.0)

    def transmission(self, r_px: ArrayLike) -> NDArray[np.float64]:
        """Intensity relative to background at distance ``r_px`` from the centre."""
        return 1.0 - self.contrast * self.fraction(r_px)


def pixel_table(model: SpotModel, supersampling: int = 8) -> tuple[NDArray, float, int]:
    """Pixel-area-integrated transmission on a fine grid of spot-to-pixel offsets.

    The box integral over a pixel is a trapezoid rule with ``4 · supersampling`` intervals per
    axis, done separably, so rendering needs one bilinear look-up per pixel instead of many
    profile evaluations per pixel.

    Returns
    -------
    table, step_px, half_width_px
        ``table[iy, ix]`` is the mean transmission over the pixel whose centre lies at offset
        (ix·step − half_width, iy·step − half_width) from the spot centre.
    """
    w = int(np.ceil(model.support_px)) + 1
    n_sub = 4 * supersampling  # table nodes per pixel
    step = 1.0 / n_sub
    half = n_sub // 2
    fine = np.arange(-(w * n_sub + half), w * n_sub + half + 1) * step
    prof = model.transmission(np.hypot(fine[:, None], fine[None, :]))
    k = np.ones(n_sub + 1)
    k[[0, -1]] = 0.5
    k /= n_sub  # trapezoid weights over one pixel, centred on a node

    def box(v: NDArray) -> NDArray:
        return np.convolve(v, k, mode="valid")

    table = np.apply_along_axis(box, 1, np.apply_along_axis(box, 0, prof))
    return table, step, float(w)


def render_spots(
    background: NDArray[np.float64],
    centers_xy_px: ArrayLike,
    model: SpotModel,
    supersampling: int = 8,
) -> NDArray[np.float64]:
    """Render dark spots onto a background image (float grey levels, not quantised).

    Parameters
    ----------
    background
        Background grey levels, shape (rows, cols).
    centers_xy_px
        Spot centres, shape (N, 2): x along columns, y along rows, pixel centres at integers.
    model
        The spot model.
    supersampling
        Sub-samples per pixel and axis for the pixel-area integration.

    Returns
    -------
    ndarray
        The image, same shape as ``background``.
    """
    centers = np.asarray(centers_xy_px, float).reshape(-1, 2)
    flat, log_t = _log_transmission(background.shape, centers,
                                    *pixel_table(model, supersampling))
    rows, cols = background.shape
    total = np.bincount(flat, weights=log_t, minlength=rows * cols)
    return background * np.exp(total).reshape(rows, cols)


#: Step of the diameters and blurs of :func:`render_dots`, px: dots are rendered with the
#: spot model of the nearest node (a 2 px dot is off by at most 1 % of its size).
DOT_STEP_PX = 0.05


def render_dots(
    background: NDArray[np.float64],
    centers_xy_px: ArrayLike,
    diameter_px: ArrayLike,
    sigma_px: ArrayLike,
    contrast: float,
    supersampling: int = 8,
) -> NDArray[np.float64]:
    """Render dark spots that differ in diameter and blur (one value each per spot).

    Spots are grouped on a grid of :data:`DOT_STEP_PX` in diameter and blur; each group uses
    its spot model's pixel table (kept between calls), and the transmissions of all groups
    multiply, as in :func:`render_spots`.

    Parameters
    ----------
    background
        Background grey levels, shape (rows, cols).
    centers_xy_px
        Spot centres, (N, 2), px.
    diameter_px, sigma_px
        Each spot's disk diameter and total Gaussian blur sigma, (N,), px.
    contrast
        Relative darkening at the centre of an unblurred disk.
    supersampling
        Sub-samples per pixel and axis for the pixel-area integration.
    """
    centers = np.asarray(centers_xy_px, float).reshape(-1, 2)
    n = len(centers)
    d = np.broadcast_to(np.asarray(diameter_px, float), (n,))
    sg = np.broadcast_to(np.asarray(sigma_px, float), (n,))
    kd = np.maximum(np.rint(d / DOT_STEP_PX), 1).astype(np.int64)
    ks = np.maximum(np.rint(sg / DOT_STEP_PX), 1).astype(np.int64)
    rows, cols = background.shape
    total = np.zeros(rows * cols)
    keys = np.unique(np.column_stack([kd, ks]), axis=0) if n else np.zeros((0, 2), np.int64)
    for a, b in keys:
        sel = (kd == a) & (ks == b)
        flat, log_t = _log_transmission(background.shape, centers[sel],
                                        *_table(int(a), int(b), float(contrast), supersampling))
        total += np.bincount(flat, weights=log_t, minlength=rows * cols)
    return background * np.exp(total).reshape(rows, cols)


@functools.lru_cache(maxsize=512)
def _table(d_steps: int, s_steps: int, contrast: float,
           supersampling: int) -> tuple[NDArray, float, float]:
    model = SpotModel(d_steps * DOT_STEP_PX, s_steps * DOT_STEP_PX, contrast)
    return pixel_table(model, supersampling)


def _log_transmission(shape: tuple[int, int], centers: NDArray, table: NDArray, step: float,
                      half: float) -> tuple[NDArray, NDArray]:
    """Flat pixel indices and log-transmissions of every pixel of every spot's patch."""
    rows, cols = shape
    w = int(half)
    offs = np.arange(-w, w + 1)
    ix = np.round(centers[:, 0]).astype(int)
    iy = np.round(centers[:, 1]).astype(int)
    px = ix[:, None] + offs[None, :]  # (n, P) pixel columns of each spot's patch
    py = iy[:, None] + offs[None, :]
    # fractional table coordinates of every pixel of every patch
    tx = ((px - centers[:, :1]) + half) / step
    ty = ((py - centers[:, 1:]) + half) / step
    n_t = table.shape[0]
    x0 = np.clip(np.floor(tx).astype(int), 0, n_t - 2)
    y0 = np.clip(np.floor(ty).astype(int), 0, n_t - 2)
    fx, fy = tx - x0, ty - y0
    Y0, X0 = y0[:, :, None], x0[:, None, :]
    FY, FX = fy[:, :, None], fx[:, None, :]
    t = ((1 - FY) * ((1 - FX) * table[Y0, X0] + FX * table[Y0, X0 + 1])
         + FY * ((1 - FX) * table[Y0 + 1, X0] + FX * table[Y0 + 1, X0 + 1]))
    inside = ((px >= 0) & (px < cols))[:, None, :] & ((py >= 0) & (py < rows))[:, :, None]
    flat = (py[:, :, None] * cols + px[:, None, :])[inside]
    return flat, np.log(t[inside])


def add_noise(
    image: NDArray[np.float64],
    rng: np.random.Generator,
    full_scale: float,
    full_well_electrons: float | None = None,
    read_noise_DN: float | None = None,
) -> NDArray[np.float64]:
    """Shot noise (Poisson on electrons) and read noise (Gaussian, DN), each only if given.

    Parameters
    ----------
    image
        Noise-free grey levels, DN.
    rng
        Random generator (seeded by the caller).
    full_scale
        Grey level of the full well, DN (2**bits − 1).
    full_well_electrons
        Electrons at ``full_scale``; ``None`` for no shot noise.
    read_noise_DN
        Standard deviation of the read noise, DN; ``None`` for none.
    """
    out = image
    if full_well_electrons is not None:
        gain = full_well_electrons / full_scale  # electrons per DN
        out = rng.poisson(np.clip(out, 0, None) * gain) / gain
    if read_noise_DN is not None and read_noise_DN > 0:
        out = out + rng.normal(0.0, read_noise_DN, size=out.shape)
    return out


def quantize(image: NDArray[np.float64], bit_depth: int) -> NDArray[np.unsignedinteger]:
    """Round and clip grey levels to ``0 … 2**bit_depth − 1`` (8 to 16 bits), in the integer
    type a camera writes them in: uint8 for 8 bits, uint16 for 9 to 16 (a 12-bit camera's
    data sit in a 16-bit file and saturate at 4095)."""
    if not 8 <= bit_depth <= 16:
        raise ValueError(f"bit_depth must be 8 to 16, got {bit_depth}")
    dtype = np.uint8 if bit_depth == 8 else np.uint16
    top = 2**bit_depth - 1
    return np.clip(np.rint(image), 0, top).astype(dtype)
