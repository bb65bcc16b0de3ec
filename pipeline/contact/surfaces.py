"""Periodic rigid surfaces for the contact solver: height maps with their exact slopes.

A surface is a height h (m, positive towards the rubber) on a periodic grid, 1-D (a profile
along x, plane strain) or 2-D [y, x], with ∂h/∂x from the geometry itself (not spectral: a
spectral slope rings at the kink where a cap meets the plane), and the mask of the points where
contact may happen (everything, or the caps only: the "suspended state").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError


@dataclass(frozen=True)
class Surface:
    """A periodic rigid surface.

    Attributes
    ----------
    x_m, y_m
        Grid coordinates (cell centres), m; ``y_m`` is ``None`` for a 1-D profile.
    height_m, slope_x
        h and ∂h/∂x on the grid ([y, x] or [x]).
    contact_allowed
        Where the rubber may touch the surface.
    kind
        The surface's kind; ``info`` holds what was drawn (asperity count, heights ...).
    area_factor
        True (curved) area per projected area at each point, from the geometry: 1/cos of the
        surface's inclination (``None``: flat, 1 everywhere).  The intimate contact area is
        the sum of it over the points in contact.
    raised
        The points on an asperity, the rest being the base plane (``None``: no base plane).
    """

    x_m: NDArray
    y_m: NDArray | None
    height_m: NDArray
    slope_x: NDArray
    contact_allowed: NDArray[np.bool_]
    kind: str
    info: dict = field(default_factory=dict)
    area_factor: NDArray | None = None
    raised: NDArray[np.bool_] | None = None

    @property
    def ndim(self) -> int:
        return 1 if self.y_m is None else 2

    @property
    def dx_m(self) -> float:
        return float(self.x_m[1] - self.x_m[0])

    @property
    def window_m(self) -> float:
        return self.dx_m * self.x_m.size


# Random sequential placement of equal discs jams at a covered fraction of 0.547 (Feder,
# J. Theor. Biol. 87 (1980) 237); beyond it no placement exists, and near it the search
# takes minutes before failing
RANDOM_PACKING = 0.54


def _grid(window_m: float, n: int) -> NDArray:
    return (np.arange(n) - n / 2 + 0.5) * (window_m / n)


def _mesh(window_m: float, n: int, ndim: int):
    x = _grid(window_m, n)
    if ndim == 1:
        return x, None, x, None
    X, Y = np.meshgrid(x, x)
    return x, x, X, Y


def _cap(dx: NDArray, dy: NDArray | None, radius_m: float, top_m: float):
    """A sphere of ``radius_m`` whose top is at ``top_m`` above the base plane: height above the
    plane (> 0 where the sphere is above it), its exact x-slope and its true area per projected
    area R/√(R² − r²).  A top above R is a hemisphere on a vertical stem of radius R (seen from
    above, the height falls from top − R to the plane at r = R; the slope is vertical there).
    Its 1-D form (``dy`` None) is the cylinder's."""
    r2 = dx * dx + (0.0 if dy is None else dy * dy)
    inside = r2 < radius_m**2
    root = np.sqrt(np.where(inside, radius_m**2 - r2, 1.0))
    h = np.where(inside, root - (radius_m - top_m), -np.inf)
    slope = np.where(inside, -dx / root, 0.0)
    factor = np.where(inside, radius_m / root, 1.0)
    return h, slope, factor


def cap_radius(base_radius_m: float | NDArray, height_m: float | NDArray) -> NDArray:
    """The sphere radius R of a cap of base radius b and height h (the fixed-base protocol):
    (b² + h²)/(2h) up to the hemisphere (h = b); a taller cap is a hemisphere of radius b on a
    stem (R = b)."""
    b, h = np.asarray(base_radius_m, float), np.asarray(height_m, float)
    return np.where(h <= b, (b * b + h * h) / (2 * h), b)


def base_radius(cap_radius_m: float | NDArray, height_m: float | NDArray) -> NDArray:
    """The base radius of a cap of sphere radius R and height h: √(2Rh − h²) up to the
    hemisphere, R for a taller cap (a hemisphere on a stem)."""
    R, h = np.asarray(cap_radius_m, float), np.asarray(height_m, float)
    return np.where(h <= R, np.sqrt(np.clip(2 * R * h - h * h, 0, None)), R)


