"""Linear solves of the block's mixed (displacement, pressure) systems.

The Taylor–Hood systems are symmetric saddle points, [A Bᵀ; B −C] [u; p] = [f; g], A the
displacement block (elastic, or the tangent at a strained state), C the pressure mass over λ
(0 at ν = 0.5).  Two methods:

- ``direct``: SciPy's SuperLU on the whole matrix — exact, but its fill-in grows fast in 3-D:
  3.8 s at 13k unknowns, 27 s at 26k, 143 s at 53k on the 2-core machine
  (``analyses/bench_fe_solvers.py``, the seed's block);
- ``amg``: MINRES preconditioned by the block-diagonal diag(Â⁻¹, μ M_p⁻¹): Â⁻¹ one V-cycle
  of smoothed-aggregation algebraic multigrid (PyAMG) built with the six rigid-body modes as
  the near-null space, M_p the pressure mass matrix (the Schur complement B A⁻¹ Bᵀ of an
  incompressible solid is spectrally equivalent to M_p/μ: Elman, Silvester & Wathen, *Finite
  Elements and Fast Iterative Solvers*, 2nd ed., Oxford 2014, ch. 4).  1.4 s at 13k, 3.9 s
  at 26k, 10.3 s at 53k unknowns, within 3e-4 of the direct solution.

``auto`` takes the direct solve below :data:`DIRECT_MAX_UNKNOWNS`, where it is both fast and
exact, and the multigrid one above.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.linalg import LinearOperator, minres, splu

#: Below this many unknowns SuperLU is as fast as the iterative solve, and exact.
DIRECT_MAX_UNKNOWNS = 15_000

#: MINRES's relative tolerance (in the preconditioner's norm: ~1e-4 of u in the true norm).
AMG_RTOL = 1e-13


class LinearSolveError(RuntimeError):
    """A tangent system the linear solver could not solve (singular, indefinite where the
    preconditioner needs it definite, or MINRES out of iterations)."""


def rigid_body_modes(points: NDArray, component: NDArray) -> NDArray:
    """The six rigid-body motions (3 translations, 3 rotations) on displacement dofs at
    ``points`` (3, n), m, of components ``component`` (n,) ∈ {0, 1, 2}: the near-null space
    that smoothed aggregation needs for elasticity."""
    n = component.size
    B = np.zeros((n, 6))
    for c in range(3):
        B[component == c, c] = 1.0
    x, y, z = points
    cx, cy, cz = (component == c for c in range(3))
    B[cx, 3], B[cy, 3] = -y[cx], x[cy]
    B[cy, 4], B[cz, 4] = -z[cy], y[cz]
    B[cz, 5], B[cx, 5] = -x[cz], z[cx]
    # lengths in units of the block so the modes are commensurate
    B[:, 3:] /= max(float(np.abs(points).max()), 1e-300)
    return B


def saddle_preconditioner(K, n_u: int, *, shear_modulus_Pa: float, pressure_mass,
                          points: NDArray, component: NDArray) -> LinearOperator:
    """The block-diagonal preconditioner diag(Â⁻¹, μ M_p⁻¹) of the mixed system K (module
    docstring), Â⁻¹ one V-cycle of smoothed aggregation on K's displacement block.

    Built from one matrix, it serves others close to it: the hierarchy of the tangent at
    rest preconditions the tangents of a strained neo-Hookean block as well as their own
    (78 against 77 MINRES iterations at the seed's contact, 60k unknowns, J down to 0.75),
    and its set-up is a third of a solve's time.  Parameters as :func:`saddle_solver`.
    """
    import pyamg

    K = K.tocsr()
    n = K.shape[0]
    ml = pyamg.smoothed_aggregation_solver(K[:n_u][:, :n_u],
                                           B=rigid_body_modes(points, component),
                                           symmetry="symmetric", max_coarse=500)
    mass = splu(pressure_mass.tocsc())
    mu = float(shear_modulus_Pa)

    def precondition(v: NDArray) -> NDArray:
        out = np.empty_like(v)
        out[:n_u] = ml.solve(v[:n_u], maxiter=1, cycle="V", tol=1e-30)
        out[n_u:] = mu * mass.solve(v[n_u:])
        return out

    return LinearOperator((n, n), matvec=precondition)


def uses_multigrid(n: int, method: str, iterative_possible: bool = True) -> bool:
    """Whether :func:`saddle_solver` takes the multigrid path for ``n`` unknowns."""
    if method not in ("auto", "direct", "amg"):
        raise ValueError(f"method must be 'auto', 'direct' or 'amg', got {method!r}")
    if method == "amg" and not iterative_possible:
        raise ValueError("the amg method needs pressure_mass, points and component")
    return method == "amg" or (method == "auto" and n > DIRECT_MAX_UNKNOWNS
                               and iterative_possible)


def saddle_solver(K, n_u: int, *, shear_modulus_Pa: float, pressure_mass=None,
                  points: NDArray | None = None, component: NDArray | None = None,
                  method: str = "auto", preconditioner: LinearOperator | None = None,
                  maxiter: int = 2000) -> Callable[[NDArray], NDArray]:
    """A solver x = solve(rhs) of the mixed system K x = rhs, set up once (the LU factors or
    the multigrid hierarchy) for as many right-hand sides as needed.

    Parameters
    ----------
    K
        The (free-dof) sparse matrix, the ``n_u`` displacement unknowns first.
    n_u
        Number of displacement unknowns.
    shear_modulus_Pa
        μ, the Schur complement's scale.
    pressure_mass
        The pressure mass matrix on the pressure unknowns (for ``amg``).
    points, component
        Positions (3, n_u) and components (n_u,) of the displacement unknowns (for ``amg``).
    method
        ``auto``, ``direct`` or ``amg`` (``amg`` without ``pressure_mass`` and ``points`` is
        an error).
    preconditioner
        On the multigrid path, a :func:`saddle_preconditioner` built from a nearby matrix,
        used instead of building one from K.
    maxiter
        MINRES's iteration limit.

    Raises :class:`LinearSolveError` (here for a singular matrix, from the returned function
    when MINRES does not converge or meets an indefinite preconditioner: a tangent past a
    stability limit).
    """
    n = K.shape[0]
    iterative_possible = pressure_mass is not None and points is not None
    if not uses_multigrid(n, method, iterative_possible or preconditioner is not None):
        try:
            return splu(K.tocsc()).solve
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise LinearSolveError(f"SuperLU on a {n}-unknown block system: {exc}") from None
    K = K.tocsr()
    M = preconditioner if preconditioner is not None else saddle_preconditioner(
        K, n_u, shear_modulus_Pa=shear_modulus_Pa, pressure_mass=pressure_mass,
        points=points, component=component)

    def solve(rhs: NDArray) -> NDArray:
        try:
            x, info = minres(K, rhs, M=M, rtol=AMG_RTOL, maxiter=maxiter)
        except ValueError as exc:  # SciPy: "indefinite preconditioner"
            raise LinearSolveError(f"MINRES on a {n}-unknown block system: {exc}") from None
        if info != 0:
            raise LinearSolveError(f"MINRES did not converge in {maxiter} iterations (info "
                                   f"{info}) on a {n}-unknown block system")
        return x

    return solve


__all__ = ["DIRECT_MAX_UNKNOWNS", "rigid_body_modes", "saddle_preconditioner",
           "saddle_solver", "uses_multigrid"]
