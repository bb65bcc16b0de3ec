"""The active-set solver: the contact set by trial sets and bordered linear solves.

For any modulus (the moving-frame viscoelastic operator is not symmetric, and Polonsky–Keer
stalls on it).  On each trial contact set C the bordered system
[K_CC −1; 1ᵀ 0][p_C; c] = [h_C; load] is solved — by GMRES with FFT mat-vecs
(:class:`~pipeline.contact.operators.SetKernel`), preconditioned by the whole-window inverse
|q|E*/2 (exact in full contact; where that crawls, corrected by the exterior band next to the
set, :class:`~pipeline.contact.operators.SetInverse`), loose while the set still moves and at
the full tolerance once it has settled, or by a dense LU where that costs less than the GMRES
iterations of the last solve.  Points with p < 0 leave C first; penetrating points join once
none leaves, until C no longer changes.

:func:`search_set` starts from a given pressure map and returns a :class:`SetSearch` with its
status — converged, cycling, a misplaced start, the Krylov budget spent, unconverged linear
solves, or still moving — and never calls anything back: the strategy
(:mod:`pipeline.contact.solver`) decides what a status leads to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.linalg import LinearOperator, gmres

from pipeline.contact.operators import Kernel, SetInverse, SetKernel, _bordered, loss_dominance
from pipeline.contact.options import DEFAULT_OPTIONS, SolverOptions
from pipeline.contact.surfaces import Surface

#: The statuses of :func:`search_set`.
STATUSES = ("converged", "cycling", "misplaced start", "budget spent", "linear solves",
            "still moving", "skipped")


@dataclass(frozen=True)
class SetSearch:
    """Where an active-set search ended.

    Attributes
    ----------
    pressure_Pa
        The last set's pressures, clipped at 0, Pa.
    iterations, outer_iterations, residual
        Krylov iterations (a dense solve counts one), set updates, and the last solve's
        relative residual.
    status
        One of :data:`STATUSES` ("skipped": the strategy went to the Newton iteration without
        searching).
    diagnosis
        Why it did not converge (with the set sizes and the loss measure), "" when it did.
    """

    pressure_Pa: NDArray
    iterations: int
    outer_iterations: int
    residual: float
    status: str
    diagnosis: str = ""

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def _dense_is_cheaper(n: int, N: int, iterations: int, options: SolverOptions) -> bool:
    """Whether a dense LU of an n-point set costs less than ``iterations`` GMRES iterations
    on an N-point grid (a mild kernel needs ~10 iterations on a sphere's 1400 points at 128²,
    where the dense LU costs as much as 200)."""
    work = iterations * (N * math.log2(max(N, 2)) + options.iteration_overhead)
    return n <= options.dense_max and options.dense_cost * float(n) ** 3 < work



def search_set(surface: Surface, kernel: Kernel, mean_pressure_Pa: float, tol: float,
               p0: NDArray, max_outer: int = 60, max_krylov: int = 3000, rescue: bool = True,
               options: SolverOptions = DEFAULT_OPTIONS) -> SetSearch:
    """Active-set iterations from the pressure map ``p0`` (its support is the first set).

    Parameters
    ----------
    surface, kernel
        The rigid surface and the rubber's moving-frame operator.
    mean_pressure_Pa
        Load per nominal area, Pa.
    tol
        Relative tolerance of the linear solves and of the penetration (× the height range).
    p0
        Start, Pa; must be positive on at least one allowed point.
    max_outer, max_krylov
        Set updates, and Krylov iterations per solve.
    rescue
        Whether the caller has a rescue to hand for a set that will not settle (complex
        kernels only): the Krylov budget is then ``options.krylov_budget`` and a misplaced
        start stops the search early.  Without (``False`` on a complex kernel: the finish
        from a Newton set, nearly right) the band preconditioner is on from the first solve
        and that solve is at the full tolerance, warm-started from ``p0``.
    options
        The solver's knobs.
    """
    h = surface.height_m
    allowed = surface.contact_allowed
    N = h.size
    C = allowed & (p0 > 0)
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
    while outer < max_outer:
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
    if converged:
        return SetSearch(np.clip(p, 0.0, None), iters, outer, residual, "converged")
    if iters > budget:
        status, why = "budget spent", f"the Krylov budget ({budget} iterations) is spent"
    elif not krylov_ok:
        status, why = "linear solves", "the Krylov solves did not converge"
    elif misplaced:
        status = "misplaced start"
        why = (f"the start's set is misplaced: shrinking it raised the penetrating points "
               f"from {first_join} to {n_join} (sizes {history})")
    elif stalled:
        status = "cycling"
        why = (f"the contact set cycles: {options.patience} updates without fewer wrong points "
               f"(sizes {history[-4:]}; best {best_wrong} points with tension or "
               f"penetration)")
    else:
        status = "still moving"
        why = f"the contact set still changed after {outer} updates (sizes {history[-4:]})"
    loss = loss_dominance(kernel, p)
    why += f"; energy-weighted |E*|/E' = {loss:.2f} at this contact's scales"
    if loss > 1.2:
        why += (" (the loss modulus matters: the moving-frame operator is far from "
                "symmetric and the trial sets' pressures swing to large tension, as for a "
                "standard linear solid with E∞/E0 = 1000 near vτ/a = 1e-3)")
    return SetSearch(np.clip(p, 0.0, None), iters, outer, residual, status, why)


__all__ = ["STATUSES", "SetSearch", "search_set"]
