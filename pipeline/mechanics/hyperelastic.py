"""The PDMS block at large strains: a neo-Hookean solid in total Lagrangian form (scikit-fem).

Strain energy per reference volume, in the mixed (displacement u, pressure p) form that stays
free of locking up to exact incompressibility (Taylor–Hood P2–P1 tetrahedra, as
:mod:`pipeline.mechanics.layer`)::

    W(F, p) = μ/2 (tr FᵀF − 3) − μ ln J + p (J − 1) − p² / (2λ),     J = det F,

the compressible neo-Hookean solid μ/2 (I₁ − 3) − μ ln J + λ/2 (J − 1)² with p = λ (J − 1)
eliminated; λ = ∞ (ν = 0.5) leaves p the Lagrange multiplier of J = 1.  It linearises to
Hooke's law with the Lamé constants (λ, μ), so small loads give the linear block's answer.
The first Piola–Kirchhoff stress and its tangent::

    P = μ (F − F⁻ᵀ) + p J F⁻ᵀ,
    ∂P_ij/∂F_kl = μ δ_ik δ_jl + (μ − p J) F⁻¹_jk F⁻¹_li + p J F⁻¹_lk F⁻¹_ji,
    ∂P/∂p = J F⁻ᵀ,    the constraint  J − 1 − p/λ = 0.

Loads are dead tractions on the reference surface (first Piola–Kirchhoff, per reference
area): the shear map and the lens pressure are measured per area of the undeformed marker
lattice.  The solve is Newton's method with a backtracking line search on the residual norm
(keeping J > 0 at every quadrature point), from a guess at the full load where one is given
(the linear solution: the contact's strains leave it within Newton's reach), else — or when
the guess fails — inside load steps that halve when a step fails; when even the smallest step
fails, :class:`ConvergenceError` says which load fraction was reached.  References: Bonet &
Wood, *Nonlinear Continuum Mechanics for Finite Element Analysis* (2nd ed., 2008), ch. 6
and 8; Ogden, *Non-linear Elastic Deformations* (1984), §4.3 for the
homogeneous solutions used as oracles.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import bmat

Load = Callable[[NDArray, NDArray], NDArray]  # (X, Y) reference position ↦ traction, Pa


#: Peak memory a tetrahedron of :class:`LargeStrainBlock` costs (bases, the tangent's
#: assembly and its sparsity pattern, the linear solver over Newton's steps): 67 kB at 1.5k
#: tetrahedra, 108 kB at 3.0k (SuperLU's fill-in), 80 kB at 9.7k (multigrid), above the
#: ~80 MB the imports take (2026-12-20, one build and a four-step solve); with the batched
#: tangent, 121 kB at 8.3k and 119 kB at 18.5k (the seed's inversion and synthesis meshes,
#: 2026-12-22, one build and one correction; 109 kB at 8.3k before).
BYTES_PER_TET = 125e3

#: The smallest volume ratio J at the block's quadrature points that still reads as the
#: incompressible rubber (the mixed elements hold J = 1 only on average): the seed's contact
#: gives 0.70–0.77; its gradient shear 0.16 on the synthesis's finest mesh and 0.16–0.34 in
#: an oscillating inversion loop.
MIN_J_TRUSTED = 0.5


def squeezed_warning(min_J: float, poisson_ratio: float, where: str = "") -> str | None:
    """The warning for a solve whose incompressible block (ν ≥ 0.49) reached ``min_J`` below
    :data:`MIN_J_TRUSTED` — what it means for its correction (``where``: e.g. " in outer
    step 3") — or None where J says nothing amiss (a compressible rubber changes volume)."""
    if min_J >= MIN_J_TRUSTED or poisson_ratio < 0.49:
        return None
    return (f"large_strain: the block's volume ratio J fell to {min_J:.2g}{where} (an "
            "incompressible rubber keeps J = 1): strains at the contact's edge beyond what "
            "its mesh resolves; Δ near the edge is the mesh's, not the rubber's (a shear near "
            "the modulus that steps to zero there)")


#: MINRES iterations allowed with a preconditioner kept from an earlier tangent before it is
#: built again (its own tangent's solve takes ~80 at the seed's contact).
REUSED_MAXITER = 400

#: Newton iterations a start from a guess may take before the load is stepped from rest.
GUESS_ITERATIONS = 10


class ConvergenceError(RuntimeError):
    """The large-strain solve did not converge: ``reached`` is the load fraction (0–1) of the
    last converged step."""

    def __init__(self, message: str, reached: float) -> None:
        super().__init__(message)
        self.reached = reached


@dataclass(frozen=True)
class NewtonReport:
    """How the large-strain solve went: load steps taken, Newton iterations in all, the final
    relative residual, the smallest J met, the wall time (s), and whether a start from a
    guess failed and the load was stepped from rest."""

    steps: int
    iterations: int
    residual: float
    min_J: float
    wall_time_s: float
    guess_abandoned: bool = False


def _tangent_fields(grad_u: NDArray, p: NDArray, mu: float):
    """F, J, F⁻¹ and the stress P at quadrature points (3, 3, elements, points)."""
    from skfem.helpers import det, inv, transpose

    eye = np.eye(3)[:, :, None, None]
    F = grad_u + eye
    J = det(F)
    Finv = inv(F)
    FinvT = transpose(Finv)
    P = mu * (F - FinvT) + p * J * FinvT
    return F, J, Finv, FinvT, P


class _TangentPattern:
    """The tangent's blocks K_uu and K_up assembled element by element with batched matrix
    products, on a sparsity pattern computed once per mesh.

    scikit-fem's form assembly evaluates a form once per pair of local basis functions —
    900 pairs for the vector P2 tetrahedron, each contracting 3 × 3 tensors at every
    quadrature point — which made the tangent 25 s of a 27 s Newton iteration at 60k
    unknowns.  A vector basis function (scalar φ_a, component i) has the gradient e_i ⊗ ∇φ_a,
    so with H_am = ∂_j φ_a F⁻¹_jm the tangent of the module docstring is, per element,

        K_(a i)(b k) = ∫ μ δ_ik ∇φ_a·∇φ_b + (μ − pJ) H_ak H_bi + pJ H_ai H_bk dV,
        K_(a i) b    = ∫ J H_ai ψ_b dV        (ψ_b the pressure basis),

    three batched products of 30 × n_q matrices per element.  ``tests/mechanics/
    test_hyperelastic.py`` checks it against scikit-fem's own assembly of the forms.
    """

    def __init__(self, basis_u, basis_p) -> None:
        from scipy.sparse import csr_matrix

        n_loc = basis_u.element_dofs.shape[0]
        if n_loc % 3 or basis_p.dx.shape != basis_u.dx.shape:
            raise ValueError("the tangent needs a 3-D vector basis and a pressure basis on "
                             "the same quadrature")
        # local dof 3a + i is (scalar function a, component i) in scikit-fem's vector element
        self.grad = np.stack([basis_u.basis[3 * a][0].grad[0] for a in range(n_loc // 3)])
        self.psi = np.stack([np.asarray(b[0]) for b in basis_p.basis])  # (n_p, elements, points)
        self.dx = basis_u.dx  # (elements, points), weights × |det J|
        self.shape = (basis_u.N, basis_p.N)
        # each local entry's place in the CSR data: the pattern found once, then every
        # assembly is a bincount (the local matrices' order: element, row, column)
        self._index = []
        for rows, cols, n_cols in ((basis_u.element_dofs, basis_u.element_dofs, basis_u.N),
                                   (basis_u.element_dofs, basis_p.element_dofs, basis_p.N)):
            r = np.broadcast_to(rows.T[:, :, None], (rows.shape[1], rows.shape[0],
                                                     cols.shape[0])).ravel()
            c = np.broadcast_to(cols.T[:, None, :], (rows.shape[1], rows.shape[0],
                                                     cols.shape[0])).ravel()
            pattern = csr_matrix((np.ones(r.size), (r, c)), shape=(basis_u.N, n_cols))
            pattern.sum_duplicates()
            pattern.sort_indices()
            # position of (r, c) in the sorted CSR: the row's start plus the column's rank
            lin = r.astype(np.int64) * n_cols + c
            keys = (np.repeat(np.arange(pattern.shape[0]), np.diff(pattern.indptr))
                    .astype(np.int64) * n_cols + pattern.indices)
            self._index.append((np.searchsorted(keys, lin).astype(np.int64), pattern))

    def _sparse(self, which: int, local: NDArray):
        from scipy.sparse import csr_matrix

        index, pattern = self._index[which]
        data = np.bincount(index, weights=local.ravel(), minlength=pattern.nnz)
        return csr_matrix((data, pattern.indices, pattern.indptr), shape=pattern.shape)

    def tangent(self, Finv: NDArray, J: NDArray, pJ: NDArray, mu: float):
        """K_uu (N_u, N_u) and K_up (N_u, N_p), CSR, at quadrature fields F⁻¹ (3, 3, e, q),
        J and pJ (e, q)."""
        G, dx = self.grad, self.dx
        n_a, n_e, n_q = G.shape[0], G.shape[2], G.shape[3]
        # H[e, (a m), q] = ∂_j φ_a F⁻¹_jm
        H = np.einsum("ajeq,jmeq->eamq", G, Finv, optimize=True).reshape(n_e, 3 * n_a, n_q)
        Ht = H.transpose(0, 2, 1)
        t3 = (H * (pJ * dx)[:, None, :]) @ Ht  # [(a i), (b k)] = pJ H_ai H_bk
        t2 = (H * ((mu - pJ) * dx)[:, None, :]) @ Ht  # [(a k), (b i)] = (μ − pJ) H_ak H_bi
        t2 = t2.reshape(n_e, n_a, 3, n_a, 3).transpose(0, 1, 4, 3, 2)
        Gf = G.transpose(2, 0, 1, 3).reshape(n_e, n_a, 3 * n_q)
        dx3 = np.tile(dx, (1, 3))[:, None, :]
        S = (Gf * (mu * dx3)) @ Gf.transpose(0, 2, 1)  # μ ∇φ_a·∇φ_b
        local = t3.reshape(n_e, n_a, 3, n_a, 3) + t2
        local += S[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]
        Kuu = self._sparse(0, local)
        Kup = self._sparse(1, (H * (J * dx)[:, None, :]) @ self.psi.transpose(1, 2, 0))
        return Kuu, Kup


class NeoHookeanSolver:
    """Newton's method for the mixed neo-Hookean problem on given Taylor–Hood bases.

    Parameters
    ----------
    basis_u, basis_p
        Vector P2 displacement and P1 pressure bases on one tetrahedral mesh.
    shear_modulus_Pa
        μ, Pa.
    poisson_ratio
        ν in (0, 0.5]; 0.5 is exactly incompressible.
    fixed
        Displacement dofs held at zero (the bonded base, symmetry planes).
    method
        The tangent systems' solver: ``auto``, ``direct`` or ``amg``
        (:func:`~pipeline.mechanics.solvers.saddle_solver`).
    """

    def __init__(self, basis_u, basis_p, shear_modulus_Pa: float, poisson_ratio: float,
                 fixed: NDArray[np.int64], method: str = "auto") -> None:
        if not 0.0 < poisson_ratio <= 0.5:
            raise ValueError("poisson_ratio must be in (0, 0.5]")
        self.basis_u, self.basis_p = basis_u, basis_p
        self.method = method
        self.mu = float(shear_modulus_Pa)
        # 1/λ with λ = 2μν/(1 − 2ν): 0 at ν = 0.5
        self.inv_lam = (1 - 2 * poisson_ratio) / (2 * self.mu * poisson_ratio)
        nu_, np_ = basis_u.N, basis_p.N
        self.n = nu_ + np_
        self.free = np.setdiff1d(np.arange(self.n), np.asarray(fixed, np.int64))
        from skfem import BilinearForm

        @BilinearForm
        def mass(p, q, w):
            return p * q

        self._M = mass.assemble(basis_p)
        self._pattern = _TangentPattern(basis_u, basis_p)
        self._preconditioner = None  # kept across tangents (_linear_solver)
        self.preconditioner_rebuilds = 0  # MINRES stalled on a kept one
        self.preconditioner_resets = 0  # a load step failed with a kept one

    def _linear_solver(self, K):
        """The tangent system's solver (:func:`~pipeline.mechanics.solvers.saddle_solver`).

        On the multigrid path the preconditioner built for the first tangent is kept for the
        later ones (Newton's steps, later loads): it serves them as well as their own
        (:func:`~pipeline.mechanics.solvers.saddle_preconditioner`).  Should a tangent have
        moved too far from it for MINRES to converge in :data:`REUSED_MAXITER` iterations,
        the preconditioner is built again from that tangent.
        """
        from pipeline.mechanics.layer import _components
        from pipeline.mechanics.solvers import (
            LinearSolveError,
            saddle_preconditioner,
            saddle_solver,
            uses_multigrid,
        )

        bu = self.basis_u
        fr = self.free
        fu, fp = fr[fr < bu.N], fr[fr >= bu.N] - bu.N
        kw = dict(shear_modulus_Pa=self.mu, pressure_mass=self._M.tocsr()[fp][:, fp],
                  points=bu.doflocs[:, fu], component=_components(bu)[fu])
        if not uses_multigrid(K.shape[0], self.method):
            return saddle_solver(K, fu.size, method=self.method, **kw)
        if self._preconditioner is None:
            self._preconditioner = saddle_preconditioner(K, fu.size, **kw)
        reused = saddle_solver(K, fu.size, method="amg", preconditioner=self._preconditioner,
                               maxiter=REUSED_MAXITER, **kw)

        def solve(rhs: NDArray) -> NDArray:
            try:
                return reused(rhs)
            except LinearSolveError:
                self.preconditioner_rebuilds += 1
                self._preconditioner = saddle_preconditioner(K, fu.size, **kw)
                return saddle_solver(K, fu.size, method="amg",
                                     preconditioner=self._preconditioner, **kw)(rhs)

        return solve

    def _assemble(self, x: NDArray, tangent: bool = True) -> tuple[NDArray, object, float]:
        """Internal force vector, tangent matrix (``None`` unless ``tangent``) and min J at
        the state x = (u, p)."""
        from skfem import LinearForm
        from skfem.helpers import grad

        bu, bp = self.basis_u, self.basis_p
        u, p = x[:bu.N], x[bu.N:]
        uf = bu.interpolate(u)
        pf = bp.interpolate(p)
        # p lives on the pressure basis' quadrature, which is the same mesh and rule
        pv = np.asarray(pf)
        F, J, Finv, FinvT, P = _tangent_fields(uf.grad, pv, self.mu)
        mu = self.mu
        pJ = pv * J

        @LinearForm
        def r_u(v, w):
            return np.einsum("ij...,ij...", P, grad(v))

        @LinearForm
        def r_p(q, w):
            return (J - 1.0) * q

        r = np.concatenate([r_u.assemble(bu), r_p.assemble(bp) - self.inv_lam * (self._M @ p)])
        if not tangent:
            return r, None, float(J.min())
        Kuu, Kup = self._pattern.tangent(Finv, J, pJ, mu)
        K = bmat([[Kuu, Kup], [Kup.T, -self.inv_lam * self._M]], format="csc")
        return r, K, float(J.min())

    def solve(self, f_ext: NDArray, steps: int = 4, tol: float = 1e-9, max_iterations: int = 25,
              min_step: float = 1.0 / 256, x0: NDArray | None = None,
              ) -> tuple[NDArray, NewtonReport]:
        """Displacement and pressure (u, p) under the dead external force vector ``f_ext``.

        Parameters
        ----------
        f_ext
            External nodal forces on the displacement dofs (basis_u.N,), N.
        steps
            Initial number of equal load steps.
        tol
            Newton stops when ‖residual‖ ≤ tol ‖f_ext‖ on the free dofs.
        max_iterations
            Newton iterations a load step may take before it is halved.
        min_step
            The smallest load step (fraction of the full load) tried before giving up.
        x0
            A guess of the solution under the full load (the last load's state, the linear
            solution): Newton starts from it at the full load; should that fail, the load is
            stepped from rest as without a guess.  ``None``: from rest.

        Raises
        ------
        ConvergenceError
            No load step of at least ``min_step`` converged; the message and ``reached`` say
            how far the load got.
        """
        from pipeline.mechanics.solvers import LinearSolveError

        t0 = time.perf_counter()
        nu_ = self.basis_u.N
        fr = self.free
        scale = max(float(np.linalg.norm(f_ext[fr[fr < nu_]])), 1e-300)
        guessed, abandoned = x0 is not None, False
        x = np.array(x0, float) if guessed else np.zeros(self.n)
        reached, step = 0.0, 1.0 if guessed else 1.0 / steps
        n_steps = iterations = 0
        res_rel, min_J = 0.0, 1.0
        while reached < 1.0 - 1e-12:
            target = min(1.0, reached + step)
            f = np.zeros(self.n)
            f[:nu_] = target * f_ext
            trial, ok = x.copy(), False
            # a guess that is any good converges fast: give up on it early
            for _ in range(min(max_iterations, GUESS_ITERATIONS) if guessed
                           else max_iterations):
                r, K, jmin = self._assemble(trial)
                g = (r - f)[fr]
                res = float(np.linalg.norm(g))
                if res <= tol * scale:
                    ok = True
                    break
                iterations += 1
                dx = np.zeros(self.n)
                try:
                    dx[fr] = self._linear_solver(K[fr][:, fr])(-g)
                except LinearSolveError:
                    break  # a tangent past a stability limit: as no descent, a smaller step
                # backtracking: the residual must fall and J stay positive
                alpha = 1.0
                while alpha > 1.0 / 64:
                    cand = trial + alpha * dx
                    rc, _, jc = self._assemble(cand, tangent=False)
                    if jc > 0 and np.linalg.norm((rc - f)[fr]) < res:
                        break
                    alpha *= 0.5
                else:
                    break  # no descent: halve the load step
                trial = cand
            if ok:
                x, reached = trial, target
                n_steps += 1
                res_rel, min_J = res / scale, jmin
                step = min(2 * step, 1.0 - reached) if reached < 1 else step
                continue
            # A kept preconditioner may have steered Newton wrong near a hard state (MINRES
            # meets its tolerance in the preconditioner's norm, not the tangent's): the retry
            # builds its own.  Measured: the seed's gradient shear on a/3 halved twice failed
            # at 97.3 % of the load with the first tangent's kept throughout, and converged
            # with fresh ones.
            if self._preconditioner is not None:
                self._preconditioner = None
                self.preconditioner_resets += 1
            if guessed:  # the guess was not close enough: from rest, load step by step
                guessed, abandoned, x, step = False, True, np.zeros(self.n), 1.0 / steps
                continue
            step /= 2
            if step < min_step:
                raise ConvergenceError(
                    f"the large-strain solve did not converge beyond {100 * reached:.1f} % of "
                    f"the load (a load step of {100 * step * 2:.2g} % failed after "
                    f"{max_iterations} Newton iterations or found no descent; smallest J met "
                    f"{min_J:.3g}): the strains are beyond what the mesh or the neo-Hookean "
                    "model can carry", reached)
        return x, NewtonReport(steps=n_steps, iterations=iterations, residual=res_rel,
                               min_J=min_J, wall_time_s=time.perf_counter() - t0,
                               guess_abandoned=abandoned)


@dataclass(frozen=True)
class LargeStrainResponse:
    """Surface displacement (u_x, u_y, u_z) of the large-strain block at reference points.

    Attributes
    ----------
    x_m, y_m
        The points (reference, lens frame), m.
    u_m
        (3, *shape) displacement, u_z > 0 into the rubber, m.
    stretch
        (*shape) the surface's in-plane area stretch J_s = |cof F e_z| (deformed area over
        reference area of a surface element), −.
    report
        How the Newton solve went.
    dofs
        Unknowns solved for.
    """

    x_m: NDArray
    y_m: NDArray
    u_m: NDArray
    stretch: NDArray
    report: NewtonReport
    dofs: int


@dataclass(frozen=True)
class LargeStrainCorrection:
    """The neo-Hookean block's surface displacement less the linear block's, on one mesh.

    Attributes
    ----------
    x_m, y_m
        The points (reference, lens frame), m.
    delta_m
        (3, *shape) u_NL − u_lin, u_z > 0 into the rubber, m.
    linear_m
        (3, *shape) the linear solution on the same mesh, m (the scale Δ is measured
        against).
    report
        How the non-linear solve went.
    linear_time_s
        Wall time of the linear solve, s.
    dofs, fine_cell_m, fine_extent_m, edge_halvings
        The mesh: unknowns, its fine cell and the extent it covers, m, and how many times
        the cell is halved at the contact's edge.
    """

    x_m: NDArray
    y_m: NDArray
    delta_m: NDArray
    linear_m: NDArray
    report: NewtonReport
    linear_time_s: float
    dofs: int
    fine_cell_m: float
    fine_extent_m: float
    edge_halvings: int = 0

    def to_dict(self) -> dict:
        """The mesh and the solve, for the run's records (SI)."""
        r = self.report
        return {"dofs": self.dofs, "fine_cell_m": self.fine_cell_m,
                "fine_extent_m": self.fine_extent_m, "edge_halvings": self.edge_halvings,
                "load_steps": r.steps,
                "newton_iterations": r.iterations, "relative_residual": r.residual,
                "min_J": r.min_J, "guess_abandoned": r.guess_abandoned,
                "nonlinear_time_s": r.wall_time_s,
                "linear_time_s": self.linear_time_s,
                "max_abs_delta_m": float(np.abs(self.delta_m).max()),
                "max_abs_linear_m": float(np.abs(self.linear_m).max())}


def _mesh_size(x: NDArray, y: NDArray, z: NDArray):
    """The half block's mesh size from the quarter block's axes (x mirrored: the mesh spans
    the full length)."""
    from pipeline.mechanics.layer import MeshSize

    return MeshSize.of_axes(2 * x.size - 1, y.size, z.size)


def refine_at_edge(mesh, top_z_m: float, radius_m: float, cell_m: float, halvings: int):
    """``mesh`` with its cells halved ``halvings`` times about the contact's edge.

    A uniform or graded shear steps to zero at the edge r = ``radius_m`` (the circle on the
    top face z = ``top_z_m`` about the apex), where the displacement's gradient is singular:
    the error of the correction Δ concentrates there.  Within ``cell_m`` / 2^k of the circle
    (in r and in depth, k = 0 … halvings − 1) the longest edge is to be at most the fine
    cell's (its diagonal, √3 ``cell_m``) over 2^(k+1): tetrahedra longer than that are
    bisected by longest edge (three bisections halve one of the tensor mesh) until none is;
    the bisection's closure keeps the mesh conforming (it refines some way beyond the band).
    Marking by size, not by pass, keeps the closure's small tetrahedra from being bisected
    again.

    Parameters
    ----------
    mesh : skfem.MeshTet
        The half block's mesh (y ≥ 0, the apex at the origin of x and y).
    top_z_m, radius_m, cell_m
        The top face's height, the edge's radius and the fine cell there, m.
    halvings
        How many times the cell halves at the edge (0: the mesh as given).
    """
    if halvings <= 0:
        return mesh

    def shape(m):
        p = m.p[:, m.t]
        c = p.mean(axis=1)
        longest = np.max([np.linalg.norm(p[:, i] - p[:, j], axis=0)
                          for i in range(4) for j in range(i + 1, 4)], axis=0)
        d = np.maximum(np.abs(np.hypot(c[0], c[1]) - radius_m), top_z_m - c[2])
        return longest, d

    longest, d = shape(mesh)
    fine = np.sqrt(3.0) * cell_m  # a fine cube's tetrahedra: their longest edge its diagonal
    # skfem logs a warning each time a refined mesh's arrays are made contiguous, an internal
    # copy that says nothing to a user: kept off the run's output.
    skfem_log = logging.getLogger("skfem.mesh.mesh")
    level_was = skfem_log.level
    skfem_log.setLevel(logging.ERROR)
    try:
        for _ in range(3 * halvings + 9):  # three a halving, and the closure's few more
            level = sum((d < cell_m / 2**k).astype(int) for k in range(halvings))
            marked = np.flatnonzero((level > 0) & (longest > 1.01 * fine / 2.0**level))
            if marked.size == 0:
                break
            mesh = mesh.refined(marked)
            longest, d = shape(mesh)
    finally:
        skfem_log.setLevel(level_was)
    return mesh


def _half_block_mesh(axes: tuple[NDArray, NDArray, NDArray], edge_radius_m: float | None,
                     cell_m: float, halvings: int):
    """The half block's tetrahedral mesh (x mirrored to the full length), refined about the
    contact's edge when asked."""
    from skfem import MeshTet

    x, y, z = axes
    mesh = MeshTet.init_tensor(np.concatenate([-x[:0:-1], x]), y, z)
    if edge_radius_m is None or halvings <= 0:
        return mesh
    return refine_at_edge(mesh, float(z[-1]), edge_radius_m, cell_m, halvings)


#: The largest tensor mesh that :func:`memory_estimate` refines to count its tetrahedra.
_COUNTED_TETS = 2_000_000


def memory_estimate(block, fine_cell_m: float, fine_extent_m: float, growth: float = 1.5,
                    edge_radius_m: float | None = None, edge_halvings: int = 0):
    """Peak memory of building and solving :class:`LargeStrainBlock` on this mesh
    (:class:`~pipeline.budget.Estimate`, :data:`BYTES_PER_TET` a tetrahedron).  The tensor
    mesh is counted from its axes (nothing allocated); one refined about the contact's edge
    is built and counted (the bisection's closure is not predictable from the axes; a
    fraction of a second on the meshes used here), unless its tensor mesh alone is past
    :data:`_COUNTED_TETS`, when 2^halvings × the tensor mesh stands in (a rough figure: such
    a tensor mesh alone is past any memory budget of this machine)."""
    from pipeline.mechanics.layer import MeshSize, block_axes, mesh_memory_estimate

    axes = block_axes(block, fine_cell_m, fine_extent_m, growth)
    size = _mesh_size(*axes)
    what = f"fine_cell_m = {fine_cell_m:g} m over {fine_extent_m:g} m"
    if edge_radius_m is not None and edge_halvings > 0:
        if size.tets <= _COUNTED_TETS:
            size = MeshSize.of_mesh(_half_block_mesh(axes, edge_radius_m, fine_cell_m,
                                                     edge_halvings))
        else:
            k = 2**edge_halvings
            size = MeshSize(nodes=k * size.nodes, tets=k * size.tets, dofs=k * size.dofs)
        what += f", the cell halved {edge_halvings}× about the contact's edge"
    b = block
    what += f" of a {1e3 * b.length_m:g} × {1e3 * b.width_m:g} × {1e3 * b.thickness_m:g} mm block"
    return mesh_memory_estimate(size, BYTES_PER_TET, what)


class LargeStrainBlock:
    """The block of :class:`~pipeline.mechanics.layer.Block` as an incompressible (or
    compressible) neo-Hookean solid: base bonded, sides free, top loaded by dead tractions.

    The loads the contact puts on the block — a shear along x and a pressure, both even in y,
    and a lateral shear odd in y — keep the mirror symmetry y → −y, so half the block
    (y ≥ 0, u_y = 0 on y = 0) is meshed.  Unlike the linear model, x → −x is *not* a symmetry
    (it reverses the shear, and the response is not odd in the load): the mesh spans the full
    length, graded from ``fine_cell_m`` over ``fine_extent_m`` about the contact as in
    :class:`~pipeline.mechanics.layer.LayerModel`.

    Parameters
    ----------
    block
        The block.
    fine_cell_m, fine_extent_m, growth
        The mesh (as :class:`~pipeline.mechanics.layer.LayerModel`).
    edge_radius_m, edge_halvings
        The contact's edge, where the cell is halved ``edge_halvings`` times
        (:func:`refine_at_edge`; none by default).
    method
        The linear solver (:func:`~pipeline.mechanics.solvers.saddle_solver`).
    max_memory
        Memory budget (bytes or a size such as ``"8GB"``; default half the machine's): a mesh
        estimated over it (:data:`BYTES_PER_TET` a tetrahedron) is refused before it is built.

    Raises
    ------
    InputError
        The mesh's estimated memory exceeds the budget (the estimate, the mesh's size and
        the cell that sets it named).
    """

    def __init__(self, block, fine_cell_m: float, fine_extent_m: float,
                 growth: float = 1.5, edge_radius_m: float | None = None,
                 edge_halvings: int = 0, method: str = "auto",
                 max_memory: str | float | None = None) -> None:
        from skfem import Basis, ElementTetP1, ElementTetP2, ElementVector

        from pipeline.budget import budget_bytes, check
        from pipeline.mechanics.layer import MeshSize, block_axes, mesh_memory_estimate

        self.block = block
        self.fine_cell_m, self.fine_extent_m = fine_cell_m, fine_extent_m
        halvings = edge_halvings if edge_radius_m is not None else 0
        self.edge_radius_m, self.edge_halvings = edge_radius_m, halvings
        axes = block_axes(block, fine_cell_m, fine_extent_m, growth)
        budget = budget_bytes(max_memory)
        # the tensor mesh refused before anything is allocated, with the estimate; the
        # refined one as soon as it is built (a mesh, before any basis or matrix)
        check([memory_estimate(block, fine_cell_m, fine_extent_m, growth)], budget,
              "the large-strain block")
        self.top_z_m = float(axes[2][-1])
        self.mesh = _half_block_mesh(axes, edge_radius_m, fine_cell_m, halvings)
        self.size = MeshSize.of_mesh(self.mesh)
        if halvings:
            check([mesh_memory_estimate(self.size, BYTES_PER_TET,
                                        f"fine_cell_m = {fine_cell_m:g} m halved "
                                        f"{halvings}× about the contact's edge")],
                  budget, "the large-strain block")
        self.basis_u = Basis(self.mesh, ElementVector(ElementTetP2()), intorder=4)
        self.basis_p = Basis(self.mesh, ElementTetP1(), intorder=4)
        bu = self.basis_u
        fixed = np.concatenate([bu.get_dofs(lambda p: np.isclose(p[2], 0.0)).all(),
                                bu.get_dofs(lambda p: np.isclose(p[1], 0.0)).all("u^2")])
        E, nu = block.youngs_modulus_Pa, block.poisson_ratio
        self.solver = NeoHookeanSolver(bu, self.basis_p, E / (2 * (1 + nu)), nu, fixed,
                                       method)
        self._linear = None  # the linear solve's set-up (correction)
        # the last converged (u, p) and the linear solution at its load (correction)
        self._state: tuple[NDArray, NDArray] | None = None

    @property
    def dofs(self) -> int:
        return int(self.solver.free.size)

    def load_vector(self, shear_x: Load | None = None, shear_y: Load | None = None,
                    pressure: Load | None = None) -> NDArray:
        """Nodal forces (N) of dead tractions on the top (Pa, per reference area; ``pressure``
        pushes into the rubber, along −z)."""
        from pipeline.mechanics.layer import surface_load

        return surface_load(self.mesh, self.basis_u.elem, self.top_z_m, shear_x=shear_x,
                            shear_y=shear_y, pressure=pressure)

    def solve(self, x_m: NDArray, y_m: NDArray, *, shear_x: Load | None = None,
              shear_y: Load | None = None, pressure: Load | None = None,
              steps: int = 4) -> LargeStrainResponse:
        """Surface displacement at reference points (x_m, y_m) (any sign of y: the other half
        by the mirror symmetry) under the given dead tractions.

        Raises
        ------
        ConvergenceError
            The load is beyond what the solve reached (with the fraction reached).
        """
        f = self.load_vector(shear_x, shear_y, pressure)
        x, rep = self.solver.solve(f, steps=steps)
        bu = self.basis_u
        X, Y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        pts = np.vstack([X.ravel(), np.abs(Y.ravel()), np.full(X.size, self.top_z_m)])
        u = (bu.probes(pts) @ x[:bu.N]).reshape(3, *X.shape)
        u[1] *= np.sign(np.where(Y == 0, 1.0, Y))  # u_y is odd in y
        u[2] *= -1.0  # the project's u_z is positive into the rubber
        # the surface stretch from the displacement's in-plane gradient at the points
        stretch = _surface_stretch(bu, x[:bu.N], pts).reshape(X.shape)
        return LargeStrainResponse(x_m=X, y_m=Y, u_m=u, stretch=stretch, report=rep,
                                   dofs=self.dofs)


    def correction(self, x_m: NDArray, y_m: NDArray, *, shear_x: Load | None = None,
                   shear_y: Load | None = None, pressure: Load | None = None,
                   steps: int = 4, warm: bool = False) -> LargeStrainCorrection:
        """What finite strain adds to the linear block's surface displacement: the
        neo-Hookean solve less the linear one (the tangent at rest), both on this mesh and
        under the same dead loads, at reference points (x_m, y_m).

        On one mesh the two solutions share most of their discretisation error (the part
        linear in the load), so the difference is the non-linear response at the mesh's
        resolution, to be added to an exact linear solution (the analytic half-space or
        layer) — the design the synthesis uses for ``large_strain``, and the inversion in
        its outer iterations (``warm``: Newton starts from the last call's solution moved by
        the linear response to the change of load; the linear solve's set-up is kept between
        calls).

        Raises
        ------
        ConvergenceError
            The non-linear solve did not reach the full load.
        """
        f = self.load_vector(shear_x, shear_y, pressure)
        t0 = time.perf_counter()
        sol = self.solver
        fr = sol.free
        if self._linear is None:  # the tangent at rest does not change: set up once
            _, K0, _ = sol._assemble(np.zeros(sol.n))
            self._linear = sol._linear_solver(K0[fr][:, fr])
        rhs = np.zeros(sol.n)
        rhs[:f.size] = f
        lin = np.zeros(sol.n)
        lin[fr] = self._linear(rhs[fr])
        t_lin = time.perf_counter() - t0
        # Newton starts from a guess at the full load: the linear solution, or (``warm``)
        # the last load's equilibrium moved by the linear response to the change of load;
        # three to four iterations from it where load steps from rest took twelve
        if warm and self._state is not None:
            guess = self._state[0] + (lin - self._state[1])
        else:
            guess = lin
        x, rep = sol.solve(f, steps=steps, x0=guess)
        self._state = (x, lin)
        bu = self.basis_u
        X, Y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        pts = np.vstack([X.ravel(), np.abs(Y.ravel()), np.full(X.size, self.top_z_m)])
        probe = bu.probes(pts)
        sign = np.array([1.0, 1.0, -1.0])[:, None] * np.array(
            [np.ones(X.size), np.sign(np.where(Y.ravel() == 0, 1.0, Y.ravel())),
             np.ones(X.size)])
        u_nl = (probe @ x[:bu.N]).reshape(3, -1) * sign
        u_lin = (probe @ lin[:bu.N]).reshape(3, -1) * sign
        return LargeStrainCorrection(
            x_m=X, y_m=Y, delta_m=(u_nl - u_lin).reshape(3, *X.shape),
            linear_m=u_lin.reshape(3, *X.shape), report=rep, linear_time_s=t_lin,
            dofs=self.dofs, fine_cell_m=self.fine_cell_m, fine_extent_m=self.fine_extent_m,
            edge_halvings=self.edge_halvings)


    def check_grid(self, x_m: NDArray, y_m: NDArray) -> None:
        """Refuse a grid (1-D axes, m, about the apex) that reaches past the block
        (:func:`~pipeline.mechanics.layer.check_inside`)."""
        from pipeline.mechanics.layer import check_inside

        check_inside(self.block, x_m, y_m, "large_strain")

    def correction_on_grid(self, x_m: NDArray, y_m: NDArray, *, shear_x: Load | None = None,
                           shear_y: Load | None = None, pressure: Load | None = None,
                           warm: bool = False) -> tuple[NDArray, LargeStrainCorrection]:
        """:meth:`correction` on the grid ``x_m`` × ``y_m`` (1-D, m): (3, ny, nx) Δ, m, and
        the correction as solved.  The mesh's resolution, not the grid's, limits Δ: it is
        probed a quarter of a fine cell apart and interpolated bicubically onto the grid.

        Raises
        ------
        InputError
            The grid reaches past the block (the grid's size and the block's named).
        ConvergenceError
            As :meth:`correction`.
        """
        from pipeline.mechanics.layer import probe_axes, spline_onto

        self.check_grid(x_m, y_m)
        # a few probes to the finest cell: the spline through them carries its resolution
        xs, ys = probe_axes(x_m, y_m, min(self.fine_cell_m / 4,
                                          self.fine_cell_m / 2**self.edge_halvings / 2))
        X, Y = np.meshgrid(xs, ys)
        c = self.correction(X, Y, shear_x=shear_x, shear_y=shear_y, pressure=pressure,
                            warm=warm)
        delta = spline_onto(c.delta_m, xs, ys, x_m, y_m)
        return delta, c


def _surface_stretch(basis_u, u: NDArray, pts: NDArray) -> NDArray:
    """J_s = |cof(F) e_z| at surface points: the deformed over the reference area of a
    surface element (Nanson's formula), from F interpolated at the points."""
    from skfem import Basis
    from skfem.helpers import det, inv, transpose

    mesh = basis_u.mesh
    elems = mesh.element_finder()(*pts)
    # the points' reference coordinates in their elements, one quadrature point each
    out = np.empty(pts.shape[1])
    for k, (e, p) in enumerate(zip(elems, pts.T, strict=True)):
        mapping = mesh._mapping()
        ref = mapping.invF(p[:, None, None], tind=np.array([e]))[:, 0, :]
        b = Basis(mesh, basis_u.elem, elements=np.array([e]), quadrature=(ref, np.ones(1)))
        g = b.interpolate(u).grad  # (3, 3, 1, 1)
        F = g + np.eye(3)[:, :, None, None]
        cof = det(F) * transpose(inv(F))
        out[k] = float(np.linalg.norm(cof[:, 2, 0, 0]))
    return out


__all__ = ["ConvergenceError", "LargeStrainBlock", "LargeStrainCorrection",
           "LargeStrainResponse", "NeoHookeanSolver", "NewtonReport", "memory_estimate"]
