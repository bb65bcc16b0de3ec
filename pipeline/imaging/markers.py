"""Marker detection with sub-pixel precision.

Per frame:

1. **Noise** — the frame's own noise, from the median absolute difference of neighbouring
   pixels (robust to the sparse dots and to smooth illumination).
2. **Background** — a morphological closing removes the dark dots, a Gaussian smooths it;
   the *darkness* ``background − image`` is flat whatever the illumination.
3. **Candidates** — local maxima of the darkness filtered by a Gaussian matched to the dot, above
   ``threshold_snr`` times the filtered noise.  Thresholds come from the frame's own noise, so
   8- and 16-bit, dim and bright stacks need no re-tuning.
4. **Sub-pixel fit** — a pixel-integrated Gaussian (erf differences) on a background plane
   (a level and two slopes), fitted by Levenberg–Marquardt on the raw grey levels of a small
   window, vectorised over all dots of the frame.  The fit gives each dot's covariance, hence
   ``sigma_px``.  The plane, not a constant: a background that changes across the window
   pulls a constant-offset fit's centre toward its dark side — at the contact zone's shaded
   edge (6 % over 40 µm, dots of 2.5 px at 8 µm/px) by 0.11–0.13 px, a marker's whole sd,
   the same way for every marker that crosses it, which put the apex 17 µm off on
   hard_low_snr's recording at the seed's camera.
5. **Quality** — weaker candidates on a dot's flank are dropped (noise); dots are rejected as
   merged (another candidate at least half as strong within 1.5 × the dot's own extent,
   ±2.5 σ: the fit window is wider, for the slopes), saturated (a
   window pixel at 0 or full scale), non-converged, outliers in width or contrast against
   the frame's median dot (dust is larger or smaller, lighter or darker) by more than the
   tolerance and four of their own standard errors, or outliers in shape: a residual
   variance above ``chi2_tolerance`` times the median dot's (dust larger than the fit window,
   debris, two dots fused — the model does not describe them, whatever width it returns).

Coordinates: x along columns, y along rows, pixel centres at integers, origin at the centre of
the top-left pixel.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import special
from tqdm import tqdm

from pipeline.errors import InputError
from pipeline.records import StageSummary
from pipeline.scene import Detection

# the defaults have one home, the scene's [detection] table (its docs and ranges)
_SCENE_DEFAULTS = Detection()

#: The marker table's columns (``markers.csv``): unit and meaning, written into detect.json
#: so the table describes itself; :func:`read_markers` checks them on the way back in.
MARKER_COLUMNS: dict[str, tuple[str, str]] = {
    "frame": ("1", "frame index in the stack, from 0"),
    "x_px": ("px", "dot centre along the image columns (pixel centres at integers)"),
    "y_px": ("px", "dot centre along the image rows"),
    "sigma_px": ("px", "localisation sd, the rms of sigma_x_px and sigma_y_px"),
    "sigma_x_px": ("px", "localisation sd along x, from the fit's curvature"),
    "sigma_y_px": ("px", "localisation sd along y"),
    "amplitude": ("DN px2", "integrated darkness of the dot: N in the fitted b − N·G(x, y)"),
    "width_px": ("px", "Gaussian sigma of the fitted dot profile"),
    "background": ("DN", "local background level b"),
    "contrast": ("px2", "amplitude over the local background, N/b"),
    "chi2": ("1", "reduced chi-square of the dot's fit"),
}
COLUMNS = tuple(MARKER_COLUMNS)
# what the displacement stage needs of a table
REQUIRED_COLUMNS = ("frame", "x_px", "y_px", "sigma_px")
_SQRT2 = math.sqrt(2.0)
_SQRTPI = math.sqrt(math.pi)


@dataclass(frozen=True)
class DetectionSettings:
    """How to find and fit dots.

    Parameters
    ----------
    dot_diameter_px
        Expected marker diameter, px (from the scene: diameter_m / pixel_size_m).
    width_px
        Measured Gaussian sigma of the dots, px, when known (e.g. from a first frame);
        default: estimated from the diameter and an in-focus PSF.
    threshold_snr
        Candidate threshold, in units of the matched-filtered noise.
    window_px
        Half-width of the fit window, px; default from the dot size.
    max_iterations
        Levenberg–Marquardt iterations.
    width_tolerance, contrast_tolerance
        Accepted relative deviation of a dot's width and contrast from the frame's median dot.
    full_scale_DN
        The sensor's saturation level, DN (2**bit_depth − 1); default: the frame type's
        maximum.  A 12-bit camera saturates at 4095 inside a 16-bit file.
    chi2_tolerance
        Largest accepted reduced chi-square of a dot's fit, as a multiple of the frame's median
        dot's.  Marker dots fit the model alike (the ratio's 99th percentile is 1.5–1.7 on the
        shipped samples and the benchmark frames, its maximum 2.4); a dust spot wider than the
        window leaves residuals 20–50× larger.
    polarity
        ``"dark"``: dots darker than the background (the default); ``"bright"``: brighter
        (fluorescent or back-lit markers).  Bright frames are detected as their negative,
        ``full_scale − frame``, so every threshold and fit is the same; the ``background``
        and ``contrast`` columns then describe the negative.
    """

    dot_diameter_px: float
    width_px: float | None = None
    threshold_snr: float = _SCENE_DEFAULTS.threshold_snr
    window_px: int | None = None
    max_iterations: int = 10
    width_tolerance: float = _SCENE_DEFAULTS.width_tolerance
    contrast_tolerance: float = _SCENE_DEFAULTS.contrast_tolerance
    full_scale_DN: float | None = None
    chi2_tolerance: float = 4.0
    polarity: str = "dark"

    def __post_init__(self) -> None:
        if self.polarity not in ("dark", "bright"):
            raise InputError(f"dot polarity must be 'dark' or 'bright', got {self.polarity!r}")

    @classmethod
    def from_scene(cls, scene) -> DetectionSettings:
        """The settings a scene asks for: its dot size in pixels and its ``[detection]``
        table (the one place ``run`` and ``detect --scene`` both read)."""
        d = scene.detection
        return cls(scene.markers.diameter_m / scene.camera.pixel_size_m,
                   threshold_snr=d.threshold_snr, width_tolerance=d.width_tolerance,
                   contrast_tolerance=d.contrast_tolerance,
                   full_scale_DN=float(2**scene.camera.bit_depth - 1), polarity=d.polarity)

    @property
    def expected_width_px(self) -> float:
        """Gaussian sigma of a dot: measured, or a disk of this diameter with a 0.7 px PSF."""
        if self.width_px is not None:
            return self.width_px
        return math.sqrt((0.5 * self.dot_diameter_px) ** 2 / 4.0 + 0.7**2)

    @property
    def dot_half_extent(self) -> int:
        """Half-width of the square that holds the dot itself (±2.5 σ, at least 3 px), px:
        two candidates closer than 1.5 of it are merged (a dot's fit would hold the other's
        core)."""
        return max(3, int(round(2.5 * self.expected_width_px)))

    @property
    def half_window(self) -> int:
        if self.window_px is not None:
            return int(self.window_px)
        # ±2.5 σ holds the dot, but the background's slopes, fitted with it, then share its
        # centre's information (the dot's ∂/∂x0 and a slope are both odd across the window):
        # at ±3 px a dot's rms error was 1.06–1.13 of the Cramér–Rao bound of a level
        # background, at ±5 px 0.99–1.01 (a level fit's: 0.97–1.01 at any size)
        return max(5, int(round(4.0 * self.expected_width_px)))


def frame_noise(image: NDArray) -> float:
    """Robust noise standard deviation of a frame, DN (MAD of horizontal differences / √2).

    Every 16th row (64k differences on a 1024² frame) is plenty for a robust estimate; integer
    frames take their medians from a histogram, which is cheaper than sorting.
    """
    rows = image[::16]
    if rows.dtype.kind in "ui":
        d = np.diff(rows.astype(np.int32), axis=1).ravel()
        med = _hist_median(d)
        mad = _hist_median(np.abs(d - int(round(med))))
    else:
        d = np.diff(rows.astype(np.float32), axis=1).ravel()
        mad = np.median(np.abs(d - np.median(d)))
    return float(1.4826 * mad / _SQRT2)


def _hist_median(v: NDArray) -> float:
    lo = int(v.min())
    counts = np.bincount(v - lo)
    return float(np.searchsorted(np.cumsum(counts), (v.size + 1) / 2.0) + lo)


def background(image: NDArray[np.float32], dot_diameter_px: float) -> NDArray[np.float32]:
    """Bright background under the dark dots: closing, then Gaussian smoothing.

    The background is smooth on the scale of several dots, and it only serves to find
    candidates (each fit has its own offset), so it is computed coarse: the closing at half
    resolution, with a square element (separable, 4× cheaper than a disc, and it removes the
    dots as well), the smoothing at quarter resolution, then interpolated back.  Against a
    disc closing smoothed at half resolution it differs by < 0.2 noise sd (99th percentile,
    the benchmark frames and the shipped samples) at a third of the cost.
    """
    half = cv2.pyrDown(image)
    k = 2 * int(math.ceil(0.75 * dot_diameter_px + 1)) + 1  # half-resolution px
    closed = cv2.morphologyEx(half, cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    quarter = cv2.pyrDown(closed)
    # σ = k/2 half-resolution px in all, less what pyrDown's own kernel (σ ≈ 1) smoothed
    sigma = math.sqrt(max((k / 2.0) ** 2 - 1.0, 0.25)) / 2.0
    ksize = 2 * int(math.ceil(2.5 * sigma)) + 1
    smooth = cv2.GaussianBlur(quarter, (ksize, ksize), sigma)
    return cv2.resize(smooth, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)


def find_candidates(darkness: NDArray[np.float32], noise_sd: float, settings: DetectionSettings
                    ) -> tuple[NDArray[np.int64], NDArray, NDArray]:
    """Local maxima of the matched-filtered darkness above threshold.

    Returns
    -------
    xy, strength, start
        Integer (x, y) of each maximum (n, 2), its filtered strength (n,), and its sub-pixel
        position (n, 2) from a parabola through the logarithms of the filtered maximum and its
        four neighbours — exact for a Gaussian spot, and within 1.0–1.3× the fit's own
        precision on the benchmark's frames, so the fit starts near its answer and stops two
        iterations sooner than from the window's centroid.
    """
    s = settings.expected_width_px
    ksize = 2 * int(math.ceil(2.5 * s)) + 1  # ±2.5σ holds 98.8 % of the kernel
    filt = cv2.GaussianBlur(darkness, (ksize, ksize), s)
    # noise of a Gaussian-filtered white noise: σ / (2√π s)
    thr = settings.threshold_snr * noise_sd / (2.0 * math.sqrt(math.pi) * s)
    # a local maximum equals the maximum of its 3 × 3 neighbourhood (a grey dilation);
    # OpenCV's dilate, compare and findNonZero are several times faster than numpy's
    peak = cv2.compare(filt, cv2.dilate(filt, np.ones((3, 3), np.uint8)), cv2.CMP_GE)
    above = cv2.compare(filt, thr, cv2.CMP_GT)
    mask = cv2.bitwise_and(peak, above)
    mask[0, :] = mask[-1, :] = 0  # the frame's edge rows and columns are no candidates
    mask[:, 0] = mask[:, -1] = 0
    nz = cv2.findNonZero(mask)
    if nz is None:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.float32), np.zeros((0, 2))
    nz = nz.reshape(-1, 2)  # (x, y) pairs; OpenCV versions differ in the array's shape
    xs, ys = nz[:, 0].astype(np.int64), nz[:, 1].astype(np.int64)
    v = filt[ys, xs]
    start = np.stack([xs + _log_parabola(filt[ys, xs - 1], v, filt[ys, xs + 1]),
                      ys + _log_parabola(filt[ys - 1, xs], v, filt[ys + 1, xs])], axis=1)
    return np.stack([xs, ys], axis=1), v, start


def _log_parabola(left: NDArray, centre: NDArray, right: NDArray) -> NDArray:
    """Sub-pixel offset of a maximum from three samples, by a parabola through their logs.

    Within ±0.5 px; 0 where the samples do not make a strict maximum of positive values (a
    plateau, or a neighbour at or below zero at the lowest SNR).
    """
    tiny = 1e-6 * centre
    with np.errstate(invalid="ignore", divide="ignore"):
        lo, c, hi = (np.log(np.maximum(v.astype(float), tiny)) for v in (left, centre, right))
        curv = lo - 2.0 * c + hi
        off = 0.5 * (lo - hi) / curv
    ok = (curv < 0) & (left > 0) & (right > 0) & np.isfinite(off)
    return np.where(ok, np.clip(off, -0.5, 0.5), 0.0)


def suppress(cand: NDArray, strength: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """Keep the strongest candidate of each cluster; flag clusters of two real dots.

    A weaker candidate within ``radius`` of a stronger one is noise on the dot's flank and is
    dropped, unless it is at least half as strong: then both are two dots too close to fit
    apart, and are flagged as merged.

    Returns the indices of the kept candidates (strongest first) and their merged flags.
    """
    from scipy.spatial import cKDTree

    order = np.argsort(-strength)
    cand, strength = cand[order], strength[order]

    pairs = cKDTree(cand).query_pairs(radius, output_type="ndarray")  # (a, b), a < b
    keep = np.ones(len(cand), bool)
    merged = np.zeros(len(cand), bool)
    if len(pairs):
        # strongest first: a candidate survives unless a stronger survivor is close by
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        for a, b in pairs:  # a is stronger (sorted by strength)
            if keep[a] and keep[b]:
                keep[b] = False
                if strength[b] >= 0.5 * strength[a]:
                    merged[a] = True
    return order[keep], merged[keep]


def _windows(image: NDArray, cx: NDArray, cy: NDArray, half: int) -> NDArray:
    """The (2·half + 1)² windows of ``image`` centred on integer (cx, cy), (n, w, w)."""
    w = 2 * half + 1
    return np.lib.stride_tricks.sliding_window_view(image, (w, w))[cy - half, cx - half]


def _pixel_basis(edges: NDArray, c: NDArray, s: NDArray) -> NDArray:
    """The 1-D bases of the spot model along x and along y, (2, 3, n, w).

    For each axis t and spot: the integral g of a unit Gaussian over each pixel, ∂g/∂c and
    ∂g/∂s (the constant basis vector, 1, is implicit).  ``edges`` (2, n, w + 1) are the pixel
    edges of the windows along x and y, ``c`` (2, n) the centres, ``s`` (n,) the sigmas.
    Neighbouring pixels share an edge, so erf and exp are evaluated once per edge.
    """
    e = (edges - c[:, :, None]) * (1.0 / _SQRT2 / s)[None, :, None]
    E = special.erf(e)
    X = np.exp(-e * e)
    eX = e * X
    B = np.empty((2, 3, *e.shape[1:2], e.shape[2] - 1))
    B[:, 0] = 0.5 * (E[..., 1:] - E[..., :-1])
    B[:, 1] = (X[..., :-1] - X[..., 1:]) * (1.0 / (_SQRTPI * _SQRT2) / s)[None, :, None]
    B[:, 2] = (eX[..., :-1] - eX[..., 1:]) * (1.0 / _SQRTPI / s)[None, :, None]
    return B


# The Jacobian's columns (b, N, x0, y0, s, β_x, β_y) as separable products By[j] ⊗ Bx[i] of
# the 1-D bases (0: 1, 1: g, 2: ∂g/∂c, 3: ∂g/∂s, 4: ℓ, the pixel's offset from the window's
# centre): c0 = 1⊗1, c1 = g⊗g, c2 = g⊗∂g/∂c (x0), c3 = ∂g/∂c⊗g (y0), c4 = ∂g/∂s⊗g +
# g⊗∂g/∂s (width) — a sum of two pairs —, c5 = 1⊗ℓ and c6 = ℓ⊗1 (the background's slopes).
# The true columns are c0, −c1, −N c2, −N c3, −N c4, c5, c6.
_PAIR_Y = np.array([0, 1, 1, 2, 3, 1, 0, 4])
_PAIR_X = np.array([0, 1, 2, 1, 1, 3, 4, 0])
# pairs → columns (c4 the sum of pairs 4 and 5)
_PAIR_COLUMN = np.zeros((7, 8))
_PAIR_COLUMN[[0, 1, 2, 3, 4, 4, 5, 6], np.arange(8)] = 1.0


def _normal_equations(th: NDArray, win: NDArray, win_sums: tuple[NDArray, NDArray],
                      edges: NDArray, linear: bool = False) -> tuple[NDArray, NDArray, NDArray]:
    """Sum of squared residuals, JᵀJ and Jᵀr of the spot model on a sloping background,
    μ = b + β_x ℓ_x + β_y ℓ_y − N·g_y ⊗ g_x (ℓ the pixel's offset from the window's centre).

    The model is separable, so the inner product of two Jacobian columns is a product of
    1-D sums, and that of a column with the data needs the window contracted along x with
    four vectors only.  The residual is never formed: μ is itself a combination of columns,
    so Jᵀr = Jᵀd − Jᵀμ and Σr² = Σd² − 2 dᵀμ + Σμ².  Arrays are laid out spot-last, ``th``
    (7, n) = (b, N, x0, y0, s, β_x, β_y), so the 7 × 7 algebra is a few dozen operations on
    length-n vectors rather than n tiny matrix products (whose per-call cost dominates).

    ``win`` (n, w, w) is the data less a per-spot constant (which keeps Σd² small, so the
    expanded sum of squares loses no digits), ``win_sums`` its (Σd², Σd); ``edges``
    (2, n, w + 1) the pixel edges along x and y.  With ``linear``, the offset b and the
    amplitude N of ``th`` are first replaced, in place, by their least-squares values at its
    centre and width and a level background (the model is linear in them: a 2 × 2 solve
    from sums already formed), where N comes out positive.

    Returns ``ssq`` (n,), ``JtJ`` (7, 7, n) and ``Jtr`` (7, n).
    """
    b, N, _, _, s, bx, by = th
    d2, d1 = win_sums
    n, w = win.shape[0], win.shape[-1]
    B = _pixel_basis(edges, th[2:4], s)
    ell = np.arange(w) - 0.5 * (w - 1)
    # every 1-D sum, along x (t = 0) and y (t = 1), of two basis vectors: 1 (index 0), g,
    # ∂g/∂c, ∂g/∂s, ℓ (index 4)
    S = np.empty((2, 5, 5, n))
    S[:, 1:4, 1:4] = np.einsum("tanw,tbnw->tabn", B, B)
    S[:, 0, 1:4] = S[:, 1:4, 0] = B.sum(axis=-1)
    S[:, 4, 1:4] = S[:, 1:4, 4] = B @ ell
    S[:, 0, 0] = w
    S[:, 0, 4] = S[:, 4, 0] = 0.0  # Σℓ over a centred window
    S[:, 4, 4] = ell @ ell
    K = S[1][_PAIR_Y[:, None], _PAIR_Y[None, :]] * S[0][_PAIR_X[:, None], _PAIR_X[None, :]]
    C = np.einsum("ip,pqn,jq->ijn", _PAIR_COLUMN, K, _PAIR_COLUMN)
    # the data against the pairs: contracted along x with g, ∂g/∂c, ∂g/∂s, then along y
    D = np.matmul(win, B[0].transpose(1, 2, 0)).transpose(2, 0, 1)  # (3, n, w)
    q = np.einsum("any,any->an", B[1, _PAIR_Y[1:6] - 1], D[_PAIR_X[1:6] - 1])
    r = np.empty((7, n))
    r[0] = d1
    r[1:4] = q[:3]
    r[4] = q[3] + q[4]
    r[5] = (win @ ell).sum(axis=1)  # Σ d ℓ_x
    r[6] = win.sum(axis=2) @ ell  # Σ d ℓ_y
    if linear:  # b C00 − N C01 = Σd, b C01 − N C11 = Σ g d
        det = C[0, 1] ** 2 - C[0, 0] * C[1, 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            b_ls = (C[0, 1] * q[0] - C[1, 1] * d1) / det
            N_ls = (C[0, 0] * q[0] - C[0, 1] * d1) / det
        ok = np.isfinite(b_ls) & (N_ls > 0)
        th[0], th[1] = np.where(ok, b_ls, b), np.where(ok, N_ls, N)
        th[5:7] = np.where(ok, 0.0, th[5:7])
        b, N, bx, by = th[0], th[1], th[5], th[6]
    # μ = b c0 − N c1 + β_x c5 + β_y c6: its projections are C's columns 0, 1, 5, 6
    coef = np.zeros((7, n))
    coef[0], coef[1], coef[5], coef[6] = b, -N, bx, by
    C_mu = np.einsum("ijn,jn->in", C, coef)
    ssq = np.maximum(d2 - 2.0 * np.einsum("in,in->n", coef, r)
                     + np.einsum("in,in->n", coef, C_mu), 0.0)
    r -= C_mu
    scale = np.ones((7, n))
    scale[1] = -1.0
    scale[2:5] = -N
    C *= scale[:, None] * scale[None, :]
    return ssq, C, r * scale


def _cholesky(A: NDArray) -> list[list[NDArray]]:
    """Lower Cholesky factors of n symmetric positive m × m matrices ``A`` (m, m, n)."""
    m = A.shape[0]
    L = [[None] * m for _ in range(m)]
    for j in range(m):
        d = A[j, j] - sum(L[j][k] ** 2 for k in range(j))
        L[j][j] = np.sqrt(d)  # NaN where not positive: the caller rejects that step
        inv = 1.0 / L[j][j]
        for i in range(j + 1, m):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv
    return L


def _inverse_diagonal(L: list[list[NDArray]]) -> NDArray:
    """The diagonal of (L Lᵀ)⁻¹ for each spot, (m, n): the squared columns of L⁻¹ summed."""
    m = len(L)
    inv = [[None] * m for _ in range(m)]
    for j in range(m):
        inv[j][j] = 1.0 / L[j][j]
        for i in range(j + 1, m):
            inv[i][j] = -sum(L[i][k] * inv[k][j] for k in range(j, i)) / L[i][i]
    return np.stack([sum(inv[i][j] ** 2 for i in range(j, m)) for j in range(m)])


def _cho_solve(L: list[list[NDArray]], b: NDArray) -> NDArray:
    """Solve L Lᵀ x = b for each spot (``b`` of shape (m, n))."""
    m = len(L)
    y = [None] * m
    for i in range(m):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, m))) / L[i][i]
    return np.stack(x)


@dataclass(frozen=True)
class SpotFit:
    """Result of fitting N spots (all arrays of length N)."""

    x: NDArray
    y: NDArray
    amplitude: NDArray  # integrated darkness N, DN·px²
    width: NDArray  # Gaussian sigma, px
    offset: NDArray  # local background b, DN
    sigma_x: NDArray
    sigma_y: NDArray
    sigma_width: NDArray
    sigma_amplitude: NDArray
    chi2: NDArray  # residual variance / frame noise variance
    converged: NDArray


def fit_spots(image: NDArray, xy0: NDArray, half: int, width0: float,
              noise_sd: float, max_iterations: int = 10,
              width_prior: float | None = None, start_xy: NDArray | None = None) -> SpotFit:
    """Levenberg–Marquardt fit of pixel-integrated Gaussians, vectorised over spots.

    Model in each (2·half + 1)² window: b + β_x ℓ_x + β_y ℓ_y − N · G_x(x0, s) · G_y(y0, s),
    ℓ the pixel's offset from the window's centre (a background plane: see the module's notes).

    Parameters
    ----------
    image
        Frame, float grey levels.
    xy0
        Integer starting centres (N, 2); windows must lie inside the image.
    half
        Window half-width, px.
    width0
        Starting Gaussian sigma, px.
    noise_sd
        Frame noise, DN (normalises ``chi2`` and weighs the width prior).
    width_prior
        Relative standard deviation of a Gaussian prior on the width, centred on ``width0``
        (the stack's measured dot width).  At low SNR a free width is poorly determined and
        costs position precision; the prior keeps it near the stack's value, while at high
        SNR the data dominate (a dust spot of another size still fits its own width).
        ``None``: free width.
    start_xy
        Sub-pixel starting centres (N, 2), px, e.g. the candidates' filtered peaks
        (:func:`find_candidates`); default: the centroid of each window's darkness.
    """
    n = len(xy0)
    cx, cy = xy0[:, 0], xy0[:, 1]
    # (n, w, w) windows, gathered as blocks of a strided view (3× faster than by pixel)
    win = _windows(image, cx, cy, half).astype(float)
    border = np.concatenate([win[:, 0, :], win[:, -1, :], win[:, 1:-1, 0], win[:, 1:-1, -1]],
                            axis=1)
    # the median of an even count, by a sort (3× faster than np.median's partition here)
    m = border.shape[1] // 2
    b = b_border = np.sort(border, axis=1)[:, m - 1:m + 1].mean(axis=1)
    dark = np.clip(b[:, None, None] - win, 0, None)
    tot = dark.sum(axis=(1, 2)) + 1e-12
    if start_xy is None:  # the darkness's centroid
        offs = np.arange(-half, half + 1)
        x = (dark.sum(axis=1) * (cx[:, None] + offs)).sum(axis=1) / tot
        y = (dark.sum(axis=2) * (cy[:, None] + offs)).sum(axis=1) / tot
    else:
        x, y = (np.asarray(v, float) for v in np.asarray(start_xy).T)
    # (7, n): b, N, x0, y0, s and the background's slopes β_x, β_y (DN/px)
    theta = np.stack([b, tot, x, y, np.full(n, width0), np.zeros(n), np.zeros(n)])
    lam = np.full(n, 1e-3)
    # (2, n, w + 1) pixel edges of the windows along x and y
    edges = np.stack([cx, cy])[:, :, None] + (np.arange(-half, half + 2) - 0.5)

    # the prior adds ((w − w0)/σ_w)² in units of the noise variance, so that it weighs
    # against the data term Σ r² as one more observation would
    k_prior = 0.0 if width_prior is None else (noise_sd / (width_prior * width0)) ** 2

    # the data less its border level: the expanded sum of squares then keeps its digits
    win -= b[:, None, None]
    theta[0] = 0.0
    sums = ((win * win).sum(axis=(1, 2)), win.sum(axis=(1, 2)))

    def normal(th, idx, linear=False):
        ssq, JtJ, Jtr = _normal_equations(th, win[idx], (sums[0][idx], sums[1][idx]),
                                          edges[:, idx], linear)
        JtJ[4, 4] += k_prior
        Jtr[4] += k_prior * (width0 - th[4])
        return ssq, ssq + k_prior * (th[4] - width0) ** 2, JtJ, Jtr

    every = np.arange(n)
    # start from the least-squares offset and amplitude at the starting centre and width
    ssq, cost, JtJ, Jtr = normal(theta, every, linear=True)
    done = np.zeros(n, bool)
    diag_idx = np.arange(7)
    dof = (2 * half + 1) ** 2 - 7
    for _ in range(max_iterations):
        a = np.flatnonzero(~done)  # iterate only the spots still moving
        if a.size == 0:
            break
        A = JtJ[:, :, a]
        diag = A[diag_idx, diag_idx]
        # Marquardt damping, plus a tiny ridge so a degenerate window cannot be singular
        A[diag_idx, diag_idx] = diag * (1.0 + lam[a]) + 1e-12 * diag.max(axis=0) + 1e-300
        with np.errstate(invalid="ignore", divide="ignore"):
            L = _cholesky(A)
            step = _cho_solve(L, Jtr[:, a])
            var = _inverse_diagonal(L)
        step[:, ~np.isfinite(step).all(axis=0)] = 0.0
        # converged when the step would move every parameter by less than a tenth of its
        # sd (the centre: or by 2e-3 px, whichever is larger): that step is taken without
        # evaluating the model there — the steps shrink ~3× each, so what is left is
        # < 0.05 sd (< 0.2 % of the variance), and the last evaluation is saved
        with np.errstate(invalid="ignore", divide="ignore"):  # N = 0: no centre to move
            sd = np.sqrt(ssq[a] / dof * var)
        tol = 0.1 * sd
        tol[2:4] = np.maximum(tol[2:4], 2e-3)  # px
        small = (np.abs(step) < tol).all(axis=0)
        fin = a[small]
        theta[:, fin] += step[:, small]
        theta[4, fin] = np.clip(theta[4, fin], 0.3, 3.0 * half)
        done[fin] = True
        a, step = a[~small], step[:, ~small]
        if a.size == 0:
            break
        trial = theta[:, a] + step
        trial[4] = np.clip(trial[4], 0.3, 3.0 * half)
        ssq_t, cost_t, JtJ_t, Jtr_t = normal(trial, a)
        better = cost_t < cost[a]
        bi = a[better]
        theta[:, bi], JtJ[:, :, bi], Jtr[:, bi] = (trial[:, better], JtJ_t[:, :, better],
                                                   Jtr_t[:, better])
        ssq[bi], cost[bi] = ssq_t[better], cost_t[better]
        lam[a] = np.where(better, lam[a] * 0.3, lam[a] * 10.0)
        done[a] = lam[a] > 1e8  # damping has given up
    s2 = ssq / dof
    diag = JtJ[diag_idx, diag_idx]
    JtJ[diag_idx, diag_idx] = diag + 1e-12 * diag.max(axis=0) + 1e-300
    with np.errstate(invalid="ignore", divide="ignore"):
        var = _inverse_diagonal(_cholesky(JtJ))[1:] * s2
    sd = np.sqrt(np.where(var >= 0, var, np.nan))
    b, N, x, y, s = theta[:5]
    b = b + b_border
    inside = (np.abs(x - cx) < half / 2) & (np.abs(y - cy) < half / 2)
    return SpotFit(x=x, y=y, amplitude=N, width=s, offset=b, sigma_x=sd[1], sigma_y=sd[2],
                   sigma_width=sd[3], sigma_amplitude=sd[0],
                   chi2=s2 / max(noise_sd**2, 1e-12), converged=done & inside & (N > 0))


def _scatter_fits(parts: list[tuple[NDArray, SpotFit]], n: int) -> SpotFit:
    """One :class:`SpotFit` of ``n`` spots from fits of disjoint subsets (index, fit)."""
    if len(parts) == 1 and parts[0][0].size == n:
        return parts[0][1]
    cols = {}
    for name in SpotFit.__dataclass_fields__:
        first = getattr(parts[0][1], name)
        out = np.empty(n, dtype=first.dtype)
        for sel, f in parts:
            out[sel] = getattr(f, name)
        cols[name] = out
    return SpotFit(**cols)


def detect_frame(frame: NDArray, settings: DetectionSettings, full_scale: float | None = None,
                 frame_index: int = 0) -> tuple[pd.DataFrame, dict[str, int]]:
    """Detect and fit the dots of one frame.

    Parameters
    ----------
    frame
        2-D grey-level image (any integer or float type).
    settings
        Detection settings.
    full_scale
        Saturation level, DN; default: the dtype's maximum for integer frames.
    frame_index
        Written into the ``frame`` column.

    Returns
    -------
    table, rejected
        One row per accepted dot (columns :data:`COLUMNS`), and counts of rejected
        candidates by reason.
    """
    if full_scale is None:
        full_scale = settings.full_scale_DN
    if full_scale is None:
        full_scale = float(np.iinfo(frame.dtype).max) if frame.dtype.kind in "ui" else np.inf
    if settings.polarity == "bright":  # the negative: bright dots become dark ones
        lo, hi = float(frame.min()), float(frame.max())
        # a float frame without a full scale: shifted to stay positive, nothing flagged
        # as saturated (its saturation level is unknown)
        top = full_scale if np.isfinite(full_scale) else 2 * hi - lo + 1.0
        frame = top - frame.astype(np.float64)
    img = frame.astype(np.float32)
    noise = frame_noise(frame)  # an integer frame takes the cheaper histogram medians
    bg = background(img, settings.dot_diameter_px)
    darkness = bg - img
    darkness -= np.median(darkness[::8, ::8])  # the closing sits slightly above the noise
    cand, strength, start = find_candidates(darkness, max(noise, 1e-6), settings)
    h = settings.half_window
    H, W = img.shape
    empty = pd.DataFrame({c: np.zeros(0) for c in COLUMNS})
    if len(cand) == 0:
        return empty, {"edge": 0}
    kept, merged = suppress(cand, strength, 1.5 * settings.dot_half_extent)
    cand, start = cand[kept], start[kept]
    def inside(c: NDArray, k: int) -> NDArray[np.bool_]:
        return (c[:, 0] >= k) & (c[:, 0] < W - k) & (c[:, 1] >= k) & (c[:, 1] < H - k)

    # a dot whose full window leaves the frame is fitted on the square of its own extent
    h0 = min(settings.dot_half_extent, h)
    ok = inside(cand, h0)
    rejected = {"edge": int((~ok).sum())}
    cand, start, merged = cand[ok], start[ok], merged[ok]
    if len(cand) == 0:
        return empty, rejected
    prior = 0.08 if settings.width_px is not None else None  # width measured on the stack
    full = inside(cand, h)
    parts, saturated = [], np.zeros(len(cand), bool)
    for k, sel in ((h, np.flatnonzero(full)), (h0, np.flatnonzero(~full))):
        if sel.size == 0:
            continue
        wins = _windows(frame, cand[sel, 0], cand[sel, 1], k).reshape(sel.size, -1)
        saturated[sel] = (wins.min(axis=1) <= 0) | (wins.max(axis=1) >= full_scale)
        parts.append((sel, fit_spots(img, cand[sel], k, settings.expected_width_px, noise,
                                     settings.max_iterations, prior, start_xy=start[sel])))
    fit = _scatter_fits(parts, len(cand))
    contrast = fit.amplitude / np.maximum(fit.offset, 1e-9)
    good = fit.converged & ~merged & ~saturated & np.isfinite(fit.sigma_x + fit.sigma_y)
    if good.sum() >= 3:
        w_med = np.median(fit.width[good])
        c_med = np.median(contrast[good])
        # an outlier differs from the median dot by more than the tolerance *and* by more
        # than 4 of its own standard errors (noisy low-SNR dots are not outliers)
        width_bad = ((np.abs(fit.width / w_med - 1) > settings.width_tolerance)
                     & (np.abs(fit.width - w_med) > 4 * fit.sigma_width))
        c_sd = fit.sigma_amplitude / np.maximum(fit.offset, 1e-9)
        contrast_bad = ((np.abs(contrast / c_med - 1) > settings.contrast_tolerance)
                        & (np.abs(contrast - c_med) > 4 * c_sd))
        shape_bad = fit.chi2 > settings.chi2_tolerance * np.median(fit.chi2[good])
    else:
        width_bad = contrast_bad = shape_bad = np.zeros(len(cand), bool)
    rejected.update({
        "merged": int(merged.sum()), "saturated": int((saturated & ~merged).sum()),
        "not_converged": int((~fit.converged & ~merged & ~saturated).sum()),
        "width_outlier": int((good & width_bad).sum()),
        "contrast_outlier": int((good & ~width_bad & contrast_bad).sum()),
        "shape_outlier": int((good & ~width_bad & ~contrast_bad & shape_bad).sum()),
    })
    keep = good & ~width_bad & ~contrast_bad & ~shape_bad
    # row-major order (by y, then x): stable whatever the candidates' strengths
    keep = np.flatnonzero(keep)[np.lexsort((fit.x[keep], fit.y[keep]))]
    sx, sy = fit.sigma_x[keep], fit.sigma_y[keep]
    table = pd.DataFrame({
        "frame": np.full(keep.size, frame_index, dtype=np.int64),
        "x_px": fit.x[keep], "y_px": fit.y[keep],
        "sigma_px": np.sqrt(0.5 * (sx**2 + sy**2)), "sigma_x_px": sx, "sigma_y_px": sy,
        "amplitude": fit.amplitude[keep], "width_px": fit.width[keep],
        "background": fit.offset[keep], "contrast": contrast[keep], "chi2": fit.chi2[keep],
    })
    return table, rejected


# Float64 frames a detection holds at once (the frame, its background at two resolutions,
# the matched filter, the noise map, the candidate masks, the fit windows): counted from
# the code, rounded up.
FRAME_COPIES = 16


def memory_estimate(scene):
    """Peak working memory of the detection of one frame (frames are read one at a time):
    ``FRAME_COPIES`` float64 copies of a frame (an :class:`~pipeline.budget.Estimate`)."""
    from pipeline.budget import Estimate

    cam = scene.camera
    return Estimate("detect", FRAME_COPIES * 8.0 * cam.width_px * cam.height_px,
                    f"[camera] width_px × height_px = {cam.width_px} × {cam.height_px}")


def detect_stack(frames: Iterable[NDArray], settings: DetectionSettings,
                 progress: bool | None = None, source: str = "stack",
                 expected_frames: int | None = None) -> tuple[pd.DataFrame, list[dict]]:
    """Detect dots in every frame (streamed one at a time).

    Returns the concatenated table and one record per frame (counts and rejections).

    Raises
    ------
    InputError
        If a frame has no dot at all (an empty or non-marker image), naming the frame.
    """
    if progress is None:
        progress = sys.stderr.isatty()
    tables, per_frame = [], []
    for f, frame in enumerate(tqdm(frames, desc="detect", total=expected_frames,
                                   disable=not progress, file=sys.stderr)):
        if settings.full_scale_DN is not None and frame.size and \
                float(frame.max()) > settings.full_scale_DN:
            bits = int(round(math.log2(settings.full_scale_DN + 1)))
            raise InputError(f"{source}: frame {f}: grey level {float(frame.max()):g} above the "
                             f"full scale {settings.full_scale_DN:g} of a {bits}-bit sensor "
                             f"([camera] bit_depth = {bits}); set the camera's real bit depth")
        table, rej = detect_frame(frame, settings, frame_index=f)
        if f == 0 and settings.width_px is None and len(table) >= 5:
            # the dots' real width (defocus) sets the fit window for the whole stack
            settings = replace(settings, width_px=float(np.median(table["width_px"])))
            table, rej = detect_frame(frame, settings, frame_index=f)
        if len(table) == 0:
            other = "bright" if settings.polarity == "dark" else "dark"
            hint = ""
            if len(detect_frame(frame, replace(settings, polarity=other), frame_index=f)[0]):
                hint = (f"; {other} dots are there: set [detection] polarity = \"{other}\" "
                        f"(or detect --polarity {other})")
            raise InputError(f"{source}: frame {f}: no marker dot found (expected "
                             f"{settings.polarity} dots of ~{settings.dot_diameter_px:.1f} px)"
                             f"{hint}")
        tables.append(table)
        per_frame.append({"frame": f, "dots": len(table), "rejected": rej})
    if not tables:
        raise InputError(f"{source}: the stack has no frames")
    return pd.concat(tables, ignore_index=True), per_frame


def locate(frame: NDArray, dot_diameter_px: float, *, polarity: str = "dark",
           threshold_snr: float = _SCENE_DEFAULTS.threshold_snr) -> pd.DataFrame:
    """The dots of one frame as a table, trackpy's ``tp.locate`` shape of
    :func:`detect_frame` (whose rejection counts go to ``table.attrs["rejected"]``).

    Parameters
    ----------
    frame
        2-D grey-level image.
    dot_diameter_px
        Expected marker diameter, px.
    polarity
        ``"dark"`` or ``"bright"`` dots (trackpy's ``invert=True`` is ``"dark"``).
    threshold_snr
        Candidate threshold, in units of the matched-filtered noise.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`MARKER_COLUMNS` (:func:`to_trackpy` renames them to trackpy's).
    """
    table, rejected = detect_frame(frame, DetectionSettings(
        dot_diameter_px, threshold_snr=threshold_snr, polarity=polarity))
    table.attrs["rejected"] = rejected
    return table


def batch(frames: Iterable[NDArray], dot_diameter_px: float, *, polarity: str = "dark",
          threshold_snr: float = _SCENE_DEFAULTS.threshold_snr,
          progress: bool | None = None) -> pd.DataFrame:
    """Every frame's dots in one table (trackpy's ``tp.batch``): :func:`detect_stack`, the
    dot width measured on the first frame; per-frame counts in ``table.attrs["frames"]``.

    Raises
    ------
    InputError
        A frame without any dot (naming it, and the other polarity if its dots are there).
    """
    table, per_frame = detect_stack(frames, DetectionSettings(
        dot_diameter_px, threshold_snr=threshold_snr, polarity=polarity), progress=progress)
    table.attrs["frames"] = per_frame
    return table


#: trackpy's column for each of ours (``tp.locate``'s table): what :func:`to_trackpy` writes.
TRACKPY_COLUMNS = {"x_px": "x", "y_px": "y", "frame": "frame", "sigma_px": "ep",
                   "amplitude": "mass"}


def to_trackpy(table: pd.DataFrame) -> pd.DataFrame:
    """The marker table with trackpy's column names, for trackpy's linking and plots.

    ``x``, ``y`` (px), ``frame``, ``ep`` (the localisation sd, px — trackpy's static error),
    ``mass`` (integrated darkness, DN px²), ``size`` (radius of gyration √2 σ of the fitted
    Gaussian, px) and ``signal`` (its peak, N/(2πσ²), DN); the pipeline's own columns
    follow unchanged.  Positions keep this project's convention (pixel centres at integers),
    which is trackpy's too.

    Parameters
    ----------
    table
        A marker table (:func:`detect_stack`, ``markers.csv``).
    """
    out = table.rename(columns=TRACKPY_COLUMNS)
    if "width_px" in table:
        out["size"] = _SQRT2 * table["width_px"]
        if "amplitude" in table:
            out["signal"] = table["amplitude"] / (2 * math.pi * table["width_px"] ** 2)
    first = ["x", "y", "mass", "size", "signal", "ep", "frame"]
    first = [c for c in first if c in out]
    return out[first + [c for c in out.columns if c not in first]]


def from_trackpy(table: pd.DataFrame, source: str = "table") -> pd.DataFrame:
    """A trackpy table (``tp.locate`` or ``tp.batch``) as a marker table the displacement
    stage reads: ``frame``, ``x_px``, ``y_px``, ``sigma_px`` from ``frame``, ``x``, ``y``,
    ``ep``.

    Raises
    ------
    InputError
        A column missing, or ``ep`` not a positive number (trackpy writes NaN where it could
        not estimate it; such dots carry no error and cannot enter the field's uncertainty).
    """
    missing = [c for c in ("frame", "x", "y", "ep") if c not in table]
    if missing:
        raise InputError(f"{source}: missing trackpy column(s) {', '.join(missing)} "
                         "(tp.locate(..., characterize=True) writes ep; tp.batch writes frame)")
    ep = pd.to_numeric(table["ep"], errors="coerce").to_numpy(float)
    bad = ~(np.isfinite(ep) & (ep > 0))
    if bad.any():
        raise InputError(f"{source}: ep (the localisation sd) is not a positive number in "
                         f"{int(bad.sum())} of {len(ep)} rows (first row "
                         f"{int(np.flatnonzero(bad)[0])}); drop them first, e.g. "
                         "table[table.ep > 0]")
    back = {v: k for k, v in TRACKPY_COLUMNS.items()}
    out = table.drop(columns=[c for c in ("size", "signal") if c in table]).rename(columns=back)
    out["frame"] = out["frame"].astype(np.int64)
    return out[list(REQUIRED_COLUMNS) + [c for c in out.columns if c not in REQUIRED_COLUMNS]]


def write_markers(table: pd.DataFrame, f) -> None:
    """Write a marker table as CSV to the open text file ``f``: integer columns as integers,
    the others with 6 decimals (a µpx, far below any localisation sd).

    Formatted by one printf-style operation per block of rows, two times faster than
    ``np.savetxt`` (a call per row) and six than pandas' ``float_format`` (a call per value):
    the writing was a fifth of ``detect``'s time.
    """
    cols = list(table.columns)
    row = ",".join("%d" if table[c].dtype.kind in "iub" else "%.6f" for c in cols) + "\n"
    f.write(",".join(cols) + "\n")
    if len(table):
        data = np.column_stack([table[c].to_numpy(dtype=np.float64) for c in cols])
        block = 10_000  # rows a call: bounds the template and the argument tuple
        for i in range(0, len(data), block):
            chunk = data[i:i + block]
            f.write((row * len(chunk)) % tuple(chunk.ravel().tolist()))


def read_markers(path: Path) -> pd.DataFrame:
    """Read a marker table (``markers.csv``), checking the columns the analysis needs.

    Raises
    ------
    InputError
        Naming the file and column: a missing file or column, a non-numeric or non-finite
        value, a negative localisation sd.
    """
    try:
        table = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a marker table ({exc})") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (a marker table has "
                         f"{', '.join(REQUIRED_COLUMNS)}, …)")
    for c in REQUIRED_COLUMNS:
        v = pd.to_numeric(table[c], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(v)
        if bad.any():
            raise InputError(f"{path}: column {c} ({MARKER_COLUMNS[c][1]}, "
                             f"{MARKER_COLUMNS[c][0]}) is not a finite number in row "
                             f"{int(np.flatnonzero(bad)[0]) + 2}")
    if len(table) == 0:
        raise InputError(f"{path}: the marker table has no rows (no dot detected)")
    if (table["sigma_px"] <= 0).any():
        raise InputError(f"{path}: column sigma_px has values ≤ 0 in row "
                         f"{int(np.flatnonzero(table['sigma_px'] <= 0)[0]) + 2}; a measured "
                         "localisation sd is > 0")
    frame = table["frame"].to_numpy(float)
    if np.any(frame < 0) or np.any(frame != np.round(frame)):
        bad = int(np.flatnonzero((frame < 0) | (frame != np.round(frame)))[0])
        raise InputError(f"{path}: column frame holds {frame[bad]:g} in row {bad + 2}; frames "
                         "are whole numbers from 0")
    return table


# --- the detect stage: its adapter for pipeline.run (settings, inputs, run) -----------------------


@dataclass(frozen=True, kw_only=True)
class DetectSummary(StageSummary):
    """The detect stage's record: how many dots, how precisely, what was rejected."""

    stage: ClassVar[str] = "detect"
    frames: int
    dots: int
    dots_per_frame_median: float
    reference_dots: int
    median_sigma_px: float
    median_width_px: float
    rejected: dict

    @property
    def error(self) -> Any:
        return {"median_sigma_px": self.median_sigma_px}


SUMMARY = DetectSummary


def stage_settings(scene) -> dict[str, Any]:
    """What the detection depends on: ``[detection]`` and the dots' size in pixels."""
    return {"detection": scene.section_dict("detection")["detection"],
            "dot_diameter_px": scene.markers.diameter_m / scene.camera.pixel_size_m}


def stage_inputs(scene, run_dir: Path) -> dict[str, Path]:
    """Stack, reference and force log: the synth stage's outputs or the scene's [inputs]."""
    from pipeline.layout import RunLayout

    return RunLayout(run_dir).experiment_inputs(scene)


def run_stage(scene, out: Path, inputs: dict[str, Path], progress: bool) -> DetectSummary:
    """Detect the dots of every frame and of the reference; ``markers.csv``,
    ``reference_markers.csv`` and ``detect.json`` into ``out``."""
    from pipeline.imaging.stack import check_frame_shape, open_stack
    from pipeline.io import AtomicDir, dumps_json

    if "reference" not in inputs:
        raise InputError(f"{scene.path}: [inputs] reference is required: the displacement "
                         "field is measured against an image of the unloaded block")
    settings = DetectionSettings.from_scene(scene)
    stack = open_stack(inputs["stack"])
    check_frame_shape(scene, stack.first(), inputs["stack"])
    table, per_frame = detect_stack(stack, settings, progress, str(inputs["stack"]),
                                    stack.n_frames)
    ref = open_stack(inputs["reference"])
    check_frame_shape(scene, ref.first(), inputs["reference"])
    ref_table, _ = detect_stack(ref, settings, False, str(inputs["reference"]), ref.n_frames)
    with AtomicDir(out) as tmp:
        with open(tmp.path("markers.csv"), "w", encoding="utf-8", newline="\n") as f:
            write_markers(table, f)
        with open(tmp.path("reference_markers.csv"), "w", encoding="utf-8",
                  newline="\n") as f:
            write_markers(ref_table[ref_table["frame"] == 0], f)
        rejected: dict[str, int] = {}
        for rec in per_frame:
            for k, v in rec["rejected"].items():
                rejected[k] = rejected.get(k, 0) + v
        summary = {"frames": len(per_frame), "dots": int(len(table)),
                   "dots_per_frame_median": float(np.median([r["dots"] for r in per_frame])),
                   "reference_dots": int((ref_table["frame"] == 0).sum()),
                   "median_sigma_px": float(table["sigma_px"].median()),
                   "median_width_px": float(table["width_px"].median()),
                   "rejected": rejected,
                   "warnings": [w for w in (stack.lossy_warning(),) if w]}
        with open(tmp.path("detect.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({"summary": summary, "per_frame": per_frame,
                                "columns": {k: {"unit": u, "description": d}
                                            for k, (u, d) in MARKER_COLUMNS.items()},
                                "effects": scene.resolved_effects()}))
    return DetectSummary.produced(summary)