def intimate_area_increase(cap_radius_m: NDArray, height_m: NDArray) -> float:
    """The area the caps add to the plane when the rubber covers them entirely (the seed's
    "maximum increase in the intimate contact area"), m²: per cap its curved area — 2πRh for a
    cap, 2πR² plus the stem's wall 2πR(h − R) above a hemisphere — less its base πb²."""
    R, h = np.asarray(cap_radius_m, float), np.asarray(height_m, float)
    curved = 2 * np.pi * R * np.minimum(h, R) + 2 * np.pi * R * np.clip(h - R, 0, None)
    return float(np.sum(curved - np.pi * base_radius(R, h) ** 2))


def sphere(window_m: float, n: int, radius_m: float, ndim: int = 2) -> Surface:
    """A sphere (exact, not a paraboloid) with its apex at h = 0 at the window's centre; a
    cylinder along y when ``ndim`` = 1."""
    if radius_m <= window_m / 2:
        raise InputError(f"the sphere radius {radius_m:g} m must exceed half the window "
                         f"({window_m / 2:g} m)")
    x, y, X, Y = _mesh(window_m, n, ndim)
    h, s, factor = _cap(X, Y, radius_m, 0.0)
    return Surface(x, y, h, s, np.ones(h.shape, bool), "sphere" if ndim == 2 else "cylinder",
                   {"radius_m": radius_m}, area_factor=factor)


def sinusoid(window_m: float, n: int, amplitude_m: float, wavelength_m: float,
             ndim: int = 2) -> Surface:
    """h = Δ cos(2πx/λ); λ must divide the window."""
    m = window_m / wavelength_m
    if abs(m - round(m)) > 1e-9 or round(m) < 1:
        raise InputError(f"the window {window_m:g} m must hold a whole number of wavelengths "
                         f"({wavelength_m:g} m)")
    x, y, X, _ = _mesh(window_m, n, ndim)
    k = 2 * math.pi / wavelength_m
    h = amplitude_m * np.cos(k * X)
    slope = -amplitude_m * k * np.sin(k * X)
    return Surface(x, y, h, slope, np.ones(h.shape, bool), "sinusoid",
                   {"amplitude_m": amplitude_m, "wavelength_m": wavelength_m},
                   area_factor=np.sqrt(1 + slope * slope))


