"""Spectral contact of a rigid periodic surface on a (visco)elastic half-space, load control:
the strategy that composes the solvers.

In the frame of the rigid surface the rubber slides at ``velocity_m_s`` towards +x; in steady
state a material point sees a mode e^{iq·x} at ω = q_x v, so the surface displacement (into the
rubber) is

    ũ(q) = 2 p̃(q) / (|q| E*(q_x v)),       E*(ω) = 2 G*(ω)/(1 − ν),

with the mean (q = 0) left to the rigid approach.  E*(−ω) = conj E*(ω) keeps the kernel real;
on the Nyquist line the real part is used.  Contact: where p > 0 the rubber follows the surface,
u = h − h_max + δ; elsewhere the gap u − h + h_max − δ ≥ 0 and p = 0; the mean pressure is the
load.

The house (each solver starts from a given state and returns; only this module decides what
comes next):

====================================  ======================================================
:mod:`pipeline.contact.operators`     the kernel, its restriction to a set, the set's inverse
:mod:`pipeline.contact.linalg`        flexible right-preconditioned GMRES
:mod:`pipeline.contact.polonsky_keer` Polonsky–Keer CG, real moduli only
:mod:`pipeline.contact.active_set`    trial sets + bordered solves; returns a status
:mod:`pipeline.contact.newton`        Fischer–Burmeister semismooth Newton for the set
:mod:`pipeline.contact.options`       every knob, with its default and reason
:mod:`pipeline.contact.solution`      the result type
====================================  ======================================================

The strategy.  :func:`solve_contact` uses the active set (faster, also on elastic problems)
with Polonsky–Keer as the elastic fallback and for 1-D elastic profiles.  The active set starts
(:func:`_start`) from the elastic contact with Re E*, or — where the loss modulus matters at
the contact's scales and that set is far too large — from the same problem solved on the grid
half as fine; where the loss only displaces it (a measure between ``options.loss_shift`` and
``options.loss_dominance``), the Newton iteration finds the set at once, from the coarsest grid
up (the Newton ladder).  When the search reports a cycle or a misplaced start (measured for an
SLS with E∞/E0 = 1000 at vτ/a ≈ 3e-4 … 2e-3), the Fischer–Burmeister iteration finds the
contact set from the half grid's solution and the active set finishes from it
(:func:`_newton_rescue`); where the half grid's set already cycled, the Newton iteration runs
at once.  The half grid is solved by this same strategy, so the recursion lives here alone.
Converged means both the set and the linear solves converged; otherwise the result says why.

Float64 (but for the band preconditioner's LU), rfft with ``scipy.fft`` workers; the memory is
a few N² arrays plus at most ~200 MB of Krylov vectors and the band's LUs (pieces of ≤
``options.band_max`` points, 18 MB each).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from pipeline.contact.active_set import SetSearch, search_set
from pipeline.contact.newton import fischer_burmeister
from pipeline.contact.operators import Kernel, loss_dominance
from pipeline.contact.options import DEFAULT_OPTIONS, SolverOptions
from pipeline.contact.polonsky_keer import polonsky_keer
from pipeline.contact.solution import ContactSolution, solution_from_pressure
from pipeline.contact.surfaces import Surface
from pipeline.materials import Prony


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
        polonsky_keer(coarse, ck.symmetric(), mean_pressure_Pa, tol=1e-3,
                      max_iterations=options.start_iterations).pressure_Pa
    # the coarse level's own exact finish pays only where the next level is costly
    # (options.large_grid; measured in the README, "Contact model")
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
        p_c = polonsky_keer(coarse, ck.symmetric(), mean_pressure_Pa, tol=pk_tol,
                            max_iterations=options.start_iterations).pressure_Pa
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
                         p0=guess, max_iterations=options.start_iterations).pressure_Pa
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
        return solution_from_pressure(kernel, surface, start, "fischer-burmeister", t0,
                                      steps + krylov, 0, res, why in ("converged", "set settled"),
                                      []), steps, krylov, res, why
    fin = active_set(surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov, p0=start,
                     rescue=False, options=options)
    return fin, steps, krylov, res, why


def _with_contact(surface: Surface, p0: NDArray, mean_pressure_Pa: float) -> NDArray:
    """``p0``, or, where it touches no allowed point (a failed start), the load on the
    highest allowed points."""
    h, allowed = surface.height_m, surface.contact_allowed
    if (allowed & (p0 > 0)).any():
        return p0
    C = allowed & (h >= np.max(np.where(allowed, h, -np.inf)))
    return np.where(C, mean_pressure_Pa * h.size / max(int(C.sum()), 1), 0.0)


def active_set(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float = 1e-8,
               max_outer: int = 60, max_krylov: int = 3000,
               p0: NDArray | None = None, rescue: bool = True,
               options: SolverOptions = DEFAULT_OPTIONS) -> ContactSolution:
    """Contact for a non-symmetric (moving-frame viscoelastic) operator: the strategy around
    the active-set search (:func:`~pipeline.contact.active_set.search_set`).

    Without ``p0`` it starts from :func:`_start`.  Should the set not settle on a
    non-symmetric kernel (``rescue``), the contact set is found by :func:`fischer_burmeister`
    from the half grid's solution and the active set finishes from it (``rescue=False``: then
    the band preconditioner from the first solve, at the full tolerance, warm-started from
    ``p0``).  When the start already solved the half grid and that needed the rescue, or the
    loss displaces the start's set (the Newton ladder), the set updates are skipped."""
    t0 = time.perf_counter()
    half, direct = None, False
    if p0 is None or not np.any(p0 > 0):
        p0, half, newton = _start(surface, kernel, mean_pressure_Pa, tol, options=options)
        # a half grid whose own set cycled predicts the same here: straight to the Newton
        # rescue, as where the start's set is displaced by the loss (the Newton ladder)
        direct = rescue and (newton or (half is not None
                                        and half.solver.endswith("fischer-burmeister")))
        if direct:
            search = SetSearch(np.zeros(surface.height_m.shape), 0, 0, 0.0, "skipped",
                               "skipped, as the loss displaces the start's set (Newton ladder)"
                               if newton else "skipped, as the half grid's set cycled")
    p0 = _with_contact(surface, p0, mean_pressure_Pa)
    if not direct:
        search = search_set(surface, kernel, mean_pressure_Pa, tol, p0, max_outer, max_krylov,
                            rescue=rescue, options=options)
    warnings = [] if search.converged else [f"active set: {search.diagnosis}"]
    if search.converged or not rescue or kernel.real:
        return solution_from_pressure(kernel, surface, search.pressure_Pa, "active-set gmres",
                                      t0, search.iterations, search.outer_iterations,
                                      search.residual, search.converged, warnings)
    fin, steps, fb_krylov, fb_res, fb_why = _newton_rescue(
        surface, kernel, mean_pressure_Pa, tol, max_outer, max_krylov, p0, half,
        options=options)
    note = (f"after {fin.outer_iterations} set updates from {steps} Fischer–Burmeister "
            f"Newton steps (rms φ {fb_res:.1e} of the load, {fb_why})")
    return replace(fin, solver="active-set gmres + fischer-burmeister",
                   iterations=search.iterations + fin.iterations + steps + fb_krylov,
                   outer_iterations=search.outer_iterations + fin.outer_iterations,
                   wall_time_s=time.perf_counter() - t0,
                   warnings=[] if fin.converged else
                   warnings + [w + "; " + note for w in fin.warnings])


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


__all__ = ["ContactSolution", "Kernel", "active_set", "loss_dominance", "polonsky_keer",
           "solve_contact"]
