"""The shear's priors on fields sampled along marker tracks: what the smooth prior buys.

The pipeline measures the displacement only where markers pass: along tracks one pitch apart
(400 µm for the samples), 7–8 % of the 20 µm cells.  Here each sample's truth (256² × 20 µm) is
kept on tracks 30 µm wide, a pitch apart and turned by 0.05 rad like the samples' lattice, with
white noise, and inverted at ``standard`` with each prior (the smooth one with each trend inside
the contact: mean, gradient and pressure — the default —, mean and gradient, none).  Metrics,
over the Hertz contact:

- ripple: mean τ on the tracks (within 40 µm) minus between them (> 150 µm), over r < 0.7a,
  relative to the median τ there — stripes the maps should not have;
- L2 of τ_x in the contact on 40 µm cells; force error over the contact + margin;
- edge: radial 90 % → 10 % width of the median τ, µm (uniform and gradient truths only: the
  Amontons shear falls with the pressure);
- sd on / off: the median posterior sd on and between the tracks, kPa;
- time: wall time of the inversion, s.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/bench_priors.py
Writes analyses/out/bench_priors.json and prints a table.
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np
from bench_inversion import LENS, OUT, ROOT, blocks  # the same lens, folders, 40 µm blocks

from pipeline.inversion import invert_displacement
from pipeline.io import load_npz

PITCH, TILT, HALF_WIDTH = 400e-6, 0.05, 15e-6
# (prior, ℓ, trend): the smooth prior with its trend (mean, gradient and pressure: the default),
# a linear one, and zero-mean
PRIORS = (("identity", None, "none"), ("smooth", 100e-6, "pressure"),
          ("smooth", 100e-6, "linear"), ("smooth", 100e-6, "none"),
          ("smooth", 200e-6, "pressure"))


def across(X, Y):
    """Signed distance across the nearest track, m."""
    return np.mod(Y - X * np.tan(TILT) + PITCH / 2, PITCH) - PITCH / 2


def measure(st, t, a, F_true, edge):
    Xc, Yc = np.meshgrid(st.x_m, st.y_m)
    r = np.hypot(Xc, Yc)
    core = r < 0.7 * a
    tau = -st.shear_x_Pa
    d = np.abs(across(Xc, Yc))
    on, off = core & (d < 40e-6), core & (d > 150e-6)
    level = np.median(tau[core])
    truth = blocks(t["shear_x_Pa"], 2)
    inside = blocks(t["pressure_Pa"], 2) > 0
    out = {"ripple": float((tau[on].mean() - tau[off].mean()) / level),
           "L2": float(np.linalg.norm((st.shear_x_Pa - truth)[inside])
                       / np.linalg.norm(truth[inside])),
           "force": float(st.info["friction_force_N"][0] / F_true - 1),
           "sd_on_kPa": float(np.median(st.shear_x_sd_Pa[on]) / 1e3),
           "sd_off_kPa": float(np.median(st.shear_x_sd_Pa[off]) / 1e3), "edge_um": None}
    if edge:
        radii = np.linspace(0.5, 1.3, 81) * a
        prof = np.array([np.median(tau[np.abs(r - r0) < 10e-6]) for r0 in radii])
        out["edge_um"] = float(1e6 * (radii[np.argmax(prof < 0.1 * level)]
                                      - radii[np.argmax(prof < 0.9 * level)]))
    return out


def main() -> None:
    rows = []
    for sample, edge in (("smooth_uniform", True), ("rough_gradient", True),
                         ("hard_low_snr", False)):
        t = load_npz(ROOT / "data_samples" / sample / "truth.npz")
        a, F = float(t["contact_radius_m"]), -float(t["friction_force_N"])
        X, Y = np.meshgrid(t["x_m"], t["y_m"])
        keep = np.abs(across(X, Y)) < HALF_WIDTH
        for noise in (0.5e-6, 1e-6):
            rng = np.random.default_rng(7)
            ux = np.where(keep, t["ux_m"] + rng.normal(0, noise, X.shape), np.nan)
            uy = np.where(keep, t["uy_m"] + rng.normal(0, noise, X.shape), np.nan)
            for prior, ell, trend in PRIORS:
                t0 = time.perf_counter()
                st = invert_displacement(t["x_m"], t["y_m"], ux, uy, np.full(X.shape, noise),
                                         contact_radius_m=a, prior=prior,
                                         correlation_length_m=ell, trend=trend, **LENS)
                row = {"sample": sample, "noise_um": noise * 1e6, "prior": prior,
                       "correlation_length_um": None if ell is None else ell * 1e6,
                       "trend": trend,
                       "time_s": time.perf_counter() - t0,
                       "iterations": st.info["iterations"]} | measure(st, t, a, F, edge)
                rows.append(row)
                print(row, flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "bench_priors.json").write_text(json.dumps(
        {"machine": platform.platform(), "python": platform.python_version(),
         "coverage": float(keep.mean()), "rows": rows}, indent=2) + "\n")
    print("\n| sample | noise | prior | ripple | L2 | force | edge (µm) | sd on/off (kPa) "
          "| time (s) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        name = r["prior"] + ("" if r["correlation_length_um"] is None
                             else f" ℓ = {r['correlation_length_um']:.0f} µm, "
                             f"trend {r['trend']}")
        e = "–" if r["edge_um"] is None else f"{r['edge_um']:.0f}"
        print(f"| {r['sample']} | {r['noise_um']:g} µm | {name} | {100 * r['ripple']:+.1f} % "
              f"| {r['L2']:.3f} | {100 * r['force']:+.2f} % | {e} | "
              f"{r['sd_on_kPa']:.1f} / {r['sd_off_kPa']:.1f} | {r['time_s']:.1f} |")


if __name__ == "__main__":
    main()