def asperities(window_m: float, n: int, density_per_m2: float, cap_radius_m: float | None,
               height_m: float, height_sd_m: float = 0.0, seed: int = 0,
               caps_only: bool = True, max_tries: int = 200000,
               base_radius_m: float | None = None) -> Surface:
    """Spherical caps on a flat base plane, placed at random without overlap (periodic).

    Parameters
    ----------
    density_per_m2
        Caps per unit area (the window holds round(density × window²) of them).
    cap_radius_m, base_radius_m
        Exactly one: the sphere radius R of every cap (a cap of height h then has the base
        radius :func:`base_radius`), or the base radius b of every cap, R following from its
        height (:func:`cap_radius`: the fixed-base protocol).
    height_m, height_sd_m
        The caps' tops above the plane, normal with this mean and sd, clipped at 0 (a cap
        drawn at or below the plane is absent: the realised density counts the rest).  A top
        above R is a hemisphere on a vertical stem.
    caps_only
        Contact only on the caps (the suspended state); else anywhere, the plane included.

    Raises
    ------
    InputError
        Caps that cannot be placed without overlap at this density; neither or both radii.
    """
    if (cap_radius_m is None) == (base_radius_m is None):
        raise InputError("asperities need exactly one of cap_radius_m (the sphere radius) "
                         "and base_radius_m (the fixed-base protocol)")
    if not height_m > 0:
        raise InputError(f"asperity height {height_m:g} m must be > 0")
    rng = np.random.default_rng(seed)
    drawn = int(round(density_per_m2 * window_m**2))
    if drawn < 1:
        raise InputError(f"density {density_per_m2:g} /m² puts no asperity in a window of "
                         f"{window_m:g} m; enlarge [contact] window_m")
    tops = np.clip(rng.normal(height_m, height_sd_m, drawn), 0.0, None)
    tops = tops[tops > 0]  # a cap at or below the plane does not protrude
    count = tops.size
    if count < 1:
        raise InputError(f"every asperity drawn lies at or below the base plane (height "
                         f"{height_m:g} ± {height_sd_m:g} m)")
    radii = (np.full(count, float(cap_radius_m)) if cap_radius_m is not None
             else cap_radius(base_radius_m, tops))
    base = base_radius(radii, tops)
    if 2 * base.max() >= window_m:
        raise InputError(f"a cap's base diameter ({2 * base.max():g} m) reaches across the "
                         f"{window_m:g} m window: it would overlap its own periodic image; "
                         "enlarge [contact] window_m or give smaller caps")
    coverage = float(np.sum(np.pi * base**2)) / window_m**2
    if coverage > RANDOM_PACKING:
        raise InputError(f"{count} caps of mean base radius {np.mean(base):g} m cover "
                         f"{coverage:.2f} of the window: random placement without overlap "
                         f"jams near {RANDOM_PACKING} (lower density_per_m2 or the caps' size)")
    centres: list[tuple[float, float]] = []
    tries = 0
    for i in range(count):
        while True:
            tries += 1
            if tries > max_tries:
                raise InputError(
                    f"cannot place {count} non-overlapping caps of base radius up to "
                    f"{base.max():g} m in a {window_m:g} m window (coverage "
                    f"{count * math.pi * np.mean(base**2) / window_m**2:.2f}); lower the density")
            c = rng.random(2) * window_m - window_m / 2
            ok = True
            for j, (cx, cy) in enumerate(centres):
                ddx = (c[0] - cx + window_m / 2) % window_m - window_m / 2
                ddy = (c[1] - cy + window_m / 2) % window_m - window_m / 2
                if ddx * ddx + ddy * ddy < (base[i] + base[j]) ** 2:
                    ok = False
                    break
            if ok:
                centres.append((float(c[0]), float(c[1])))
                break
    L2 = window_m**2
    x, y, X, Y = _mesh(window_m, n, 2)
    h = np.zeros(X.shape)
    slope = np.zeros(X.shape)
    factor = np.ones(X.shape)
    on_cap = np.zeros(X.shape, bool)
    for (cx, cy), top, R in zip(centres, tops, radii, strict=True):
        ddx = (X - cx + window_m / 2) % window_m - window_m / 2
        ddy = (Y - cy + window_m / 2) % window_m - window_m / 2
        hc, sc, fc = _cap(ddx, ddy, R, top)
        cap = hc > 0
        h = np.where(cap, hc, h)
        slope = np.where(cap, sc, slope)
        factor = np.where(cap, fc, factor)
        on_cap |= cap
    return Surface(x, y, h, slope, on_cap if caps_only else np.ones(h.shape, bool),
                   "asperities",
                   {"count": count, "centres_m": centres, "tops_m": tops.tolist(),
                    "density_per_m2": count / window_m**2,
                    "requested_density_per_m2": density_per_m2,
                    "below_plane": drawn - count,
                    "cap_radius_m": float(np.mean(radii)),
                    "base_radius_m": float(np.mean(base)),
                    "protocol": "fixed base" if base_radius_m is not None else "fixed radius",
                    "radii_m": radii.tolist(), "base_radii_m": base.tolist(),
                    "intimate_area_increase_max": intimate_area_increase(radii, tops) / L2,
                    "caps_only": caps_only,
                    "cap_radius_cells": float(np.mean(base)) / (window_m / n)},
                   area_factor=factor, raised=on_cap)


