"""Polonsky–Keer conjugate gradients (Polonsky & Keer 1999) for elastic contact.

CG on the contact set with the mean gap removed, conjugacy reset when the set changes, p < 0
clipped, penetrating points re-admitted, rescaled to the load; it stops when
Σ|p − p_old| / Σp < tol.  For symmetric operators only (a real modulus: elastic, or the
storage-modulus start of the viscoelastic strategy in :mod:`pipeline.contact.solver`).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from pipeline.contact.operators import Kernel
from pipeline.contact.solution import ContactSolution, solution_from_pressure
from pipeline.contact.surfaces import Surface


def polonsky_keer(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float = 1e-8,
                  max_iterations: int = 10000, p0: NDArray | None = None) -> ContactSolution:
    """Elastic contact by Polonsky–Keer conjugate gradients (symmetric operators only)."""
    t0 = time.perf_counter()
    h = surface.height_m
    allowed = surface.contact_allowed
    N = h.size
    W = mean_pressure_Pa * N
    p = np.where(allowed, mean_pressure_Pa / max(allowed.mean(), 1e-300), 0.0) if p0 is None \
        else np.where(allowed, np.clip(p0, 0, None), 0.0)
    if p.sum() <= 0:
        p = np.where(allowed, 1.0, 0.0)
    p *= W / p.sum()
    t = np.zeros_like(p)
    scale = max(float(np.ptp(h)), 1e-300)
    G_old, delta = 1.0, 0.0
    err, converged, k = np.inf, False, 0
    while k < max_iterations:
        k += 1
        u = kernel(p)
        g = u - h
        on = p > 0
        g = g - g[on].mean()
        G = float(np.sum(g[on] ** 2))
        t = np.where(on, g + delta * (G / G_old) * t, 0.0)
        G_old = G
        r = kernel(t)
        r = r - r[on].mean()
        den = float(np.sum(r[on] * t[on]))
        # a vanishing gradient on the set is convergence, not a step: its rounding-level
        # denominator (−4e-71 on a 2-column stripe contact of a y-invariant sinusoid) made a
        # step of 1e30 and emptied the set
        flat = G <= (1e-12 * scale) ** 2 * max(int(on.sum()), 1)
        tau = float(np.sum(g[on] * t[on]) / den) if den > 0 and not flat else 0.0
        p_old = p
        p = np.where(on, p - tau * t, 0.0)
        p = np.clip(p, 0.0, None)
        J = allowed & (p == 0) & (g < 0)
        delta = 0.0 if J.any() else 1.0
        p = np.where(J, p - tau * g, p)
        s = p.sum()
        if s <= 0:
            break
        p *= W / s
        err = float(np.sum(np.abs(p - p_old)) / W)
        if err < tol:
            converged = True
            break
    warnings = [] if converged else [f"Polonsky–Keer did not reach tol {tol:g} in {k} "
                                     f"iterations (last change {err:.2g})"]
    return solution_from_pressure(kernel, surface, p, "polonsky-keer", t0, k, 0, err, converged,
                                  warnings)


__all__ = ["polonsky_keer"]
