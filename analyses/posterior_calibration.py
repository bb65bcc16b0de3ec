"""Are the shear's error bars calibrated?  z-scores of the posterior over noise seeds.

smooth_uniform's truth (uniform 0.4 MPa) seen along marker tracks (400 µm apart, 30 µm wide,
turned by 0.05 rad; 7.7 % of the 20 µm cells), white noise σ, inverted with each prior over many
noise seeds.  For each seed, z = (estimate − truth) / sd for:

- five single traction cells, their sd *exact* (conjugate gradients on the normal equations,
  ``ShearInversion.covariance``), and every cell of r < 0.7a with the map's Krylov sd (an upper
  bound);
- the mean τ over r < 0.7a;
- the friction law's τ0 and α (truth 0.4 MPa and 0) over r < 0.7a.

A calibrated posterior gives rms z ≈ 1 over seeds.  Measured (2026-12-19, 10 seeds, σ 0.5 µm):

- smooth prior: single cells 0.25–0.67, the Krylov map 0.30, τ0 0.27, α 0.30, the mean τ 2.0
  (mean z +1.9: a bias) — too wide for cells, too narrow for the mean;
- identity prior: single cells 0.32–4.7 (mean z up to −4.7: the stripes are a bias), the
  Krylov map 0.71, τ0 3.2, α 3.0, the mean τ 4.3 — too narrow wherever the bias shows.

The errors are the regularisation's bias, not the noise: a posterior whose amplitude the
discrepancy principle sets is not a frequentist error bar on a smooth truth.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/posterior_calibration.py [seeds] [sigma_m]
Writes analyses/out/posterior_calibration.json.
"""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np
from bench_inversion import OUT, ROOT, blocks

from pipeline.friction import shear_pressure_law
from pipeline.inversion import (
    ShearOperator,
    contact_support,
    invert_shear,
    make_prior,
    traction_grid,
)
from pipeline.io import load_npz

CELLS = [(64, 64), (64, 80), (70, 50), (58, 84), (94, 64)]  # traction-grid (row, column)


def main(seeds: int = 10, sigma_m: float = 0.5e-6) -> None:
    t = load_npz(ROOT / "data_samples" / "smooth_uniform" / "truth.npz")
    x, y, a = t["x_m"], t["y_m"], float(t["contact_radius_m"])
    X, Y = np.meshgrid(x, y)
    track = np.abs(np.mod(Y - X * np.tan(0.05) + 200e-6, 400e-6) - 200e-6) < 15e-6
    xc, yc = traction_grid(x, y, 2)
    Xc, Yc = np.meshgrid(xc, yc)
    r = np.hypot(Xc, Yc)
    contact, core = r <= a, r < 0.7 * a
    support = contact_support(xc, yc, a, 120e-6)
    op = ShearOperator(x, y, support, 2, 2.4e6, 0.5, None)
    truth, p = blocks(t["shear_x_Pa"], 2), blocks(t["pressure_Pa"], 2)
    n = int(support.sum())
    index = -np.ones(support.shape, int)
    index[support] = np.arange(n)
    names = ["mean τ (r < 0.7a)"] + [f"cell {c}" for c in CELLS]
    L = np.zeros((len(names), n))
    L[0] = core[support] / core.sum()
    for i, c in enumerate(CELLS, 1):
        L[i, index[c]] = 1.0
    out = {}
    for prior in ("identity", "smooth"):
        z = {k: [] for k in [*names, "τ0", "α", "Krylov map"]}
        t0 = time.perf_counter()
        for seed in range(seeds):
            rng = np.random.default_rng(100 + seed)
            ux = np.where(track, t["ux_m"] + rng.normal(0, sigma_m, X.shape), np.nan)
            uy = np.where(track, t["uy_m"] + rng.normal(0, sigma_m, X.shape), np.nan)
            pr = make_prior(prior, support, contact & support, op.traction_cell_m, 100e-6)
            sh = invert_shear(ux, uy, np.full(X.shape, sigma_m), op, prior=pr)
            C = sh.covariance(L)
            err = L @ (sh.shear_x_Pa - truth)[support]
            for i, k in enumerate(names):
                z[k].append(float(err[i] / np.sqrt(C[i, i])))
            z["Krylov map"].extend(((sh.shear_x_Pa - truth) / sh.shear_x_sd_Pa)[core].tolist())
            law = shear_pressure_law(xc, yc, sh.shear_x_Pa, p, a, covariance=sh.covariance,
                                     support_mask=support)
            z["τ0"].append((law.tau0_Pa - 0.4e6) / law.tau0_sd_Pa)
            z["α"].append(law.slope / law.slope_sd)
        rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in z.items()}
        mean = {k: float(np.mean(v)) for k, v in z.items()}
        out[prior] = {"rms_z": rms, "mean_z": mean, "time_s": time.perf_counter() - t0}
        print(f"{prior}: {seeds} seeds, σ = {sigma_m * 1e6:g} µm, "
              f"{out[prior]['time_s']:.0f} s")
        for k in z:
            print(f"  {k:22s} rms z {rms[k]:5.2f}   mean z {mean[k]:+5.2f}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "posterior_calibration.json").write_text(json.dumps(
        {"machine": platform.platform(), "seeds": seeds, "sigma_m": sigma_m, **out},
        indent=2) + "\n")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(int(args[0]) if args else 10, float(args[1]) if len(args) > 1 else 0.5e-6)
