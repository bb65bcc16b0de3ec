"""The material question of the seed's model, answered by computation.

The seed reports a partial-contact slope dτ_v/dφ ≈ 5e-8 N from its simulation, and a scaling
estimate G″R² ≈ 4e-9 N per asperity (from G″(v/R) ≈ 2.7 MPa).  Its master curve exists only as
a figure, so the project's default PDMS Prony set is an estimate (docs/physics.md §5).  This
study scales the default's dispersive band — the relaxations from 10² down to 10⁻⁸ s; the two
glassy terms (10⁻¹¹, 10⁻¹² s) are left alone — by a factor k, computes the slope on the
paper's geometry (caps R = 38.5 nm, 55 ± 10 nm high, partial contact at 0.3 MPa, v = 1 mm/s,
φ = 5 … 30 µm⁻²), and finds by log–log interpolation the k that gives 5e-8 N and the k that
gives 4e-9 N.  It also builds the ``seed_scaling`` material: the default with its band scaled
so that G″(v/R) = 2.7 MPa, the paper's own statement — written to
analyses/pdms_seed_scaling_prony.csv — and reports its slope and its relaxed modulus.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/seed_material.py [--preset draft|standard]
Writes analyses/out/seed_material.json and .png.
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

from pipeline.contact.dissipation import friction  # noqa: E402
from pipeline.contact.model import contact_areas  # noqa: E402
from pipeline.contact.solver import Kernel, solve_contact  # noqa: E402
from pipeline.contact.surfaces import asperities  # noqa: E402
from pipeline.materials import Prony, default_pdms  # noqa: E402
from pipeline.presets import PRESETS  # noqa: E402

ROOT = Path(__file__).resolve().parent
OUT = ROOT / "out"
R, H, H_SD, V, L, P = 38.5e-9, 55e-9, 10e-9, 1e-3, 1.0e-6, 0.3e6
DENSITIES = np.array([5, 10, 20, 30]) * 1e12
SEED_SLOPE_N, SEED_SCALING_N, SEED_LOSS_PA = 5e-8, 4e-9, 2.7e6
GLASSY_S = 1e-9  # relaxation times below this are the glassy terms, left unscaled


def scaled(material: Prony, k: float, name: str) -> Prony:
    """The material with its dispersive band (τ ≥ GLASSY_S) scaled by k."""
    g = tuple(gi * k if t >= GLASSY_S else gi
              for gi, t in zip(material.moduli_Pa, material.times_s, strict=True))
    return Prony(material.equilibrium_Pa, g, material.times_s, material.poisson_ratio,
                 source=name)


def slope(material: Prony, n: int, tol: float) -> tuple[float, list[float], list[float]]:
    """The slope of τ_v against φ, the τ_v, and the fraction of the window where the rubber
    touches the base plane (0: the contact is suspended on the caps, not partial)."""
    taus, base = [], []
    for phi in DENSITIES:
        s = asperities(L, n, phi, R, H, H_SD, seed=1, caps_only=False)
        sol = solve_contact(s, material, P, V, tol)
        taus.append(friction(sol, s, Kernel(s, material, V)).tau_v_Pa)
        base.append(contact_areas(s, sol)["true_contact_fraction_base"])
    return float(np.polyfit(DENSITIES, taus, 1)[0]), taus, base


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="draft", choices=list(PRESETS))
    args = ap.parse_args()
    n, tol = PRESETS[args.preset].contact_grid, PRESETS[args.preset].contact_tol
    base = default_pdms()
    t0 = time.perf_counter()
    ks = np.array([0.3, 1, 2, 3, 5, 7, 10, 30, 100], float)
    rows = []
    for k in ks:
        s, taus, on_base = slope(scaled(base, k, f"default ×{k:g}"), n, tol)
        rows.append({"k": k, "slope_N": s, "tau_v_Pa": taus, "base_contact_fraction": on_base})
        print(f"k = {k:6g}: slope {s:.3g} N, τ_v {np.round(np.array(taus) / 1e3, 2).tolist()} "
              f"kPa, on the plane {np.round(on_base, 3).tolist()}", flush=True)
    slopes = np.array([r["slope_N"] for r in rows])

    def k_for(target):
        """The smallest k whose slope reaches ``target`` (log–log between scan points), or
        None where no scanned k does."""
        for i in range(1, ks.size):
            if slopes[i - 1] < target <= slopes[i] and slopes[i - 1] > 0:
                t = (np.log(target) - np.log(slopes[i - 1])) / np.log(slopes[i] / slopes[i - 1])
                return float(np.exp(np.log(ks[i - 1]) + t * np.log(ks[i] / ks[i - 1])))
        return None

    w_R = V / R
    k_s = SEED_LOSS_PA / float(base.shear_modulus(w_R).imag)
    seed_scaling = scaled(base, k_s, "seed_scaling: default PDMS, band scaled to "
                                     "G''(v/R) = 2.7 MPa (the seed's statement)")
    seed_scaling.save_csv(ROOT / "pdms_seed_scaling_prony.csv")
    s_s, _, _ = slope(seed_scaling, n, tol)
    out = {"preset": args.preset, "grid": n, "tolerance": tol,
           "geometry": {"cap_radius_m": R, "height_m": H, "height_sd_m": H_SD,
                        "pressure_Pa": P, "velocity_m_s": V, "densities_per_m2":
                        DENSITIES.tolist(), "state": "partial contact"},
           "scan": rows,
           "largest_slope_N": float(slopes.max()),
           "k_at_largest_slope": float(ks[int(np.argmax(slopes))]),
           "k_for_seed_slope_5e-8_N": k_for(SEED_SLOPE_N),
           "k_for_seed_scaling_4e-9_N": k_for(SEED_SCALING_N),
           "seed_scaling": {"k": k_s, "loss_modulus_at_v_over_R_Pa": SEED_LOSS_PA,
                            "slope_N": s_s,
                            "relaxed_youngs_modulus_Pa": 3 * seed_scaling.equilibrium_Pa,
                            "storage_modulus_at_v_over_R_Pa":
                                float(seed_scaling.shear_modulus(w_R).real)},
           "default_loss_modulus_at_v_over_R_Pa": float(base.shear_modulus(w_R).imag),
           "wall_time_s": time.perf_counter() - t0}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "seed_material.json").write_text(json.dumps(out, indent=2))
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    ax.semilogx(ks, slopes, "o-", label="this model")
    ax.set_yscale("symlog", linthresh=1e-11)
    ax.axhline(SEED_SLOPE_N, ls="--", c="k", label="seed simulation 5e-8 N")
    ax.axhline(SEED_SCALING_N, ls=":", c="k", label="seed scaling G″R² 4e-9 N")
    ax.plot([k_s], [s_s], "s", label=f"seed_scaling material (k = {k_s:.0f})")
    ax.set_xlabel("k (dispersive band of the default PDMS × k)")
    ax.set_ylabel("dτ_v/dφ (N)")
    ax.set_title(f"partial contact, paper's caps, preset {args.preset} ({n}²), "
                 f"{out['wall_time_s']:.0f} s", fontsize=8)
    ax.legend(fontsize=7)
    fig.savefig(OUT / "seed_material.png", dpi=120)
    plt.close(fig)
    print(f"largest slope {slopes.max():.3g} N at k = {out['k_at_largest_slope']:g}; "
          f"k for 5e-8 N: {out['k_for_seed_slope_5e-8_N']}, for 4e-9 N: "
          f"{out['k_for_seed_scaling_4e-9_N']}; seed_scaling k = {k_s:.3g}: slope {s_s:.3g} N "
          f"({out['wall_time_s']:.0f} s)")


if __name__ == "__main__":
    main()
