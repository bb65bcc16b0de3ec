"""Marker detection with sub-pixel precision.

Per frame:

1. **Noise** — the frame's own noise, from the median absolute difference of neighbouring
   pixels (robust to the sparse dots and to smooth illumination).
2. **Background** — a morphological closing removes the dark dots, a Gaussian smooths it;
   the *darkness* ``background − image`` is flat whatever the illumination.
3. **Candidates** — local maxima of the darkness filtered by a Gaussian matched to the dot, above
   ``threshold_snr`` times the filtered noise.  Thresholds come from the frame's own noise, so
   8- and 16-bit, dim and bright stacks need no re-tuning.
4. **Sub-pixel fit** — a pixel-integrated Gaussian (erf differences) plus a constant offset,
   fitted by Levenberg–Marquardt on the raw grey levels of a small window, vectorised over all
   dots of the frame.  The fit gives each dot's covariance, hence ``sigma_px``.
5. **Quality** — weaker candidates on a dot's flank are dropped (noise); dots are rejected as
   merged (another candidate at least half as strong within 1.5 fit windows), saturated (a
   window pixel at 0 or full scale), non-converged, or outliers in width or contrast against
   the frame's median dot (dust is larger or smaller, lighter or darker) by more than the
   tolerance and four of their own standard errors.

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
    def half_window(self) -> int:
        if self.window_px is not None:
            return int(self.window_px)
        # ±2.5 σ holds the dot; wider windows only add background pixels (and time)
        return max(3, int(round(2.5 * self.expected_width_px)))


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

    Computed at half resolution (the background is smooth on the scale of several dots, and
    it only serves to find candidates: each fit has its own offset), four times cheaper.
    """
    half = cv2.pyrDown(image)
    k = 2 * int(math.ceil(0.75 * dot_diameter_px + 1)) + 1
    closed = cv2.morphologyEx(half, cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    sigma = k / 2.0
    ksize = 2 * int(math.ceil(2.5 * sigma)) + 1
    smooth = cv2.GaussianBlur(closed, (ksize, ksize), sigma)
    return cv2.resize(smooth, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)


def find_candidates(darkness: NDArray[np.float32], noise_sd: float,
                    settings: DetectionSettings) -> tuple[NDArray[np.int64], NDArray]:
    """Integer (x, y) of local maxima of the matched-filtered darkness above threshold,
    and their filtered strength."""
    s = settings.expected_width_px
    ksize = 2 * int(math.ceil(2.5 * s)) + 1  # ±2.5σ holds 98.8 % of the kernel
    filt = cv2.GaussianBlur(darkness, (ksize, ksize), s)
    # noise of a Gaussian-filtered white noise: σ / (2√π s)
    thr = settings.threshold_snr * noise_sd / (2.0 * math.sqrt(math.pi) * s)
    # OpenCV's threshold and findNonZero are several times faster than numpy's on a full frame
    _, mask = cv2.threshold(filt, thr, 1, cv2.THRESH_BINARY)
    nz = cv2.findNonZero(mask.astype(np.uint8))
    if nz is None:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
    nz = nz.reshape(-1, 2)  # (x, y) pairs; OpenCV versions differ in the array's shape
    xs, ys = nz[:, 0].astype(np.int64), nz[:, 1].astype(np.int64)
    H, W = filt.shape
    inner = (ys > 0) & (ys < H - 1) & (xs > 0) & (xs < W - 1)
    ys, xs = ys[inner], xs[inner]
    v = filt[ys, xs]
    is_max = np.ones(ys.size, bool)
    for dy in (-1, 0, 1):  # local maximum of its 3 × 3 neighbourhood (sparse check)
        for dx in (-1, 0, 1):
            if dy or dx:
                is_max &= v >= filt[ys + dy, xs + dx]
    return np.stack([xs[is_max], ys[is_max]], axis=1), v[is_max]


def suppress(cand: NDArray, strength: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """Keep the strongest candidate of each cluster; flag clusters of two real dots.

    A weaker candidate within ``radius`` of a stronger one is noise on the dot's flank and is
    dropped, unless it is at least half as strong: then both are two dots too close to fit
    apart, and are flagged as merged.

    Returns the kept candidates and their merged flags.
    """
    order = np.argsort(-strength)
    cand, strength = cand[order], strength[order]
    from scipy.spatial import cKDTree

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
    return cand[keep], merged[keep]


def _pixel_gauss(u: NDArray, c: NDArray, s: NDArray):
    """Integral of a unit 1-D Gaussian over pixels centred at u, and its derivatives."""
    a = (u + 0.5 - c) / (_SQRT2 * s)
    b = (u - 0.5 - c) / (_SQRT2 * s)
    g = 0.5 * (special.erf(a) - special.erf(b))
    ea, eb = np.exp(-a * a), np.exp(-b * b)
    dg_dc = -(ea - eb) / (math.sqrt(math.pi) * _SQRT2 * s)
    dg_ds = -(a * ea - b * eb) / (math.sqrt(math.pi) * s)
    return g, dg_dc, dg_ds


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
              width_prior: float | None = None) -> SpotFit:
    """Levenberg–Marquardt fit of pixel-integrated Gaussians, vectorised over spots.

    Model in each (2·half + 1)² window: b − N · G_x(x0, s) · G_y(y0, s).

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
    """
    n = len(xy0)
    offs = np.arange(-half, half + 1)
    cx, cy = xy0[:, 0], xy0[:, 1]
    px = cx[:, None] + offs[None, :]  # (n, w) columns
    py = cy[:, None] + offs[None, :]
    win = image[py[:, :, None], px[:, None, :]].astype(float)  # (n, w, w)
    border = np.concatenate([win[:, 0, :], win[:, -1, :], win[:, 1:-1, 0], win[:, 1:-1, -1]],
                            axis=1)
    b = np.median(border, axis=1)
    dark = np.clip(b[:, None, None] - win, 0, None)
    tot = dark.sum(axis=(1, 2)) + 1e-12
    x = (dark.sum(axis=1) * px).sum(axis=1) / tot
    y = (dark.sum(axis=2) * py).sum(axis=1) / tot
    theta = np.stack([b, tot, x, y, np.full(n, width0)], axis=1)  # (n, 5)
    lam = np.full(n, 1e-3)

    def model(th, px, py):
        gx, dgx_dc, dgx_ds = _pixel_gauss(px, th[:, 2:3], th[:, 4:5])
        gy, dgy_dc, dgy_ds = _pixel_gauss(py, th[:, 3:4], th[:, 4:5])
        N = th[:, 1][:, None, None]
        G = gy[:, :, None] * gx[:, None, :]
        mu = th[:, 0][:, None, None] - N * G
        J = np.empty((len(th), 5, 2 * half + 1, 2 * half + 1))
        J[:, 0] = 1.0
        J[:, 1] = -G
        J[:, 2] = -N * gy[:, :, None] * dgx_dc[:, None, :]
        J[:, 3] = -N * dgy_dc[:, :, None] * gx[:, None, :]
        J[:, 4] = -N * (dgy_ds[:, :, None] * gx[:, None, :] + gy[:, :, None] * dgx_ds[:, None, :])
        return mu, J.reshape(len(th), 5, -1)

    # the prior adds ((w − w0)/σ_w)² in units of the noise variance, so that it weighs
    # against the data term Σ r² as one more observation would
    k_prior = 0.0 if width_prior is None else (noise_sd / (width_prior * width0)) ** 2

    def prior_cost(th):
        return k_prior * (th[:, 4] - width0) ** 2

    mu, J = model(theta, px, py)
    res = (win - mu).reshape(n, -1)
    cost = (res**2).sum(axis=1) + prior_cost(theta)
    done = np.zeros(n, bool)
    for _ in range(max_iterations):
        a = np.flatnonzero(~done)  # iterate only the spots still moving
        if a.size == 0:
            break
        Ja, ra = J[a], res[a]
        JtJ = np.einsum("npk,nqk->npq", Ja, Ja)
        Jtr = np.einsum("npk,nk->np", Ja, ra)
        JtJ[:, 4, 4] += k_prior
        Jtr[:, 4] += k_prior * (width0 - theta[a, 4])
        diag = np.diagonal(JtJ, axis1=1, axis2=2)
        # Marquardt damping, plus a tiny ridge so a degenerate window cannot be singular
        A = JtJ + np.eye(5) * (lam[a, None] * diag + 1e-12 * diag.max(axis=1, keepdims=True)
                               + 1e-300)[:, :, None]
        step = np.linalg.solve(A, Jtr[..., None])[..., 0]
        step[~np.isfinite(step).all(axis=1)] = 0.0
        trial = theta[a] + step
        trial[:, 4] = np.clip(trial[:, 4], 0.3, 3.0 * half)
        mu_t, J_t = model(trial, px[a], py[a])
        res_t = (win[a] - mu_t).reshape(a.size, -1)
        cost_t = (res_t**2).sum(axis=1) + prior_cost(trial)
        better = cost_t < cost[a]
        b_idx = a[better]
        theta[b_idx], J[b_idx], res[b_idx] = trial[better], J_t[better], res_t[better]
        cost[b_idx] = cost_t[better]
        lam[a] = np.where(better, lam[a] * 0.3, lam[a] * 10.0)
        small = np.abs(step[:, 2:4]).max(axis=1) < 2e-3  # px, ≥ 10× below any precision
        # converged when the centre no longer moves (a rejected tiny step means we sit at
        # the minimum already), or when damping has given up
        done[a] = small | (lam[a] > 1e8)
    dof = J.shape[2] - 5
    s2 = (res**2).sum(axis=1) / dof
    JtJ = np.einsum("npk,nqk->npq", J, J)
    JtJ[:, 4, 4] += k_prior
    JtJ += np.eye(5) * (1e-12 * np.diagonal(JtJ, axis1=1, axis2=2).max(axis=1)
                        + 1e-300)[:, None, None]
    cov = np.linalg.inv(JtJ) * s2[:, None, None]
    inside = (np.abs(theta[:, 2] - cx) < half / 2) & (np.abs(theta[:, 3] - cy) < half / 2)
    return SpotFit(x=theta[:, 2], y=theta[:, 3], amplitude=theta[:, 1], width=theta[:, 4],
                   offset=theta[:, 0], sigma_x=np.sqrt(cov[:, 2, 2]),
                   sigma_y=np.sqrt(cov[:, 3, 3]), sigma_width=np.sqrt(cov[:, 4, 4]),
                   sigma_amplitude=np.sqrt(cov[:, 1, 1]), chi2=s2 / max(noise_sd**2, 1e-12),
                   converged=done & inside & (theta[:, 1] > 0))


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
    noise = frame_noise(img)
    bg = background(img, settings.dot_diameter_px)
    darkness = bg - img
    darkness -= np.median(darkness[::8, ::8])  # the closing sits slightly above the noise
    cand, strength = find_candidates(darkness, max(noise, 1e-6), settings)
    h = settings.half_window
    H, W = img.shape
    empty = pd.DataFrame({c: np.zeros(0) for c in COLUMNS})
    if len(cand) == 0:
        return empty, {"edge": 0}
    cand, merged = suppress(cand, strength, 1.5 * h)
    ok = ((cand[:, 0] >= h) & (cand[:, 0] < W - h) & (cand[:, 1] >= h) & (cand[:, 1] < H - h))
    rejected = {"edge": int((~ok).sum())}
    cand, merged = cand[ok], merged[ok]
    if len(cand) == 0:
        return empty, rejected
    offs = np.arange(-h, h + 1)
    wins = frame[(cand[:, 1, None] + offs)[:, :, None], (cand[:, 0, None] + offs)[:, None, :]]
    saturated = (wins.reshape(len(cand), -1).min(axis=1) <= 0) | \
        (wins.reshape(len(cand), -1).max(axis=1) >= full_scale)
    prior = 0.08 if settings.width_px is not None else None  # width measured on the stack
    fit = fit_spots(img, cand, h, settings.expected_width_px, noise, settings.max_iterations,
                    prior)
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
    else:
        width_bad = contrast_bad = np.zeros(len(cand), bool)
    rejected.update({
        "merged": int(merged.sum()), "saturated": int((saturated & ~merged).sum()),
        "not_converged": int((~fit.converged & ~merged & ~saturated).sum()),
        "width_outlier": int((good & width_bad).sum()),
        "contrast_outlier": int((good & ~width_bad & contrast_bad).sum()),
    })
    keep = good & ~width_bad & ~contrast_bad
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

    Formatted by NumPy in one pass, three times faster than pandas' ``float_format`` (which
    formats value by value in Python) — the writing was a fifth of ``detect``'s time.
    """
    cols = list(table.columns)
    ints = [table[c].dtype.kind in "iub" for c in cols]
    f.write(",".join(cols) + "\n")
    if len(table):
        data = np.column_stack([table[c].to_numpy(dtype=np.float64) for c in cols])
        np.savetxt(f, data, fmt=["%d" if i else "%.6f" for i in ints], delimiter=",")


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
