"""Mesh convergence of the finite-strain correction Δ about the contact's edge (issue 17).

The tiny scene's contact (R = 9.4 mm, F_N = 1.4 N, E = 2.4 MPa, ν = 0.5, a = 1.455 mm) on an
8 × 8 × 2 mm block under a uniform shear of 0.4 MPa that steps to zero at r = a and the Hertz
pressure: Δ = u_NL − u_lin (:meth:`pipeline.mechanics.hyperelastic.LargeStrainBlock.correction`)
on meshes of cell a/2 and a/3, each halved 0, 1 and 2 times about the edge
(:func:`pipeline.mechanics.hyperelastic.refine_at_edge`), against the finest (a/3, halved
twice): the largest and the rms difference of Δ_x within half a radius of the edge, the
unknowns and the time.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/large_strain_edge_convergence.py   (~25 min)
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.mechanics.hertz import hertz_sphere
from pipeline.mechanics.hyperelastic import LargeStrainBlock
from pipeline.mechanics.layer import Block

MESHES = [(2, 0), (2, 1), (2, 2), (3, 0), (3, 1), (3, 2)]  # (a over the cell, halvings)


def main() -> None:
    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    hz = hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5)
    a = hz.radius_m

    def shear(X, Y):
        return np.where(np.hypot(X, Y) < a, -0.4e6, 0.0)

    def pressure(X, Y):
        return hz.pressure(np.hypot(X, Y))

    x, y = np.linspace(-2.2 * a, 2.2 * a, 89), np.linspace(-1.6 * a, 1.6 * a, 65)
    X, Y = np.meshgrid(x, y)
    edge = np.abs(np.hypot(X, Y) - a) < 0.5 * a
    out, rows = {}, []
    for frac, n in MESHES:
        t0 = time.perf_counter()
        m = LargeStrainBlock(blk, a / frac, 2 * a, 2.0, edge_radius_m=a, edge_halvings=n)
        out[frac, n], _ = m.correction_on_grid(x, y, shear_x=shear, pressure=pressure)
        rows.append((frac, n, m.dofs, time.perf_counter() - t0))
        print(f"a/{frac}, halved {n}×: {m.dofs} unknowns, {rows[-1][3]:.0f} s", flush=True)
    ref = out[MESHES[-1]]
    print("\n| mesh | unknowns | time | max / rms |Δ_x − Δ_x(finest)| within a/2 of the edge |"
          "\n| --- | --- | --- | --- |")
    for frac, n, dofs, s in rows:
        e = (out[frac, n] - ref)[0][edge]
        print(f"| a/{frac}, halved {n}× | {dofs} | {s:.0f} s | {1e6 * np.abs(e).max():.2f} / "
              f"{1e6 * np.sqrt(np.mean(e**2)):.2f} µm |")


if __name__ == "__main__":
    main()
