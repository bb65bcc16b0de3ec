"""Every knob of the contact solver, with its default and the reason for it.

A solver takes a frozen :class:`SolverOptions` (``options=``) instead of reading module
globals, so a caller or a test changes one knob for one call with
``dataclasses.replace(DEFAULT_OPTIONS, band_width=0)``.  The defaults were measured on this
project's reference machine (x86-64, 2 cores, numpy 2.4 / OpenBLAS, one thread); the history
of those measurements is in README.md ("Contact model") and the benchmark
``analyses/bench_contact.py``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SolverOptions:
    """Tuning of :func:`pipeline.contact.solver.solve_contact` and its solvers.

    Attributes
    ----------
    dense_max
        Contact sets up to this size may be solved by a dense LU (where it is cheaper than
        the last solve's GMRES iterations).
    newton_dense_max
        Newton systems up to this size are solved densely (GMRES is cheaper beyond).
    band_width
        Cells of the exterior band that corrects the set's inverse (``SetInverse``); 2 took
        a set's solve from 166 to 44 GMRES iterations at a third of 3 cells' LU.
    band_max
        Points of a band piece beyond which it is cut into tiles (its LU costs ~ points³).
    band_after
        GMRES iterations of one set's solve that switch the band on.
    crop_margin
        Cells of H's sub-window beyond the band (4 was a poor preconditioner on 512²).
    soft_max
        Newton edge rows with λ below this × K(0) join the set's inverse.
    dense_cost, iteration_overhead
        A dense LU's cost per n³ and a GMRES iteration's fixed cost, in units of an
        iteration's per N log₂N (measured: 1.7 ms against 0.13 ms at n = 253, N = 64²).
    first_iterations
        GMRES iterations expected of a set's first solve.
    loss_dominance
        Above this loss measure of the Re E* start the set is far too large: start from the
        half grid (an asperity field at 10 µm/s, measure 1.49, was 2× faster so).
    loss_shift, loss_shift_large
        From this measure (up to ``loss_dominance``) the loss displaces the set: the Newton
        ladder; ``loss_shift_large`` from ``large_grid`` points on, where even a slightly
        displaced set takes the active set many updates.
    large_grid
        Grid points from which ``loss_shift_large`` applies and the coarse ladder levels get
        their exact finish.
    krylov_budget
        GMRES iterations of all the set's solves before the Newton rescue.
    patience
        Set updates without fewer wrong points before the set counts as cycling.
    misplaced
        Growth of the penetrating points over the first leave step that marks a misplaced
        start.
    coarse_min
        Grid size down to which the coarse-grid start recurses (64 was 10–25 % slower at the
        loss-peak speeds on 128²).
    settle
        rms Fischer–Burmeister residual (of the load) below which a settled Newton set goes
        to the active set.
    settle_change
        A Newton set settles when a step changes at most this fraction of its points.
    newton_forcing
        The Newton systems' relative residual, at most (0.1 took 9 steps instead of 8).
    start_iterations
        Iterations of a Polonsky–Keer *start* (the storage-modulus contact at tol 1e-3 that
        the active set or the Newton ladder begins from).  In partial contact on caps with
        vertical stems it can stall: re-admitted points reset its conjugacy every step, and
        10 000 iterations bought nothing — from the 1000th iterate (and from the 300th) the
        active set reached the same solution bit for bit (the seed's caps at 6.7 µm⁻², 62 kPa,
        128²: 37 s → 5.4 s).  Converging starts take 10–40 iterations.
    """

    dense_max: int = 1500
    newton_dense_max: int = 400
    band_width: int = 2
    band_max: int = 1500
    band_after: int = 100
    crop_margin: int = 8
    soft_max: float = 30.0
    dense_cost: float = 0.046
    iteration_overhead: float = 1.3e5
    first_iterations: int = 30
    loss_dominance: float = 1.3
    loss_shift: float = 1.02
    loss_shift_large: float = 1.005
    large_grid: int = 256 * 256
    krylov_budget: int = 250
    patience: int = 3
    misplaced: float = 4
    coarse_min: int = 32
    settle: float = 5e-2
    settle_change: float = 1e-3
    newton_forcing: float = 0.03
    start_iterations: int = 1000


DEFAULT_OPTIONS = SolverOptions()

__all__ = ["DEFAULT_OPTIONS", "SolverOptions"]
