"""From indexed markers to the steady lateral displacement field in the lens frame.

Steps (each a function):

1. :func:`rigid_translation` — the block's translation per frame: the force log's stage
   position when there is one, else the frame-to-frame step of the markers themselves.
2. :func:`steady_frames` — frames of steady sliding: the plateau of the friction force in the
   log, else the plateau of the spread of the markers' displacements (translation-free).
3. :func:`marker_samples` — each indexed marker's displacement u = image position −
   (reference position + translation), placed at its reference (Lagrangian) position in the
   lens frame, with its uncertainty.
4. :func:`refine_offsets` — per-frame rigid offsets: in steady sliding the field is stationary
   in the lens frame, so the same point seen in different frames must show the same
   displacement.  Leave-one-frame-out cell means give each frame's offset (stage jitter);
   the mean offset is fixed at zero (gauge).  The field edge is never taken as the zero of
   displacement: the Cerruti field still reaches ~100 µm there, and the absolute rigid offset
   stays an unknown for the inversion.
   :func:`leading_unsteady_frames` drops the start-up's last frames the force log admitted.
4b. :func:`screen_outliers` — robust accumulation: single samples far off their
   neighbourhood and whole marker tracks biased alike in every frame (dust on the rubber,
   a reference position's error) are removed, each at a 1 % false-alarm rate per recording.
5. :func:`grid_field` — per cell (default 20 µm): the mean of the samples in the cell, each
   moved to the cell centre with the local gradient (fitted on the 3 × 3 cells around), the
   count, and a standard error; cells without data are NaN and masked, never interpolated.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from pipeline.errors import InputError
from pipeline.forcelog import ForceLog, Plateau, find_plateau
from pipeline.imaging.camera import CameraGeometry
from pipeline.imaging.lattice import LatticeFit, StackIndex, site_key
from pipeline.records import StageSummary, column, load_record, save_record


@dataclass(frozen=True)
class CellSamples:
    """A gridded field stated at its samples' mean position in each cell (SI).

    Attributes
    ----------
    offset_m
        Position of each cell's value relative to the cell's centre, (2, ny, nx), m (NaN
        where the cell is empty).
    ux_m, uy_m, sigma_m
        The displacement there and its standard error, 2-D [y, x], m.
    """

    offset_m: NDArray[np.float64]
    ux_m: NDArray[np.float64]
    uy_m: NDArray[np.float64]
    sigma_m: NDArray[np.float64]


@dataclass(frozen=True)
class TrackErrors:
    """Errors a marker shares with every cell its track crosses (SI).

    A cell's mean holds e_c = Σ_m w_cm ε_m + (its own frames' errors), ε_m the error marker
    m carries through all its frames (its measured reference position's), of sd ``sd_m``;
    the cells' covariance is diag(σ_c² − Σ_m w_cm² s_m²) + B S Bᵀ (B the shares w_cm,
    S = diag(s_m²)).

    Attributes
    ----------
    cell
        Flat index ([y, x] order) of the cell of each loading, (L,).
    track
        Index of its marker into ``sd_m``, (L,).
    weight
        The marker's share of the cell's samples, (L,), in (0, 1].
    sd_m
        Each marker's shared error, (T,), m.
    """

    cell: NDArray[np.int64]
    track: NDArray[np.int64]
    weight: NDArray[np.float64]
    sd_m: NDArray[np.float64]

    def columns(self) -> dict[str, NDArray]:
        """As :class:`DisplacementField` stores them."""
        return {"shared_cell": self.cell, "shared_track": self.track,
                "shared_weight": self.weight, "track_shared_sd_m": self.sd_m}

    def variance(self, size: int) -> NDArray[np.float64]:
        """Σ_m w_cm² s_m² per cell, (size,) flat, m²: the shared part of each cell's σ²."""
        out = np.zeros(size)
        np.add.at(out, self.cell, (self.weight * self.sd_m[self.track]) ** 2)
        return out


@dataclass(frozen=True)
class DisplacementField:
    """Steady lateral surface displacement on a grid in the lens frame, SI.

    Attributes
    ----------
    x_m, y_m
        Cell centres, 1-D, m.
    ux_m, uy_m
        Mean displacement per cell, 2-D [y, x], m; NaN where the cell has no sample.
    sigma_m
        Standard error of each cell's mean (per component), m; NaN where empty.
    count
        Samples per cell.
    frame_offsets_m
        Per-frame rigid offsets found by :func:`refine_offsets`, (F, 2), m.
    steady
        Which frames were accumulated, (F,).
    calibration
        Per component, the scale factors applied to the a priori sample variances
        (localisation, gradient correction) after calibration on repeatedly seen cells.
    sample_offset_m, ux_at_samples_m, uy_at_samples_m, sigma_at_samples_m
        The same cells stated where their samples lie: the samples' mean position relative
        to the centre, (2, ny, nx), m, and the displacement there with its standard error
        (:func:`grid_field`); ``None`` in files written before them.
    shared_cell, shared_track, shared_weight, track_shared_sd_m
        The errors markers share along their tracks (:class:`TrackErrors`); ``None`` when
        none is stated (fitted reference sites, files written before them).  ``sigma_m``
        and ``sigma_at_samples_m`` include each cell's share.
    """

    x_m: NDArray[np.float64] = column("m", "cell centres along x (sliding)", "x_m")
    y_m: NDArray[np.float64] = column("m", "cell centres along y", "y_m")
    ux_m: NDArray[np.float64] = column("m", "mean lateral displacement along x per cell, NaN "
                                       "where empty", "y_m,x_m")
    uy_m: NDArray[np.float64] = column("m", "mean lateral displacement along y per cell, NaN "
                                       "where empty", "y_m,x_m")
    sigma_m: NDArray[np.float64] = column("m", "standard error of each cell's mean, per "
                                          "component, NaN where empty", "y_m,x_m")
    count: NDArray[np.int64] = column("1", "samples per cell", "y_m,x_m", kind="int")
    frame_offsets_m: NDArray[np.float64] = column(
        "m", "per-frame rigid offsets found by refine_offsets", "frame,2",
        default_factory=lambda: np.zeros((0, 2)))
    steady: NDArray[np.bool_] = column("", "which frames were accumulated", "frame",
                                       kind="bool", default_factory=lambda: np.zeros(0, bool))
    calibration: tuple[dict[str, float], ...] = column(
        "1", "per component, the scale factors applied to the a priori sample variances",
        kind="json", default=())
    sample_offset_m: NDArray[np.float64] | None = column(
        "m", "mean position of each cell's samples relative to its centre (x, y), where the "
        "*_at_samples values hold; NaN where empty", "2,y_m,x_m", default=None)
    ux_at_samples_m: NDArray[np.float64] | None = column(
        "m", "u_x at the cell's samples' mean position, NaN where empty", "y_m,x_m",
        default=None)
    uy_at_samples_m: NDArray[np.float64] | None = column(
        "m", "u_y at the cell's samples' mean position, NaN where empty", "y_m,x_m",
        default=None)
    sigma_at_samples_m: NDArray[np.float64] | None = column(
        "m", "standard error of the *_at_samples values, per component, NaN where empty",
        "y_m,x_m", default=None)
    shared_cell: NDArray[np.int64] | None = column(
        "1", "cell (flat [y, x] index) of each loading of a marker's shared error", "loading",
        kind="int", default=None)
    shared_track: NDArray[np.int64] | None = column(
        "1", "marker (index into track_shared_sd_m) of each loading", "loading", kind="int",
        default=None)
    shared_weight: NDArray[np.float64] | None = column(
        "1", "the marker's share of the cell's samples", "loading", default=None)
    track_shared_sd_m: NDArray[np.float64] | None = column(
        "m", "error each marker carries through every frame (its measured reference "
        "position's), shared by the cells its track crosses", "track", default=None)

    def track_errors(self) -> TrackErrors | None:
        """The errors markers share along their tracks, or ``None`` if none is stated."""
        if self.track_shared_sd_m is None:
            return None
        return TrackErrors(cell=self.shared_cell, track=self.shared_track,
                           weight=self.shared_weight, sd_m=self.track_shared_sd_m)

    @property
    def mask(self) -> NDArray[np.bool_]:
        """Cells with data."""
        return self.count > 0

    @property
    def coverage(self) -> float:
        """Fraction of cells with data."""
        return float(self.mask.mean())

    def at_samples(self) -> CellSamples | None:
        """The field stated where each cell's samples lie, or ``None`` if the file has not
        got it."""
        if self.sample_offset_m is None or self.ux_at_samples_m is None \
                or self.uy_at_samples_m is None or self.sigma_at_samples_m is None:
            return None
        return CellSamples(offset_m=self.sample_offset_m, ux_m=self.ux_at_samples_m,
                           uy_m=self.uy_at_samples_m, sigma_m=self.sigma_at_samples_m)

    def save(self, path, effects: list | None = None) -> None:
        """Write ``displacement.npz`` (deterministic, atomic; each column described in the
        file), with the resolved effects of the scene under ``effects``."""
        save_record(self, path, effects=effects or [])

    @classmethod
    def load(cls, path) -> DisplacementField:
        """Read ``displacement.npz``; raises InputError for a missing column, a bad array or
        values no measurement gives (empty field, non-finite data, σ ≤ 0)."""
        d = load_record(cls, path)
        for k in ("x_m", "y_m"):
            if d[k].size < 2 or not np.all(np.isfinite(d[k])) or np.any(np.diff(d[k]) <= 0):
                raise InputError(f"{path}: {k} must be finite, increasing cell centres (m)")
        seen = d["count"] > 0
        if not seen.any():
            raise InputError(f"{path}: no cell holds data (count is 0 everywhere)")
        at_samples = ("sample_offset_m", "ux_at_samples_m", "uy_at_samples_m",
                      "sigma_at_samples_m")
        given = [k for k in at_samples if k in d]
        if given and len(given) < len(at_samples):
            raise InputError(f"{path}: holds {', '.join(given)} but not "
                             f"{', '.join(k for k in at_samples if k not in d)}: the field at "
                             "the samples' positions comes whole or not at all")
        for k in ("ux_m", "uy_m", "sigma_m", *given):
            v = d[k][:, seen] if k == "sample_offset_m" else d[k][seen]
            if not np.all(np.isfinite(v)):
                bad = int((~np.isfinite(v)).sum())
                raise InputError(f"{path}: {k} is not finite in {bad} cells that hold data")
        for k in ("sigma_m", "sigma_at_samples_m")[:1 + bool(given)]:
            if np.any(d[k][seen] <= 0):
                raise InputError(f"{path}: {k} is zero or negative in "
                                 f"{int((d[k][seen] <= 0).sum())} cells that hold data; a "
                                 "measured displacement has a positive standard error")
        if given:
            half = 0.5 * np.array([d["x_m"][1] - d["x_m"][0], d["y_m"][1] - d["y_m"][0]])
            if np.any(np.abs(d["sample_offset_m"][:, seen]) > half[:, None] * (1 + 1e-9)):
                raise InputError(f"{path}: sample_offset_m puts samples outside their cells "
                                 "(more than half a cell from the centre)")
        _check_track_errors(d, seen, bool(given), path)
        cal = d.get("calibration", [])
        if not isinstance(cal, list) or not all(
                isinstance(c, dict) and all(isinstance(v, int | float) for v in c.values())
                for c in cal):
            raise InputError(f"{path}: calibration must be a list of tables of scale factors "
                             f"(one per component), got {cal!r}")
        d["calibration"] = tuple(cal)
        return cls(**d)


