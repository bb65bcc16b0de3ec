"""Force logs: reading them, and finding the steady-sliding plateau.

A force log is a CSV with columns ``time_s``, ``normal_force_N``, ``tangential_force_N``
(the friction force, positive) and ``stage_position_m`` (the stage sensor, the rubber moving
towards +x).  :func:`find_plateau` locates steady sliding in any signal that rises through a
start-up transient to a plateau; the displacement stage uses it on the friction force, and the
friction analysis on the forces themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import stats

from pipeline.errors import InputError

COLUMNS = ("time_s", "normal_force_N", "tangential_force_N", "stage_position_m")

# Plausibility bands of a force log against its scene (see check_force_log): a log within
# LOAD_OK of the scene's load is silent, one within LOAD_WARN is a warning (a human judges:
# the load set by hand and the load measured may differ), beyond is an error.
LOAD_OK = 1.2
LOAD_WARN = 2.0
SPEED_OK = 1.25  # stage speed against [sliding] velocity_m_s: beyond is an error
FRICTION_COEFFICIENT_MAX = 20.0  # F_T/F_N above this is a unit error, not rubber friction


@dataclass(frozen=True)
class ForceLog:
    """A validated force log (SI units, time strictly increasing)."""

    path: Path
    time_s: NDArray[np.float64]
    normal_force_N: NDArray[np.float64]
    tangential_force_N: NDArray[np.float64]
    stage_position_m: NDArray[np.float64]

    def stage_at(self, t_s: NDArray) -> NDArray[np.float64]:
        """Stage position at times ``t_s`` (linear interpolation), m.

        Raises
        ------
        InputError
            If a time lies outside the log.
        """
        t_s = np.asarray(t_s, float)
        lo, hi = self.time_s[0], self.time_s[-1]
        tol = 1e-9 * max(1.0, abs(hi))
        if t_s.size and (t_s.min() < lo - tol or t_s.max() > hi + tol):
            raise InputError(f"{self.path}: frames span {t_s.min():g}–{t_s.max():g} s but the "
                             f"log covers {lo:g}–{hi:g} s")
        return np.interp(t_s, self.time_s, self.stage_position_m)


def read_force_log(path: str | Path) -> ForceLog:
    """Read and check a force log CSV.

    Raises
    ------
    InputError
        Missing file or column, non-numeric or non-finite values (row named), time not
        strictly increasing, fewer than 3 rows.
    """
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError(f"{path}: force log not found") from None
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"{path}: not a readable CSV ({exc})") from None
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; expected "
                         f"{', '.join(COLUMNS)}")
    out = {}
    for c in COLUMNS:
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError(f"{path}: column {c}, data row {bad[0] + 1}: "
                             f"'{df[c].iloc[bad[0]]}' is not a finite number")
        out[c] = v
    if len(df) < 3:
        raise InputError(f"{path}: {len(df)} rows; a force log needs at least 3")
    dt = np.diff(out["time_s"])
    if np.any(dt <= 0):
        r = int(np.flatnonzero(dt <= 0)[0]) + 2
        raise InputError(f"{path}: time_s must increase strictly (data row {r})")
    return ForceLog(path=path, **out)


def _unit_hint(ratio: float, columns: str = "the column") -> str:
    """' — 10^3: a unit error (...)' when a ratio is within a factor 2 of a power of 1000."""
    k = round(math.log10(ratio) / 3) if ratio > 0 else 0
    if k != 0 and abs(math.log10(ratio) - 3 * k) < math.log10(2):
        if columns != "the column":
            return f" — 10^{3 * k}: a unit error (check the units of {columns})"
        prefix = {1: "m (milli)", 2: "µ (micro)", -1: "k (kilo)", -2: "M (mega)"}.get(k, "")
        return f" — 10^{3 * k}: a unit error (the column in {prefix}units?)"
    return ""


def check_force_log(log: ForceLog, *, normal_force_N: float, velocity_m_s: float,
                    steady_tolerance: float, accept_transient: bool = False) -> list[str]:
    """Check a force log against its scene before any number is computed from it.

    Errors (a log no analysis can use as it is): a normal force or stage speed beyond a
    factor LOAD_WARN / SPEED_OK of the scene's (with the power of 1000 named when it is a unit
    error), a friction force that is not positive, a friction coefficient above
    FRICTION_COEFFICIENT_MAX, and a record with no steady plateau (unless
    ``accept_transient``: then a loud warning).  Warnings (a human must judge): a load
    within LOAD_WARN but beyond LOAD_OK of the scene's, a doubtful plateau.

    Parameters
    ----------
    log
        The force log.
    normal_force_N, velocity_m_s
        The scene's load ([lens] normal_force_N) and sliding speed ([sliding] velocity_m_s).
    steady_tolerance
        The plateau band ([displacement] steady_tolerance), relative.
    accept_transient
        Accept a record without a steady plateau ([displacement] accept_transient).

    Returns
    -------
    list of str
        Warnings, for the stage's record and the run's summary.

    Raises
    ------
    InputError
        For the errors above, naming the file, the column and what was expected.
    """
    where = f"{log.path}"
    n = len(log.time_s)
    late = slice(n // 2, n)  # the second half of a record is where sliding is steady
    fn = float(np.median(log.normal_force_N[late]))
    ft = float(np.median(log.tangential_force_N[late]))
    warnings: list[str] = []
    if fn <= 0:
        raise InputError(f"{where}: normal_force_N has median {fn:.4g} N over the second half "
                         "of the record; a loaded contact has a positive normal force")
    ratio = fn / normal_force_N
    if not 1 / LOAD_WARN <= ratio <= LOAD_WARN:
        raise InputError(f"{where}: normal_force_N is {fn:.4g} N, {ratio:.4g}× the scene's "
                         f"[lens] normal_force_N = {normal_force_N:g} N"
                         f"{_unit_hint(ratio)}")
    if not 1 / LOAD_OK <= ratio <= LOAD_OK:
        warnings.append(f"the log's normal force ({fn:.4g} N) differs from the scene's "
                        f"[lens] normal_force_N ({normal_force_N:g} N) by "
                        f"{100 * (ratio - 1):+.0f} %")
    if ft <= 0:
        raise InputError(f"{where}: tangential_force_N has median {ft:.4g} N; the column is the "
                         "friction force and must be positive (flip its sign if the sensor "
                         "counts the other way)")
    if ft / fn > FRICTION_COEFFICIENT_MAX:
        raise InputError(f"{where}: tangential_force_N / normal_force_N = {ft / fn:.4g}: not "
                         f"a friction coefficient{_unit_hint(ft / fn)}; check the columns' "
                         "units (N)")
    t, x = log.time_s, log.stage_position_m
    speed = float(np.polyfit(t - t[0], x, 1)[0])
    sr = speed / velocity_m_s
    if not 1 / SPEED_OK <= sr <= SPEED_OK:
        moved = float(np.ptp(x))
        # "does not move" only when it really does not: a time column in ms also gives a
        # speed 1000× too small, from a stage that does move
        what = ("the stage does not move" if moved <= 1e-3 * velocity_m_s * float(np.ptp(t))
                and moved < 1e-9 else
                f"the stage moves at {speed:.4g} m/s, {sr:.4g}× the scene's [sliding] "
                f"velocity_m_s = {velocity_m_s:g} m/s"
                f"{_unit_hint(sr, 'time_s and stage_position_m') if sr > 0 else ''}")
        raise InputError(f"{where}: stage_position_m: {what}")
    p = find_plateau(t, log.tangential_force_N, steady_tolerance)
    transient = p.warning is not None and (p.warning.startswith("no steady plateau") or
                                           p.warning.startswith("short plateau"))
    if transient:
        found = (f"the friction force goes from {log.tangential_force_N[0]:.4g} to "
                 f"{log.tangential_force_N[-1]:.4g} N and stays within ±"
                 f"{100 * steady_tolerance:g} % of its final level only from "
                 f"{p.start_s:.4g} s of {t[0]:.4g}–{t[-1]:.4g} s")
        if not accept_transient:
            raise InputError(f"{where}: no steady sliding plateau: {found}; set "
                             "[displacement] accept_transient = true to analyse the record "
                             "anyway (the numbers are then not steady-state friction)")
        warnings.append(f"accepted a transient ([displacement] accept_transient): {found}")
    elif p.warning is not None:
        warnings.append(p.warning)
    return warnings


@dataclass(frozen=True)
class Plateau:
    """The steady part of a signal.

    Attributes
    ----------
    start_s, end_s
        Window of steady sliding, s.
    level
        Median of the signal over the window.
    spread
        Standard deviation of the signal over the window.
    noise
        Sample-to-sample noise of the signal (robust), same unit.
    tolerance
        Half-width of the band around ``level`` that a window mean must leave to count as
        unsteady: the relative band plus the false-alarm margin of the window means' noise.
    warning
        A message when the plateau is doubtful (stick-slip, drift, too short); else ``None``.
    window_s
        Duration of the averaging window, s.
    window_noise
        Standard deviation of a window mean on the plateau (white and correlated noise
        alike), same unit as the signal.
    """

    start_s: float
    end_s: float
    level: float
    spread: float
    noise: float
    tolerance: float
    warning: str | None
    window_s: float = float("nan")
    window_noise: float = float("nan")

    def contains(self, t_s: NDArray) -> NDArray[np.bool_]:
        """Whether each time lies in the steady window."""
        t_s = np.asarray(t_s, float)
        return (t_s >= self.start_s) & (t_s <= self.end_s)


#: Averaging window of the plateau finder, as a fraction of the record's duration: a fixed
#: duration, so two logs of one experiment at different rates average the same stretch.
WINDOW_FRACTION = 1.0 / 20.0
#: Chance that noise alone pushes one window mean of a steady record out of the band.
FALSE_ALARM = 0.01


def find_plateau(t_s: NDArray, y: NDArray, rel_tolerance: float = 0.01) -> Plateau:
    """Steady window of a signal that rises through a transient to a plateau.

    The level is the median of the second half of the record; the noise is measured on its
    last quarter, then again on the whole plateau found.  Each sample time t gets the mean
    of the signal over the window [t, t + T) looking forward, for T = the record's duration
    / 20 (at least 5 samples) and each halving of it down to one sample (long windows see a
    small lasting offset, short ones a brief large one); steady sliding starts after the last
    window whose mean lies
    significantly outside the band, ``|mean − level| > rel_tolerance · |level| + k · s_T``.
    s_T is the noise of a window mean measured on the plateau (:func:`_window_noise`: the
    scatter of successive window means and their spread about a line, which also hold for a
    sensor's correlated or low-frequency noise), and k the normal quantile that keeps the
    chance of a false alarm anywhere in the record at :data:`FALSE_ALARM` (Bonferroni over
    the record's windows).  A window of fixed duration, a forward-looking mean and a margin
    that scales with the noise of that mean make the start the same, within a frame, for logs
    of one experiment recorded at different rates or started at different times.

    A warning is given for stick-slip (the spread in the window is more than 5× the noise and
    exceeds the tolerance), for a window shorter than 10 % of the record, and for a drift
    across the window larger than the tolerance.

    Parameters
    ----------
    t_s
        Sample times, s, increasing.
    y
        Signal (any unit).
    rel_tolerance
        Band around the plateau level, relative.
    """
    t_s, y = np.asarray(t_s, float), np.asarray(y, float)
    n = len(y)
    if n < 5:
        raise InputError(f"a plateau needs at least 5 samples, got {n}")
    duration = float(t_s[-1] - t_s[0])
    level = float(np.median(y[n // 2:]))
    band = rel_tolerance * abs(level)
    # window lengths in samples: the longest a fixed duration, then halved down to one sample
    longest = max(5, int(round(WINDOW_FRACTION * (n - 1))))
    lengths = sorted({max(1, longest >> k) for k in range(int(math.log2(longest)) + 1)},
                     reverse=True)
    csum = np.concatenate([[0.0], np.cumsum(y)])
    alpha = FALSE_ALARM / len(lengths)

    def search(first: int) -> tuple[int, float, float, float]:
        """The start, with the noise measured on the samples from ``first`` on."""
        d = np.diff(y[first:])
        noise = float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2))
        start, tol, s_window = 0, band, 0.0
        for m in lengths:
            fwd = (csum[m:] - csum[:-m]) / m  # fwd[i]: mean of y[i:i+m], looking forward
            s_m = _window_noise(fwd, m, noise, first)
            k = float(stats.norm.isf(alpha / (2 * max(1.0, n / m))))
            thr = band + k * s_m
            outside = np.abs(fwd - level) > thr
            if m == longest:
                tol, s_window = thr, s_m
            if outside.any():
                start = max(start, int(np.flatnonzero(outside)[-1]) + 1)
        return start, noise, tol, s_window

    # the noise is measured first on the last quarter, which a record of steady sliding is sure
    # to be steady over (a start-up may reach into the second half of a short record), then on
    # all of the plateau that first search found
    last = (3 * n) // 4
    start, noise, tol, s_window = search(last)
    if start < last:
        start, noise, tol, s_window = search(start)
    warning = None
    if start >= n - 1:
        start = n - 1
        warning = "no steady plateau: the signal never settles within the tolerance"
    sel = slice(start, n)
    spread = float(np.std(y[sel]))
    if warning is None and t_s[-1] - t_s[start] < 0.1 * duration:
        warning = (f"short plateau: only the last {n - start} of {n} samples are steady; "
                   "the record may end before steady sliding")
    if warning is None and spread > max(5 * noise, tol):
        warning = (f"stick-slip or unsteady sliding: spread {spread:.3g} over the plateau is "
                   f"{spread / max(noise, 1e-300):.1f}× the noise")
    if warning is None and n - start >= 10:
        third = (n - start) // 3
        drift = abs(np.median(y[n - third:]) - np.median(y[start:start + third]))
        if drift > tol:
            warning = f"drifting plateau: the level changes by {drift:.3g} across the window"
    return Plateau(start_s=float(t_s[start]), end_s=float(t_s[-1]),
                   level=float(np.median(y[sel])), spread=spread, noise=noise, tolerance=tol,
                   warning=warning, window_s=float(longest * duration / (n - 1)),
                   window_noise=s_window)


def _window_noise(fwd: NDArray, m: int, noise: float, first: int) -> float:
    """Standard deviation of an ``m``-sample window mean on the plateau (the windows from
    sample ``first`` on).

    The larger of two measurements on the plateau, so that no kind of sensor noise makes it
    too small: the scatter of successive non-overlapping window means (trends cancel in the
    differences, correlation over several windows shows) and the robust spread of all window
    means about a straight line (noise correlated over more than ``m`` samples, which the
    sample-to-sample σ does not see; noise that alternates from sample to sample, which
    inflates the differences, does not inflate it).  With fewer than four windows' worth of
    plateau, the white-noise value σ/√m (σ from successive differences) is also a floor.
    """
    tail = fwd[first:]
    blocks = tail[::m]
    d = np.diff(blocks)
    s_block = (float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2))
               if d.size >= 4 else 0.0)
    s_line = 0.0
    if tail.size >= 5:
        x = np.arange(tail.size, dtype=float)
        r = tail - np.polyval(np.polyfit(x, tail, 1), x)
        s_line = float(1.4826 * np.median(np.abs(r - np.median(r))))
    if tail.size < 4 * m:  # too few windows on the plateau to measure them: white noise
        return max(noise / math.sqrt(m), s_block, s_line)
    return max(s_block, s_line)


@dataclass(frozen=True)
class SteadyForces:
    """The forces of steady sliding: the means over the friction force's plateau.

    Attributes
    ----------
    normal_force_N, tangential_force_N
        Mean normal and friction force (positive) over the window, N.
    tangential_force_sd_N
        Uncertainty of the mean friction force: the plateau's standard error ⊕ the sensor's
        relative calibration uncertainty, N.
    tangential_force_spread_N
        Standard deviation of the friction force over the window (stick-slip shows here), N.
    tangential_force_se_N, normal_force_se_N
        The plateau's standard errors alone: the part of the uncertainty that is independent
        between two experiments on one sensor (the calibration is common to them), N; NaN
        where not computed.
    window_s
        The steady window, s.
    warning
        The plateau's doubt, if any.
    """

    normal_force_N: float
    tangential_force_N: float
    tangential_force_sd_N: float
    tangential_force_spread_N: float
    window_s: tuple[float, float]
    warning: str | None
    tangential_force_se_N: float = float("nan")
    normal_force_se_N: float = float("nan")


def steady_forces(log: ForceLog, steady_tolerance: float,
                  relative_sd: float) -> SteadyForces:
    """Mean forces over the plateau of the friction force, with the friction force's
    uncertainty (the one home of this number: the inversion's force constraint and τ̄ = F_T/A
    both read it).

    Parameters
    ----------
    log
        The force log.
    steady_tolerance
        Relative band of the plateau ([displacement] steady_tolerance).
    relative_sd
        Calibration uncertainty of the force sensor, relative ([inversion] force_relative_sd).
    """
    p = find_plateau(log.time_s, log.tangential_force_N, steady_tolerance)
    sel = p.contains(log.time_s)
    ft = log.tangential_force_N[sel]
    F = float(ft.mean())
    n = max(int(sel.sum()), 1)
    # the white-noise standard error, or the window means' (correlated sensor noise), larger
    plateau_s = max(p.end_s - p.start_s, 1e-300)
    se = float(max(p.noise / np.sqrt(n),
                   p.window_noise * math.sqrt(min(1.0, p.window_s / plateau_s))))
    sd = float(np.hypot(se, relative_sd * abs(F)))
    fn = log.normal_force_N[sel]
    se_n = float(fn.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    return SteadyForces(float(fn.mean()), F, sd, float(ft.std()),
                        (p.start_s, p.end_s), p.warning, se, se_n)


def read_checked_log(scene, path: Path) -> tuple[ForceLog, list[str]]:
    """Read a force log and check it against the scene (load, sign, speed, plateau).

    Returns the :class:`ForceLog` and its warnings; raises InputError for a log no analysis
    can use (see :func:`check_force_log`).
    """
    log = read_force_log(path)
    warnings = check_force_log(log, normal_force_N=scene.lens.normal_force_N,
                               velocity_m_s=scene.sliding.velocity_m_s,
                               steady_tolerance=scene.displacement.steady_tolerance,
                               accept_transient=scene.displacement.accept_transient)
    return log, warnings
