"""Are the shear's error bars calibrated?  z-scores over noise seeds, both covariances.

A sample's truth seen along marker tracks (400 µm apart, 30 µm wide, turned by 0.05 rad; 7.7 %
of the 20 µm cells), white noise σ, inverted with each prior and trend over many noise seeds:
smooth_uniform (τ uniform, 0.4 MPa: the seed's adhesive friction) and hard_low_snr (τ ∝ p:
Amontons).  For each seed, z = (estimate − truth) / sd for the mean τ over r < 0.7a, five
single cells, and the friction law's τ0 and α (the truth's own law over the same cells), with
two standard deviations:

- the *posterior* sd (what the data and the prior together leave open: it covers the
  regularisation's bias for truths like the prior's draws);
- the *noise-only* sd (the estimate's scatter over repeated measurements: right where the
  estimate has no bias, too narrow where it has).

A calibrated sd gives rms z ≈ 1 over seeds; a bias shows as a mean z away from 0.  Numbers and
their reading: README, "Benchmarks"; tests/test_posterior.py checks both on model truths.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/posterior_calibration.py [seeds] [sigma_m]
Writes analyses/out/posterior_calibration.json and prints a table.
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

VARIANTS = (("identity", "none"), ("smooth", "none"), ("smooth", "linear"),
            ("smooth", "pressure"))
CELLS_A = ((0.0, 0.0), (0.3, 0.0), (0.0, 0.5), (-0.4, 0.2), (0.2, -0.6))  # (x, y) / a


def main(seeds: int = 20, sigma_m: float = 1e-6) -> None:
    out = {}
    for sample in ("smooth_uniform", "hard_low_snr"):
        t = load_npz(ROOT / "data_samples" / sample / "truth.npz")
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
        true_law = shear_pressure_law(xc, yc, truth, p, a, shear_sd_Pa=np.ones_like(p))
        n = int(support.sum())
        index = -np.ones(support.shape, int)
        index[support] = np.arange(n)
        names = ["mean τ (r < 0.7a)"] + [f"cell ({cx:+.1f}a, {cy:+.1f}a)" for cx, cy in CELLS_A]
        L = np.zeros((len(names), n))
        L[0] = core[support] / core.sum()
        for i, (cx, cy) in enumerate(CELLS_A, 1):
            L[i, index[np.unravel_index(np.argmin(np.hypot(Xc - cx * a, Yc - cy * a)
                                                  + 1e9 * ~support), support.shape)]] = 1.0
        for prior, trend in VARIANTS:
            keys = [*names, "τ0", "α"]
            z = {kind: {k: [] for k in keys} for kind in ("posterior", "noise")}
            t0 = time.perf_counter()
            for seed in range(seeds):
                rng = np.random.default_rng(100 + seed)
                ux = np.where(track, t["ux_m"] + rng.normal(0, sigma_m, X.shape), np.nan)
                uy = np.where(track, t["uy_m"] + rng.normal(0, sigma_m, X.shape), np.nan)
                pr = make_prior(prior, support, contact & support, op.traction_cell_m, 100e-6,
                                trend, p)
                sh = invert_shear(ux, uy, np.full(X.shape, sigma_m), op, prior=pr)
                err = L @ (sh.shear_x_Pa - truth)[support]
                for kind in z:
                    def cov(M, kind=kind, sh=sh):
                        return sh.covariance(M, kind=kind)
                    C = cov(L)
                    for i, k in enumerate(names):
                        z[kind][k].append(float(err[i] / np.sqrt(C[i, i])))
                    law = shear_pressure_law(xc, yc, sh.shear_x_Pa, p, a, covariance=cov,
                                             support_mask=support)
                    z[kind]["τ0"].append((law.tau0_Pa - true_law.tau0_Pa) / law.tau0_sd_Pa)
                    z[kind]["α"].append((law.slope - true_law.slope) / law.slope_sd)
            label = f"{sample} {prior}/{trend}"
            out[label] = {kind: {"rms_z": {k: float(np.sqrt(np.mean(np.square(v))))
                                           for k, v in z[kind].items()},
                                 "mean_z": {k: float(np.mean(v)) for k, v in z[kind].items()}}
                          for kind in z}
            out[label]["time_s"] = time.perf_counter() - t0
            print(f"{label}: {seeds} seeds, σ = {sigma_m * 1e6:g} µm, "
                  f"{out[label]['time_s']:.0f} s", flush=True)
            for k in keys:
                print(f"  {k:22s}" + "".join(
                    f"  {kind[:5]} rms z {out[label][kind]['rms_z'][k]:5.2f} "
                    f"(mean {out[label][kind]['mean_z'][k]:+5.2f})" for kind in z), flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "posterior_calibration.json").write_text(json.dumps(
        {"machine": platform.platform(), "seeds": seeds, "sigma_m": sigma_m, **out},
        indent=2) + "\n")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(int(args[0]) if args else 20, float(args[1]) if len(args) > 1 else 1e-6)