def _check_track_errors(d: dict[str, Any], seen: NDArray, at_samples: bool, path) -> None:
    """The shared errors of a field file: whole or absent, on cells with data, shares in
    (0, 1] that sum to at most 1 per cell, positive sds, and within each cell's σ."""
    names = ("shared_cell", "shared_track", "shared_weight", "track_shared_sd_m")
    given = [k for k in names if k in d]
    if not given:
        return
    if len(given) < len(names):
        raise InputError(f"{path}: holds {', '.join(given)} but not "
                         f"{', '.join(k for k in names if k not in d)}: the errors shared "
                         "along marker tracks come whole or not at all")
    cell, track, w, sd = (np.asarray(d[k]) for k in names)
    if not (cell.shape == track.shape == w.shape):
        raise InputError(f"{path}: shared_cell, shared_track and shared_weight must have one "
                         "length (one row per loading)")
    if np.any((cell < 0) | (cell >= seen.size)) or not np.all(seen.ravel()[cell]):
        raise InputError(f"{path}: shared_cell names cells outside the grid or without data")
    if np.any((track < 0) | (track >= sd.size)):
        raise InputError(f"{path}: shared_track names markers beyond track_shared_sd_m "
                         f"({sd.size} markers)")
    if not np.all(np.isfinite(sd)) or np.any(sd <= 0):
        raise InputError(f"{path}: track_shared_sd_m must be finite and positive (m)")
    total = np.bincount(cell, w, seen.size) if cell.size else np.zeros(seen.size)
    if not np.all(np.isfinite(w)) or np.any(w <= 0) or np.any(total > 1 + 1e-9):
        raise InputError(f"{path}: shared_weight must be shares of a cell's samples: in "
                         "(0, 1], at most 1 summed over a cell")
    shared = TrackErrors(cell, track, w, sd).variance(seen.size).reshape(seen.shape)
    for k in ("sigma_m", "sigma_at_samples_m")[:1 + at_samples]:
        if np.any(d[k][seen] ** 2 <= shared[seen]):
            raise InputError(f"{path}: {k} is not larger than the error its markers share "
                             f"in {int((d[k][seen] ** 2 <= shared[seen]).sum())} cells: σ "
                             "is a cell's whole error, the shared part one part of it")


# --- 1. rigid translation -------------------------------------------------------------------


def rigid_translation(frame_times_s: NDArray, force_log: ForceLog | None,
                      positions_px: list[NDArray] | None = None,
                      guess_step_px: NDArray | None = None,
                      pitch_px: float | None = None) -> tuple[NDArray, str]:
    """Translation of the block in each frame since the reference image, px-free (m or px).

    With a force log: the stage position at each frame time (m, along +x).  Without one: the
    cumulative frame-to-frame step of the dots (px), each step the median of the matched
    nearest-neighbour displacements around ``guess_step_px`` (from the scene's speed).

    Returns
    -------
    translation, source
        (F, 2) array — metres with a log, pixels without — and ``"force_log"`` or
        ``"markers"``.
    """
    t = np.asarray(frame_times_s, float)
    if force_log is not None:
        s = force_log.stage_at(t)
        return np.stack([s, np.zeros_like(s)], axis=1), "force_log"
    if positions_px is None or guess_step_px is None or pitch_px is None:
        raise ValueError("without a force log, positions, a guess of the step and the pitch "
                         "are needed")
    steps = np.zeros((len(positions_px), 2))
    for f in range(1, len(positions_px)):
        a, b = positions_px[f - 1], positions_px[f]
        step = np.asarray(guess_step_px, float)
        if len(a) and len(b):
            tree = cKDTree(b)
            for _ in range(3):
                d, k = tree.query(a + step)
                ok = d < 0.3 * pitch_px
                if ok.sum() < 3:
                    break
                step = step + np.median(b[k[ok]] - (a[ok] + step), axis=0)
        steps[f] = step
    return np.cumsum(steps, axis=0), "markers"


# --- 2. steady state ------------------------------------------------------------------------


def steady_frames(frame_times_s: NDArray, force_log: ForceLog | None,
                  spread_per_frame: NDArray | None = None,
                  rel_tolerance: float = 0.01) -> tuple[NDArray[np.bool_], Plateau, str]:
    """Frames in steady sliding, the plateau found, and what it was found on."""
    t = np.asarray(frame_times_s, float)
    if force_log is not None:
        p = find_plateau(force_log.time_s, force_log.tangential_force_N, rel_tolerance)
        source = "force_log"
    else:
        if spread_per_frame is None:
            raise ValueError("without a force log the per-frame displacement spread is needed")
        p = find_plateau(t, spread_per_frame, rel_tolerance)
        source = "displacement_spread"
    steady = p.contains(t)
    return steady, p, source


# --- 3. samples -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Samples:
    """One displacement sample per valid indexed marker and frame (lens frame, m).

    ``sigma_m`` is a sample's whole standard error (per component); ``shared_sigma_m`` the
    part of it its marker carries through every frame — the error of its measured reference
    position, the same in each of its samples (zeros: none, e.g. fitted lattice sites).  The
    part of a frame alone is √(σ² − σ_shared²).
    """

    frame: NDArray[np.int64]
    i: NDArray[np.int64]
    j: NDArray[np.int64]
    x_m: NDArray[np.float64]  # reference (Lagrangian) position + translation
    y_m: NDArray[np.float64]
    ux_m: NDArray[np.float64]
    uy_m: NDArray[np.float64]
    sigma_m: NDArray[np.float64]
    shared_sigma_m: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.shared_sigma_m is None:
            object.__setattr__(self, "shared_sigma_m", np.zeros_like(self.sigma_m))

    @property
    def frame_sigma_m(self) -> NDArray[np.float64]:
        """The part of each sample's σ its frame alone carries, m."""
        return np.sqrt(np.clip(self.sigma_m**2 - self.shared_sigma_m**2, 0.0, None))

    def table(self) -> pd.DataFrame:
        return pd.DataFrame({k: getattr(self, k) for k in _SAMPLE_FIELDS})


_SAMPLE_FIELDS = ("frame", "i", "j", "x_m", "y_m", "ux_m", "uy_m", "sigma_m", "shared_sigma_m")


