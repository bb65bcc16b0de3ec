"""Where the lens acts: loads on the material points at X (the pipeline) or at X + u (physics).

Everywhere in the pipeline a traction acts on the material point at its reference position X
(per reference area), and the maps are stated there: the marker positions the field is placed
at are reference positions.  The lens, though, presses and drags the rubber where the rubber
*is*, x = X + u(X); on a material point it exerts t(X + u(X)) J_s(X) per reference area
(J_s = det(I + ∂u/∂X) the surface's area stretch).  In linear theory the two are the same to
first order in the displacement gradient; at the seed's strains they are not.

This analysis solves the linear half-space (the synthesis's kernel) both ways at the seed's
contact (R = 9.4 mm, F_N = 1.4 N, E = 2.4 MPa, ν = 0.5, uniform τ = 0.4 MPa in the lens frame):
the loads at X, and at X + u by an under-relaxed fixed point u ← K t(X + u) J_s.  It reports

- how far the contact moves in material coordinates (the best rigid shift of the X-field onto
  the X + u one, which the pipeline's location would absorb), and what is left after it: the
  distortion, against the field's noise (~0.3–1 µm);
- the gradient along sliding a map stated per reference area shows for a uniform lens-frame τ:
  τ J_s fitted as c0 (1 + g X/a) over r < 0.8 a about the contact's centre in material
  coordinates (as ``sliding_gradient``).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/lens_frame_loads.py [--tau-Pa T]
Writes analyses/out/lens_frame_loads.json and prints the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy import interpolate, optimize

from pipeline.mechanics.hertz import hertz_sphere
from pipeline.synth import TractionField, surface_displacement

OUT = Path(__file__).resolve().parent / "out"
E, NU, R, F_N = 2.4e6, 0.5, 9.4e-3, 1.4
CELL = 20e-6
HALF_CELLS = 150  # ±3 mm


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tau-Pa", type=float, default=0.4e6)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    contact = hertz_sphere(F_N, R, E, NU)
    a = contact.radius_m
    x = (np.arange(-HALF_CELLS, HALF_CELLS) + 0.5) * CELL
    X, Y = np.meshgrid(x, x)

    def loads(xs, ys):
        p = contact.pressure(np.hypot(xs, ys))
        return -np.where(p > 0, args.tau_Pa, 0.0), p

    def field(tx, p):
        g = surface_displacement(TractionField(x, x, tx, 0 * tx, p, CELL, contact), x, x, E, NU)
        return g.from_pressure + g.from_shear

    def stretch(u):
        return ((1 + np.gradient(u[0], CELL, axis=1)) * (1 + np.gradient(u[1], CELL, axis=0))
                - np.gradient(u[0], CELL, axis=0) * np.gradient(u[1], CELL, axis=1))

    u_ref = field(*loads(X, Y))
    u, changes = u_ref, []
    for _ in range(60):
        sx = interpolate.RectBivariateSpline(x, x, u[0]).ev(Y, X)
        sy = interpolate.RectBivariateSpline(x, x, u[1]).ev(Y, X)
        J = stretch(u)
        tx, p = loads(X + sx, Y + sy)
        new = field(tx * J, p * J)
        changes.append(float(np.sqrt(np.mean((new - u) ** 2))))
        u = 0.5 * u + 0.5 * new  # the strain's edge singularity makes the plain map oscillate
        if changes[-1] < 1e-9:
            break
    J = stretch(u)

    # the X-field shifted rigidly (and offset) onto the X + u one: the location absorbs that
    def residual(q):
        v = field(*loads(X + 1e-4 * q[0], Y + 1e-4 * q[1]))
        return np.concatenate([(v[c] + 1e-6 * q[2 + c] - u[c]).ravel() for c in range(2)])

    grid = np.arange(-8.0, 8.01, 0.5)
    start = min(grid, key=lambda s: float(np.sum(residual(np.array([s, 0, 0, 0])) ** 2)))
    q = optimize.least_squares(residual, np.array([start, 0, 0, 0]), diff_step=1e-2).x
    left = residual(q).reshape(2, *X.shape)
    # in material coordinates the contact sits where the shift put it
    xc = -1e-4 * float(q[0])
    r_mat = np.hypot(X - xc, Y)
    inside, near, core = r_mat < a, r_mat < 2 * a, r_mat < 0.8 * a
    A = np.column_stack([np.ones(core.sum()), (X[core] - xc) / a])
    c_tau = np.linalg.lstsq(A, args.tau_Pa * J[core], rcond=None)[0]
    c_J = np.linalg.lstsq(A, J[core], rcond=None)[0]
    out = {
        "contact_radius_m": a, "tau_Pa": args.tau_Pa,
        "max_abs_u_x_m": float(np.abs(u_ref[0]).max()),
        "fixed_point_rms_changes_m": changes,
        "max_abs_difference_m": [float(np.abs(u[c] - u_ref[c]).max()) for c in range(2)],
        "material_shift_m": [1e-4 * float(q[0]), 1e-4 * float(q[1])],
        "after_shift_rms_m": {"r<a": [float(np.sqrt(np.mean(left[c][inside] ** 2)))
                                      for c in range(2)],
                              "r<2a": [float(np.sqrt(np.mean(left[c][near] ** 2)))
                                       for c in range(2)]},
        "after_shift_max_m": [float(np.abs(left[c][near]).max()) for c in range(2)],
        "stretch_range_r<0.8a": [float(J[core].min()), float(J[core].max())],
        "stretch_gradient": float(c_J[1] / c_J[0]),
        "apparent_gradient_g": float(c_tau[1] / c_tau[0]),
        "wall_time_s": time.perf_counter() - t0,
        "machine": {"machine": platform.machine(), "cpus": os.cpu_count(),
                    "python": platform.python_version(), "date": time.strftime("%Y-%m-%d"),
                    "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
    }
    OUT.mkdir(exist_ok=True)
    (OUT / "lens_frame_loads.json").write_text(json.dumps(out, indent=1))
    um = 1e6
    print(f"a = {a * 1e3:.3f} mm, max |u_x| = {out['max_abs_u_x_m'] * um:.0f} µm; fixed point "
          f"{len(changes)} steps, last rms change {changes[-1] * um:.2g} µm")
    print(f"X + u against X: max |Δu| = ({out['max_abs_difference_m'][0] * um:.1f}, "
          f"{out['max_abs_difference_m'][1] * um:.1f}) µm; best rigid shift of the contact "
          f"in material coordinates {out['material_shift_m'][0] * um:+.0f} µm; left after it: "
          f"rms ({out['after_shift_rms_m']['r<a'][0] * um:.2f}, "
          f"{out['after_shift_rms_m']['r<a'][1] * um:.2f}) µm in the contact, "
          f"({out['after_shift_rms_m']['r<2a'][0] * um:.2f}, "
          f"{out['after_shift_rms_m']['r<2a'][1] * um:.2f}) µm within 2a, max "
          f"({out['after_shift_max_m'][0] * um:.1f}, {out['after_shift_max_m'][1] * um:.1f}) µm")
    print(f"J_s over r < 0.8a: {out['stretch_range_r<0.8a'][0]:.3f}–"
          f"{out['stretch_range_r<0.8a'][1]:.3f} (J_s = 1 + {out['stretch_gradient']:.3f} x/a); "
          f"a uniform lens-frame τ, stated per reference area, reads g = "
          f"{out['apparent_gradient_g']:+.3f}; {out['wall_time_s']:.0f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
