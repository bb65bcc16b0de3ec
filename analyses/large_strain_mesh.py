"""The finite-strain correction Δ = u_NL − u_lin at the seed's contact, over mesh levels.

The seed's block (60 × 30 × 15 mm, PDMS E = 2.4 MPa, ν = 0.5) under its Hertz contact
(R = 9.4 mm, F_N = 1.4 N: a = 1.456 mm, p0 = 0.32 MPa) and a uniform shear of 0.4 MPa on the
disc: Δ along a line y = a/4 at x = −2a … 2a for each mesh level (fine cell as a fraction of
a, fine region 2a, the growth beyond), with the mesh's unknowns and the wall time of the
linear and the non-linear solve.  Accuracy against time: how Δ changes between levels is
what the coarser level costs in accuracy.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/large_strain_mesh.py [CELL/a:GROWTH ...]
      (default 0.5:2.0 0.35:2.0; each level is one build, one linear and one Newton solve)
Writes analyses/out/large_strain_mesh.json and prints a table.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.mechanics.hertz import hertz_sphere
from pipeline.mechanics.hyperelastic import LargeStrainBlock
from pipeline.mechanics.layer import Block

OUT = Path(__file__).resolve().parent / "out"


def main() -> None:
    levels = [tuple(float(v) for v in arg.split(":")) for arg in sys.argv[1:]] or \
        [(0.5, 2.0), (0.35, 2.0)]
    E, nu = 2.4e6, 0.5
    hz = hertz_sphere(1.4, 9.4e-3, E, nu)
    a = hz.radius_m
    block = Block(60e-3, 30e-3, 15e-3, E, nu)

    def shear(X, Y):
        return np.where(X**2 + Y**2 < a**2, -0.4e6, 0.0)

    def pressure(X, Y):
        return hz.pressure(np.hypot(X, Y))

    x = np.linspace(-2, 2, 9) * a
    y = np.full(x.size, 0.25 * a)
    rows = []
    for frac, growth in levels:
        t0 = time.perf_counter()
        model = LargeStrainBlock(block, frac * a, 2 * a, growth)
        c = model.correction(x, y, shear_x=shear, pressure=pressure)
        rows.append({"cell_over_a": frac, "growth": growth, "wall_s": time.perf_counter() - t0,
                     **c.to_dict(), "x_over_a": list(x / a), "delta_x_m": list(c.delta_m[0]),
                     "delta_z_m": list(c.delta_m[2]), "linear_x_m": list(c.linear_m[0])})
        print(json.dumps(rows[-1]), flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "large_strain_mesh.json").write_text(json.dumps(
        {"machine": platform.platform(), "python": platform.python_version(), "rows": rows},
        indent=2) + "\n")
    print("\n| fine cell | unknowns | time | Δx at x/a = " +
          " ".join(f"{v:+.1f}" for v in x / a) + " (µm) |\n| --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['cell_over_a']:g} a | {r['dofs']} | {r['wall_s']:.0f} s | " +
              " ".join(f"{1e6 * v:.1f}" for v in r["delta_x_m"]) + " |")


if __name__ == "__main__":
    main()
