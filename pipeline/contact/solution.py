"""The result of a contact solve, and how a pressure map becomes one.

Every solver (:mod:`pipeline.contact.polonsky_keer`, :mod:`pipeline.contact.active_set`,
:mod:`pipeline.contact.newton`) ends in a pressure map; :func:`solution_from_pressure` derives
the displacement, the approach and the gap from it, so each state is computed one way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pipeline.contact.operators import Kernel
from pipeline.contact.surfaces import Surface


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


def solution_from_pressure(kernel: Kernel, surface: Surface, p: NDArray, solver: str, t0: float,
                           it: int, outer: int, residual: float, converged: bool,
                           warnings: list[str]) -> ContactSolution:
    """The contact state of a pressure map: its displacement, the approach that closes the
    mean gap over the contact, the gap; ``t0`` the solve's start (``time.perf_counter``)."""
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


__all__ = ["ContactSolution", "solution_from_pressure"]
