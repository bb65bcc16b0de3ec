"""The seed's numerical results (its §4) with this solver: τ_v of silica caps on PDMS.

1. Suspended state (contact on the caps only), v = 1 mm/s, φ = 10, 30, 60 µm⁻²: τ_v against
   the mean pressure, and the power-law exponents in p and in φ (the seed: 1.43 and −0.4,
   against the scaling 4/3 and −1/3).
2. Partial contact (the rubber may reach the base plane): τ_v against φ, linear; its slope
   against the seed's ≈ 5e-8 N.
3. τ_v/φ against the caps' height at fixed cap radius, and against h/R at a fixed base radius
   (the seed's protocol: R follows from h, up to the hemisphere h/R = 1), in partial contact:
   at 0.3 MPa and 30 µm⁻² the suspended state sinks through the base plane at every height
   (measured at draft), so the state the rubber is really in is contact with the plane.

Caps: R = 38.5 nm, height 30 ± 5 nm (``--geometry shipped``) or the paper's 55 ± 10 nm
(``--geometry paper``: taller than R, a hemisphere on a stem), default PDMS model
(docs/physics.md §5).  Several random placements a point; each figure states its preset
(grid, tolerance) and run time.  In the suspended state a point where the rubber sinks through
the base plane (``max_base_penetration_m`` > 0) is not the state asked for: it is drawn hollow
and left out of the power-law fits.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/seed_model_figures.py [--preset draft|standard]
      [--geometry shipped|paper] [--material PRONY.csv]   (a user model; e.g.
      analyses/pdms_high_loss_prony.csv, the default's relaxing moduli ×40 — the G″ the seed's
      own estimate implies)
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
from pipeline.contact.model import contact_areas  # noqa: E402
from pipeline.contact.solver import Kernel, solve_contact  # noqa: E402
from pipeline.contact.surfaces import asperities  # noqa: E402
from pipeline.materials import default_pdms  # noqa: E402
from pipeline.presets import PRESETS  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "analyses" / "out"
R, H, H_SD, V, L = 38.5e-9, 30e-9, 5e-9, 1e-3, 1.0e-6
SEEDS = (1, 2, 3)


MATERIAL = default_pdms()


def tau_v(density, pressure, n, tol, caps_only=True, height=None, seed=1, base=None):
    """τ_v, converged, and whether the state is the one asked for (no rubber through the
    base plane in the suspended state)."""
    m = MATERIAL
    height = H if height is None else height
    s = asperities(L, n, density, None if base else R, height,
                   H_SD if height == H else 0.0, seed=seed, caps_only=caps_only,
                   base_radius_m=base)
    sol = solve_contact(s, m, pressure, V, tol)
    sink = contact_areas(s, sol).get("max_base_penetration_m", 0.0)
    valid = sink <= 10 * tol * float(np.ptp(s.height_m))
    return friction(sol, s, Kernel(s, m, V)).tau_v_Pa, sol.converged, valid


def mean_over_seeds(**kw):
    vals = [tau_v(seed=sd, **kw) for sd in SEEDS]
    t = np.array([v[0] for v in vals])
    return (float(t.mean()), float(t.std(ddof=1) / np.sqrt(t.size)), all(v[1] for v in vals),
            all(v[2] for v in vals))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="standard", choices=list(PRESETS))
    ap.add_argument("--material", help="a Prony CSV (relaxation_time_s, shear_modulus_Pa) "
                                       "instead of the default PDMS model")
    ap.add_argument("--geometry", default="shipped", choices=("shipped", "paper"),
                    help="caps of 30 ± 5 nm (the shipped scene) or the paper's 55 ± 10 nm")
    args = ap.parse_args()
    global MATERIAL, H, H_SD
    if args.geometry == "paper":
        H, H_SD = 55e-9, 10e-9
    tag = ""
    if args.material:
        from pipeline.materials import read_prony_csv

        MATERIAL = read_prony_csv(args.material)
        tag = "_" + Path(args.material).stem
    if args.geometry == "paper":
        tag += "_paper_geometry"
    n, tol = PRESETS[args.preset].contact_grid, PRESETS[args.preset].contact_tol
    label = (f"preset {args.preset} ({n}², tol {tol:g}), {len(SEEDS)} seeds a point, "
             f"{Path(MATERIAL.source).name}, caps {H * 1e9:.0f} ± {H_SD * 1e9:.0f} nm")
    OUT.mkdir(parents=True, exist_ok=True)
    out: dict = {"preset": args.preset, "grid": n, "tolerance": tol,
                 "material": MATERIAL.to_dict(), "cap_radius_m": R, "height_m": H,
                 "height_sd_m": H_SD}

    # 1. suspended state
    t0 = time.perf_counter()
    pressures = np.array([0.05, 0.1, 0.2, 0.3, 0.5]) * 1e6
    dens = np.array([10, 30, 60]) * 1e12
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    table = {}
    for phi in dens:
        res = [mean_over_seeds(density=phi, pressure=p, n=n, tol=tol) for p in pressures]
        taus = np.array([r[0] for r in res])
        ok = np.array([r[3] for r in res])
        key = f"{phi / 1e12:.0f}"
        table[key] = {"tau_v_Pa": taus.tolist(), "sem_Pa": [r[1] for r in res],
                      "converged": all(r[2] for r in res), "valid": ok.tolist()}
        fit = power_law(pressures[ok], taus[ok]) if ok.sum() >= 3 else None
        table[key]["exponent_p"] = fit.exponent if fit else None
        table[key]["exponent_p_ci95"] = fit.exponent_ci95 if fit else None
        line = ax.errorbar(pressures[ok] / 1e6, taus[ok] / 1e3,
                           yerr=np.array([r[1] for r in res])[ok] / 1e3, marker="o",
                           label=f"φ = {phi / 1e12:.0f} µm⁻²: " + (
                               f"p^{fit.exponent:.2f}" if fit else "< 3 valid points"))
        ax.plot(pressures[~ok] / 1e6, taus[~ok] / 1e3, "o", mfc="none",
                color=line[0].get_color())
    # exponent in φ at each pressure where every density is valid
    ex_phi = [power_law(dens, [table[f"{d / 1e12:.0f}"]["tau_v_Pa"][i] for d in dens]).exponent
              if all(table[f"{d / 1e12:.0f}"]["valid"][i] for d in dens) else None
              for i in range(pressures.size)]
    out["suspended"] = {"table": table, "exponent_phi_per_pressure": ex_phi,
                        "wall_time_s": time.perf_counter() - t0}
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("mean pressure (MPa)")
    ax.set_ylabel("τ_v (kPa)")
    ax.set_title(f"suspended state, v = 1 mm/s (hollow: rubber through the base plane)\n"
                 f"{label}, {out['suspended']['wall_time_s']:.0f} s", fontsize=8)
    ax.legend(fontsize=7)
    fig.savefig(OUT / f"seed_model_suspended{tag}.png", dpi=120)
    plt.close(fig)
    def r2(x):
        return None if x is None else round(x, 2)

    print(f"suspended: exponents in p {[r2(table[k]['exponent_p']) for k in table]}, "
          f"in φ {[r2(x) for x in ex_phi]}, valid points "
          f"{sum(sum(table[k]['valid']) for k in table)}/{pressures.size * dens.size} "
          f"({out['suspended']['wall_time_s']:.0f} s)", flush=True)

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
    res = [mean_over_seeds(density=30e12, pressure=0.3e6, n=n, tol=tol, height=h,
                           caps_only=False) for h in heights]
    per = np.array([r[0] for r in res]) / 30e12
    ok = [r[3] for r in res]
    # the seed's protocol: "the base diameter of the particles is kept constant and equal to
    # 38.5 nm", R from h, up to the hemisphere (h = b)
    from pipeline.contact.surfaces import cap_radius

    b = 38.5e-9 / 2
    h_base = np.array([4, 8, 12, 16, 19.25]) * 1e-9
    res_b = [mean_over_seeds(density=30e12, pressure=0.3e6, n=n, tol=tol, height=h, base=b,
                             caps_only=False) for h in h_base]
    per_b = np.array([r[0] for r in res_b]) / 30e12
    hr_b = h_base / cap_radius(b, h_base)
    out["height"] = {"height_m": heights.tolist(), "h_over_R": (heights / R).tolist(),
                     "tau_v_per_density_N": per.tolist(), "valid": ok,
                     "fixed_base": {"base_radius_m": b, "height_m": h_base.tolist(),
                                    "h_over_R": hr_b.tolist(),
                                    "tau_v_per_density_N": per_b.tolist(),
                                    "valid": [r[3] for r in res_b]},
                     "wall_time_s": time.perf_counter() - t0}
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    ax.plot(heights / R, per, "o-", label=f"fixed R = {R * 1e9:.1f} nm")
    ax.plot(hr_b, per_b, "s-", label=f"fixed base diameter {2 * b * 1e9:.1f} nm (the seed's)")
    ax.legend(fontsize=7)
    ax.set_xlabel("h / R")
    ax.set_ylabel("τ_v / φ (N)")
    ax.set_title(f"φ = 30 µm⁻², p = 0.3 MPa, partial contact\n{label}, "
                 f"{out['height']['wall_time_s']:.0f} s", fontsize=8)
    fig.savefig(OUT / f"seed_model_height{tag}.png", dpi=120)
    plt.close(fig)
    print(f"height: τ_v/φ {np.round(per, 12).tolist()} at fixed R, "
          f"{np.round(per_b, 12).tolist()} at a fixed base (h/R {np.round(hr_b, 2).tolist()}) "
          f"({out['height']['wall_time_s']:.0f} s)", flush=True)
    (OUT / f"seed_model{tag}.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
