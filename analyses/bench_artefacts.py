"""What a lab's artefacts cost: the clean rough_gradient recording, the same contact filmed
with every artefact of data_samples/lab_rough_gradient.toml, and each artefact alone.

Each case is synthesised and run end to end (synth → detect → displacement → invert →
friction) and measured against its truth:

- dots per frame, the steady frames and how far the first one is from the truth (the first
  frame at or after the end of the start-up transient on the log's clock, in frames);
- the field: RMS error once the free rigid offset is removed, the median stated σ, rms z =
  RMS(error / σ), the share beyond 3σ;
- the inversion: λ rule, noise scale, converged, shear L2 in the contact, the gradient g along
  sliding (least squares of τ = τ0 (1 + g x / a) over r < 0.7 a; truth 0.25), the shear
  force against the truth;
- τ̄ from the force log and the area against the truth; the wall time of the run.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/bench_artefacts.py [case …]
      (cases: clean, clean12, lab, and the names of the lab's artefacts, each added alone to
      clean12; default: all; CASE@1024 films the case with the seed's camera, 1024² px at
      8 µm, 90 frames)
Writes analyses/out/bench_artefacts.json and prints a table.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from bench_inversion import blocks

from pipeline.displacement import DisplacementField
from pipeline.inversion import StressMap
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out" / "bench_artefacts"
CLEAN = ROOT / "data_samples" / "rough_gradient.toml"
LAB = ROOT / "data_samples" / "lab_rough_gradient.toml"
TRUE_G = 0.25


def scenes() -> dict[str, dict]:
    """The cases as scene dicts: clean (8 bits, as shipped), clean12 (the same at the lab's
    12 bits, its read noise scaled to the same fraction of full scale), lab, and clean12 plus
    each of the lab's artefacts with the lab's parameters."""
    clean = load_scene(CLEAN).to_dict()
    lab = load_scene(LAB).to_dict()
    for d in (clean, lab):
        d.pop("path")
    clean12 = json.loads(json.dumps(clean))
    clean12["camera"]["bit_depth"] = 12
    clean12["effect"]["read_noise"] = dict(lab["effect"]["read_noise"])
    clean12["scene"]["name"] = "clean12"
    out = {"clean": clean, "clean12": clean12, "lab": lab}
    base = set(clean["scene"]["effects"])
    for name in [e for e in lab["scene"]["effects"] if e not in base]:
        d = json.loads(json.dumps(clean12))
        d["scene"]["effects"] = [*clean12["scene"]["effects"], name]
        if name in lab.get("effect", {}):
            d.setdefault("effect", {})[name] = lab["effect"][name]
        d["scene"]["name"] = f"clean12+{name}"
        out[name] = d
    return out


def measure(run: Path, wall_s: float) -> dict:
    truth = load_npz(run / "synth" / "truth.npz")
    synth = json.loads((run / "synth" / "synth.json").read_text())
    detect = json.loads((run / "detect" / "detect.json").read_text())["summary"]
    disp = json.loads((run / "displacement" / "displacement.json").read_text())
    inv = json.loads((run / "invert" / "inversion.json").read_text())
    fric = json.loads((run / "friction" / "friction.json").read_text())
    fld = DisplacementField.load(run / "displacement" / "displacement.npz")
    m = fld.mask
    err = np.concatenate([(fld.ux_m - truth["ux_m"])[m], (fld.uy_m - truth["uy_m"])[m]])
    sig = np.concatenate([fld.sigma_m[m], fld.sigma_m[m]])
    n = m.sum()
    err[:n] -= np.median(err[:n])  # the free rigid offset, per component
    err[n:] -= np.median(err[n:])
    z = err / sig
    frames = truth["frame_time_s"]
    true_first = int(np.flatnonzero(frames >= synth["steady_from_log_s"] - 1e-9)[0])
    steady = np.asarray(fld.steady, bool)
    first = int(np.flatnonzero(steady)[0]) if steady.any() else -1
    st = StressMap.load(run / "invert" / "stress.npz")
    a = float(truth["contact_radius_m"])
    f = round(float(st.x_m[1] - st.x_m[0]) / float(truth["x_m"][1] - truth["x_m"][0]))
    tr, p = blocks(truth["shear_x_Pa"], f), blocks(truth["pressure_Pa"], f)
    inside = p > 0
    # the maps are on the apex-centred grid of the inversion; the truth on the lens frame:
    # compare where both are, the shear maps' grid being the truth's blocks
    shape = tuple(min(u, v) for u, v in zip(st.shear_x_Pa.shape, tr.shape, strict=True))
    sx = st.shear_x_Pa[:shape[0], :shape[1]]
    tr, inside = tr[:shape[0], :shape[1]], inside[:shape[0], :shape[1]]
    l2 = float(np.linalg.norm((sx - tr)[inside]) / np.linalg.norm(tr[inside]))
    X, Y = np.meshgrid(st.x_m[:shape[1]], st.y_m[:shape[0]])
    core = np.hypot(X, Y) < 0.7 * a
    A = np.column_stack([np.ones(core.sum()), X[core] / a])
    c = np.linalg.lstsq(A, -sx[core], rcond=None)[0]
    tau_true = synth["friction_force_N"] / (np.pi * a**2)
    return {
        "dots_per_frame": detect["dots_per_frame_median"],
        "steady_frames": int(steady.sum()), "first_steady_frame": first,
        "first_steady_frame_truth": true_first,
        "field_rms_error_um": float(1e6 * np.sqrt(np.mean(err**2))),
        "median_sigma_um": float(1e6 * np.median(sig)),
        "rms_z": float(np.sqrt(np.mean(z**2))), "beyond_3sigma": float(np.mean(np.abs(z) > 3)),
        "coverage": float(fld.coverage),
        "lambda_rule": inv["lambda_rule"], "noise_scale": inv.get("noise_scale", 1.0),
        "converged": inv["converged"], "iterations": inv["iterations"],
        "shear_L2": l2, "g": float(c[1] / c[0]),
        "force_rel_error": float(-inv["friction_force_N"][0] / synth["friction_force_N"] - 1),
        "tau_mean_rel_error": float(fric["tau_mean_Pa"] / tau_true - 1),
        "steady_window_s": disp["steady_window_s"], "wall_s": wall_s,
        "warnings": inv.get("warnings", []) + disp.get("force_log_warnings", []),
    }


def at_seed_camera(d: dict) -> dict:
    """The case filmed by the seed's camera: 1024² px at 8 µm, 90 frames."""
    d = json.loads(json.dumps(d))
    d["camera"].update({"width_px": 1024, "height_px": 1024, "pixel_size_m": 8e-6})
    d["synth"]["n_frames"] = 90
    d["scene"]["name"] += "@1024"
    return d


