"""Accuracy and cost of the inversion: this project's presets against pyTFM's FTTC.

Fields: the ground truth of the three samples (uniform, Amontons and gradient shear; 256² cells
of 20 µm, computed by the synthesis on 10 µm cells — a different discretisation from the
inversion's) with 1 µm and 3 µm of white noise, and the field the pipeline itself measures from
smooth_uniform's images (sparse, 7 % of the cells).  Metrics, inside the Hertz contact:

- L2: ‖τ_x − τ_x,true‖ / ‖τ_x,true‖ on 40 µm cells (truth, and the 20 µm maps of ``fine``
  and pyTFM, block-averaged onto them);
- force: relative error of the friction force Σ τ_x dA over the contact + 100 µm;
- edge: 90 % → 10 % width of the ring-averaged shear's fall at the contact edge, µm (for the
  uniform and gradient truths it is one 40 µm cell; Amontons shear falls with the pressure);
- DTMB: mean |τ| in the background (outside a + 2 cells) over the mean true |τ| inside;
- time: median wall time of 3 runs, s (shear inversion, pressure and operator set-up included).

Each Krylov preset runs with the identity prior (zeroth-order Tikhonov, 3 repeats) and the
smooth prior (ℓ = 100 µm, one run: its dense-field solves take a minute).

pyTFM (optional, ``pip install --no-deps pyTFM openpiv``) gets its Gaussian filter chosen with
the truth (the best of several widths): an upper bound on what it can do.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/bench_inversion.py
Writes analyses/out/bench_inversion.json and prints a table.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.inversion import invert_displacement, traction_grid
from pipeline.io import load_npz
from pipeline.presets import PRESETS

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out"
SMOOTH_ELL_M = 100e-6  # the smooth prior's ℓ: a quarter of the samples' 400 µm pitch
KRYLOV = [name for name, p in PRESETS.items() if p.inversion_method == "krylov"]
LENS = {"lens_radius_m": 9.4e-3, "normal_force_N": 1.4, "youngs_modulus_Pa": 2.4e6,
        "poisson_ratio": 0.5}


def blocks(a, f):
    ny, nx = a.shape[0] // f, a.shape[1] // f
    return a[:ny * f, :nx * f].reshape(ny, f, nx, f).mean(axis=(1, 3))


def metrics(x, y, tx, ty, truth, a, F_true, cell):
    """Scores on the common 40 µm grid (finer maps are block-averaged onto it)."""
    d = float(truth["x_m"][1] - truth["x_m"][0])
    f = int(round(cell / d))
    if f == 1:  # a 20 µm map: onto the 40 µm grid
        tx, ty = blocks(tx, 2), blocks(ty, 2)
        x, y = traction_grid(x, y, 2)
        cell = 2 * cell
    tt = blocks(truth["shear_x_Pa"], 2)
    inside = blocks(truth["pressure_Pa"], 2) > 0
    X, Y = np.meshgrid(x, y)
    R = np.hypot(X, Y)
    l2 = float(np.linalg.norm((tx - tt)[inside]) / np.linalg.norm(tt[inside]))
    F = float(tx[R <= a + 100e-6].sum() * cell * cell)  # over the contact + 100 µm
    back = R > a + 2 * cell
    dtmb = float(np.mean(np.hypot(tx, ty)[back]) / np.mean(np.abs(tt[inside])))
    # edge: ring-averaged τ(r), 90 % → 10 % of its value at r < a/2, searched outwards
    ring = np.round(R / cell).astype(int)
    prof = np.bincount(ring.ravel(), (-tx).ravel()) / np.maximum(
        np.bincount(ring.ravel()), 1)
    r = np.arange(prof.size) * cell
    plateau = np.mean(prof[r < 0.5 * a])
    out = r > 0.5 * a
    try:
        i90 = np.nonzero(out & (prof < 0.9 * plateau))[0][0]
        i10 = np.nonzero(out & (r > r[i90]) & (prof < 0.1 * plateau))[0][0]
        edge = float((r[i10] - r[i90]) * 1e6)
    except IndexError:
        edge = float("nan")
    return {"L2": l2, "force_error": F / F_true - 1, "edge_um": edge, "DTMB": dtmb}


def timed(fn, repeats=3):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, statistics.median(ts)


def ours(field, truth, preset, force, prior="identity"):
    a, F = float(truth["contact_radius_m"]), -float(truth["friction_force_N"])
    p = PRESETS[preset]  # the package's own presets
    kw = {"method": p.inversion_method, "factor": p.traction_factor, "tol": p.inversion_tol,
          "prior": prior, "correlation_length_m": SMOOTH_ELL_M}
    # the smooth prior's dense-field solves take a minute: one run each
    st, t = timed(lambda: invert_displacement(
        truth["x_m"], truth["y_m"], *field, contact_radius_m=a,
        friction_force_N=(F, None) if force else None, friction_force_sd_N=0.003,
        **kw, **LENS), repeats=3 if prior == "identity" else 1)
    cell = float(st.x_m[1] - st.x_m[0])
    return metrics(st.x_m, st.y_m, st.shear_x_Pa, st.shear_y_Pa, truth, a, F, cell) | {
        "time_s": t, "lambda_rule": st.info["lambda_rule"], "iterations": st.info["iterations"]}


def pytfm(field, truth):
    from pyTFM.TFM_functions import ffttc_traction

    a, F = float(truth["contact_radius_m"]), -float(truth["friction_force_N"])
    d = float(truth["x_m"][1] - truth["x_m"][0])
    best = None
    for fs in (0.5, 1.0, 2.0, 3.0, 5.0):
        (tx, ty), t = timed(lambda fs=fs: ffttc_traction(field[0] / d, field[1] / d, d, d,
                                                         2.4e6, sigma=0.49,
                                                         spatial_filter="gaussian", fs=fs))
        m = metrics(truth["x_m"], truth["y_m"], tx, ty, truth, a, F, d) | {
            "time_s": t, "filter_px": fs}
        if best is None or m["L2"] < best["L2"]:
            best = m
    return best


def main() -> None:
    rows = []
    try:
        import pyTFM  # noqa: F401
        have_pytfm = True
    except ImportError:
        have_pytfm = False
        print("pyTFM not installed: its rows are skipped", file=sys.stderr)
    for sample in ("smooth_uniform", "hard_low_snr", "rough_gradient"):
        truth = load_npz(ROOT / "data_samples" / sample / "truth.npz")
        for noise in (1e-6, 3e-6):
            rng = np.random.default_rng(0)
            shape = truth["ux_m"].shape
            field = (truth["ux_m"] + rng.normal(0, noise, shape),
                     truth["uy_m"] + rng.normal(0, noise, shape), np.full(shape, noise))
            runs = ([(p, True, "identity") for p in PRESETS] + [("standard", False, "identity")]
                    + [(p, True, "smooth") for p in KRYLOV])
            for preset, force, prior in runs:
                r = ours(field, truth, preset, force, prior)
                rows.append({"sample": sample, "noise_m": noise, "prior": prior,
                             "method": f"{preset}{'' if force else ' (no force log)'}"
                             f"{' smooth' if prior == 'smooth' else ''}", **r})
            if have_pytfm:
                rows.append({"sample": sample, "noise_m": noise,
                             "method": "pyTFM FTTC (best filter)", **pytfm(field, truth)})
            for r in rows[-(len(runs) + have_pytfm):]:
                print(f"{sample:15s} {noise * 1e6:.0f} µm  {r['method']:28s} L2 {r['L2']:.3f}  "
                      f"force {100 * r['force_error']:+6.2f} %  edge {r['edge_um']:5.0f} µm  "
                      f"DTMB {r['DTMB']:.3f}  {r['time_s']:.2f} s", flush=True)
    # the pipeline's own field from smooth_uniform's images
    run = ROOT / "analyses" / "out" / "bench_inversion_run"
    from pipeline.run import run_scene
    from pipeline.scene import load_scene

    run_scene(load_scene(ROOT / "data_samples" / "smooth_uniform.toml"), run, progress=False)
    d = load_npz(run / "displacement" / "displacement.npz")
    truth = load_npz(ROOT / "data_samples" / "smooth_uniform" / "truth.npz")
    for preset, prior in [(p, "identity") for p in PRESETS] + [(p, "smooth") for p in KRYLOV]:
        r = ours((d["ux_m"], d["uy_m"], d["sigma_m"]), truth, preset, True, prior)
        rows.append({"sample": "smooth_uniform (pipeline field)", "noise_m": None,
                     "prior": prior, "method": f"{preset} {prior}", **r})
        print(f"pipeline field   {preset + ' ' + prior:28s} L2 {r['L2']:.3f}  force "
              f"{100 * r['force_error']:+6.2f} %  edge {r['edge_um']:5.0f} µm  "
              f"{r['time_s']:.2f} s", flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "bench_inversion.json").write_text(json.dumps(
        {"machine": platform.platform(), "python": sys.version.split()[0], "rows": rows},
        indent=2))


if __name__ == "__main__":
    main()
