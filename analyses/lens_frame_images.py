"""The lens frame from images: smooth_uniform's scene with ``lens_frame_loads``, end to end.

The shipped smooth_uniform scene (R = 9.4 mm, F_N = 1.4 N, E = 2.4 MPa, uniform τ = 0.4 MPa
in the lens frame, 512² px at 10 µm/px, 40 frames) is simulated with its loads where the
rubber is and run through every stage at ``standard``, the contact located from the field.
The truth's fields (``synth/truth.npz``: the material points' displacement) give where the
apex's material point and the material contact's centre truly are; the lens's apex is at the
synthesis's origin.  Reported: the located apex against the truth, the maps' origin and the
apex's material point against theirs, the radius, and the gradient and τ–p law per reference
area and in the lens frame.

With ``--normal`` the scene names ``lens_normal_pressure`` too (the lens presses along its
own normal; the truth's apex and material points are unchanged by it).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/lens_frame_images.py [--normal]
Writes analyses/out/lens_frame_images[_normal].json (the run under analyses/out/).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from pipeline.inversion.lens_frame import FittedMotion
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import scene_from_dict

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--normal", action="store_true", help="name lens_normal_pressure too")
    args = ap.parse_args(argv)
    tag = "_normal" if args.normal else ""
    d = tomllib.loads((HERE.parent / "data_samples" / "smooth_uniform.toml").read_text())
    d["scene"]["effects"] = [*d["scene"]["effects"], "lens_frame_loads"] + (
        ["lens_normal_pressure"] if args.normal else [])
    run = OUT / f"lens_frame_run{tag}"
    shutil.rmtree(run, ignore_errors=True)
    t0 = time.perf_counter()
    run_scene(scene_from_dict(d), run, report=False)
    wall = time.perf_counter() - t0
    inv = json.loads((run / "invert" / "inversion.json").read_text())
    truth = load_npz(run / "synth" / "truth.npz")
    motion = FittedMotion(truth["x_m"], truth["y_m"], np.stack([truth["ux_m"], truth["uy_m"]]))
    a = float(truth["contact_radius_m"])
    apex_true = motion.material_points(np.array(0.0), np.array(0.0))
    centre_true = motion.edge((0.0, 0.0), a).mean(axis=1)
    origin = np.array(inv["maps_origin_m"])
    lf = inv["lens_frame"]
    out = {
        "contact_center_m": inv["contact_center_m"],
        "contact_center_sd_m": inv["contact_center_sd_m"],
        "contact_center_source": inv["contact_center_source"],
        "maps_origin_m": origin.tolist(), "material_center_true_m": centre_true.tolist(),
        "apex_material_m": (origin + lf["apex_material_position_m"]).tolist(),
        "apex_material_true_m": apex_true.tolist(),
        "contact_radius_m": inv["contact_radius_m"], "contact_radius_true_m": a,
        "material_frame": {k: inv["sliding_gradient"][k] for k in ("gradient", "gradient_sd")},
        "lens_frame": {"gradient": lf["sliding_gradient"]["gradient"],
                       "gradient_sd": lf["sliding_gradient"]["gradient_sd"],
                       "tau0_Pa": lf["sliding_gradient"]["tau0_Pa"],
                       "slope": lf["shear_pressure_law"]["slope"],
                       "slope_sd": lf["shear_pressure_law"]["slope_sd"]},
        "wall_time_s": wall,
        "machine": {"machine": platform.machine(), "cpus": os.cpu_count(),
                    "python": platform.python_version(), "date": time.strftime("%Y-%m-%d"),
                    "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
    }
    OUT.mkdir(exist_ok=True)
    (OUT / f"lens_frame_images{tag}.json").write_text(json.dumps(out, indent=1))
    um = 1e6
    c, sd = np.array(out["contact_center_m"]), np.array(out["contact_center_sd_m"])
    print(f"apex located at ({c[0] * um:+.2f} ± {sd[0] * um:.2f}, {c[1] * um:+.2f} ± "
          f"{sd[1] * um:.2f}) µm, the truth at the origin")
    print(f"maps' origin x {origin[0] * um:.2f} µm (truth {centre_true[0] * um:.2f}); the "
          f"apex's material point x {out['apex_material_m'][0] * um:.2f} µm (truth "
          f"{apex_true[0] * um:.2f}); radius {(out['contact_radius_m'] - a) * um:+.2f} µm off")
    m, lens = out["material_frame"], out["lens_frame"]
    print(f"g per reference area {m['gradient']:+.4f} ± {m['gradient_sd']:.4f}; lens frame "
          f"{lens['gradient']:+.4f} ± {lens['gradient_sd']:.4f}, τ0 {lens['tau0_Pa'] * 1e-6:.4f}"
          f" MPa, τ–p slope {lens['slope']:+.4f} ± {lens['slope_sd']:.4f}; run {wall:.0f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
