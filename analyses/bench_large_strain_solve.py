"""What one large-strain correction costs at the seed's contact, and where the time goes.

The seed's block (60 × 30 × 15 mm, E = 2.4 MPa, ν = 0.5) under its Hertz contact (R = 9.4 mm,
F_N = 1.4 N) and a uniform shear of 0.4 MPa, on the ``large_strain`` effect's default
inversion mesh (cell a/2, growth 2, halved twice about the edge) or the synthesis's
(``--synth``: a/3).  Timed, in one process:

- the tangent's assembly: scikit-fem's forms (one call per pair of local basis functions, the
  project's assembly until 2026-12-22, kept here as the baseline) against the batched element
  products of :class:`pipeline.mechanics.hyperelastic._TangentPattern` — and that both give
  the same matrix;
- the multigrid preconditioner's set-up, and MINRES with the preconditioner of the tangent at
  rest against one built for the strained tangent;
- the whole correction (:meth:`LargeStrainBlock.correction`: the linear solve, then Newton
  from the linear solution at the full load — the solve's first call), then a warm one (an
  outer step's: Newton from the last state moved by the linear response to the new load).

Run: ``OPENBLAS_NUM_THREADS=1 python3 analyses/bench_large_strain_solve.py [--synth]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
from scipy.sparse.linalg import minres


def forms_tangent(solver, x):
    """K_uu and K_up by scikit-fem's form assembly (the baseline)."""
    from skfem import BilinearForm
    from skfem.helpers import grad

    from pipeline.mechanics.hyperelastic import _tangent_fields

    bu, bp = solver.basis_u, solver.basis_p
    uf = bu.interpolate(x[:bu.N])
    pv = np.asarray(bp.interpolate(x[bu.N:]))
    _, J, Finv, FinvT, _ = _tangent_fields(uf.grad, pv, solver.mu)
    mu, pJ = solver.mu, pv * J

    @BilinearForm
    def k_uu(du, v, w):
        gu, gv = grad(du), grad(v)
        t1 = mu * np.einsum("ij...,ij...", gu, gv)
        a = np.einsum("jk...,kl...->jl...", Finv, gu)
        t2 = (mu - pJ) * np.einsum("jl...,li...,ij...", a, Finv, gv)
        t3 = pJ * np.einsum("lk...,kl...", Finv, gu) * np.einsum("ji...,ij...", Finv, gv)
        return t1 + t2 + t3

    @BilinearForm
    def k_up(dp, v, w):
        return J * np.einsum("ij...,ij...", FinvT, grad(v)) * dp

    return k_uu.assemble(bu), k_up.assemble(bp, bu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", action="store_true", help="the synthesis's mesh (a/3)")
    args = ap.parse_args()

    from pipeline.effects import LargeStrain
    from pipeline.mechanics.hertz import hertz_sphere
    from pipeline.mechanics.hyperelastic import LargeStrainBlock
    from pipeline.mechanics.layer import Block, _components
    from pipeline.mechanics.solvers import AMG_RTOL, saddle_preconditioner

    E, nu = 2.4e6, 0.5
    hz = hertz_sphere(1.4, 9.4e-3, E, nu)
    a = hz.radius_m
    block = Block(60e-3, 30e-3, 15e-3, E, nu)
    mesh = LargeStrain().mesh(a, "synth" if args.synth else "invert")
    out: dict = {"mesh": mesh}
    t0 = time.perf_counter()
    m = LargeStrainBlock(block, **mesh)
    out |= {"unknowns": m.dofs, "tetrahedra": int(m.mesh.t.shape[1]),
            "build_s": time.perf_counter() - t0}
    print(json.dumps(out), flush=True)

    def shear(X, Y):
        return np.where(X**2 + Y**2 < a**2, -0.4e6, 0.0)

    def pressure(X, Y):
        return hz.pressure(np.hypot(X, Y))

    s = m.solver
    bu, fr = m.basis_u, s.free
    f = m.load_vector(shear_x=shear, pressure=pressure)

    # a strained state: the linear solution under the full load
    r0, K0, _ = s._assemble(np.zeros(s.n))
    rhs = np.zeros(s.n)
    rhs[:f.size] = f
    x = np.zeros(s.n)
    x[fr] = s._linear_solver(K0[fr][:, fr])(rhs[fr])
    t0 = time.perf_counter()
    r, K, min_J = s._assemble(x)
    out["batched_assembly_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Kuu, Kup = forms_tangent(s, x)
    out["forms_assembly_s"] = time.perf_counter() - t0
    n = bu.N
    out["assembly_rel_diff"] = float(max(abs(K[:n, :n] - Kuu).max() / abs(Kuu).max(),
                                         abs(K[:n, n:] - Kup).max() / abs(Kup).max()))
    out["min_J_linear_state"] = min_J
    print(json.dumps(out), flush=True)

    # MINRES on the strained tangent: the rest preconditioner against its own
    Kf = K[fr][:, fr].tocsr()
    g = -(r - rhs)[fr]
    fu, fp = fr[fr < n], fr[fr >= n] - n
    kw = dict(shear_modulus_Pa=s.mu, pressure_mass=s._M.tocsr()[fp][:, fp],
              points=bu.doflocs[:, fu], component=_components(bu)[fu])
    for name, mat in (("rest", K0[fr][:, fr]), ("own", Kf)):
        t0 = time.perf_counter()
        M = saddle_preconditioner(mat, fu.size, **kw)
        setup = time.perf_counter() - t0
        count = [0]

        def tally(_, count=count):
            count[0] += 1

        t0 = time.perf_counter()
        _, info = minres(Kf, g, M=M, rtol=AMG_RTOL, maxiter=2000, callback=tally)
        out[f"preconditioner_{name}"] = {"setup_s": setup, "minres_s": time.perf_counter() - t0,
                                         "iterations": count[0], "info": int(info)}
    print(json.dumps(out), flush=True)

    # the whole correction cold, then a warm one at a 5 % larger load (an outer step)
    pts = np.linspace(-2 * a, 2 * a, 9)
    X, Y = np.meshgrid(pts, pts)
    m2 = LargeStrainBlock(block, **mesh)
    t0 = time.perf_counter()
    c = m2.correction(X, Y, shear_x=shear, pressure=pressure)
    out["correction_cold"] = c.to_dict() | {"wall_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    c = m2.correction(X, Y, shear_x=lambda X, Y: 1.05 * shear(X, Y), pressure=pressure,
                      warm=True)
    out["correction_warm"] = c.to_dict() | {"wall_s": time.perf_counter() - t0}
    out["preconditioner_rebuilds"] = m2.solver.preconditioner_rebuilds
    out["max_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    print(json.dumps(out, indent=1), flush=True)


if __name__ == "__main__":
    main()
