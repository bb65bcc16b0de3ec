"""The seed's PDMS block as a finite-element model against the analytic operators.

Block 60 × 30 × 15 mm (docs/physics.md §1), base bonded, E = 2.4 MPa, ν = 0.5; a uniform shear of
0.4 MPa and the Hertz pressure of 1.4 N on the contact (a = 1.46 mm).  The FE surface
displacement over the field of view (|x|, |y| ≤ 2.5 mm) is set against

- the half-space (exact cell integrals, what the inversion uses by default), and
- the infinite bonded layer of 15 mm (what ``finite_thickness`` selects),

in full and after removing the mean over the window (the rigid offset the inversion leaves
free).  Two FE meshes show the discretisation error; the cost of each is reported.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/layer_model_check.py
Writes analyses/out/layer_model_check.json and prints a table (a few minutes).
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.mechanics.hertz import hertz_sphere
from pipeline.mechanics.layer import Block, LayerModel, analytic_response, disc, hertz

OUT = Path(__file__).resolve().parent.parent / "analyses" / "out"


def compare(fe, ref, scale):
    d = fe - ref
    return {"max_rel": float(np.max(np.abs(d)) / scale),
            "max_rel_after_offset": float(np.max(np.abs(d - d.mean())) / scale)}


def main() -> None:
    blk = Block(60e-3, 30e-3, 15e-3, 2.4e6, 0.5)
    hz = hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5)
    a = hz.radius_m
    shear, pres = disc(0.4e6, a), hertz(hz.peak_pressure_Pa, a)
    g = np.linspace(0, 2.5e-3, 6)
    X, Y = np.meshgrid(g, g)
    t0 = time.perf_counter()
    ref = {}
    for name, layer in (("half-space", False), ("bonded layer", True)):
        ref[name] = {"shear": analytic_response(X, Y, blk, shear_x=shear, extent_m=a,
                                                cell_m=a / 50, layer=layer),
                     "pressure": analytic_response(X, Y, blk, pressure=pres, extent_m=a,
                                                   cell_m=a / 50, layer=layer)}
    t_ref = time.perf_counter() - t0
    rows = []
    for fine in (0.6e-3, 0.45e-3):
        m = LayerModel(blk, fine, 2.6e-3, 1.7)
        fs = m.solve(X, Y, shear_x=shear)
        fp = m.solve(X, Y, pressure=pres)
        row = {"fine_cell_m": fine, "dofs": int(m.dofs), "assembly_s": m.assembly_s,
               "shear_solve_s": fs.wall_time_s, "pressure_solve_s": fp.wall_time_s,
               "ux0_fe_m": float(fs.u_m[0, 0, 0])}
        for name, r in ref.items():
            ux0 = r["shear"][0, 0, 0]
            uz0 = r["pressure"][2, 0, 0]
            row[name] = {"shear u_x": compare(fs.u_m[0], r["shear"][0], ux0),
                         "shear u_y": compare(fs.u_m[1], r["shear"][1], ux0),
                         "pressure u_z": compare(fp.u_m[2], r["pressure"][2], uz0),
                         "ux0_m": float(ux0)}
        rows.append(row)
        print(f"FE {fine * 1e3:.2f} mm cells, {m.dofs} dofs: assembly {m.assembly_s:.1f} s, "
              f"solves {fs.wall_time_s:.1f} + {fp.wall_time_s:.1f} s", flush=True)
        for name in ref:
            r = row[name]
            print(f"  vs {name:12s}: u_x {100 * r['shear u_x']['max_rel']:.2f} % "
                  f"({100 * r['shear u_x']['max_rel_after_offset']:.2f} % after offset), "
                  f"u_y {100 * r['shear u_y']['max_rel_after_offset']:.2f} %, "
                  f"u_z {100 * r['pressure u_z']['max_rel']:.2f} % "
                  f"({100 * r['pressure u_z']['max_rel_after_offset']:.2f} %)", flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "layer_model_check.json").write_text(json.dumps({
        "machine": platform.platform(), "python": sys.version.split()[0],
        "analytic_reference_s": t_ref, "window_m": 2.5e-3, "contact_radius_m": a,
        "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