def marker_samples(markers: pd.DataFrame, lat: LatticeFit, index: StackIndex,
                   translation_px: NDArray, cam: CameraGeometry) -> Samples:
    """Displacement of every valid indexed dot, at its reference position in the lens frame.

    Parameters
    ----------
    markers
        Detected dots (``frame``, ``x_px``, ``y_px``, ``sigma_px``), rows grouped by frame in
        the order the index was built.
    lat, index
        The reference lattice and the stack's indices.
    translation_px
        Rigid translation per frame, (F, 2), px.
    cam
        Pixel ↔ lens-frame mapping.
    """
    parts = []
    for f, (fi, valid) in enumerate(zip(index.frames, index.valid, strict=True)):
        rows = markers[markers["frame"] == f]
        if not valid.any():
            continue
        xy = rows[["x_px", "y_px"]].to_numpy()[valid]
        sig = rows["sigma_px"].to_numpy()[valid]
        ref = lat.reference_positions(fi.i[valid], fi.j[valid]) + translation_px[f]
        ref_sig = np.zeros(valid.sum())
        if lat.use_measured:
            # measured where the reference saw the marker; a marker that entered the field
            # later sits at its fitted site, off by the lattice's irregularity
            row = lat.lookup(fi.i[valid], fi.j[valid])
            ref_sig = np.where(row >= 0, lat.sigma_px[np.maximum(row, 0)], lat.irregularity_px)
        X = cam.to_m(ref)
        u = (xy - ref) * cam.pixel_size_m
        # a measured reference position's error is the marker's in every frame: kept apart,
        # so the field's noise model can share it along the marker's track
        parts.append((np.full(valid.sum(), f), fi.i[valid], fi.j[valid], X, u,
                      np.hypot(sig, ref_sig) * cam.pixel_size_m, ref_sig * cam.pixel_size_m))
    if not parts:
        raise InputError("no indexed marker in any frame: the displacement field is empty")
    f, i, j, X, u, s, r = (np.concatenate(p) for p in zip(*parts, strict=True))
    return Samples(frame=f.astype(np.int64), i=i, j=j, x_m=X[:, 0], y_m=X[:, 1],
                   ux_m=u[:, 0], uy_m=u[:, 1], sigma_m=s, shared_sigma_m=r)


# --- 4. per-frame offsets -------------------------------------------------------------------


def _cell_index(x: NDArray, y: NDArray, xc: NDArray, yc: NDArray) -> tuple[NDArray, NDArray,
                                                                          NDArray]:
    d = xc[1] - xc[0]
    ix = np.floor((x - (xc[0] - 0.5 * d)) / d).astype(np.int64)
    iy = np.floor((y - (yc[0] - 0.5 * d)) / d).astype(np.int64)
    inside = (ix >= 0) & (ix < xc.size) & (iy >= 0) & (iy < yc.size)
    return ix, iy, inside


