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
from scipy import ndimage

from pipeline.errors import InputError

COLUMNS = ("time_s", "normal_force_N", "tangential_force_N", "stage_position_m")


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
                             f"{df[c].iloc[bad[0]]!r} is not a finite number")
        out[c] = v
    if len(df) < 3:
        raise InputError(f"{path}: {len(df)} rows; a force log needs at least 3")
    dt = np.diff(out["time_s"])
    if np.any(dt <= 0):
        r = int(np.flatnonzero(dt <= 0)[0]) + 2
        raise InputError(f"{path}: time_s must increase strictly (data row {r})")
    return ForceLog(path=path, **out)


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
        Half-width of the band around ``level`` that defines steady sliding.
    warning
        A message when the plateau is doubtful (stick-slip, drift, too short); else ``None``.
    """

    start_s: float
    end_s: float
    level: float
    spread: float
    noise: float
    tolerance: float
    warning: str | None

    def contains(self, t_s: NDArray) -> NDArray[np.bool_]:
        """Whether each time lies in the steady window."""
        t_s = np.asarray(t_s, float)
        return (t_s >= self.start_s) & (t_s <= self.end_s)


def find_plateau(t_s: NDArray, y: NDArray, rel_tolerance: float = 0.01) -> Plateau:
    """Steady window of a signal that rises through a transient to a plateau.

    The level is the median of the last half of the signal; steady sliding starts at the first
    time after which a running median of the signal stays within ``tolerance`` of the level,
    where ``tolerance = max(rel_tolerance · |level|, 4 · noise / √window)``.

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
    noise = float(1.4826 * np.median(np.abs(np.diff(y) - np.median(np.diff(y)))) / math.sqrt(2))
    w = max(5, (n // 50) | 1)
    smooth = ndimage.median_filter(y, size=w, mode="nearest")
    level = float(np.median(y[n // 2:]))
    tol = max(rel_tolerance * abs(level), 4.0 * noise / math.sqrt(w))
    outside = np.abs(smooth - level) > tol
    start = int(np.flatnonzero(outside)[-1]) + 1 if outside.any() else 0
    warning = None
    if start >= n - 1:
        start = n - 1
        warning = "no steady plateau: the signal never settles within the tolerance"
    sel = slice(start, n)
    spread = float(np.std(y[sel]))
    if warning is None and (n - start) < 0.1 * n:
        warning = (f"short plateau: only the last {n - start} of {n} samples are steady; "
                   "the record may end before steady sliding")
    if warning is None and spread > max(5 * noise, tol):
        warning = (f"stick-slip or unsteady sliding: spread {spread:.3g} over the plateau is "
                   f"{spread / max(noise, 1e-300):.1f}× the noise")
    if warning is None and n - start >= 10:
        k = (n - start) // 3
        drift = abs(np.median(y[n - k:]) - np.median(y[start:start + k]))
        if drift > tol:
            warning = f"drifting plateau: the level changes by {drift:.3g} across the window"
    return Plateau(start_s=float(t_s[start]), end_s=float(t_s[-1]),
                   level=float(np.median(y[sel])), spread=spread, noise=noise, tolerance=tol,
                   warning=warning)