def main(names: list[str]) -> int:
    cases = scenes()
    names = names or list(cases)
    for name in names:  # NAME@1024: the case at the seed's camera
        if name.endswith("@1024") and name[:-5] in cases:
            cases[name] = at_seed_camera(cases[name[:-5]])
    OUT.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in names:
        run = OUT / name
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.perf_counter()
        run_scene(scene_from_dict(cases[name], path=OUT / f"{name}.toml"), run, progress=False,
                  report=False)
        results[name] = measure(run, time.perf_counter() - t0)
        r = results[name]
        print(f"{name:22s} dots {r['dots_per_frame']:5.0f}  steady {r['steady_frames']:3d} "
              f"from {r['first_steady_frame']} (truth {r['first_steady_frame_truth']})  "
              f"rms {r['field_rms_error_um']:.2f}/{r['median_sigma_um']:.2f} µm z "
              f"{r['rms_z']:.2f} ({100 * r['beyond_3sigma']:.1f} % >3σ)  {r['lambda_rule']} "
              f"×{r['noise_scale']:.2f} conv {r['converged']}  L2 {r['shear_L2']:.3f}  g "
              f"{r['g']:+.3f}  F {100 * r['force_rel_error']:+.2f} %  τ̄ "
              f"{100 * r['tau_mean_rel_error']:+.2f} %  {r['wall_s']:.0f} s", flush=True)
    out = {"machine": {"machine": platform.machine(), "cpus": os.cpu_count(),
                       "python": platform.python_version(),
                       "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
           "true_g": TRUE_G, "cases": results}
    path = ROOT / "analyses" / "out" / "bench_artefacts.json"
    old = json.loads(path.read_text()) if path.exists() else {"cases": {}}
    out["cases"] = {**old.get("cases", {}), **results}
    path.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
