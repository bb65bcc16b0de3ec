"""Cost and accuracy of the synthetic forward model.

1. Accuracy versus time of the aperiodic displacement operator: u_x at the centre of a uniform
   shear disc against (1+ν)(2−ν)τa/E, and u_z inside the Hertz contact against δ − r²/2R, for
   several traction grid sizes (the `[synth] grid_m` knob).
2. Cost of a full synthetic stack: field, rendering per frame, TIFF writing, for the 512² sample
   camera and the full 1024² camera of the seed.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/bench_synth.py
Writes analyses/out/bench_synth.json and prints a table.  Medians of 3 repeats.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.scene import load_scene, scene_from_dict
from pipeline.synth import cell_centres, surface_displacement, synthesize, traction_field

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out"


def median_time(fn, repeats=3):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), res


def accuracy_vs_grid():
    base = load_scene(ROOT / "data_samples" / "smooth_uniform.toml")
    d = base.to_dict()
    d.pop("path")
    rows = []
    for grid in (40e-6, 20e-6, 10e-6, 5e-6):
        d["synth"]["grid_m"] = grid
        d["synth"]["truth_grid_m"] = max(grid, 20e-6)
        s = scene_from_dict(d)
        E, nu = s.substrate.youngs_modulus_Pa, s.substrate.poisson_ratio

        def solve(s=s, grid=grid, E=E, nu=nu):
            tr = traction_field(s, grid)
            x = cell_centres(-5.1e-3 / 2 - 1e-3, 5.1e-3 / 2 + 1e-3, grid)  # the sample's field
            return tr, x, surface_displacement(tr, x, x, E, nu)

        t, (tr, x, field) = median_time(solve)
        a = tr.contact.radius_m
        i = np.searchsorted(x, 0.0)
        u0 = field.from_shear[0][i - 1:i + 1, i - 1:i + 1].mean()
        ex = -(1 + nu) * (2 - nu) * 0.4e6 * a / E
        X, Y = np.meshgrid(x, x)
        inside = np.hypot(X, Y) < 0.95 * a
        uz = field.from_pressure[2]
        hz = tr.contact
        ez = hz.indentation_m - (X**2 + Y**2) / (2 * s.lens.radius_m)
        rows.append({
            "grid_m": grid, "cells": int(x.size**2), "time_s": t,
            "ux_centre_rel_error": float(u0 / ex - 1),
            "uz_contact_max_rel_error": float(np.abs(uz - ez)[inside].max() / hz.indentation_m),
        })
    return rows


def stack_cost():
    rows = []
    for name, camera in (("512^2 sample", {}),
                         ("1024^2 seed camera", {"width_px": 1024, "height_px": 1024,
                                                 "pixel_size_m": 8e-6})):
        s0 = load_scene(ROOT / "data_samples" / "smooth_uniform.toml")
        d = s0.to_dict()
        d.pop("path")
        d["camera"].update(camera)
        d["synth"]["n_frames"] = 20
        s = scene_from_dict(d)
        with tempfile.TemporaryDirectory() as tmp:
            t, res = median_time(lambda s=s, tmp=tmp: synthesize(s, tmp, progress=False), 1)
            size = sum(p.stat().st_size for p in Path(tmp).iterdir())
        rows.append({"case": name, "frames": 20, "total_s": t, "per_frame_s": t / 20,
                     "markers_per_frame": res.summary["markers_per_frame_mean"],
                     "bytes": size})
    return rows


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    acc = accuracy_vs_grid()
    cost = stack_cost()
    machine = {"machine": platform.machine(), "python": platform.python_version(),
               "cpus": __import__("os").cpu_count(), "numpy": np.__version__}
    (OUT / "bench_synth.json").write_text(json.dumps({"machine": machine, "accuracy": acc,
                                                      "stack": cost}, indent=2))
    print(f"machine: {machine}")
    print("grid_m   cells     time_s  ux(0) rel err  uz max rel err (r<0.95a)")
    for r in acc:
        print(f"{r['grid_m']:.0e}  {r['cells']:8d}  {r['time_s']:7.3f}  "
              f"{r['ux_centre_rel_error']:+.2e}      {r['uz_contact_max_rel_error']:.2e}")
    print("case                 frames  total_s  s/frame  markers/frame  MB")
    for r in cost:
        print(f"{r['case']:20s} {r['frames']:6d}  {r['total_s']:7.2f}  {r['per_frame_s']:7.3f}"
              f"  {r['markers_per_frame']:13.0f}  {r['bytes'] / 1e6:5.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
