"""Time from a 300-frame 1024² stack on disk to displacement.npz (issue target: < 30 s on 2 cores).

The stack is the smooth_uniform scene at the seed's full camera (1024² px at 8 µm, 300 frames
at 10 Hz), simulated once into analyses/out/bench_pipeline/ (not timed).  Then the run's
detect and displacement stages are timed (the synth stage is cached), and the field is
checked against the truth: RMS error, coverage of the ±2σ band.

Run:  python3 analyses/bench_pipeline.py
Writes analyses/out/bench_pipeline.json and prints the numbers.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.displacement import DisplacementField
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out" / "bench_pipeline"


def main() -> int:
    base = load_scene(ROOT / "data_samples" / "smooth_uniform.toml")
    d = base.to_dict()
    d.pop("path")
    d["camera"].update({"width_px": 1024, "height_px": 1024, "pixel_size_m": 8e-6})
    d["synth"]["n_frames"] = 300
    scene = scene_from_dict(d)
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rec = run_scene(scene, OUT, progress=False)
    total = time.perf_counter() - t0
    times = {st["stage"]: (st["wall_time_s"], st["cached"]) for st in rec.stages}
    fld = DisplacementField.load(OUT / "displacement" / "displacement.npz")
    truth = load_npz(OUT / "synth" / "truth.npz")
    m = fld.mask
    res = {}
    for comp in ("ux_m", "uy_m"):
        e = (getattr(fld, comp) - truth[comp])[m]
        res[comp] = {"rms_m": float(np.sqrt(np.mean(e**2))), "bias_m": float(e.mean()),
                     "coverage_2sigma": float(np.mean(np.abs(e) / fld.sigma_m[m] < 2))}
    out = {
        "machine": {"machine": platform.machine(), "cpus": os.cpu_count(),
                    "python": platform.python_version()},
        "stage_times_s": times, "total_s": total,
        "stack_to_displacement_s": sum(times[s][0] for s in ("detect", "displacement")
                                       if not times[s][1]),
        "coverage_cells": fld.coverage, "median_sigma_m": float(np.nanmedian(fld.sigma_m)),
        "accuracy": res,
    }
    (ROOT / "analyses" / "out" / "bench_pipeline.json").write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
