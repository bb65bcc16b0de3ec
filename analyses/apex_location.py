"""The lens apex and contact radius located from the image-measured field, at the seed's camera.

Issue target: the apex within 10 µm on a 1024² recording at 8 µm/px.  Scenes: the shipped
smooth_uniform (uniform shear 0.4 MPa, mild noise), hard_low_snr (low contrast, strong
noise, an Amontons shear) and rough_gradient (a graded shear) re-shot with the seed's full
camera (1024² px at 8 µm, an 8.2 mm field) and the lens apex off the image centre by
(30, −20) µm (``[camera] field_center_m`` = (−30, 20) µm: the lens-frame position of the
image centre).  Each recording is then analysed as an experiment
whose scene does not know where the apex is (``field_center_m`` = (0, 0), no
``[inversion] contact_center_m``): detection, displacement and the inversion at
``standard``, which locates the apex and the radius from the field.  Reported: the located
apex against the truth, with its sd and the error in sd; the radius against Hertz's (the
truth of a uniform shear's edge).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/apex_location.py [--centres] [--lens] [scene ...]
      (``--centres``: ``[inversion] data_positions = "centres"``, each cell fitted at its
      centre, as before the samples' positions were kept; ``--lens``: the recording and the
      experiment name ``lens_frame_loads`` and ``lens_normal_pressure``, the lens's loads
      where the rubber is and along its normal)
Writes analyses/out/apex_location[_centres][_lens].json and prints a Markdown table.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.cli import keep_freed_memory
from pipeline.mechanics.hertz import hertz_sphere
from pipeline.run import run_scene
from pipeline.scene import load_scene, scene_from_dict
from pipeline.synth import synthesize

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out"
APEX_M = (30e-6, -20e-6)  # the apex relative to the image centre


LENS_EFFECTS = ["lens_frame_loads", "lens_normal_pressure"]


def main(names: list[str], positions: str = "samples", lens: bool = False) -> None:
    keep_freed_memory()  # as the command line does
    rows = []
    for name in names:
        d = load_scene(ROOT / "data_samples" / f"{name}.toml").to_dict()
        d.pop("path")
        if lens:
            d["scene"]["effects"] = [*d["scene"]["effects"], *LENS_EFFECTS]
        d["camera"].update({"width_px": 1024, "height_px": 1024, "pixel_size_m": 8e-6,
                            "field_center_m": [-APEX_M[0], -APEX_M[1]]})
        d.setdefault("inversion", {}).pop("contact_center_m", None)
        scene = scene_from_dict(d)
        out = OUT / ("apex_location_lens" if lens else "apex_location") / name
        if not (out / "recording" / "stack.tif").is_file():
            synthesize(scene, out / "recording", progress=False)
        # the experiment: the same recording, its scene ignorant of the apex
        d.pop("synth")
        d.pop("effect", None)
        d["scene"]["effects"] = LENS_EFFECTS if lens else []  # the inversion's physics
        d["camera"]["field_center_m"] = [0.0, 0.0]
        d["inversion"]["data_positions"] = positions
        d["inputs"] = {k: str(out / "recording" / f) for k, f in
                       (("stack", "stack.tif"), ("reference", "reference.tif"),
                        ("force_log", "force_log.csv"))}
        exp = scene_from_dict(d, out / "experiment.toml")
        run = out / ("run" if positions == "samples" else f"run_{positions}")
        t0 = time.perf_counter()
        run_scene(exp, run, force=True, progress=False, report=False)
        wall = time.perf_counter() - t0
        inv = json.loads((run / "invert" / "inversion.json").read_text())
        c, sd = np.array(inv["contact_center_m"]), np.array(inv["contact_center_sd_m"])
        err = c - np.array(APEX_M)
        a_hertz = hertz_sphere(scene.lens.normal_force_N, scene.lens.radius_m,
                               scene.substrate.youngs_modulus_Pa,
                               scene.substrate.poisson_ratio).radius_m
        rows.append({"scene": name, "apex_m": c.tolist(), "apex_sd_m": sd.tolist(),
                     "apex_error_m": err.tolist(), "apex_error_sd": (err / sd).tolist(),
                     "apex_error_norm_m": float(np.hypot(*err)),
                     "radius_m": inv["contact_radius_m"],
                     "radius_sd_m": inv["contact_location"].get("radius_sd_m"),
                     "radius_determined": inv["contact_location"].get("radius_determined"),
                     "radius_hertz_m": a_hertz, "source": inv["contact_center_source"],
                     "data_positions": inv.get("data_positions"), "wall_s": wall})
        print(json.dumps(rows[-1]), file=sys.stderr)
    machine = {"machine": platform.machine(), "cpus": os.cpu_count(),
               "python": platform.python_version(), "date": time.strftime("%Y-%m-%d")}
    name = ("apex_location" + ("" if positions == "samples" else f"_{positions}")
            + ("_lens" if lens else "") + ".json")
    (OUT / name).write_text(json.dumps({"machine": machine, "rows": rows}, indent=1))
    print("| scene | apex − truth (µm) | apex sd (µm) | error / sd | radius − Hertz (µm) | "
          "time from the images (s) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        e, s, z = (np.array(r[k]) * f for k, f in (("apex_error_m", 1e6), ("apex_sd_m", 1e6),
                                                   ("apex_error_sd", 1.0)))
        print(f"| {r['scene']} | ({e[0]:+.1f}, {e[1]:+.1f}) | ({s[0]:.1f}, {s[1]:.1f}) | "
              f"({z[0]:+.1f}, {z[1]:+.1f}) | "
              + (f"{1e6 * (r['radius_m'] - r['radius_hertz_m']):+.1f} ± "
                 f"{1e6 * r['radius_sd_m']:.1f}"
                 if r["radius_determined"] else "not determined (Hertz's used)") + " | "
              f"{r['wall_s']:.0f} |")


if __name__ == "__main__":
    args = sys.argv[1:]
    centres, lens = "--centres" in args, "--lens" in args
    args = [a for a in args if a not in ("--centres", "--lens")]
    main(args or ["smooth_uniform", "hard_low_snr", "rough_gradient"],
         "centres" if centres else "samples", lens)
