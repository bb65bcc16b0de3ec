"""Errors a marker shares along its track: are the friction law's error bars right with them?

A lattice of markers that sit off their sites (``marker_placement``, as printed or moulded
dots do) is irregular beyond the localisation noise, so the displacement stage measures each
marker's reference position in the one reference image — and that measurement's error is the
marker's in every frame, shared by every cell its track crosses.  The inversion either weighs
the field with that correlation (``shared``: the field's
:meth:`~pipeline.displacement.DisplacementField.track_errors`) or as independent cells of the
same whole σ.

For each noise seed: smooth_uniform's scene (uniform τ = 0.4 MPa, so the friction law's slope α
and the gradient g along sliding are truly 0) with ``marker_placement`` (sd 1 µm) is simulated,
detected and gridded once, then inverted both ways at ``standard`` with the contact's centre and
radius given (the location's own error kept out) and without the force log (which would pin
the mean).  Over the seeds: the rms of α/sd(α) and g/sd(g) with the posterior and the
noise-only sds, the rms error of τ0 and its sds, and each inversion's time.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/track_errors.py [--seeds N] [--sd-m S]
Writes analyses/out/track_errors.json and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.cli import keep_freed_memory
from pipeline.displacement import DisplacementField
from pipeline.forcelog import read_force_log
from pipeline.inversion.stage import invert_scene
from pipeline.mechanics.hertz import hertz_sphere
from pipeline.run import run_scene
from pipeline.scene import load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out"


def scene_for(seed: int, sd_m: float, folder: Path):
    d = load_scene(ROOT / "data_samples" / "smooth_uniform.toml").to_dict()
    d.pop("path")
    d["scene"]["seed"] = seed
    d["scene"]["effects"] = [*d["scene"]["effects"], "marker_placement"]
    d.setdefault("effect", {})["marker_placement"] = {"sd_m": sd_m}
    sub = d["substrate"]
    a = hertz_sphere(d["lens"]["normal_force_N"], d["lens"]["radius_m"],
                     sub["youngs_modulus_Pa"], sub["poisson_ratio"]).radius_m
    d.setdefault("inversion", {}).update({"contact_center_m": [0.0, 0.0],
                                          "contact_radius_m": a, "use_force_log": False})
    return scene_from_dict(d, folder / "scene.toml")


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--sd-m", type=float, default=1e-6)
    args = ap.parse_args(argv)
    keep_freed_memory()
    rows: dict[str, list[dict]] = {"correlated": [], "independent": []}
    fields = []
    for seed in range(1, args.seeds + 1):
        folder = OUT / "track_errors" / f"seed{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        sc = scene_for(seed, args.sd_m, folder)
        run_scene(sc, folder / "run", progress=False, report=False)
        field = DisplacementField.load(folder / "run" / "displacement" / "displacement.npz")
        disp = json.loads((folder / "run" / "displacement" / "displacement.json").read_text())
        te = field.track_errors()
        fields.append({"seed": seed, "reference_positions":
                       disp["lattice"]["reference_positions"],
                       "markers_with_shared_error": 0 if te is None else int(te.sd_m.size),
                       "median_shared_sd_m": None if te is None else float(np.median(te.sd_m)),
                       "median_sigma_m": disp["median_sigma_m"]})
        log = read_force_log(folder / "run" / "synth" / "force_log.csv")
        for kind in rows:
            f = field if kind == "correlated" else dataclasses.replace(
                field, shared_cell=None, shared_track=None, shared_weight=None,
                track_shared_sd_m=None)
            t0 = time.perf_counter()
            st = invert_scene(sc, f, log)
            law, grad = st.info["shear_pressure_law"], st.info["sliding_gradient"]
            rows[kind].append({
                "seed": seed, "tau0_error_Pa": law["tau0_Pa"] - sc.synth.shear_stress_Pa,
                "tau0_sd_Pa": law["tau0_sd_Pa"], "tau0_noise_sd_Pa": law["tau0_noise_sd_Pa"],
                "slope": law["slope"], "slope_sd": law["slope_sd"],
                "slope_noise_sd": law["slope_noise_sd"],
                "g": grad["gradient"], "g_sd": grad["gradient_sd"],
                "g_noise_sd": grad["gradient_noise_sd"],
                "lambda": st.info["lambda"], "iterations": st.info["iterations"],
                "track_errors": st.info["track_errors"], "stage_s": time.perf_counter() - t0})
            print(json.dumps({"kind": kind, **rows[kind][-1]}), file=sys.stderr, flush=True)
    summary = []
    for kind, rs in rows.items():
        def rms(num, den, rs=rs):
            return float(np.sqrt(np.mean([(r[num] / r[den]) ** 2 for r in rs])))
        summary.append({
            "weighting": kind, "seeds": len(rs),
            "slope_rms_z_posterior": rms("slope", "slope_sd"),
            "slope_rms_z_noise": rms("slope", "slope_noise_sd"),
            "g_rms_z_posterior": rms("g", "g_sd"), "g_rms_z_noise": rms("g", "g_noise_sd"),
            "tau0_rms_z_noise": rms("tau0_error_Pa", "tau0_noise_sd_Pa"),
            "slope_scatter": float(np.std([r["slope"] for r in rs])),
            "median_slope_noise_sd": float(np.median([r["slope_noise_sd"] for r in rs])),
            "g_scatter": float(np.std([r["g"] for r in rs])),
            "median_g_noise_sd": float(np.median([r["g_noise_sd"] for r in rs])),
            "median_stage_s": float(np.median([r["stage_s"] for r in rs]))})
    machine = {"machine": platform.machine(), "cpus": os.cpu_count(),
               "python": platform.python_version(), "date": time.strftime("%Y-%m-%d"),
               "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}
    (OUT / "track_errors.json").write_text(json.dumps(
        {"machine": machine, "placement_sd_m": args.sd_m, "fields": fields, "rows": rows,
         "summary": summary}, indent=1))
    print(f"fields: {json.dumps(fields)}")
    print("| weighting | seeds | α: rms z posterior / noise-only | α scatter / median noise sd | "
          "g: rms z posterior / noise-only | g scatter / median noise sd | τ0: rms z "
          "noise-only | stage (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for s in summary:
        print(f"| {s['weighting']} | {s['seeds']} | {s['slope_rms_z_posterior']:.2f} / "
              f"{s['slope_rms_z_noise']:.2f} | {s['slope_scatter']:.4f} / "
              f"{s['median_slope_noise_sd']:.4f} | {s['g_rms_z_posterior']:.2f} / "
              f"{s['g_rms_z_noise']:.2f} | {s['g_scatter']:.4f} / {s['median_g_noise_sd']:.4f} | "
              f"{s['tau0_rms_z_noise']:.2f} | {s['median_stage_s']:.0f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
