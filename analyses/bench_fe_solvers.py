"""The finite-element block's linear solve: SuperLU against multigrid-preconditioned MINRES.

The seed's block (60 × 30 × 15 mm, E = 2.4 MPa, ν = 0.5, base bonded) under a 0.4 MPa shear
on a = 1.46 mm, the quarter model of pipeline.mechanics.layer with its graded tensor mesh,
fine elements of 1.0, 0.6 and 0.45 mm over |x|, |y| ≤ 2.6 mm.  For each: unknowns, the
assembly, the direct solve (factorisation + solve), the iterative one (multigrid set-up +
MINRES), and their agreement on the surface displacement over the field.

Run:  OPENBLAS_NUM_THREADS=2 python3 analyses/bench_fe_solvers.py [fine_cell_mm …]
Writes analyses/out/bench_fe_solvers.json and prints a table (a few minutes: the direct solve
at 0.45 mm alone takes two).
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.io import dumps_json
from pipeline.mechanics.layer import Block, LayerModel, disc

OUT = Path(__file__).resolve().parent / "out"


def main(cells_mm: list[float]) -> None:
    blk = Block(60e-3, 30e-3, 15e-3, 2.4e6, 0.5)
    x = np.linspace(0, 2.5e-3, 11)
    X, Y = np.meshgrid(x, x)
    rows = []
    for cell in cells_mm:
        row = {"fine_cell_mm": cell}
        u = {}
        for method in ("amg", "direct"):
            t0 = time.perf_counter()
            m = LayerModel(blk, cell * 1e-3, 2.6e-3, 1.5, solver=method)
            row["assembly_s"] = time.perf_counter() - t0
            row["unknowns"] = m.dofs
            t0 = time.perf_counter()
            u[method] = m.solve(X, Y, shear_x=disc(0.4e6, 1.46e-3)).u_m
            row[f"{method}_s"] = time.perf_counter() - t0
        row["max_difference_relative"] = float(np.abs(u["amg"] - u["direct"]).max()
                                               / np.abs(u["direct"]).max())
        row["speed_up"] = row["direct_s"] / row["amg_s"]
        rows.append(row)
        print(f"{cell:5.2f} mm  {row['unknowns']:7d} unknowns  assembly {row['assembly_s']:5.1f}"
              f" s  direct {row['direct_s']:6.1f} s  amg {row['amg_s']:5.1f} s  "
              f"×{row['speed_up']:.1f}  max |Δu|/max|u| {row['max_difference_relative']:.1e}",
              flush=True)
    OUT.mkdir(exist_ok=True)
    (OUT / "bench_fe_solvers.json").write_text(dumps_json(
        {"machine": platform.platform(), "python": sys.version.split()[0], "rows": rows}))


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or [1.0, 0.6, 0.45])