def local_planes(X: NDArray, V: NDArray, nb: NDArray, w: NDArray,
                 robust_floor: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """Weighted least-squares planes v ≈ c0 + c1 Δx + c2 Δy through each point's neighbours.

    Parameters
    ----------
    X
        Positions (n, 2).
    V
        Values (n,).
    nb
        Neighbour indices (n, k).
    w
        Neighbour weights (n, k) (0 excludes a neighbour).
    robust_floor
        If given, (n,) m: the planes are refitted with Tukey's biweight (c = 4.685 robust
        sds of the neighbours' residuals, the sd at least this floor), three times, so that
        a few grossly wrong neighbours (a misread marker) do not tilt the plane — and, through
        it, hide themselves by inflating every neighbour's residual.

    Returns
    -------
    value, gradient
        c0 at each point (n,) and (c1, c2) (n, 2); NaN where fewer than 4 neighbours weigh
        in or their layout is degenerate.
    """
    dx = X[nb, 0] - X[:, None, 0]
    dy = X[nb, 1] - X[:, None, 1]
    v = V[nb]

    def fit(w: NDArray) -> NDArray:
        S = lambda a: (w * a).sum(1)  # noqa: E731
        A = np.stack([np.stack([S(1.0), S(dx), S(dy)], -1),
                      np.stack([S(dx), S(dx * dx), S(dx * dy)], -1),
                      np.stack([S(dy), S(dx * dy), S(dy * dy)], -1)], -2)
        b = np.stack([S(v), S(v * dx), S(v * dy)], -1)
        scale = np.maximum(A[:, 1, 1] * A[:, 2, 2], 1e-300)
        ok = ((w > 0).sum(1) >= 4) & (np.abs(np.linalg.det(A)) > 1e-9 * scale * A[:, 0, 0])
        c = np.full((len(X), 3), np.nan)
        if ok.any():
            c[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        return c

    c = fit(w)
    if robust_floor is not None:
        w0 = w
        for _ in range(3):
            e = np.abs(v - (c[:, :1] + c[:, 1:2] * dx + c[:, 2:] * dy))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # no plane: all-NaN rows
                mad = np.nanmedian(np.where(w0 > 0, e, np.nan), axis=1)
            sd = np.fmax(1.4826 * np.nan_to_num(mad, nan=np.inf), robust_floor)
            u = e / (4.685 * sd[:, None])
            w = np.where(np.isfinite(u) & (u < 1), w0 * (1 - u**2) ** 2, 0.0)
            c_new = fit(w)
            c = np.where(np.isfinite(c_new[:, :1]), c_new, c)  # a plane lost: keep the last
    return c[:, 0], c[:, 1:]


def refine_offsets(s: Samples, n_frames: int, iterations: int = 3,
                   neighbours: int = 10) -> tuple[NDArray[np.float64], dict[str, float]]:
    """Per-frame rigid offsets δ_f that make the field stationary (mean δ = 0), m.

    Each sample is predicted from its nearest samples of *other* frames by a local plane
    fit (so neither the frame itself nor the field's gradient biases it); a frame's offset is
    the median of its samples' residuals.  Offsets are applied only when they are
    significant — their scatter across frames exceeds their own errors (χ²/dof > 2) —
    otherwise refining would only add noise.

    Returns
    -------
    offsets, stats
        (F, 2) offsets in m (zeros if not significant) and {"chi2": ..., "applied": 0/1}.
    """
    X = np.column_stack([s.x_m, s.y_m])
    U = np.column_stack([s.ux_m, s.uy_m])
    n = len(X)
    k = min(neighbours + 8, n)
    offsets = np.zeros((n_frames, 2))
    stats = {"chi2": 0.0, "applied": 0.0}
    if n < 20 or n_frames < 2:
        return offsets, stats
    _, nb = cKDTree(X).query(X, k=k)
    other = s.frame[nb] != s.frame[:, None]  # (n, k): neighbours from other frames
    for _ in range(iterations):
        V = U - offsets[s.frame]
        resid = np.full((n, 2), np.nan)
        for c in range(2):
            pred, _ = local_planes(X, V[:, c], nb, other.astype(float))
            resid[:, c] = V[:, c] - pred
        new = np.zeros_like(offsets)
        err = np.full((n_frames, 2), np.inf)
        for f in range(n_frames):
            r = resid[s.frame == f]
            r = r[np.isfinite(r).all(axis=1)]
            if len(r) >= 5:
                new[f] = np.median(r, axis=0)
                mad = 1.4826 * np.median(np.abs(r - new[f]), axis=0)
                err[f] = 1.2533 * mad / math.sqrt(len(r))  # s.e. of a median
        seen = np.isfinite(err).all(axis=1)
        if seen.sum() < 2:
            break
        new[seen] -= new[seen].mean(axis=0)
        new[~seen] = 0.0
        offsets = offsets + new
        if np.abs(new).max() < 1e-10:
            break
    dev = offsets[seen] - offsets[seen].mean(axis=0)
    chi2 = float(np.mean((dev / err[seen]) ** 2))
    stats = {"chi2": chi2, "applied": float(chi2 > 2.0)}
    if chi2 <= 2.0:
        offsets[:] = 0.0
    return offsets, stats


#: A leading frame of the window is still in start-up when its field's scale against the other
#: frames' falls short of the window's by more than this many standard errors.
UNSTEADY_Z = 4.0


def leading_unsteady_frames(s: Samples, offsets: NDArray, steady: NDArray[np.bool_],
                            neighbours: int = 10) -> tuple[list[int], dict[int, float]]:
    """The first frames of the steady window whose field is not yet the steady one.

    The force log's band (0.2 % of the friction force by default) admits the last frame of
    the start-up, whose displacement still falls short of the steady field by that fraction
    — at ~1 mm of displacement at the contact, several times the field's σ.  While friction
    builds up, the field is the steady one scaled (Cattaneo–Mindlin partial slip aside), so
    each frame's samples u are compared with the local planes p of the *other* frames'
    samples (as in :func:`refine_offsets`) by the scale β of u − p ≈ β (p − p̄) + c, with its
    standard error from the fit's own scatter.  Leading frames whose β falls short of the
    window's median by more than :data:`UNSTEADY_Z` of their standard errors and of the
    frames' robust spread (one-sided: a start-up field is smaller than the steady one) are
    dropped, up to the first one that agrees.

    Returns
    -------
    dropped, scale
        The frames dropped (in order) and every steady frame's β.
    """
    X = np.column_stack([s.x_m, s.y_m])
    frames = np.flatnonzero(steady)
    if len(X) < 20 or frames.size < 4:
        return [], {}
    U = np.column_stack([s.ux_m, s.uy_m]) - offsets[s.frame]
    k = min(neighbours + 8, len(X))
    _, nb = cKDTree(X).query(X, k=k)
    other = (s.frame[nb] != s.frame[:, None]).astype(float)
    P = np.column_stack([local_planes(X, U[:, c], nb, other)[0] for c in range(2)])
    beta, se = {}, {}
    for f in frames:
        sel = (s.frame == f) & np.isfinite(P).all(axis=1)
        if sel.sum() < 10:
            continue
        p = P[sel] - P[sel].mean(axis=0)
        r = (U[sel] - P[sel]) - (U[sel] - P[sel]).mean(axis=0)
        pp = float((p * p).sum())
        if pp <= 0:
            continue
        b = float((p * r).sum()) / pp
        res = r - b * p
        beta[int(f)] = b
        se[int(f)] = float(np.sqrt((res * res).sum() / max(2 * sel.sum() - 3, 1) / pp))
    if len(beta) < 4:
        return [], beta
    values = np.array(list(beta.values()))
    mid = float(np.median(values))
    spread = float(1.4826 * np.median(np.abs(values - mid)))
    dropped: list[int] = []
    for f in frames[:-3]:  # keep at least three frames
        f = int(f)
        if f in beta and mid - beta[f] > UNSTEADY_Z * max(se[f], spread):
            dropped.append(f)
        else:
            break
    return dropped, beta


# The block's speed from the markers may differ from the stage sensor's by this fraction
# before the log is refused; a calibrated stage is within 1 %.
STAGE_SPEED_TOLERANCE = 0.03


def check_stage_against_markers(offsets_m: NDArray, frame_times_s: NDArray,
                                steady: NDArray[np.bool_], velocity_m_s: float,
                                source: str) -> None:
    """Refuse a force log whose stage moves at another speed than the markers.

    With a force log the block's translation is the stage position; if the sensor's scale
    is off (a wrong calibration, a column of another experiment), the markers drift against
    it by a constant speed, which the per-frame rigid offsets (:func:`refine_offsets`) pick up
    as a ramp.  A ramp beyond ``STAGE_SPEED_TOLERANCE`` of the sliding speed and 5 standard
    errors of its fit is an error; stage jitter (random offsets) is not a ramp.

    Raises
    ------
    InputError
        Naming the log, both speeds and their ratio.
    """
    t, dx = np.asarray(frame_times_s, float)[steady], np.asarray(offsets_m)[steady, 0]
    if t.size < 4 or not np.any(dx):
        return
    A = np.column_stack([np.ones_like(t), t - t.mean()])
    coef, res, *_ = np.linalg.lstsq(A, dx, rcond=None)
    dof = t.size - 2
    sd = math.sqrt(float(res[0]) / dof / np.sum((t - t.mean()) ** 2)) if res.size else 0.0
    drift = float(coef[1])
    if abs(drift) > STAGE_SPEED_TOLERANCE * velocity_m_s and abs(drift) > 5 * sd:
        raise InputError(
            f"{source}: stage_position_m disagrees with the markers: over steady sliding the "
            f"block moves {drift:+.3g} m/s against the stage sensor "
            f"({100 * drift / velocity_m_s:+.1f} % of [sliding] velocity_m_s = "
            f"{velocity_m_s:g} m/s); check the sensor's scale and the column's units, "
            "[camera] pixel_size_m (the markers' metres) and frame_rate_Hz, and [inputs] "
            "first_frame_time_s")


# --- 4b. outliers: samples and marker tracks that disagree with their neighbours ------------

#: Chance, per recording, that a sound sample (or a sound marker track) is screened out:
#: Bonferroni over those tested and the two components.
OUTLIER_FALSE_ALARM = 0.01

#: A track is tested when it has at least this many samples with a neighbour prediction.
TRACK_MIN_SAMPLES = 4


@dataclass(frozen=True)
class OutlierScreen:
    """What :func:`screen_outliers` removed.

    Attributes
    ----------
    samples_dropped
        Single samples far off their neighbourhood (a dust grain merging with a dot for a
        frame or two, a mis-centred blob).
    tracks_dropped
        Site keys (:func:`~pipeline.imaging.lattice.site_key`) of whole marker tracks removed.
    track_offsets_m
        Those tracks' mean departures from their neighbours, (n, 2), m.
    tracks_tested
        Tracks with enough samples to be tested.
    track_departure_sd_m
        The spread (x, y) of the sound tracks' mean departures beyond what their samples'
        scatter and their markers' stated shared errors (``Samples.shared_sigma_m``)
        explain, m (robust): an upper bound on the error a typical marker carries through
        its whole track unstated, since it also holds the neighbour prediction's model error.
    z_sample, z_track
        The bounds beyond which a sample and a track were removed.
    """

    samples_dropped: int
    tracks_dropped: NDArray[np.int64]
    track_offsets_m: NDArray[np.float64]
    tracks_tested: int
    track_departure_sd_m: tuple[float, float]
    z_sample: float
    z_track: float

    def summary(self) -> dict[str, Any]:
        return {"samples_dropped": self.samples_dropped,
                "tracks_tested": self.tracks_tested,
                "tracks_dropped": int(self.tracks_dropped.size),
                "track_departure_sd_m": list(self.track_departure_sd_m),
                "z_sample": self.z_sample, "z_track": self.z_track,
                "dropped_track_offsets_m": self.track_offsets_m.tolist()}


def _subset(s: Samples, keep: NDArray[np.bool_]) -> Samples:
    return Samples(**{f: getattr(s, f)[keep] for f in _SAMPLE_FIELDS})


def _shared_variance(mean: NDArray, se: NDArray) -> float:
    """τ² such that the median of mean² / (τ² + se²) is that of χ²₁ (0 if already below)."""
    from scipy import optimize, stats

    if mean.size < 5:
        return 0.0
    unit = float(np.median(se**2))  # in units of a typical se² (brentq's tolerance is absolute)
    m2, s2 = mean**2 / unit, se**2 / unit
    med = stats.chi2.median(1)
    f = lambda t2: float(np.median(m2 / (t2 + s2))) - med  # noqa: E731
    if f(0.0) <= 0:
        return 0.0
    hi = float(np.max(m2))
    return unit * (float(optimize.brentq(f, 0.0, hi, xtol=1e-6)) if f(hi) < 0 else hi)


def local_quadrics(X: NDArray, V: NDArray, nb: NDArray, w: NDArray) -> NDArray:
    """Weighted least-squares quadrics v ≈ c0 + c·(Δx, Δy) + (Δx, Δy)ᵀ Q (Δx, Δy) through
    each point's neighbours (0 weight excludes one): c0 at each point, NaN where fewer than
    7 neighbours weigh in or their layout is degenerate.  Coordinates are scaled to the
    neighbourhood so the normal equations stay well conditioned."""
    dx = X[nb, 0] - X[:, None, 0]
    dy = X[nb, 1] - X[:, None, 1]
    h = np.maximum(np.sqrt((w * (dx * dx + dy * dy)).sum(1) / np.maximum(w.sum(1), 1e-300)),
                   1e-300)[:, None]
    a, b = dx / h, dy / h
    B = np.stack([np.ones_like(a), a, b, a * a, a * b, b * b], -1)  # (n, k, 6)
    A = np.einsum("nk,nki,nkj->nij", w, B, B)
    rhs = np.einsum("nk,nki,nk->ni", w, B, V[nb])
    out = np.full(len(X), np.nan)
    ok = (w > 0).sum(1) >= 7
    if ok.any():
        # a degenerate layout (all neighbours on two lines) leaves A singular: judged by its
        # smallest eigenvalue against its largest
        ev = np.linalg.eigvalsh(A[ok])
        good = np.flatnonzero(ok)[ev[:, 0] > 1e-8 * ev[:, -1]]
        out[good] = np.linalg.solve(A[good], rhs[good][..., None])[:, 0, 0]
    return out


def neighbour_residuals(s: Samples, offsets: NDArray, neighbours: int = 16,
                        two_sided: bool = True, quadric: bool = True,
                        robust: bool = False) -> tuple[NDArray, NDArray]:
    """Each sample's departure from the field of the *other* markers around it, m.

    The local quadric (:func:`local_quadrics`; a plane, :func:`local_planes`, unless
    ``quadric``) through the sample's nearest samples of other marker tracks predicts it, so
    the field's gradient and curvature cancel (a plane leaves the curvature of a 1.5 mm-wide
    field, ~0.2 µm over the neighbourhood) and the marker's own errors do not.  Returns the
    residuals (n, 2) (NaN where no surface could be fitted, or, if ``two_sided``, where the
    other markers lie on one side of the sample only) and the neighbour indices (n, k), the
    sample itself first.  ``robust`` (planes only): the planes down-weight grossly wrong
    neighbours (:func:`local_planes`' ``robust_floor``, the samples' σ).
    """
    X = np.column_stack([s.x_m, s.y_m])
    V = np.column_stack([s.ux_m, s.uy_m]) - offsets[s.frame]
    key = site_key(s.i, s.j)
    _, nb = cKDTree(X).query(X, k=min(neighbours + 1, len(X)))
    other = key[nb] != key[:, None]
    w = other.astype(float)
    floor = s.sigma_m if robust else None
    r = np.column_stack([V[:, c] - (local_quadrics(X, V[:, c], nb, w) if quadric
                                    else local_planes(X, V[:, c], nb, w, floor)[0])
                         for c in range(2)])
    # interpolated, not extrapolated: other markers on both sides across the sliding
    # direction (a track at the field's border is not tested)
    dy = X[nb, 1] - X[:, None, 1]
    if two_sided:
        r[~((other & (dy > 0)).any(axis=1) & (other & (dy < 0)).any(axis=1))] = np.nan
    return r, nb


def track_departures(s: Samples, r: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Each marker track's mean departure from its neighbours (:func:`neighbour_residuals`).

    Its standard error is the residuals' scatter along the track over √n, never below the
    samples' stated σ of a frame over √n, and with the error the marker states for its whole
    track (``shared_sigma_m``, its measured reference position's) added whole: the scatter
    along a track cannot see it.  A marker whose every frame is biased alike — a dust grain
    on the rubber over it, an error of its reference position — departs by that bias; a
    sound track by its noise.

    Returns
    -------
    keys, n, mean, se
        Site keys of the tracks, their sample counts with a residual, and the mean and
        standard error of the departure, (T, 2), m.
    """
    key = site_key(s.i, s.j)
    ok = np.isfinite(r).all(axis=1)
    keys, inv = np.unique(key[ok], return_inverse=True)
    n = np.bincount(inv, minlength=keys.size).astype(float)
    mean = np.column_stack([np.bincount(inv, r[ok, c], keys.size) for c in range(2)]) / n[:, None]
    dev2 = np.column_stack([np.bincount(inv, (r[ok, c] - mean[inv, c]) ** 2, keys.size)
                            for c in range(2)])
    var = dev2 / np.maximum(n - 1, 1)[:, None]
    prior = np.bincount(inv, s.frame_sigma_m[ok] ** 2, keys.size) / n
    shared2 = np.bincount(inv, s.shared_sigma_m[ok] ** 2, keys.size) / n
    se = np.sqrt(np.maximum(var, prior[:, None]) / n[:, None] + shared2[:, None])
    return keys, n.astype(np.int64), mean, se


def _local_maxima(key: NDArray, nb: NDArray, keys: NDArray, z: NDArray) -> NDArray[np.bool_]:
    """Per track (``keys``): is its ``z`` at least that of every track whose samples are
    among its samples' neighbours (``nb``, the sample itself first)?"""
    pos = np.clip(np.searchsorted(keys, key), 0, keys.size - 1)
    known = keys[pos] == key
    a = np.repeat(np.where(known, pos, -1), nb.shape[1] - 1)
    b = np.where(known, pos, -1)[nb[:, 1:]].ravel()
    pair = (a >= 0) & (b >= 0) & (a != b)
    beaten = np.zeros(keys.size, bool)
    beaten[a[pair][z[b[pair]] > z[a[pair]]]] = True
    return ~beaten


def screen_outliers(s: Samples, offsets: NDArray,
                    passes: int = 10) -> tuple[NDArray[np.bool_], OutlierScreen]:
    """Robust accumulation: the samples and marker tracks that disagree with their neighbours.

    The field's errors have heavy tails no per-sample σ describes.  Two kinds, two tests,
    each at :data:`OUTLIER_FALSE_ALARM` per recording (Bonferroni):

    - *a sample* far off its neighbourhood: its residual against the other markers' local
      plane, less the median residual of its neighbours, beyond the bound in units of the
      neighbours' robust scatter (1.4826 MAD, at least the sample's σ) — a local scale, so
      where the plane model itself fails (the contact's edge) the bound widens with it;
    - *a whole track* — what a marker carries through every frame (its reference position's
      error, a grain of dust on the rubber over it) is shared by its track: most tracks
      share little, a dust-hit one is off by a micrometre over dozens of samples.  A track
      goes when |mean departure| / √(se² + τ²) (:func:`track_departures`, τ the typical
      tracks' spread) passes the bound and is the worst among its neighbours, repeated
      without the tracks removed (their bias leaks into their neighbours' predictions) up
      to ``passes`` times.

    Returns
    -------
    keep, screen
        Which samples to accumulate, and what was removed.
    """
    from scipy import stats

    keep = np.ones(len(s.frame), bool)
    empty = OutlierScreen(0, np.zeros(0, np.int64), np.zeros((0, 2)), 0, (0.0, 0.0),
                          float("inf"), float("inf"))
    if keep.size < 20:
        return keep, empty
    # a spike is judged against its neighbours' own residuals, so a border sample's
    # extrapolated plane is fair: its neighbours are extrapolated alike (a plane: a
    # quadric's extrapolation would swing)
    # robust planes: two misread samples of one marker next to each other (a dot merged
    # with a reflection, 50–80 µm off) once tilted every plane around them, inflated their
    # neighbours' residuals to 15–30 µm and passed at z ≈ 4 (lab_rough_gradient's border)
    r, nb = neighbour_residuals(s, offsets, two_sided=False, quadric=False, robust=True)
    rn = r[nb[:, 1:]]
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods: not tested
        mid = np.nanmedian(rn, axis=1)
        scale = 1.4826 * np.nanmedian(np.abs(rn - mid[:, None, :]), axis=1)
        z = np.nanmax(np.abs(r - mid) / np.fmax(scale, s.sigma_m[:, None]), axis=1)
    tested = np.isfinite(z)
    z_sample = float(stats.norm.isf(OUTLIER_FALSE_ALARM / (4 * max(int(tested.sum()), 1))))
    keep &= ~(tested & (z > z_sample))
    n_spikes = int((~keep).sum())

    key = site_key(s.i, s.j)
    gone: list[NDArray] = []
    off: list[NDArray] = []
    tau, n_tested, z_track = (0.0, 0.0), 0, float("inf")
    for _ in range(passes):
        sub = _subset(s, keep)
        if sub.frame.size < 20:
            break
        r, nb = neighbour_residuals(sub, offsets)
        keys, n, mean, se = track_departures(sub, r)
        test = n >= TRACK_MIN_SAMPLES
        n_tested = int(test.sum())
        if n_tested < 10:
            break
        tau = tuple(math.sqrt(_shared_variance(mean[test, c], se[test, c])) for c in range(2))
        zt = np.max(np.abs(mean) / np.sqrt(se**2 + np.square(tau)), axis=1)
        z_track = float(stats.norm.isf(OUTLIER_FALSE_ALARM / (4 * n_tested)))
        # the worst of each neighbourhood first: a biased track's neighbours inherit a share
        # of its bias through their predictions, and are judged again once it is gone
        bad = test & (zt > z_track) & _local_maxima(site_key(sub.i, sub.j), nb, keys,
                                                    np.where(test, zt, 0.0))
        if not bad.any():
            break
        gone.append(keys[bad])
        off.append(mean[bad])
        keep &= ~np.isin(key, keys[bad])
    return keep, OutlierScreen(
        samples_dropped=n_spikes,
        tracks_dropped=(np.concatenate(gone) if gone else np.zeros(0)).astype(np.int64),
        track_offsets_m=np.concatenate(off) if off else np.zeros((0, 2)),
        tracks_tested=n_tested, track_departure_sd_m=(float(tau[0]), float(tau[1])),
        z_sample=z_sample, z_track=z_track)


# --- 5. gridding ----------------------------------------------------------------------------


def grid_field(s: Samples, xc: NDArray, yc: NDArray, offsets: NDArray | None = None,
               steady: NDArray | None = None, smooth_cells: float = 2.0) -> DisplacementField:
    """Accumulate samples into cells: gradient-corrected mean, count, standard error.

    Within a 20 µm cell the field can change by several µm near the contact (strains ~0.4),
    and the samples need not be spread evenly over the cell (a lattice commensurate with the
    grid puts them all near one edge), so each sample is moved with the local gradient:
    ∂/∂x along the marker's own track (the block slides along x, so the same marker one
    frame earlier and later samples the field a step away on either side), ∂/∂y across
    neighbouring tracks (:func:`_cross_track_gradient`; where there are too few, from a
    smoothed field: normalised Gaussian convolution of the cell means, ``smooth_cells``
    wide).  Each corrected sample carries an a priori variance — its localisation error plus
    the correction's own error — scaled by a factor calibrated on the cells seen more than
    once (:func:`_calibrate`).  The standard error of a cell is that variance over √n, or the
    corrected samples' own scatter over √n when the cell has three or more and it is larger.

    Each cell is stated twice: at its centre (``ux_m``, ``uy_m``, ``sigma_m``: every sample
    moved there) and where its samples lie (``ux_at_samples_m``, ``uy_at_samples_m``,
    ``sigma_at_samples_m`` at the centre + ``sample_offset_m``, their mean position: each
    sample moved only within the cell's spread, a cell seen once not at all).  Within
    ~40 µm of the contact's edge the field bends on a scale finer than the samples' spacing
    (the strain's logarithmic singularity at a step of shear), a gradient read off
    neighbours 20–100 µm away is wrong there by 20–30 %, and the move to the centre by up to
    10 µm errs by ~1 µm, of one sign around the edge — 2–3× the cell's σ, and the contact
    radius fitted to such a field 2 µm short at 5 of its sds.  The inversion evaluates its
    model where the samples are (:class:`~pipeline.inversion.operators.ShearOperator`'s
    ``offsets_m``), with its own, exact gradient.
    """
    n_frames = int(s.frame.max()) + 1 if s.frame.size else 0
    if offsets is None:
        offsets = np.zeros((n_frames, 2))
    U = np.column_stack([s.ux_m - offsets[s.frame, 0], s.uy_m - offsets[s.frame, 1]])
    ix, iy, inside = _cell_index(s.x_m, s.y_m, xc, yc)
    shape = (yc.size, xc.size)
    flat = (iy * xc.size + ix)[inside]
    off = np.column_stack([s.x_m - xc[np.clip(ix, 0, xc.size - 1)],
                           s.y_m - yc[np.clip(iy, 0, yc.size - 1)]])[inside]
    sig = s.frame_sigma_m[inside]  # the scatter within a cell sees a frame's error only

    def cellsum(v):
        return np.bincount(flat, weights=v, minlength=xc.size * yc.size).reshape(shape)

    n = cellsum(np.ones(flat.size))
    empty = n == 0
    # the mean position of each cell's samples relative to its centre (x, y), m
    delta = np.stack([cellsum(off[:, k]) / np.where(empty, 1, n) for k in range(2)])
    delta[:, empty] = np.nan
    out, se, out_s, se_s, calibration = [], [], [], [], []
    d = xc[1] - xc[0]

    X_in = np.column_stack([s.x_m, s.y_m])[inside]

    def smooth_gradient_y(values: NDArray, width: float) -> NDArray:
        num = ndimage.gaussian_filter(cellsum(values), width, mode="constant")
        den = ndimage.gaussian_filter(n, width, mode="constant")
        smooth = num / np.where(den > 1e-3, den, np.nan)
        gy = np.gradient(smooth, d, axis=0)
        return np.nan_to_num(gy.ravel()[flat])

    # what each marker carries through its whole track (its measured reference position's
    # error) is shared by every cell its samples fall in, in the share of the cell's samples
    # it holds: stated apart (the cells' σ is the whole of their error, so a reader of σ
    # alone reads each cell right, and the inversion reads their correlation)
    shared = track_loadings(flat, site_key(s.i[inside], s.j[inside]),
                            s.shared_sigma_m[inside], n.ravel())
    extra = np.zeros(shape) if shared is None else shared.variance(n.size).reshape(shape)
    # the scatter of a cell's samples holds the differences of its markers' shared errors:
    # E[var] = k² (a priori) + n/(n − 1) Σ_m w_m (1 − w_m) s_m²
    between = np.zeros(n.size)
    if shared is not None:
        np.add.at(between, shared.cell, shared.weight * (1 - shared.weight)
                  * shared.sd_m[shared.track] ** 2)
    between = (between.reshape(shape) * n / np.where(n > 1, n - 1, 1))
    track_prev, track_next = _track_neighbours(s.i[inside], s.j[inside], s.frame[inside])
    for c in range(2):
        v = U[inside, c]
        # ∂u/∂x along each marker's own track (the same marker one frame before and after,
        # a step apart along x); ∂u/∂y across neighbouring tracks (other markers passing a
        # few µm above or below), with its standard error
        gx, bend = _track_gradient(X_in[:, 0], v, track_prev, track_next)
        no_track = ~np.isfinite(gx)
        if no_track.any():  # a marker seen once: fall back on the smoothed field along x
            num = ndimage.gaussian_filter(cellsum(v), smooth_cells, mode="constant")
            den = ndimage.gaussian_filter(n, smooth_cells, mode="constant")
            sm = num / np.where(den > 1e-3, den, np.nan)
            gx_s = np.nan_to_num(np.gradient(sm, d, axis=1).ravel()[flat])
            gx = np.where(no_track, gx_s, gx)
        gy1, gy_err = _cross_track_gradient(X_in, v, gx, s.i[inside], s.j[inside], d)
        no_gy = ~np.isfinite(gy1)
        if no_gy.any():
            gy_s = smooth_gradient_y(v, smooth_cells)
            gy_err = np.where(no_gy, np.abs(gy_s - smooth_gradient_y(v, 2 * smooth_cells)),
                              gy_err)
            gy1 = np.where(no_gy, gy_s, gy1)
        # the cell's value at its centre (each sample moved by its offset) and where its
        # samples lie (their mean position δ: each sample moved only within the cell's
        # spread, none for a cell seen once); the inversion models the second, with the
        # model's own, exact gradient, the other consumers read the first
        loc2 = sig**2
        moves = ((off[:, 0], off[:, 1], out, se),
                 (off[:, 0] - delta[0].ravel()[flat], off[:, 1] - delta[1].ravel()[flat],
                  out_s, se_s))
        for k, (mx, my, means, ses) in enumerate(moves):
            corr = v - gx * mx - gy1 * my
            cor2 = ((gy_err * my) ** 2 + (bend * mx) ** 2
                    + np.where(no_track, (gx * mx) ** 2, 0.0))
            mean = cellsum(corr) / np.where(empty, 1, n)
            var = (cellsum(corr**2) - n * mean**2) / np.where(n > 1, n - 1, 1)
            var = np.clip(var, 0, None)
            if k == 0:  # one calibration, the centred field's (the same samples' errors)
                a, b = _calibrate(var, cellsum(loc2) / np.where(empty, 1, n),
                                  cellsum(cor2) / np.where(empty, 1, n), n, between)
                calibration.append({"localisation_scale": a, "correction_scale": b})
            loc = cellsum(a * loc2 + b * cor2) / np.where(empty, 1, n)
            se2 = np.where(n >= 3, np.maximum(var - between, loc), loc) / np.where(empty, 1, n)
            mean[empty] = np.nan
            se2[empty] = np.nan
            means.append(mean)
            ses.append(np.sqrt(se2))
    sigma = np.sqrt(np.fmax(se[0], se[1]) ** 2 + extra)
    return DisplacementField(x_m=xc, y_m=yc, ux_m=out[0], uy_m=out[1], sigma_m=sigma,
                             count=n.astype(np.int64), frame_offsets_m=offsets,
                             sample_offset_m=delta, ux_at_samples_m=out_s[0],
                             uy_at_samples_m=out_s[1],
                             sigma_at_samples_m=np.sqrt(np.fmax(se_s[0], se_s[1]) ** 2 + extra),
                             steady=np.ones(n_frames, bool) if steady is None else steady,
                             calibration=tuple(calibration),
                             **({} if shared is None else shared.columns()))


def track_loadings(cell: NDArray, track_key: NDArray, shared_sd_m: NDArray,
                   count: NDArray) -> TrackErrors | None:
    """Each marker's share of the cells its samples fall in.

    Parameters
    ----------
    cell
        Flat cell index of each sample ([y, x] order).
    track_key
        Its marker's site key.
    shared_sd_m
        The error its marker carries through every frame, m (the same for each sample of a
        marker).
    count
        Samples per cell (flat).

    Returns
    -------
    TrackErrors or None
        ``None`` when no marker states a shared error.
    """
    has = shared_sd_m > 0
    if not has.any():
        return None
    keys, track = np.unique(track_key[has], return_inverse=True)
    sd = np.zeros(keys.size)
    np.maximum.at(sd, track, shared_sd_m[has])
    pair, npair = np.unique(np.column_stack([cell[has], track]), axis=0, return_counts=True)
    return TrackErrors(cell=pair[:, 0].astype(np.int64), track=pair[:, 1].astype(np.int64),
                       weight=npair / count[pair[:, 0]], sd_m=sd)


def _cross_track_gradient(X: NDArray, v: NDArray, gx: NDArray, i: NDArray, j: NDArray,
                          cell: float, k: int = 16) -> tuple[NDArray, NDArray]:
    """∂v/∂y from nearby samples of *other* markers, after removing the known x-gradient.

    Weighted least squares of Δv − g_x Δx against Δy over the ``k`` nearest samples of other
    tracks within 3 cells in y and 5 cells in x, weights falling off with |Δx|.  Returns the
    slope and its standard error (NaN where fewer than 3 usable neighbours).
    """
    n = len(X)
    kk = min(k + 1, n)
    scale = np.array([1.0 / (5 * cell), 1.0 / (3 * cell)])
    dist, nb = cKDTree(X * scale).query(X * scale, k=kk)
    dx = X[nb, 0] - X[:, None, 0]
    dy = X[nb, 1] - X[:, None, 1]
    other = ~((i[nb] == i[:, None]) & (j[nb] == j[:, None]))
    use = other & (dist <= np.sqrt(2.0)) & (np.abs(dy) > 0.1 * cell)
    w = np.where(use, 1.0 / (1.0 + (dx / (2 * cell)) ** 2), 0.0)
    r = v[nb] - v[:, None] - gx[:, None] * dx
    sw = (w * dy * dy).sum(1)
    g = np.where(sw > 0, (w * dy * r).sum(1) / np.where(sw > 0, sw, 1), np.nan)
    res = r - np.nan_to_num(g)[:, None] * dy
    m = use.sum(1)
    # residual variance (weighted, dof-corrected), then var(g) = Σ w² Δy² σ² / (Σ w Δy²)²
    s2 = (w * res**2).sum(1) / np.maximum(w.sum(1), 1e-300) * m / np.where(m > 1, m - 1, 1)
    var = s2 * (w * w * dy * dy).sum(1) / np.where(sw > 0, sw * sw, 1)
    g[m < 3] = np.nan
    return g, np.sqrt(var)


def _track_neighbours(i: NDArray, j: NDArray, frame: NDArray) -> tuple[NDArray, NDArray]:
    """Index of the same marker's sample in the previous and next frame (−1 if none)."""
    n = len(i)
    key = site_key(i, j)
    order = np.lexsort((frame, key))
    k, f = key[order], frame[order]
    same = (k[1:] == k[:-1]) & (f[1:] == f[:-1] + 1)
    prev = np.full(n, -1)
    nxt = np.full(n, -1)
    prev[order[1:][same]] = order[:-1][same]
    nxt[order[:-1][same]] = order[1:][same]
    return prev, nxt


def _track_gradient(x: NDArray, v: NDArray, prev: NDArray,
                    nxt: NDArray) -> tuple[NDArray, NDArray]:
    """∂v/∂x from the neighbours along each sample's track: central, else one-sided; NaN
    for a sample without neighbours.  Also the half-difference of the two one-sided slopes
    where both exist (0 elsewhere): how much the gradient changes across a frame's step —
    large where the field bends (the contact's edge), where a central slope moved over
    ``off_x`` is wrong by about that much."""
    g = np.full(len(x), np.nan)
    bend = np.zeros(len(x))
    both = (prev >= 0) & (nxt >= 0)
    g[both] = (v[nxt[both]] - v[prev[both]]) / (x[nxt[both]] - x[prev[both]])
    fwd = (v[nxt[both]] - v[both]) / (x[nxt[both]] - x[both])
    bwd = (v[both] - v[prev[both]]) / (x[both] - x[prev[both]])
    bend[both] = 0.5 * np.abs(fwd - bwd)
    only_n = (prev < 0) & (nxt >= 0)
    g[only_n] = (v[nxt[only_n]] - v[only_n]) / (x[nxt[only_n]] - x[only_n])
    only_p = (prev >= 0) & (nxt < 0)
    g[only_p] = (v[only_p] - v[prev[only_p]]) / (x[only_p] - x[prev[only_p]])
    return g, bend


def _calibrate(var: NDArray, loc: NDArray, cor: NDArray, n: NDArray,
               between: NDArray | None = None) -> tuple[float, float]:
    """Scale factor (≥ 1) of the a priori variances from the scatter the data show.

    In a cell seen n ≥ 2 times the sample variance estimates k² (loc + cor) + ``between``,
    the a priori localisation and gradient-correction variances scaled by a common k², and
    the differences of the errors its markers carry through their tracks (known, not
    scaled): k² is where the ratio var / (k² (loc + cor) + between), divided by the median of
    χ²_ν/ν (ν = n − 1), has median 1 (without ``between``: the median of
    var / (loc + cor) over χ²_ν/ν).  A median,
    because most such cells are seen twice (one degree of freedom each) and a few straddle
    the contact's edge; one common factor, because the two parts are not separable from so
    few samples (a two-factor fit once put 235 on a correction variance ~0 where it was not
    identifiable, and doubled every σ).  Returned for both parts, never below 1 (the a
    priori model is a floor).
    """
    from scipy import stats

    m = (n >= 2) & ((loc + cor) > 0)
    if m.sum() < 10:
        return 1.0, 1.0
    nu = n[m] - 1
    med = stats.chi2.median(nu) / nu
    if between is None or not np.any(between[m] > 0):
        k2 = float(np.median(var[m] / (loc[m] + cor[m]) / med))
    else:
        from scipy import optimize

        def excess(k2: float) -> float:
            return float(np.median(var[m] / (k2 * (loc[m] + cor[m]) + between[m]) / med)) - 1
        # decreasing in k²: a root above 1 when the scatter exceeds the known parts
        k2 = 1.0 if excess(1.0) <= 0 else float(optimize.brentq(excess, 1.0, 1e6, xtol=1e-6))
    k2 = max(1.0, k2)
    return k2, k2


def field_grid(cam: CameraGeometry, grid_m: float) -> tuple[NDArray, NDArray]:
    """Cell centres (aligned on the lens apex) covering the camera's field."""
    x0, x1, y0, y1 = cam.field_m()
    xc = (np.arange(math.floor(x0 / grid_m), math.ceil(x1 / grid_m)) + 0.5) * grid_m
    yc = (np.arange(math.floor(y0 / grid_m), math.ceil(y1 / grid_m)) + 0.5) * grid_m
    return xc, yc


def check_plausible(fld: DisplacementField, *, pitch_m: float, contact_radius_m: float,
                    source: str = "displacement field") -> None:
    """Refuse a field whose magnitude no sliding contact of this scene can produce.

    The lateral displacement of a rubber surface under a lens is of the order of the shear
    strain (≲ 1) times the contact radius; markers move by one or two pitches.  A median
    beyond max(3 pitches, 2 contact radii) is a unit error (a field in µm reads 10⁶× too large)
    or not a displacement field; it is refused before an inversion turns it into stresses.

    Raises
    ------
    InputError
        Naming the file, the median and the bound.
    """
    seen = fld.mask
    mag = float(np.median(np.hypot(fld.ux_m[seen], fld.uy_m[seen])))
    bound = max(3.0 * pitch_m, 2.0 * contact_radius_m)
    if mag > bound:
        ratio = mag / bound
        hint = " (10⁶×: a field in µm? the arrays must be in metres)" if ratio > 1e4 else ""
        raise InputError(f"{source}: median lateral displacement {mag:.4g} m exceeds "
                         f"{bound:.3g} m (3 marker pitches or 2 contact radii of the scene)"
                         f"{hint}")
    med_sd = float(np.median(fld.sigma_m[seen]))
    if med_sd > bound:
        raise InputError(f"{source}: median standard error {med_sd:.4g} m exceeds "
                         f"{bound:.3g} m: not a displacement field in metres")


def summary(fld: DisplacementField) -> dict[str, Any]:
    """Numbers for run.json."""
    m = fld.mask
    return {
        "cells": int(m.size), "cells_with_data": int(m.sum()), "coverage": fld.coverage,
        "samples": int(fld.count.sum()),
        "median_sigma_m": float(np.nanmedian(fld.sigma_m)) if m.any() else None,
        "max_abs_ux_m": float(np.nanmax(np.abs(fld.ux_m))) if m.any() else None,
        "steady_frames": int(fld.steady.sum()),
        "error_calibration": list(fld.calibration),
        "frame_offset_sd_m": float(np.std(fld.frame_offsets_m[fld.steady], axis=0).max())
        if fld.steady.any() else None,
    }


# --- the stage -------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldResult:
    """What :func:`build_field` produced, for the stage to save and record."""

    field: DisplacementField
    samples: Samples
    used: NDArray[np.bool_]  # per sample: steady and not screened out (accumulated)
    lattice: LatticeFit
    index: StackIndex
    plateau: Plateau
    info: dict[str, Any]


def build_field(markers: pd.DataFrame, reference: pd.DataFrame, frame_times_s: NDArray,
                cam: CameraGeometry, pitch_m: float, velocity_m_s: float,
                force_log: ForceLog | None = None, grid_m: float = 20e-6,
                steady_tolerance: float = 0.002,
                reference_source: str = "reference",
                stack_source: str = "stack") -> FieldResult:
    """Index the markers, remove rigid motion, keep steady frames, grid the displacement.

    Parameters
    ----------
    markers, reference
        Detected dots of the stack and of the unloaded reference image (``frame``,
        ``x_px``, ``y_px``, ``sigma_px``).
    frame_times_s
        Time of each frame, s (the force log's clock).
    cam
        Camera geometry.
    pitch_m, velocity_m_s
        Marker pitch and nominal sliding speed (the latter guesses the step without a log).
    force_log
        The force log, if any.
    grid_m
        Output cell size, m.
    steady_tolerance
        Relative band of the plateau that counts as steady sliding.
    reference_source, stack_source
        Named in errors about the reference lattice and about the stack's frames.
    """
    from pipeline.imaging.lattice import check_lattice_found, fit_lattice, index_stack

    ps = cam.pixel_size_m
    frames_in_reference = int(reference["frame"].nunique()) if len(reference) else 0
    if frames_in_reference > 1:
        raise InputError(
            f"{reference_source}: the reference holds dots of {frames_in_reference} frames; it "
            "is one image of the unloaded block (were the stack's and the reference's dots "
            "swapped?)")
    lat = fit_lattice(reference[["x_px", "y_px"]].to_numpy(), reference["sigma_px"].to_numpy(),
                      source=reference_source, expected_pitch_px=pitch_m / ps)
    n_frames = len(frame_times_s)
    positions = [markers.loc[markers["frame"] == f, ["x_px", "y_px"]].to_numpy()
                 for f in range(n_frames)]
    dt = np.diff(frame_times_s, prepend=frame_times_s[0])
    guess = np.array([velocity_m_s * float(np.median(dt[1:])) / ps if n_frames > 1 else 0.0,
                      0.0])
    trans, source = rigid_translation(frame_times_s, force_log, positions, guess, lat.pitch_px)
    trans_px = trans / ps if source == "force_log" else trans
    # seeds far from the lens apex (the lens frame's origin): a first frame filmed during the
    # start-up is displaced by up to a pitch at the contact
    index = index_stack(lat, positions, trans_px, cam.to_px(np.zeros((1, 2)))[0])
    check_lattice_found(index, len(lat.i), stack_source)
    samples = marker_samples(markers, lat, index, trans_px, cam)
    spread = np.array([np.std(samples.ux_m[samples.frame == f]) if np.any(samples.frame == f)
                       else np.nan for f in range(n_frames)])
    if force_log is None and np.isnan(spread).any():
        spread = pd.Series(spread).ffill().bfill().to_numpy()
    steady, plateau, steady_source = steady_frames(frame_times_s, force_log, spread,
                                                   steady_tolerance)
    if steady.sum() == 0:
        where = str(force_log.path) if force_log is not None else stack_source
        raise InputError(
            f"{where}: no frame lies in steady sliding: the frames span "
            f"{frame_times_s[0]:.4g}–{frame_times_s[-1]:.4g} s ([camera] frame_rate_Hz, "
            f"[inputs] first_frame_time_s), steady sliding is {plateau.start_s:.4g}–"
            f"{plateau.end_s:.4g} s ({plateau.warning or 'the plateau of the friction force'})"
            "; the stack ends before it or the clocks disagree")
    keep = steady[samples.frame]
    steady_samples = _subset(samples, keep)
    xc, yc = field_grid(cam, grid_m)
    offsets, off_stats = refine_offsets(steady_samples, n_frames)
    dropped, misfit = leading_unsteady_frames(steady_samples, offsets, steady)
    if dropped:  # the start-up's last frames, admitted by the force log's band
        steady = steady.copy()
        steady[dropped] = False
        keep = steady[samples.frame]
        steady_samples = _subset(samples, keep)
        offsets, off_stats = refine_offsets(steady_samples, n_frames)
    offsets[~steady] = 0.0
    if source == "force_log":
        check_stage_against_markers(offsets, frame_times_s, steady, velocity_m_s,
                                    str(force_log.path))
    keep, screen = screen_outliers(steady_samples, offsets)
    fld = grid_field(_subset(steady_samples, keep), xc, yc, offsets, steady)
    used = steady[samples.frame]
    used[np.flatnonzero(used)[~keep]] = False
    info = {
        "translation_source": source,
        "steady_source": steady_source,
        "steady_window_s": [plateau.start_s, plateau.end_s],
        "steady_frames": int(steady.sum()),
        "unsteady_frames_dropped": dropped,
        "plateau_warning": plateau.warning,
        "lattice": {"pitch_px": lat.pitch_px, "angle_rad": lat.angle_rad,
                    "residual_px": lat.residual_px, "reference_dots": int(len(lat.i)),
                    "reference_positions": "measured" if lat.use_measured else "fitted"},
        "indexing": index.summary(),
        "frame_offsets": off_stats,
        "outliers": screen.summary(),
        "outlier_warning": outlier_warning(screen, int(keep.size)),
        "gauge": ("rigid offset: mean per-frame offset = 0 relative to the "
                  + ("stage sensor" if source == "force_log" else "markers' own step")
                  + "; the absolute rigid offset is left to the inversion"),
        **summary(fld),
    }
    return FieldResult(field=fld, samples=samples, used=used, lattice=lat, index=index,
                       plateau=plateau, info=info)


#: Beyond these shares of the steady samples or of the tracks tested, the outliers are not
#: a few dust grains: the run says so.
OUTLIER_WARN_SAMPLES = 0.01
OUTLIER_WARN_TRACKS = 0.03


def outlier_warning(screen: OutlierScreen, n_samples: int) -> str | None:
    """A warning when the outlier screen removed more than a lab's few dust grains."""
    share_s = screen.samples_dropped / max(n_samples, 1)
    share_t = screen.tracks_dropped.size / max(screen.tracks_tested, 1)
    if share_s <= OUTLIER_WARN_SAMPLES and share_t <= OUTLIER_WARN_TRACKS:
        return None
    return (f"the outlier screen removed {screen.samples_dropped} of {n_samples} steady samples "
            f"({100 * share_s:.1f} %) and {screen.tracks_dropped.size} of "
            f"{screen.tracks_tested} marker tracks ({100 * share_t:.1f} %): more than dust "
            "explains — check the stack for dirt on the rubber, dots out of focus or "
            "mis-indexed markers (samples.csv, column used)")


# --- the displacement stage: its adapter for pipeline.run (settings, inputs, run) -----------------


@dataclass(frozen=True, kw_only=True)
class DisplacementSummary(StageSummary):
    """The displacement stage's record: coverage, precision, the steady window's source."""

    stage: ClassVar[str] = "displacement"
    coverage: float
    cells_with_data: int
    steady_frames: int
    median_sigma_m: float
    translation_source: str
    plateau_warning: str | None = None
    outlier_warning: str | None = None
    force_log_warnings: list = field(default_factory=list)

    @property
    def warnings(self) -> list[str]:
        found = list(self.force_log_warnings)
        for w in (self.plateau_warning, self.outlier_warning):
            if w and w not in found:
                found.append(w)
        return found

    @property
    def error(self) -> Any:
        return {"median_sigma_m": self.median_sigma_m}


SUMMARY = DisplacementSummary


def stage_settings(scene) -> dict[str, Any]:
    """What the field depends on: ``[displacement]``, the camera, the markers, the speed and
    the first frame's time."""
    d = scene.section_dict("displacement", "camera", "markers", "sliding")
    d["first_frame_time_s"] = scene.first_frame_time_s()
    return d


def stage_inputs(scene, run_dir: Path) -> dict[str, Path]:
    """The detected dots and, where there is one, the force log."""
    from pipeline.layout import RunLayout

    lay = RunLayout(run_dir)
    out = {"markers": lay.file("detect", "markers.csv"),
           "reference_markers": lay.file("detect", "reference_markers.csv")}
    log = lay.experiment_inputs(scene).get("force_log")
    if log is not None:
        out["force_log"] = log
    return out


def run_stage(scene, out: Path, inputs: dict[str, Path],
              progress: bool) -> DisplacementSummary:
    """Index, de-translate and accumulate the dots into ``displacement.npz``, with
    ``samples.csv`` and ``displacement.json``."""
    from pipeline.forcelog import read_checked_log
    from pipeline.imaging.markers import read_markers
    from pipeline.io import AtomicDir, dumps_json
    from pipeline.layout import RunLayout

    markers = read_markers(inputs["markers"])
    reference = read_markers(inputs["reference_markers"])
    n_frames = int(markers["frame"].max()) + 1
    t0 = scene.first_frame_time_s()
    times = t0 + np.arange(n_frames) / scene.camera.frame_rate_Hz
    log, log_warnings = (read_checked_log(scene, inputs["force_log"]) if "force_log" in inputs
                         else (None, []))
    stack = RunLayout(out.parent).experiment_inputs(scene).get("stack")
    res = build_field(markers, reference, times, CameraGeometry.from_scene(scene),
                      scene.markers.pitch_m, scene.sliding.velocity_m_s, log,
                      scene.displacement.grid_m, scene.displacement.steady_tolerance,
                      reference_source=f"reference image (dots in {inputs['reference_markers']})",
                      stack_source=f"{stack} (dots in {inputs['markers']})")
    res.info["force_log_warnings"] = log_warnings
    with AtomicDir(out) as tmp:
        res.field.save(tmp.path("displacement.npz"), effects=scene.resolved_effects())
        res.samples.table().assign(used=res.used).to_csv(tmp.path("samples.csv"), index=False,
                                                         float_format="%.9g")
        with open(tmp.path("displacement.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({**res.info, "effects": scene.resolved_effects()}))
    return DisplacementSummary.produced(res.info)
