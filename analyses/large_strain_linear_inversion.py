"""The linear and the large-strain inversions on fields with finite strain (issue 17's targets).

The seed's contact (R = 9.4 mm, F_N = 1.4 N, PDMS E = 2.4 MPa incompressible, a 60 × 30 × 15 mm
block) under two shear truths — uniform τ = 0.4 MPa, and the gradient τ0 (1 + 0.25 x/a) with
τ0 = 0.6 MPa — is synthesised twice: linear, and with ``large_strain`` (the neo-Hookean block's
correction Δ = u_NL − u_lin on one finite-element mesh added to the analytic field;
:func:`pipeline.synth.large_strain_correction`).  Each dense truth field (256² cells of 20 µm,
1 µm of white noise, seed 0) is inverted at the ``standard`` settings (Krylov, smooth prior
ℓ = 100 µm, pressure trend, the friction force known): by the linear model, and on the
large-strain field also with ``large_strain``'s outer iterations
(:mod:`pipeline.inversion.large_strain`) on the inversion's own mesh, coarser than the
synthesis's (no inverse crime).  Scores inside the contact against the true tractions: L2 of
τ_x, the force error, and the local law τ = τ0 + α p over r < 0.7a, whose slope α is zero for
both truths (a z-score away from 0 is a pressure dependence the model error invents).

The meshes are the effect's defaults (the inversion's cell a/2, the synthesis's a/3, growth
2.0) unless the command line sets the inversion's cell as a fraction of a and the growth.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/large_strain_linear_inversion.py [CELL/a GROWTH]
      [--truth uniform|gradient]   (one truth only)
      [--synth-halvings N]   (the synthesis's mesh halved N times about the edge, not the
                              default 2: the gradient truth's 0.75 MPa step at the edge does
                              not converge on a/3 halved twice; the inversion keeps 2)
Writes analyses/out/large_strain_linear_inversion.json and prints a table.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time

import numpy as np
from bench_inversion import OUT, ROOT, metrics
from scipy import interpolate

from pipeline.effects import LargeStrain
from pipeline.inversion import invert_displacement
from pipeline.inversion.large_strain import LargeStrainModel
from pipeline.mechanics.layer import Block
from pipeline.scene import load_scene, scene_from_dict
from pipeline.synth import simulate_field, traction_field

TRUTHS = {"uniform": {"shear_model": "uniform", "shear_stress_Pa": 0.4e6},
          "gradient": {"shear_model": "gradient", "shear_stress_Pa": 0.6e6,
                       "shear_gradient": 0.25}}
NOISE_M = 1e-6
ELL_M = 100e-6


def scene_for(truth: str, large_strain: bool, cell_over_a: float | None,
              growth: float, synth_halvings: int | None = None):
    """smooth_uniform's scene with the truth's shear and no imaging effects."""
    base = load_scene(ROOT / "data_samples" / "smooth_uniform.toml")
    d = {"scene": {"name": f"{truth}{'_ls' if large_strain else ''}", "seed": 1,
                   "effects": ["large_strain"] if large_strain else []},
         "lens": {"radius_m": base.lens.radius_m, "normal_force_N": base.lens.normal_force_N},
         "sliding": {"velocity_m_s": 1e-3},
         "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5,
                       "thickness_m": 15e-3, "length_m": 60e-3, "width_m": 30e-3},
         "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
         "camera": {"pixel_size_m": 10e-6, "width_px": 512, "height_px": 512,
                    "frame_rate_Hz": 10.0, "bit_depth": 8},
         "synth": {"n_frames": 40, **TRUTHS[truth]}}
    if large_strain:
        a = 1.4556e-3  # the Hertz radius of these loads
        d["effect"] = {"large_strain": {"growth": growth} | (
            {} if cell_over_a is None else {"fine_cell_m": cell_over_a * a}) | (
            {} if synth_halvings is None else {"edge_halvings": synth_halvings})}
    return scene_from_dict(d)


def dense_truth(scene):
    """The truth on 20 µm cells over the camera's field: tractions, field, the FE's record."""
    t0 = time.perf_counter()
    tr, field, cam, _ = simulate_field(scene)
    synth_s = time.perf_counter() - t0
    truth_tr = traction_field(scene, scene.synth.truth_grid_m, cam.field_m())
    X, Y = truth_tr.x_m, truth_tr.y_m
    u = field.total()
    ux, uy = (interpolate.RectBivariateSpline(field.y_m, field.x_m, u[c])(Y, X)
              for c in range(2))
    return {"x_m": X, "y_m": Y, "ux_m": ux, "uy_m": uy, "shear_x_Pa": truth_tr.shear_x_Pa,
            "pressure_Pa": truth_tr.pressure_Pa, "a_m": tr.contact.radius_m,
            "friction_force_N": tr.friction_force_N, "synth_s": synth_s,
            "large_strain": field.large_strain}


def invert(scene, t, large_strain: bool, method: str = "krylov"):
    """The inversion at ``standard`` on the noisy truth (linear, or with ``large_strain``'s
    outer iterations on the inversion's own, coarser mesh), or at ``draft`` (``method =
    "fourier"``: linear, as the draft preset inverts a ``large_strain`` scene), scored
    against it."""
    rng = np.random.default_rng(0)
    ux = t["ux_m"] + rng.normal(0, NOISE_M, t["ux_m"].shape)
    uy = t["uy_m"] + rng.normal(0, NOISE_M, t["uy_m"].shape)
    sd = np.full(ux.shape, NOISE_M)
    x, y, a = t["x_m"], t["y_m"], t["a_m"]
    sub = scene.substrate
    model = None
    t0 = time.perf_counter()
    if large_strain:
        block = Block(sub.length_m, sub.width_m, sub.thickness_m, sub.youngs_modulus_Pa,
                      sub.poisson_ratio)
        # the inversion's mesh is the effect's default about the edge, whatever the
        # synthesis was given (--synth-halvings)
        params = dataclasses.replace(scene.params("large_strain"),
                                     edge_halvings=LargeStrain().edge_halvings)
        model = LargeStrainModel(block, params.mesh(a, "invert"), x, y)
    F = -t["friction_force_N"]
    st = invert_displacement(
        x, y, ux, uy, sd, lens_radius_m=scene.lens.radius_m,
        normal_force_N=scene.lens.normal_force_N, youngs_modulus_Pa=sub.youngs_modulus_Pa,
        poisson_ratio=sub.poisson_ratio, contact_radius_m=a, margin_m=scene.inversion.margin_m,
        friction_force_N=(F, None), friction_force_sd_N=0.003, prior="smooth",
        correlation_length_m=ELL_M, trend="pressure", large_strain=model, method=method)
    solve_s = time.perf_counter() - t0
    law = st.info["shear_pressure_law"]
    m = metrics(st.x_m, st.y_m, st.shear_x_Pa, st.shear_y_Pa, t, a, F, float(st.x_m[1] - st.x_m[0]))
    return m | {"alpha": law["slope"], "alpha_sd": law["slope_sd"], "z_alpha": law["z_uniform"],
                "tau0_MPa": law["tau0_Pa"] / 1e6, "solve_s": solve_s,
                "lambda_rule": st.info["lambda_rule"], "warnings": st.info["warnings"],
                "outer": st.info.get("large_strain")}


def main() -> None:
    args = sys.argv[1:]
    truths = list(TRUTHS)
    if "--truth" in args:
        i = args.index("--truth")
        truths, args = [args[i + 1]], args[:i] + args[i + 2:]
    synth_halvings = None
    if "--synth-halvings" in args:
        i = args.index("--synth-halvings")
        synth_halvings, args = int(args[i + 1]), args[:i] + args[i + 2:]
    cell_over_a = float(args[0]) if args else None
    growth = float(args[1]) if len(args) > 1 else 2.0
    rows = []
    for truth in truths:
        for field_ls, inv in ((False, "linear"), (True, "linear"), (True, "draft"),
                              (True, "large strain")):
            scene = scene_for(truth, field_ls, cell_over_a, growth, synth_halvings)
            if not field_ls or inv == "linear":
                t = dense_truth(scene)
            r = invert(scene, t, inv == "large strain",
                       "fourier" if inv == "draft" else "krylov")
            row = {"truth": truth, "large_strain": field_ls, "inversion": inv, **r,
                   "synth_s": t["synth_s"], "fe": t["large_strain"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "large_strain_linear_inversion.json").write_text(json.dumps(
        {"machine": platform.platform(), "python": platform.python_version(),
         "cell_over_a": cell_over_a, "growth": growth, "synth_halvings": synth_halvings,
         "rows": rows}, indent=2) + "\n")
    print("\n| truth | field | inversion | L2 (contact) | force | α ± sd | z(α) | synth | "
          "inversion time |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['truth']} | {'large strain' if r['large_strain'] else 'linear'} | "
              f"{r['inversion']} | "
              f"{r['L2']:.3f} | {100 * r['force_error']:+.2f} % | {r['alpha']:.4f} ± "
              f"{r['alpha_sd']:.4f} | {r['z_alpha']:+.1f} | {r['synth_s']:.0f} s | "
              f"{r['solve_s']:.0f} s |")


if __name__ == "__main__":
    main()