def from_file(path, window_m: float, n: int | None = None) -> Surface:
    """A square height map (.npy, or .csv of numbers) spanning ``window_m``; x-slope by
    centred differences (the file carries no geometry)."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: height map not found")
    try:
        h = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",")
    except Exception as exc:  # noqa: BLE001 - the user's file
        raise InputError(f"{path}: not a readable height map ({exc})") from None
    h = np.asarray(h, float)
    if h.ndim != 2 or h.shape[0] != h.shape[1]:
        raise InputError(f"{path}: expected a square 2-D height map, got shape {h.shape}")
    if not np.isfinite(h).all():
        raise InputError(f"{path}: the height map holds NaN or inf")
    if n is not None and n != h.shape[0]:
        m = h.shape[0]
        if n > m or m % n:
            raise InputError(f"{path}: the map is {m}² but the contact grid is {n}² (set "
                             f"[contact] grid = {m}, or give a map whose side is a multiple "
                             "of the grid's: the error estimate solves the half grid too)")
        f = m // n  # a coarser grid (the half-grid error estimate): the map's block means
        h = h.reshape(n, f, n, f).mean(axis=(1, 3))
    m = h.shape[0]
    x = _grid(window_m, m)
    d = window_m / m
    slope = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) / (2 * d)
    slope_y = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) / (2 * d)
    return Surface(x, x.copy(), h, slope, np.ones(h.shape, bool), "file", {"path": str(path)},
                   area_factor=np.sqrt(1 + slope**2 + slope_y**2))


__all__ = ["KINDS", "Surface", "SurfaceKind", "asperities", "base_radius", "cap_radius",
           "from_file", "sinusoid", "sphere"]


@dataclass(frozen=True)
class SurfaceKind:
    """One kind of ``[surface]``: the keys it needs and how it is built.

    Attributes
    ----------
    name
        The value of ``[surface] kind``.
    keys
        The ``[surface]`` keys the kind needs (the scene refuses it without them).
    build
        ``build(settings, window_m, n, seed=..., caps_only=..., folder=...)`` → :class:`Surface`
        on an n-point grid (n × n in 2-D); ``seed`` draws random placements, ``caps_only``
        is the suspended state (no ``base_plane_contact``), ``folder`` the scene's folder for
        relative paths.
    profile
        Whether the settings give a 1-D profile (n points, not n²).
    one_of
        Groups of keys of which exactly one must be given (e.g. a cap's sphere radius or its
        base radius).
    optional
        Keys the kind may take beyond those (the scene refuses any other ``[surface]`` key
        given for it).
    """

    name: str
    keys: tuple[str, ...]
    build: Callable[..., Surface]
    profile: Callable[[Any], bool] = lambda s: False
    one_of: tuple[tuple[str, ...], ...] = ()
    optional: tuple[str, ...] = ()

    @property
    def allowed(self) -> set[str]:
        return {"kind", *self.keys, *self.optional, *(k for g in self.one_of for k in g)}


#: Every surface kind, read by the scene (its keys) and the contact stage (its builder).
KINDS: dict[str, SurfaceKind] = {k.name: k for k in (
    SurfaceKind("sphere", ("radius_m",),
                lambda s, L, n, **_: sphere(L, n, s.radius_m, ndim=s.dimension),
                lambda s: s.dimension == 1, optional=("dimension",)),
    SurfaceKind("cylinder", ("radius_m",),
                lambda s, L, n, **_: sphere(L, n, s.radius_m, ndim=1), lambda s: True),
    SurfaceKind("sinusoid", ("amplitude_m", "wavelength_m"),
                lambda s, L, n, **_: sinusoid(L, n, s.amplitude_m, s.wavelength_m,
                                              ndim=s.dimension),
                lambda s: s.dimension == 1, optional=("dimension",)),
    SurfaceKind("asperities", ("density_per_m2", "height_m"),
                lambda s, L, n, seed, caps_only, **_: asperities(
                    L, n, s.density_per_m2, s.cap_radius_m, s.height_m, s.height_sd_m,
                    seed=seed, caps_only=caps_only, base_radius_m=s.base_radius_m),
                one_of=(("cap_radius_m", "base_radius_m"),), optional=("height_sd_m",)),
    SurfaceKind("file", ("path",),
                lambda s, L, n, folder, **_: from_file(Path(folder) / s.path, L, n)),
)}
