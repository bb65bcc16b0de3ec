"""Where the inversion fits each cell: at its centre or where its samples lie.

``[inversion] data_positions``: ``centres`` moves every sample to its cell's centre with the
field's gradient read off neighbouring samples; ``samples`` fits each cell at its samples' mean
position, the model carried there by the kernel's exact gradient.  Within ~40 µm of a sharp
shear edge the first errs by ~1 µm of one sign (docs/physics.md §2, "Where a cell's data lie").

For each sample scene (its committed images, read as an experiment: detection and displacement
once), the inversion stage at ``standard`` with each setting, ``--rounds`` interleaved rounds:

- the located contact radius and apex against the truth, with their sds;
- the shear map's L2 error in the contact, the gradient g along sliding (least squares of
  τ = τ0 (1 + g x/a) over r < 0.7 a), the rms of (map − truth)/sd over the contact;
- λ, the Krylov iterations, and the median wall times of the shear solve, of the location
  and of the whole stage.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/data_positions.py [--rounds N] [scene ...]
Writes analyses/out/data_positions.json and prints a Markdown table.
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
from bench_inversion import blocks

from pipeline.cli import keep_freed_memory
from pipeline.displacement import DisplacementField
from pipeline.forcelog import read_force_log
from pipeline.inversion.stage import invert_scene
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out"


def experiment(name: str, folder: Path, recording: Path | None = None,
               camera: dict | None = None):
    """A sample's images read as an experiment (no synthesis): its committed ones, or a
    ``recording`` folder filmed with ``camera`` (the scene's ``[camera]`` updated, the apex
    left to be located)."""
    d = load_scene(ROOT / "data_samples" / f"{name}.toml").to_dict()
    d.pop("path")
    d.pop("synth")
    d.pop("effect", None)
    d["scene"]["effects"] = []
    if camera is not None:
        d["camera"].update(camera)
        d.setdefault("inversion", {}).pop("contact_center_m", None)
    src = recording or ROOT / "data_samples" / name
    d["inputs"] = {k: str(src / f) for k, f in (("stack", "stack.tif"),
                                                ("reference", "reference.tif"),
                                                ("force_log", "force_log.csv"))}
    return scene_from_dict(d, folder / f"{name}.toml")


def measure(st, truth: dict) -> dict:
    info = st.info
    loc = info["contact_location"]
    a = float(truth["contact_radius_m"])
    f = round(float(st.x_m[1] - st.x_m[0]) / float(truth["x_m"][1] - truth["x_m"][0]))
    tr, pr = blocks(truth["shear_x_Pa"], f), blocks(truth["pressure_Pa"], f)
    shape = tuple(min(u, v) for u, v in zip(st.shear_x_Pa.shape, tr.shape, strict=True))
    sx = st.shear_x_Pa[:shape[0], :shape[1]]
    sd = st.shear_x_sd_Pa[:shape[0], :shape[1]]
    tr, inside = tr[:shape[0], :shape[1]], pr[:shape[0], :shape[1]] > 0
    X, Y = np.meshgrid(st.x_m[:shape[1]], st.y_m[:shape[0]])
    core = np.hypot(X, Y) < 0.7 * a
    c = np.linalg.lstsq(np.column_stack([np.ones(core.sum()), X[core] / a]), -sx[core],
                        rcond=None)[0]
    return {
        "radius_error_m": info["contact_radius_m"] - a, "radius_sd_m": loc["radius_sd_m"],
        "apex_m": list(info["contact_center_m"]), "apex_sd_m": list(info["contact_center_sd_m"]),
        "shear_L2": float(np.linalg.norm((sx - tr)[inside]) / np.linalg.norm(tr[inside])),
        "g": float(c[1] / c[0]),
        "map_rms_z": float(np.sqrt(np.mean((((sx - tr) / sd)[inside]) ** 2))),
        "lambda": info["lambda"], "lambda_rule": info["lambda_rule"],
        "iterations": info["iterations"], "shear_s": info["shear_wall_time_s"],
        "location_s": loc["wall_time_s"],
    }


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("scenes", nargs="*", default=["smooth_uniform", "rough_gradient"])
    args = ap.parse_args(argv)
    keep_freed_memory()
    rows = []
    for name in args.scenes:
        folder = OUT / "data_positions" / name
        folder.mkdir(parents=True, exist_ok=True)
        sc = experiment(name, folder)
        run_scene(sc, folder / "run", progress=False, report=False)  # cached after the first
        field = DisplacementField.load(folder / "run" / "displacement" / "displacement.npz")
        log = read_force_log(ROOT / "data_samples" / name / "force_log.csv")
        truth = load_npz(ROOT / "data_samples" / name / "truth.npz")
        out: dict[str, list] = {"centres": [], "samples": []}
        for _ in range(args.rounds):
            for where in out:
                scene = dataclasses.replace(sc, inversion=dataclasses.replace(
                    sc.inversion, data_positions=where))
                t0 = time.perf_counter()
                st = invert_scene(scene, field, log)
                m = measure(st, truth)
                m["stage_s"] = time.perf_counter() - t0
                out[where].append(m)
        for where, ms in out.items():
            row = {k: v for k, v in ms[0].items() if not k.endswith("_s")}
            row.update({k: float(np.median([m[k] for m in ms])) for k in ms[0]
                        if k.endswith("_s")})
            rows.append({"scene": name, "data_positions": where, **row})
            print(json.dumps(rows[-1]), file=sys.stderr)
    machine = {"machine": platform.machine(), "cpus": os.cpu_count(),
               "python": platform.python_version(), "date": time.strftime("%Y-%m-%d"),
               "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}
    (OUT / "data_positions.json").write_text(json.dumps({"machine": machine, "rows": rows},
                                                        indent=1))
    print("| scene | fitted at | radius − truth (µm) | apex (µm) | shear L2 | g | map rms z | "
          "λ / iterations | shear solve (s) | location (s) | stage (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        ap_, sd = np.array(r["apex_m"]) * 1e6, np.array(r["apex_sd_m"]) * 1e6
        print(f"| {r['scene']} | {r['data_positions']} | "
              f"{1e6 * r['radius_error_m']:+.2f} ± {1e6 * r['radius_sd_m']:.2f} | "
              f"({ap_[0]:+.2f}, {ap_[1]:+.2f}) ± ({sd[0]:.2f}, {sd[1]:.2f}) | "
              f"{r['shear_L2']:.4f} | {r['g']:.4f} | {r['map_rms_z']:.2f} | "
              f"{r['lambda']:.2g} / {r['iterations']} | {r['shear_s']:.1f} | "
              f"{r['location_s']:.1f} | {r['stage_s']:.1f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
