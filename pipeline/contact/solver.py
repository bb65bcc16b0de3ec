"""Spectral contact of a rigid periodic surface on a (visco)elastic half-space, load control.

In the frame of the rigid surface the rubber slides at ``velocity_m_s`` towards +x; in steady
state a material point sees a mode e^{iq·x} at ω = q_x v, so the surface displacement (into the
rubber) is

    ũ(q) = 2 p̃(q) / (|q| E*(q_x v)),       E*(ω) = 2 G*(ω)/(1 − ν),

with the mean (q = 0) left to the rigid approach.  E*(−ω) = conj E*(ω) keeps the kernel real;
on the Nyquist line the real part is used.  Contact: where p > 0 the rubber follows the surface,
u = h − h_max + δ; elsewhere the gap u − h + h_max − δ ≥ 0 and p = 0; the mean pressure is the
load.

Two solvers:

- Polonsky–Keer conjugate gradients (1999), for a real modulus only — CG on the contact set
  with the mean gap removed, conjugacy reset when the set changes, p < 0 clipped, penetrating
  points re-admitted, rescaling to the load; stop when Σ|p − p_old| / Σp < tol;
- an active set, for any modulus (the moving-frame viscoelastic operator is not symmetric, and
  Polonsky–Keer stalls on it): on each trial contact set C the bordered system
  [K_CC −1; 1ᵀ 0][p_C; c] = [h_C; load] is solved — by GMRES with FFT mat-vecs (on a zero-padded
  sub-window twice the set's extent, exact: :class:`SetKernel`), preconditioned by the
  whole-window inverse |q|E*/2 (exact in full contact; where that crawls, corrected by the
  exterior band next to the set, :class:`SetInverse`), loose while the set still moves and at the
  full tolerance once it has settled, or by a dense LU where that costs less than the GMRES
  iterations of the last solve (sets of ≤ ``options.dense_max`` points).  Points with p < 0
  leave C first;
  penetrating points join once none leaves, until C no longer changes. Converged means both the
  set and the linear solves converged; otherwise the result says so.  It starts from the elastic
  contact with Re E*, or — where the loss modulus matters at the contact's scales and that set is
  far too large — from the same problem solved on the grid half as fine; where the loss only
  displaces it (a measure between ``options.loss_shift`` and ``options.loss_dominance``), the
  Newton iteration
  below finds the set at once, from the coarsest grid up (the Newton ladder).  When the count of
  points with tension or penetration stops falling (a cycle: measured for an SLS with E∞/E0 = 1000
  at vτ/a ≈ 3e-4 … 2e-3) a Fischer–Burmeister semismooth Newton iteration finds the contact set
  and the active set finishes from it; where the half grid's set already cycled, the Newton
  iteration runs at once.  Its linear systems go to a flexible right-preconditioned GMRES
  (:func:`_gmres`, solved to the forcing on the true residual), their band's LU in single
  precision.

:func:`solve_contact` uses the active set (faster, also on elastic problems) with Polonsky–Keer
as the elastic fallback and for 1-D elastic profiles.

Where the pieces live: the operators in :mod:`pipeline.contact.operators`, the Newton
iteration in :mod:`pipeline.contact.newton`, the flexible GMRES in
:mod:`pipeline.contact.linalg`, every knob in :mod:`pipeline.contact.options`.  This module
holds the result type, Polonsky–Keer, the active set and the strategy, which still call each
other (the active set asks the strategy for its start and its Newton rescue; both solve the
half grid with the active set).

Float64 (but for that preconditioner's LU), rfft with ``scipy.fft`` workers; the memory is a
few N² arrays plus at most ~200 MB of Krylov vectors and the band's LUs (pieces of ≤
``options.band_max`` points, 18 MB each).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy.sparse.linalg import LinearOperator, gmres

from pipeline.contact.newton import fischer_burmeister
from pipeline.contact.operators import Kernel, SetInverse, SetKernel, _bordered
from pipeline.contact.options import DEFAULT_OPTIONS, SolverOptions
from pipeline.contact.surfaces import Surface
from pipeline.materials import Prony


@dataclass(frozen=True)
class ContactSolution:
    """A converged (or flagged) contact state; SI.

    Attributes
    ----------
    pressure_Pa, gap_m, displacement_m
        On the surface's grid; the displacement is into the rubber, up to the approach.
    contact
        p > 0.
    mean_pressure_Pa, contact_fraction
        The load per nominal area and the fraction of the window in contact.
    approach_m
        δ: the rigid surface's highest point sits δ deep in the undeformed rubber.
    converged, iterations, outer_iterations, residual
        Convergence record: total Krylov/CG iterations, active-set updates (0 for
        Polonsky–Keer), and the last relative pressure change or Krylov residual.
    solver
        ``polonsky-keer`` or ``active-set gmres``.
    wall_time_s
        Time of the solve, s.
    """

    pressure_Pa: NDArray
    gap_m: NDArray
    displacement_m: NDArray
    contact: NDArray[np.bool_]
    mean_pressure_Pa: float
    contact_fraction: float
    approach_m: float
    converged: bool
    iterations: int
    outer_iterations: int
    residual: float
    solver: str
    wall_time_s: float
    warnings: list = field(default_factory=list)


def _dense_is_cheaper(n: int, N: int, iterations: int, options: SolverOptions) -> bool:
    """Whether a dense LU of an n-point set costs less than ``iterations`` GMRES iterations
    on an N-point grid (a mild kernel needs ~10 iterations on a sphere's 1400 points at 128²,
    where the dense LU costs as much as 200)."""
    work = iterations * (N * math.log2(max(N, 2)) + options.iteration_overhead)
    return n <= options.dense_max and options.dense_cost * float(n) ** 3 < work


def _finish(kernel, surface, p, solver, t0, it, outer, residual, converged, warnings):
    u = kernel(p)
    h = surface.height_m
    on = p > 0
    # the approach that makes the mean gap over the contact zero: u = h + c there
    c = float(np.mean((u - h)[on])) if on.any() else float(np.min(u - h))
    gap = u - h - c
    approach = float(-c + h.max() - 0.0) if on.any() else 0.0
    return ContactSolution(pressure_Pa=p, gap_m=gap, displacement_m=u - c, contact=on,
                           mean_pressure_Pa=float(p.mean()), contact_fraction=float(on.mean()),
                           approach_m=approach, converged=bool(converged), iterations=int(it),
                           outer_iterations=int(outer), residual=float(residual),
                           solver=solver, wall_time_s=time.perf_counter() - t0,
                           warnings=warnings)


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
    return _finish(kernel, surface, p, "polonsky-keer", t0, k, 0, err, converged, warnings)


def loss_dominance(kernel: Kernel, pressure_Pa: NDArray) -> float:
    """How much the loss modulus matters where a pressure map lives: the elastic energy of
    the pressure with the storage modulus Re E* over that with |E*|, each mode weighted by
    |p̃(q)|²/|q|.  1 for an elastic or slow/fast (relaxed/glassy) contact; large where
    E'' ≫ E' at the contact's scales."""
    P2 = np.abs(sfft.rfftn(pressure_Pa, workers=kernel.workers)) ** 2
    w = np.where(kernel.q > 0, P2 / np.where(kernel.q > 0, kernel.q, 1.0), 0.0)
    den = float(np.sum(w / np.abs(kernel.modulus)))
    return float(np.sum(w / kernel.modulus.real)) / den if den > 0 else 1.0


def _coarsened(surface: Surface) -> Surface:
    """The same window on a grid half as fine: heights and slopes averaged over 2 × 2 cells
    (whose centres are the coarse cell centres), contact allowed where any fine cell allows it."""
    n = surface.x_m.size
    x = surface.x_m.reshape(-1, 2).mean(axis=1)
    if surface.ndim == 1:
        def block(a):
            return a.reshape(-1, 2).mean(axis=1)

        allowed = surface.contact_allowed.reshape(-1, 2).any(axis=1)
        return Surface(x, None, block(surface.height_m), block(surface.slope_x), allowed,
                       surface.kind)

    def block(a):
        return a.reshape(n // 2, 2, n // 2, 2).mean(axis=(1, 3))

    allowed = surface.contact_allowed.reshape(n // 2, 2, n // 2, 2).any(axis=(1, 3))
    return Surface(x, x.copy(), block(surface.height_m), block(surface.slope_x), allowed,
                   surface.kind)


def _prolonged(p: NDArray) -> NDArray:
    """A coarse-grid map on the grid twice as fine (each coarse cell to its 2 × 2 cells)."""
    out = np.repeat(p, 2, axis=-1)
    return np.repeat(out, 2, axis=0) if p.ndim == 2 else out


def _half_grid(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float,
               max_outer: int = 60, max_krylov: int = 3000, newton: bool = False,
               coarse_start: NDArray | None = None,
               options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution | None:
    """The same problem on the grid half as fine (:func:`_coarsened`) at a loose tolerance,
    or None where the grid is odd or would fall below ``options.coarse_min``.  ``newton``: straight
    to the Newton rescue there (the fine grid's set cycled, so the half grid's would too),
    from ``coarse_start`` (the half grid's Re E* contact) when it is at hand."""
    n = surface.x_m.size
    if n % 2 or n // 2 < options.coarse_min:
        return None
    coarse = _coarsened(surface)
    ck = Kernel(coarse, kernel.material, kernel.velocity_m_s)
    tol = max(tol, 1e-4)
    if not newton:
        return active_set(coarse, ck, mean_pressure_Pa, tol, max_outer, max_krylov,
                          options=options)
    p0 = coarse_start if coarse_start is not None else \
        polonsky_keer(coarse, ck.symmetric(), mean_pressure_Pa, tol=1e-3).pressure_Pa
    # the coarse level's own exact finish pays where the next level is costly: from 256² on
    # (512² at vτ/a = 3e-4: 7 fine Newton steps instead of 9, 12 % faster; on 128² and 256²
    # the finish of their coarser levels cost 5–10 %)
    fin, *_ = _newton_rescue(coarse, ck, mean_pressure_Pa, tol, max_outer, max_krylov, p0,
                             finish=coarse.height_m.size >= options.large_grid,
                             options=options)
    return fin


def _start(surface: Surface, kernel: Kernel, mean_pressure_Pa: float,
           tol: float, options: SolverOptions = DEFAULT_OPTIONS
           ) -> tuple[NDArray, ContactSolution | None, bool]:
    """A starting pressure for the active set, the half-grid solution when it was used, and
    whether the contact set is better found by the Newton ladder at once.

    The elastic contact with the storage modulus Re E* (a symmetric kernel, solved fast by
    Polonsky–Keer) is a slightly too large set that the active set shrinks in a few updates
    (measured: 4 updates instead of 29 from |E*| on a stiff SLS at low speed).  Where the
    loss modulus matters at the contact's own scale (near the loss peak) that set is far too
    large — up to 11× the area for an SLS with E∞/E0 = 1000 — and the active set would shrink
    it by a fringe per update (24 updates).  That is detected by :func:`loss_dominance` of
    that start exceeding ``options.loss_dominance``; the start is then the viscoelastic solution on
    the
    grid half as fine (recursively, at a loose tolerance), which is off by about a coarse
    cell along the edge.

    The test is made on the half grid's Re E* contact where there is one (the measure is a
    property of the contact's scales: the same to 3 digits on 64², 128² and 256² spheres),
    so a loss-dominated start never solves the fine grid's; otherwise the fine grid's
    Polonsky–Keer starts from it (half the iterations).

    Where the loss matters moderately (``options.loss_shift`` < measure ≤
    ``options.loss_dominance``, from
    ``options.loss_shift_large`` on grids of ``options.large_grid`` points or more) the
    Re E* set is a little too large and displaced (the loss moves the contact forward); the
    active set shrinks such a set a fringe per update and, on a stiff solid, cycles (E∞/E0 =
    1000 at vτ/a = 3e-4: 10 updates on 128², a misplaced start on 256²).  The Newton ladder —
    Fischer–Burmeister on the coarsest grid from its Re E* contact, on each finer one from
    the prolonged solution, the active set finishing — is then the start (its timings
    against the active set: README, "Contact model").
    """
    pk_tol = max(tol, 1e-3)
    shift = (options.loss_shift_large if surface.height_m.size >= options.large_grid
             else options.loss_shift)
    guess = None
    n = surface.x_m.size
    if not kernel.real and n % 2 == 0 and n // 2 >= options.coarse_min:
        coarse = _coarsened(surface)
        ck = Kernel(coarse, kernel.material, kernel.velocity_m_s)
        p_c = polonsky_keer(coarse, ck.symmetric(), mean_pressure_Pa, tol=pk_tol).pressure_Pa
        loss = loss_dominance(ck, p_c)
        if loss > options.loss_dominance:
            half = _half_grid(surface, kernel, mean_pressure_Pa, tol, options=options)
            return np.where(surface.contact_allowed, _prolonged(half.pressure_Pa), 0.0), half, \
                False
        if loss > shift:
            half = _half_grid(surface, kernel, mean_pressure_Pa, tol, newton=True,
                              coarse_start=p_c, options=options)
            if half is not None and half.converged:
                return np.where(surface.contact_allowed, _prolonged(half.pressure_Pa), 0.0), \
                    half, True
        guess = _prolonged(p_c)
    p_re = polonsky_keer(surface, kernel.symmetric(), mean_pressure_Pa, tol=pk_tol,
                         p0=guess).pressure_Pa
    newton = not kernel.real and shift < loss_dominance(kernel, p_re) <= options.loss_dominance
    return p_re, None, newton


def _newton_rescue(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float,
                   max_outer: int, max_krylov: int, p0: NDArray,
                   half: ContactSolution | None = None, finish: bool = True,
                   options: SolverOptions = DEFAULT_OPTIONS):
    """The contact set by :func:`fischer_burmeister`, finished by the active set.

    The Newton system grows with its start's support, so it starts from the (itself
    rescued, if need be) solution on the half grid — ``half`` when the start already solved
    it — where the grid allows, else from ``p0``.  Returns the finishing active set's
    solution and the Newton record (steps, Krylov iterations, residual, why it stopped).
    Without ``finish`` (a coarse level of the Newton ladder below ``options.large_grid``, whose
    solution is only the next level's start) the Newton iterate itself, converged where its
    set settled."""
    t0 = time.perf_counter()
    if half is None:
        half = _half_grid(surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov,
                          newton=True, options=options)
    fb_start = p0
    if half is not None and half.converged:
        fb_start = np.where(surface.contact_allowed, _prolonged(half.pressure_Pa), 0.0)
    p_fb, steps, krylov, res, why = fischer_burmeister(surface, kernel, mean_pressure_Pa,
                                                       fb_start, settle=options.settle,
                                                       options=options)
    # the Newton iterate's support as the start; tiny pressures are noise of the smoothed
    # complementarity, not contact
    start = np.where(p_fb > 1e-6 * p_fb.max(), p_fb, 0.0)
    if not finish:
        return _finish(kernel, surface, start, "fischer-burmeister", t0, steps + krylov, 0, res,
                       why in ("converged", "set settled"), []), steps, krylov, res, why
    fin = active_set(surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov, p0=start,
                     rescue=False, options=options)
    return fin, steps, krylov, res, why


def active_set(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float = 1e-8,
               max_outer: int = 60, max_krylov: int = 3000,
               p0: NDArray | None = None, rescue: bool = True,
               options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution:
    """Contact for a non-symmetric (moving-frame viscoelastic) operator: active set + GMRES.

    Should the set not settle on a non-symmetric kernel (``rescue``), the contact set is found
    by :func:`fischer_burmeister` from the half grid's solution and the active set finishes
    from it (``rescue=False``: then the band preconditioner from the first solve, at the full
    tolerance, warm-started from ``p0``).  When the start already solved the half grid and
    that needed the rescue, the set updates are skipped."""
    t0 = time.perf_counter()
    h = surface.height_m
    allowed = surface.contact_allowed
    N = h.size
    half = None
    if p0 is None or not np.any(p0 > 0):
        p0, half, newton = _start(surface, kernel, mean_pressure_Pa, tol, options=options)
        # a half grid whose own set cycled predicts the same here: straight to the Newton
        # rescue, as where the start's set is displaced by the loss (the Newton ladder)
        direct = rescue and (newton or (half is not None
                                        and half.solver.endswith("fischer-burmeister")))
    else:
        direct = newton = False
    C = allowed & (p0 > 0)
    if not C.any():  # a start without contact (a failed start): the highest allowed points
        C = allowed & (h >= np.max(np.where(allowed, h, -np.inf)))
        p0 = np.where(C, mean_pressure_Pa * N / max(int(C.sum()), 1), 0.0)
    iters, residual, krylov_ok = 0, 0.0, True
    # with a rescue to hand, a set whose GMRES solves crawl goes to it early (the largest
    # converging case measured, E∞/E0 = 1000 at vτ/a = 1e-4 on 256², used 168); without, all
    budget = options.krylov_budget if rescue and not kernel.real else 3 * max_krylov
    z_prev = None
    last_iterations = options.first_iterations
    p = np.zeros(h.shape)
    history: list[int] = []
    best_wrong, best_at, stalled = 1 << 62, 0, False
    first_join = 0  # penetrating points after the first solve, when points also had tension
    misplaced = False
    converged = False
    outer = 0
    kappa = float(np.median(np.abs(kernel.hat[kernel.q > 0])))  # balances the load row
    loose = max(tol, 1e-4) if tol < 1e-4 else None
    banded = not rescue and not kernel.real  # the finish of a rescue: a known stiff set
    if banded:
        # the set comes from the Newton iteration and is (nearly) right: solve it at the
        # full tolerance at once, from the Newton pressures and their approach
        loose = None
        u0 = kernel(np.where(C, p0, 0.0))
        z_prev = np.concatenate([p0[C].ravel(), [float(np.mean((u0 - h)[C]))]])
    while outer < max_outer and not direct:
        outer += 1
        idx = np.flatnonzero(C.ravel())
        n = idx.size

        K_C = SetKernel(kernel, C)

        def mv(z, n=n, K_C=K_C):
            return np.concatenate([K_C(z[:n]) - z[n], [kappa * z[:n].sum() / N]])

        # dense where its LU costs less than the GMRES iterations the last solve took
        dense = _dense_is_cheaper(n, N, last_iterations, options)
        inverse = [None if dense else SetInverse(kernel, C, band=banded, options=options)]

        def pre(r, n=n, inverse=inverse):
            # the exact inverse of the bordered operator in full contact: the mean-free part
            # of the displacement residual gives the pressure's variation, the load row its
            # mean, and the residual's mean the approach
            rm = float(r[:n].mean())
            g = inverse[0](r[:n] - rm)
            g += r[n] / kappa * N / n - g.mean()
            return np.concatenate([g, [-rm]])

        A = LinearOperator((n + 1, n + 1), matvec=mv, dtype=float)
        M = LinearOperator((n + 1, n + 1), matvec=pre, dtype=float)
        count = [0]

        def cb(_, count=count):
            count[0] += 1

        rhs = np.concatenate([h.ravel()[idx], [kappa * mean_pressure_Pa]])
        if dense:
            # a small contact set: the bordered matrix from the real-space kernel, solved
            # directly (cheaper than Krylov there, and immune to the operator's non-normality)
            z = np.linalg.solve(_bordered(kernel, idx, kappa / N, kernel.real_space), rhs)
            residual = float(np.linalg.norm(mv(z) - rhs) / np.linalg.norm(rhs))
            iters += 1
            loose = None
        else:
            # GMRES keeps `restart` vectors of the contact set's size: bound them to ~200 MB
            restart = int(min(n + 1, 200, max(30, 2.5e7 // (n + 1))))
            z = z_prev
            # inexact while the set still moves (a loose solve tells who leaves and who
            # joins), the full tolerance once it has settled
            rtol = tol if loose is None else loose
            for _ in range(4):  # GMRES tests the preconditioned residual: check the true one
                # the band costs an LU per set and two more FFTs per iteration: a complex
                # kernel tries the plain inverse for options.band_after iterations first
                plain = not banded and not kernel.real
                cap = max(1, min(max_krylov, budget - iters - count[0]) // restart)
                before = count[0]
                z, info = gmres(A, rhs, x0=z, rtol=rtol,
                                restart=min(restart, options.band_after) if plain else restart,
                                maxiter=1 if plain else cap, M=M, callback=cb,
                                callback_type="pr_norm")
                residual = float(np.linalg.norm(mv(z) - rhs) / np.linalg.norm(rhs))
                if residual <= 10 * rtol:
                    break
                if plain:
                    if count[0] - before >= options.band_after:  # it crawls (a stiff set): the band
                        banded = True  # from here on
                        inverse[0] = SetInverse(kernel, C, options=options)
                elif info > 0:  # the iteration cap spent
                    break
            iters += count[0]
            last_iterations = max(count[0], 1)
            if iters > budget:
                krylov_ok = False
                break
        krylov_ok = residual <= 10 * tol or (dense and residual < 1e-10)
        c = z[n]
        p = np.zeros(N)
        p[idx] = z[:n]
        p = p.reshape(h.shape)
        gap = kernel(p) - h - c
        scale = max(float(np.ptp(h)), 1e-300)
        leave = C & (p < 0)
        join = allowed & ~C & (gap < -tol * scale)
        history.append(int(C.sum()))
        n_join = int(join.sum())
        wrong = int(leave.sum()) + n_join
        if wrong == 0:
            if loose is not None:  # settled at the loose tolerance: confirm at the full one
                loose = None
                z_prev = z
                best_wrong = 1 << 62  # the full tolerance's count starts afresh
                continue
            converged = krylov_ok
            break
        # a start set that is misplaced, not merely too large: shrinking it (the first leave
        # step) pushes penetration elsewhere, several times more of it; leave-first updates
        # move such a set a fringe at a time and end up cycling (measured over 52 runs: the
        # growth, in units of options.misplaced × the first count + 0.5 % of the set, is ≤ 0.4 where
        # the set settled and 1.6–3.1 where it cycled)
        if (rescue and not kernel.real and outer == 2 and first_join and leave.any()
                and n_join >= options.misplaced * first_join + 0.005 * C.sum()):
            stalled = misplaced = True
            break
        if outer == 1 and leave.any():
            first_join = n_join
        if wrong < best_wrong:
            best_wrong, best_at = wrong, outer
        elif outer - best_at >= options.patience:  # cycling: the wrong points stopped falling
            stalled = True
            break
        # points with tension leave first; penetrating points join only once none leaves
        # (moving both at once can cycle on a stiff moving-frame operator)
        C = C & ~leave if leave.any() else C | join
        # warm start: the pressures of the points that stay, the same approach
        nidx = np.flatnonzero(C.ravel())
        z_prev = np.concatenate([p.ravel()[nidx], [c]])
    warnings = []
    if direct:
        warnings.append("active set: skipped, as the loss displaces the start's set (Newton "
                        "ladder)" if newton else "active set: skipped, as the half grid's set "
                        "cycled")
    elif not converged:
        if iters > budget:
            why = f"the Krylov budget ({budget} iterations) is spent"
        elif not krylov_ok:
            why = "the Krylov solves did not converge"
        elif misplaced:
            why = (f"the start's set is misplaced: shrinking it raised the penetrating points "
                   f"from {first_join} to {n_join} (sizes {history})")
        elif stalled:
            why = (f"the contact set cycles: {options.patience} updates without fewer wrong points "
                   f"(sizes {history[-4:]}; best {best_wrong} points with tension or "
                   f"penetration)")
        else:
            why = f"the contact set still changed after {outer} updates (sizes {history[-4:]})"
        loss = loss_dominance(kernel, p)
        why += f"; energy-weighted |E*|/E' = {loss:.2f} at this contact's scales"
        if loss > 1.2:
            why += (" (the loss modulus matters: the moving-frame operator is far from "
                    "symmetric and the trial sets' pressures swing to large tension, as for a "
                    "standard linear solid with E∞/E0 = 1000 near vτ/a = 1e-3)")
        warnings.append(f"active set: {why}")
    p = np.clip(p, 0.0, None)
    if not converged and rescue and not kernel.real:
        fin, steps, fb_krylov, fb_res, fb_why = _newton_rescue(
            surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov, p0, half,
            options=options)
        note = (f"after {fin.outer_iterations} set updates from {steps} Fischer–Burmeister "
                f"Newton steps (rms φ {fb_res:.1e} of the load, {fb_why})")
        return replace(fin, solver="active-set gmres + fischer-burmeister",
                       iterations=iters + fin.iterations + steps + fb_krylov,
                       outer_iterations=outer + fin.outer_iterations,
                       wall_time_s=time.perf_counter() - t0,
                       warnings=[] if fin.converged else
                       warnings + [w + "; " + note for w in fin.warnings])
    return _finish(kernel, surface, p, "active-set gmres", t0, iters, outer, residual,
                   converged, warnings)


def solve_contact(surface: Surface, material: Prony, mean_pressure_Pa: float,
                  velocity_m_s: float = 0.0, tol: float = 1e-8,
                  p0: NDArray | None = None, method: str = "auto",
                  options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution:
    """Load-controlled contact.

    ``method="auto"``: the active-set GMRES solver (its preconditioner, the whole-window
    inverse, makes it 2× faster than Polonsky–Keer on an elastic 1024² Hertz problem), with
    Polonsky–Keer taking over should an elastic active set not settle; 1-D elastic profiles go
    to Polonsky–Keer directly.  ``"polonsky-keer"`` or ``"active-set"`` force one.

    Parameters
    ----------
    surface
        The rigid surface (its grid is the solver's).
    material
        The rubber (a term-less :class:`~pipeline.materials.Prony` is elastic).
    mean_pressure_Pa
        Load per nominal area, Pa (> 0).
    velocity_m_s
        Sliding speed of the rubber along +x relative to the surface, m/s.
    tol
        Relative tolerance (pressure change for Polonsky–Keer, Krylov residual for GMRES).
    p0
        A previous pressure map to start from (warm start across loads or speeds).
    method
        ``auto``, ``polonsky-keer`` or ``active-set``.
    """
    if method not in ("auto", "polonsky-keer", "active-set"):
        raise ValueError(f"unknown method {method!r}")
    if not mean_pressure_Pa > 0:
        from pipeline.errors import InputError

        raise InputError(f"the mean pressure must be > 0, got {mean_pressure_Pa:g} Pa")
    kernel = Kernel(surface, material, velocity_m_s)
    if method == "polonsky-keer" or (method == "auto" and kernel.real and surface.ndim == 1):
        if not kernel.real:
            from pipeline.errors import InputError

            raise InputError("Polonsky–Keer needs a real modulus (elastic, or no sliding)")
        return polonsky_keer(surface, kernel, mean_pressure_Pa, tol, p0=p0)
    sol = active_set(surface, kernel, mean_pressure_Pa, tol, p0=p0, options=options)
    if not sol.converged and kernel.real and method == "auto":  # the robust elastic fallback
        pk = polonsky_keer(surface, kernel, mean_pressure_Pa, tol, p0=sol.pressure_Pa)
        pk.warnings.insert(0, "active set did not converge; Polonsky–Keer took over")
        return pk
    return sol


__all__ = ["ContactSolution", "Kernel", "active_set", "polonsky_keer", "solve_contact"]
