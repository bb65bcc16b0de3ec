"""The local friction law on the samples' own images, per prior and trend.

Each sample scene (smooth_uniform: uniform τ; hard_low_snr: τ = μ p, μ = 1.2; rough_gradient:
τ0 (1 + 0.25 x/a)) is run end to end at ``standard`` — images, markers, field, the apex
located — once; then its ``invert`` stage again for each (prior, ℓ, trend).  For each: the law
τ = τ0 + α p over r < 0.7a with its z-scores (``z_uniform`` = α / sd(α): a pressure dependence;
``z_amontons`` = τ0 / sd(τ0)), and the same with the noise-only covariance (the estimate's
scatter over repeated measurements, without the prior's allowance for bias), and the solve's
time.  The truth's α is 0 for smooth_uniform and rough_gradient and 1.2 for hard_low_snr.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/bench_friction_law.py
Writes analyses/out/bench_friction_law.json and prints a table; the runs go to
analyses/out/laws/ (reused: delete it to start afresh).
"""

from __future__ import annotations

import json
import platform
import time

from bench_inversion import OUT, ROOT

from pipeline.friction import shear_pressure_law
from pipeline.inversion import (
    ShearOperator,
    contact_support,
    invert_shear,
    make_prior,
    pressure_from_lens,
    traction_grid,
)
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene

VARIANTS = (("smooth", 100e-6, "pressure"), ("smooth", 100e-6, "linear"),
            ("smooth", 100e-6, "none"), ("smooth", 200e-6, "pressure"), ("identity", None, "none"))
TRUE_ALPHA = {"smooth_uniform": 0.0, "hard_low_snr": 1.2, "rough_gradient": 0.0}


def main() -> None:
    rows = []
    for sample in TRUE_ALPHA:
        scene = load_scene(ROOT / "data_samples" / f"{sample}.toml")
        run_dir = OUT / "laws" / sample
        run_scene(scene, run_dir, progress=False, report=False)
        inv = json.loads((run_dir / "invert" / "inversion.json").read_text())
        fld = load_npz(run_dir / "displacement" / "displacement.npz")
        cx, cy = inv["contact_center_m"]
        x, y = fld["x_m"] - cx, fld["y_m"] - cy
        a = float(inv["contact_radius_m"]) if "contact_radius_m" in inv else None
        a = a or float(inv["shear_pressure_law"]["region_radius_m"]) / 0.7
        sub = scene.substrate
        thickness = sub.thickness_m if scene.has("finite_thickness") else None
        xc, yc = traction_grid(x, y, 2)
        contact = contact_support(xc, yc, a, 0.0)
        support = contact_support(xc, yc, a, scene.inversion.margin_m)
        pres = pressure_from_lens(xc, yc, contact, scene.lens.radius_m, inv["normal_force_N"],
                                  sub.youngs_modulus_Pa, sub.poisson_ratio,
                                  thickness_m=thickness)
        op = ShearOperator(x, y, support, 2, sub.youngs_modulus_Pa, sub.poisson_ratio,
                           thickness)
        force = inv["measured_friction_force_N"]
        for prior, ell, trend in VARIANTS:
            pr = make_prior(prior, support, contact, op.traction_cell_m, ell, trend,
                            pres.pressure_Pa)
            t0 = time.perf_counter()
            sh = invert_shear(fld["ux_m"], fld["uy_m"], fld["sigma_m"], op,
                              friction_force_N=(force, None) if force is not None else None,
                              friction_force_sd_N=inv["measured_friction_force_sd_N"] or 0.01,
                              prior=pr)
            solve_s = time.perf_counter() - t0
            law = {}
            for kind in ("posterior", "noise"):
                def cov(L, kind=kind, sh=sh):
                    return sh.covariance(L, kind=kind)
                law[kind] = shear_pressure_law(xc, yc, sh.shear_x_Pa, pres.pressure_Pa, a,
                                               covariance=cov, support_mask=support)
            p, q = law["posterior"], law["noise"]
            row = {"sample": sample, "prior": prior, "trend": trend,
                   "correlation_length_um": None if ell is None else ell * 1e6,
                   "alpha": p.slope, "alpha_sd": p.slope_sd, "alpha_noise_sd": q.slope_sd,
                   "z_alpha_truth": (p.slope - TRUE_ALPHA[sample]) / p.slope_sd,
                   "z_alpha_truth_noise": (p.slope - TRUE_ALPHA[sample]) / q.slope_sd,
                   "tau0_MPa": p.tau0_Pa / 1e6, "z_uniform": p.z_uniform,
                   "z_amontons": p.z_amontons, "solve_s": solve_s,
                   "covariance_s": time.perf_counter() - t0 - solve_s,
                   "iterations": sh.iterations, "converged": sh.converged}
            rows.append(row)
            print(row, flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "bench_friction_law.json").write_text(json.dumps(
        {"machine": platform.platform(), "python": platform.python_version(), "rows": rows},
        indent=2) + "\n")
    print("\n| sample (truth α) | prior | α ± sd (posterior; noise-only) | (α − truth)/sd "
          "| z_amontons | solve |\n| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        name = r["prior"] + ("" if r["correlation_length_um"] is None
                             else f", ℓ = {r['correlation_length_um']:.0f} µm, {r['trend']}")
        print(f"| {r['sample']} ({TRUE_ALPHA[r['sample']]:g}) | {name} | {r['alpha']:.3f} ± "
              f"{r['alpha_sd']:.3f}; {r['alpha_noise_sd']:.3f} | {r['z_alpha_truth']:+.1f}; "
              f"{r['z_alpha_truth_noise']:+.1f} | {r['z_amontons']:.3g} | "
              f"{r['solve_s']:.1f} s |")


if __name__ == "__main__":
    main()
