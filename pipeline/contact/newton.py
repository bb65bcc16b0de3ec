"""The Fischer–Burmeister semismooth Newton iteration on the contact problem.

Used by the strategy (:mod:`pipeline.contact.solver`) to find a contact set where the active
set cycles or the loss displaces the set; its linear systems are solved densely or by the
flexible GMRES of :mod:`pipeline.contact.linalg`, preconditioned by the set's band-corrected
inverse (:class:`~pipeline.contact.operators.SetInverse`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pipeline.contact.linalg import _gmres
from pipeline.contact.operators import Kernel, SetInverse, SetKernel, _bordered
from pipeline.contact.options import DEFAULT_OPTIONS, SolverOptions
from pipeline.contact.surfaces import Surface


def _newton_gmres(kernel: Kernel, idx: NDArray, da: NDArray, db: NDArray, kappa: float,
                  k0: float, rhs: NDArray, rtol: float,
                  options: SolverOptions = DEFAULT_OPTIONS) -> tuple[NDArray, int]:
    """GMRES on the Fischer–Burmeister Newton system [da + db K/κ, −db/κ; 1ᵀ/N, 0] over the
    points idx.  Scaled by κ/db, a row is the kernel plus λ = κ da/db ≥ 0 on the diagonal.
    Preconditioner: the rows with λ < K(0) (the contact's interior, where the kernel
    dominates) count as λ = 0, those with λ up to ``options.soft_max`` K(0) (the edge, where
    complementarity is mixed) keep their λ, and together they get the inverse of
    (K + diag λ) on their points (:class:`SetInverse` with soft points: on the 1e-3 and 3e-4
    sets of an SLS with E∞/E0 = 1000 on 256², 20 % fewer iterations than with the edge rows
    on their diagonal, half as many on the first step).  The rest (nearly out of contact,
    λ → ∞) get their diagonal da + db K(0)/κ.  Soft rows from 0.1 K(0) take 256²'s 1e-3
    solve from 153 to 99 iterations but 512²'s from 221 to 444 (its longer edge's band then
    outgrows ``options.band_max``); beyond 30 K(0) the truncated band cannot cancel the rows' large
    scaled residuals (with 1e6 a many-spot contact took 800 iterations a step, not 35)."""
    shape = kernel.shape
    N, n = int(np.prod(shape)), idx.size
    lam = kappa * da / db  # ≥ 0: da, db ≤ 0, db < 0 on idx
    krow = lam < k0
    srow = ~krow & (lam < options.soft_max * k0)
    iC = np.flatnonzero(krow | srow)  # the rows of the set's inverse
    iK, iB = np.flatnonzero(krow), np.flatnonzero(~krow & ~srow)
    mask = np.zeros(N, dtype=bool)
    mask[idx[krow]] = True
    soft = np.zeros(N, dtype=bool)
    soft[idx[srow]] = True
    # the soft points' λ in flat order (idx is sorted, so idx[srow] is)
    inverse = SetInverse(kernel, mask.reshape(shape), soft=(soft.reshape(shape), lam[srow]),
                         single=True, options=options)
    diag_B = da[iB] + db[iB] * k0 / kappa

    on = np.zeros(N, dtype=bool)
    on[idx] = True
    K_S = SetKernel(kernel, on.reshape(shape))

    def mv(z):
        Kf = K_S(z[:n])
        return np.concatenate([da * z[:n] + db * (Kf - z[n]) / kappa, [z[:n].sum() / N]])

    def pre(r):
        x = np.zeros(n + 1)
        x[iB] = r[iB] / diag_B
        g = r[iC] * kappa / db[iC]  # the kernel rows as displacement residuals
        rm = float(g.mean()) if iC.size else 0.0
        x[iC] = inverse(g - rm) if iC.size else g
        # the load row fixes the mean of the contact's (λ = 0) pressures
        y = x[iK]
        x[iK] = y - y.mean() + (r[n] - (x[:n].sum() - y.sum()) / N) * N / max(iK.size, 1)
        x[n] = -rm
        return x

    # flexible GMRES keeps two sets of `restart` vectors of the system's size: ~200 MB at most
    restart = int(min(n + 1, 150, max(30, 1.25e7 // (n + 1))))
    d, its, _ = _gmres(mv, pre, rhs, rtol=rtol, restart=restart, maxiter=1500)
    return d, its

def fischer_burmeister(surface: Surface, kernel: Kernel, mean_pressure_Pa: float,
                       p0: NDArray, tol: float = 1e-6, max_newton: int = 80,
                       settle: float | None = None,
                       options: SolverOptions = DEFAULT_OPTIONS
                       ) -> tuple[NDArray, int, int, float, str]:
    """Semismooth Newton on the Fischer–Burmeister form of the contact problem.

    Complementarity p ≥ 0, w ≥ 0, p·w = 0 (w = gap/κ, κ the median compliance, so that w is
    a pressure) is written φ(p, w) = √(p² + w²) − p − w = 0 at every point, with the load as
    one linear row; Newton steps on φ with a backtracking line search on ½‖φ‖² are globally
    convergent for this problem (the compliance has a positive-definite symmetric part, so it
    is a P-matrix), where active-set updates can cycle.  Points with p = 0 and w > 0 drop out
    of the Newton system; the rest is solved densely from the real-space kernel up to
    ``options.newton_dense_max`` points, by preconditioned GMRES (:func:`_newton_gmres`) beyond.
    Used to
    find the contact set, which the active set then finishes exactly: with ``settle``, it
    stops once rms φ is below ``settle`` (of the load) and a step changed at most a fraction
    ``options.settle_change`` of the set {p > w} (measured: the set is then exact, or a few points
    off that the finish's first update corrects, 3–4 of 11 steps earlier).

    Returns
    -------
    pressure, Newton steps, GMRES iterations, rms φ / mean pressure, and why it stopped
    (``converged``, ``set settled``, ``line search`` or ``steps``).
    """
    h, allowed = surface.height_m, surface.contact_allowed
    N, shape = h.size, h.shape
    k_real = kernel.real_space
    kappa = float(np.median(np.abs(kernel.hat[kernel.q > 0])))
    p = np.where(allowed, np.clip(p0, 0.0, None), 0.0)
    p *= mean_pressure_Pa * N / p.sum()
    u = kernel(p)
    c = float(np.mean((u - h)[p > 0]))

    def state(p, u, c):
        w = (u - h - c) / kappa
        r = np.hypot(p, w)
        return w, np.where(allowed, r - p - w, 0.0), r

    w, phi, r = state(p, u, c)
    psi = 0.5 * float(np.sum(phi**2))
    why, steps, krylov = "steps", 0, 0
    support = None
    while steps < max_newton:
        res = math.sqrt(2 * psi / N) / mean_pressure_Pa
        if res < tol:
            why = "converged"
            break
        # the set {p > w} is what the active set needs: once a step leaves it (nearly)
        # unchanged near the solution, the remaining (linearly converging) steps only refine
        # the pressures that the active set's exact solve gives anyway (E∞/E0 = 1000 at
        # vτ/a = 3e-4 on 256²: the step that moved the last 2 of 4500 points, and the one
        # that confirmed it, cost more than the finish's correction)
        was, support = support, allowed & (p > w)
        if settle is not None and res < settle and was is not None \
                and np.count_nonzero(was != support) <= options.settle_change * support.sum():
            why = "set settled"
            break
        rs = np.where(r > 0, r, 1.0)
        edge = 1.0 / math.sqrt(2.0) - 1.0  # a generalized derivative at p = w = 0
        da = np.where(r > 0, p / rs - 1.0, edge)
        db = np.where(r > 0, w / rs - 1.0, edge)
        idx = np.flatnonzero((allowed & (np.abs(db) > 1e-14)).ravel())
        n = idx.size
        dai, dbi = da.ravel()[idx], db.ravel()[idx]
        rhs = np.concatenate([-phi.ravel()[idx], [mean_pressure_Pa - p.mean()]])
        if n <= options.newton_dense_max:
            A = _bordered(kernel, idx, 1.0 / N, k_real)
            A[:n] *= dbi[:, None] / kappa
            A[np.arange(n), np.arange(n)] += dai
            d = np.linalg.solve(A, rhs)
        else:  # inexact Newton: the forcing term follows the residual
            d, its = _newton_gmres(kernel, idx, dai, dbi, kappa, float(k_real.flat[0]), rhs,
                                   rtol=min(options.newton_forcing, max(res, 1e-6)),
                                   options=options)
            krylov += its
        dp = np.zeros(N)
        dp[idx] = d[:n]
        dp = dp.reshape(shape)
        du, dc = kernel(dp), d[n]
        t = 1.0
        while True:
            trial = state(p + t * dp, u + t * du, c + t * dc)
            psi_t = 0.5 * float(np.sum(trial[1] ** 2))
            if psi_t <= (1.0 - 1e-4 * t) * psi or t < 1e-8:
                break
            t *= 0.5
        if t < 1e-8:
            why = "line search"
            break
        p, u, c = p + t * dp, u + t * du, c + t * dc
        (w, phi, r), psi = trial, psi_t
        steps += 1
    return p, steps, krylov, math.sqrt(2 * psi / N) / mean_pressure_Pa, why
