"""Linear algebra of the contact solvers: a flexible, right-preconditioned GMRES.

SciPy's ``gmres`` preconditions from the left and tests that residual; the Newton systems of
the Fischer–Burmeister iteration need the true residual at the forcing, and a preconditioner
in single precision, which :func:`_gmres` gives (classical Gram–Schmidt twice, the
preconditioned vectors kept).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular


def _gmres(matvec, psolve, b: NDArray, x0: NDArray | None = None, rtol: float = 1e-8,
           restart: int = 100, maxiter: int = 1000) -> tuple[NDArray, int, bool]:
    """Flexible GMRES(``restart``) with right preconditioning, for A x = b.

    Right-preconditioned, its residual is the true one, so it stops where ‖b − A x‖ ≤ rtol ‖b‖
    and not earlier or later (SciPy's ``gmres`` preconditions from the left and tests that
    residual, then the true one: on the Newton systems its solves overshot a forcing of 0.1
    to 0.003–0.06, 20 iterations a step against 13 to the forcing itself).  Flexible (the
    preconditioned vectors are kept), it stays exact where the preconditioner is applied in
    single precision.  Classical Gram–Schmidt, twice: one matrix product per pass instead of
    a Python loop over the basis.

    Returns
    -------
    x, the iterations (mat-vecs), and whether the tolerance was met.
    """
    n = b.size
    target = rtol * float(np.linalg.norm(b))
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
    r = b - matvec(x) if x.any() else b.copy()
    m = max(1, min(restart, n))
    V, Z = np.empty((m + 1, n)), np.empty((m, n))
    its = 0
    while True:
        beta = float(np.linalg.norm(r))
        if beta <= target or its >= maxiter:
            return x, its, beta <= target
        V[0] = r / beta
        R = np.zeros((m, m))  # the triangular factor of the rotated Hessenberg matrix
        g = np.zeros(m + 1)
        g[0] = beta
        rot = np.zeros((m, 2))
        k = 0
        for j in range(m):
            Z[j] = psolve(V[j])
            w = matvec(Z[j])
            basis = V[:j + 1]
            h = basis @ w
            w -= h @ basis
            h2 = basis @ w
            w -= h2 @ basis
            h += h2
            hn = float(np.linalg.norm(w))
            for i in range(j):  # the earlier Givens rotations
                c, s = rot[i]
                h[i], h[i + 1] = c * h[i] + s * h[i + 1], c * h[i + 1] - s * h[i]
            rho = math.hypot(h[j], hn)
            if rho == 0.0:  # a breakdown: A Z[j] lies in the basis, and adds nothing
                break
            c, s = h[j] / rho, hn / rho
            rot[j] = c, s
            h[j] = rho
            R[:j + 1, j] = h
            g[j + 1], g[j] = -s * g[j], c * g[j]
            its, k = its + 1, j + 1
            if abs(g[j + 1]) <= target or hn == 0.0 or its >= maxiter:
                break
            V[j + 1] = w / hn
        if k == 0:
            return x, its, False
        x += solve_triangular(R[:k, :k], g[:k], check_finite=False) @ Z[:k]
        r = b - matvec(x)
