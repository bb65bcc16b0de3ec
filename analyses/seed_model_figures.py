"""The seed's numerical results (its §4) with this solver: τ_v of silica caps on PDMS.

1. Suspended state (contact on the caps only), v = 1 mm/s, φ = 10, 30, 60 µm⁻²: τ_v against
   the mean pressure, and the power-law exponents in p and in φ (the seed: 1.43 and −0.4,
   against the scaling 4/3 and −1/3).
2. Partial contact (the rubber may reach the base plane): τ_v against φ, linear; its slope
   against the seed's ≈ 5e-8 N.
3. τ_v/φ against the caps' height (and so h/R) at fixed cap radius.

Caps: R = 38.5 nm, height 30 ± 5 nm (the seed's ambiguities: docs/physics.md §6), default PDMS
model (docs/physics.md §5).  Several random placements a point; each figure states its preset
(grid, tolerance) and run time.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/seed_model_figures.py [--preset draft|standard]
      [--material PRONY.csv]   (a user model; e.g. analyses/pdms_high_loss_prony.csv, the
      default's relaxing moduli ×40 — the G″ the seed's own estimate implies)
Writes analyses/out/seed_model_*.png and seed_model*.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline.contact.dissipation import friction, power_law  # noqa: E402
from pipeline.contact.solver import Kernel, solve_contact  # noqa: E402
from pipeline.contact.surfaces import asperities  # noqa: E402
from pipeline.materials import default_pdms  # noqa: E402
from pipeline.presets import PRESETS  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "analyses" / "out"
R, H, H_SD, V, L = 38.5e-9, 30e-9, 5e-9, 1e-3, 1.0e-6
SEEDS = (1, 2, 3)


MATERIAL = default_pdms()


def tau_v(density, pressure, n, tol, caps_only=True, height=H, seed=1):
    m = MATERIAL
    s = asperities(L, n, density, R, height, H_SD if height == H else 0.0, seed=seed,
                   caps_only=caps_only)
    sol = solve_contact(s, m, pressure, V, tol)
    return friction(sol, s, Kernel(s, m, V)).tau_v_Pa, sol.converged


def mean_over_seeds(**kw):
    vals = [tau_v(seed=sd, **kw) for sd in SEEDS]
    t = np.array([v[0] for v in vals])
    return float(t.mean()), float(t.std(ddof=1) / np.sqrt(t.size)), all(v[1] for v in vals)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="standard", choices=list(PRESETS))
    ap.add_argument("--material", help="a Prony CSV (relaxation_time_s, shear_modulus_Pa) "
                                       "instead of the default PDMS model")
    args = ap.parse_args()
    global MATERIAL
    tag = ""
    if args.material:
        from pipeline.materials import read_prony_csv

        MATERIAL = read_prony_csv(args.material)
        tag = "_" + Path(args.material).stem
    n, tol = PRESETS[args.preset].contact_grid, PRESETS[args.preset].contact_tol
    label = (f"preset {args.preset} ({n}², tol {tol:g}), {len(SEEDS)} seeds a point, "
             f"{Path(MATERIAL.source).name}")
    OUT.mkdir(parents=True, exist_ok=True)
    out: dict = {"preset": args.preset, "grid": n, "tolerance": tol,
                 "material": MATERIAL.to_dict()}

    # 1. suspended state
    t0 = time.perf_counter()
    pressures = np.array([0.05, 0.1, 0.2, 0.3, 0.5]) * 1e6
    dens = np.array([10, 30, 60]) * 1e12
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    table = {}
    for phi in dens:
        res = [mean_over_seeds(density=phi, pressure=p, n=n, tol=tol) for p in pressures]
        taus = np.array([r[0] for r in res])
        table[f"{phi / 1e12:.0f}"] = {"tau_v_Pa": taus.tolist(),
                                      "sem_Pa": [r[1] for r in res],
                                      "converged": all(r[2] for r in res)}
        fit = power_law(pressures, taus)
        table[f"{phi / 1e12:.0f}"]["exponent_p"] = fit.exponent
        table[f"{phi / 1e12:.0f}"]["exponent_p_ci95"] = fit.exponent_ci95
        ax.errorbar(pressures / 1e6, taus / 1e3, yerr=np.array([r[1] for r in res]) / 1e3,
                    marker="o", label=f"φ = {phi / 1e12:.0f} µm⁻²: p^{fit.exponent:.2f}")
    # exponent in φ at each pressure, averaged
    ex_phi = [power_law(dens, [table[f"{d / 1e12:.0f}"]["tau_v_Pa"][i] for d in dens]).exponent
              for i in range(pressures.size)]
    out["suspended"] = {"table": table, "exponent_phi_per_pressure": ex_phi,
                        "wall_time_s": time.perf_counter() - t0}
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("mean pressure (MPa)")
    ax.set_ylabel("τ_v (kPa)")
    ax.set_title(f"suspended state, v = 1 mm/s\n{label}, "
                 f"{out['suspended']['wall_time_s']:.0f} s", fontsize=8)
    ax.legend(fontsize=7)
    fig.savefig(OUT / f"seed_model_suspended{tag}.png", dpi=120)
    plt.close(fig)
    print(f"suspended: exponents in p {[round(table[k]['exponent_p'], 2) for k in table]}, "
          f"in φ {np.round(ex_phi, 2).tolist()} ({out['suspended']['wall_time_s']:.0f} s)",
          flush=True)

    # 2. partial contact: τ_v against density
    t0 = time.perf_counter()
    dphi = np.array([5, 10, 20, 30]) * 1e12
    res = [mean_over_seeds(density=phi, pressure=0.3e6, n=n, tol=tol, caps_only=False)
           for phi in dphi]
    taus = np.array([r[0] for r in res])
    slope, intercept = np.polyfit(dphi, taus, 1)
    out["partial"] = {"density_per_m2": dphi.tolist(), "tau_v_Pa": taus.tolist(),
                      "slope_N": float(slope), "intercept_Pa": float(intercept),
                      "seed_slope_N": 5e-8, "wall_time_s": time.perf_counter() - t0}
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    ax.errorbar(dphi / 1e12, taus / 1e3, yerr=np.array([r[1] for r in res]) / 1e3, marker="o")
    ax.plot(dphi / 1e12, (slope * dphi + intercept) / 1e3, "--",
            label=f"slope {slope:.2g} N (seed ≈ 5e-8 N)")
    ax.set_xlabel("density (µm⁻²)")
    ax.set_ylabel("τ_v (kPa)")
    ax.set_title(f"partial contact, p = 0.3 MPa\n{label}, "
                 f"{out['partial']['wall_time_s']:.0f} s", fontsize=8)
    ax.legend(fontsize=7)
    fig.savefig(OUT / f"seed_model_partial{tag}.png", dpi=120)
    plt.close(fig)
    print(f"partial: slope {slope:.3g} N ({out['partial']['wall_time_s']:.0f} s)", flush=True)

    # 3. τ_v/φ against the caps' height
    t0 = time.perf_counter()
    heights = np.array([15, 20, 30, 38.5]) * 1e-9
    res = [mean_over_seeds(density=30e12, pressure=0.3e6, n=n, tol=tol, height=h)
           for h in heights]
    per = np.array([r[0] for r in res]) / 30e12
    out["height"] = {"height_m": heights.tolist(), "h_over_R": (heights / R).tolist(),
                     "tau_v_per_density_N": per.tolist(), "wall_time_s": time.perf_counter() - t0}
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    ax.plot(heights / R, per, "o-")
    ax.set_xlabel("h / R")
    ax.set_ylabel("τ_v / φ (N)")
    ax.set_title(f"φ = 30 µm⁻², p = 0.3 MPa, suspended\n{label}, "
                 f"{out['height']['wall_time_s']:.0f} s", fontsize=8)
    fig.savefig(OUT / f"seed_model_height{tag}.png", dpi=120)
    plt.close(fig)
    print(f"height: τ_v/φ {np.round(per, 12).tolist()} ({out['height']['wall_time_s']:.0f} s)",
          flush=True)
    (OUT / f"seed_model{tag}.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
