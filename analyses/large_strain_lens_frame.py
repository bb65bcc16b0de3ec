"""Finite strain with the lens's loads where the rubber is (``large_strain`` with
``lens_frame_loads``), at the seed's contact.

The seed's contact (R = 9.4 mm, F_N = 1.4 N, PDMS E = 2.4 MPa incompressible, a 60 × 30 × 15
mm block) under a uniform lens-frame shear τ = 0.4 MPa, synthesised with both effects (the
neo-Hookean block's Δ at the loads placed by the whole field, alternated with the linear
fixed point; :func:`pipeline.synth.block_corrected_field`) and, with ``--normal``,
``lens_normal_pressure`` too.  The dense field (20 µm nodes, 1 µm of white noise, seed 0),
centred on the material contact as the located stage centres it, is inverted at the
``standard`` settings (Krylov, smooth prior ℓ = 100 µm, pressure trend, the friction force
known, the lens frame's apex from the contact's edge) three ways:

- ``linear``: no finite-strain model;
- ``large strain``: the outer iterations on the inversion's own, coarser mesh, the block's
  loads the material cells' (the lens's pressure J_s p(ξ) placed by the fitted field);
- ``large strain, p at X``: the same, the block given the lens's pressure at X instead
  (what placing it buys).

Scores: L2 of τ_x against the material cells' true tractions where the truth presses, the
force error, and in the lens frame the law τ = τ0 + α p (z of α; truth 0) and the gradient
along sliding g (truth 0).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/large_strain_lens_frame.py [--normal]
Writes analyses/out/large_strain_lens_frame.json and prints a table.
"""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np
from bench_inversion import OUT, blocks
from scipy import interpolate

import pipeline.inversion.maps as maps
from pipeline.inversion import invert_displacement
from pipeline.inversion.large_strain import LargeStrainModel
from pipeline.mechanics.layer import Block
from pipeline.scene import scene_from_dict
from pipeline.synth import Deformation, simulate_field, traction_field

NOISE_M = 1e-6
ELL_M = 100e-6


def seed_scene(normal: bool):
    effects = ["large_strain", "lens_frame_loads"] + (["lens_normal_pressure"] if normal else [])
    return scene_from_dict({
        "scene": {"name": "ls_lens_frame", "seed": 1, "effects": effects},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5,
                      "thickness_m": 15e-3, "length_m": 60e-3, "width_m": 30e-3},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 512, "height_px": 512,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": 0.4e6}})


def dense_truth(scene):
    """The field on 20 µm nodes about the material contact's centre, the material cells'
    true tractions there, and the synthesis's records."""
    t0 = time.perf_counter()
    tr, field, cam, _ = simulate_field(scene)
    synth_s = time.perf_counter() - t0
    u = field.total()[:2]
    dfm = Deformation.of(field.x_m, field.y_m, u)
    truth = traction_field(scene, scene.synth.truth_grid_m, cam.field_m(), deformation=dfm)
    X, Y = truth.x_m, truth.y_m
    sx, sy = (interpolate.RectBivariateSpline(field.y_m, field.x_m, c) for c in u)
    a = tr.contact.radius_m
    # the material contact's centre: its edge's material points' mean, as the stage centres
    th = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    o = np.mean(dfm.material_points(a * np.cos(th), a * np.sin(th)), axis=1)
    return {"x_m": X - o[0], "y_m": Y - o[1], "ux_m": sx(Y, X), "uy_m": sy(Y, X),
            "shear_x_Pa": truth.shear_x_Pa, "pressure_Pa": truth.pressure_Pa, "a_m": a,
            "friction_force_N": tr.friction_force_N, "synth_s": synth_s, "centre_m": o,
            "large_strain": field.large_strain, "lens_frame_loads": field.lens_frame_loads}


def invert(scene, t, kind: str):
    rng = np.random.default_rng(0)
    ux = t["ux_m"] + rng.normal(0, NOISE_M, t["ux_m"].shape)
    uy = t["uy_m"] + rng.normal(0, NOISE_M, t["uy_m"].shape)
    x, y, a = t["x_m"], t["y_m"], t["a_m"]
    sub = scene.substrate
    t0 = time.perf_counter()
    model = None
    if kind != "linear":
        block = Block(sub.length_m, sub.width_m, sub.thickness_m, sub.youngs_modulus_Pa,
                      sub.poisson_ratio)
        model = LargeStrainModel(block, scene.params("large_strain").mesh(a, "invert"), x, y)
    placed = maps._block_loads
    if kind == "large strain, p at X":  # the block given the lens's pressure at X
        def at_x(*args, **kwargs):
            return placed(*args, **{**kwargs, "motion": None})
        maps._block_loads = at_x
    F = -t["friction_force_N"]
    try:
        st = invert_displacement(
            x, y, ux, uy, np.full(ux.shape, NOISE_M), lens_radius_m=scene.lens.radius_m,
            normal_force_N=scene.lens.normal_force_N, youngs_modulus_Pa=sub.youngs_modulus_Pa,
            poisson_ratio=sub.poisson_ratio, contact_radius_m=a,
            margin_m=scene.inversion.margin_m, friction_force_N=(F, None),
            friction_force_sd_N=0.003, prior="smooth", correlation_length_m=ELL_M,
            trend="pressure", large_strain=model, lens_frame_loads=True,
            lens_normal_pressure=scene.has("lens_normal_pressure"))
    finally:
        maps._block_loads = placed
    solve_s = time.perf_counter() - t0
    tt, pt = blocks(t["shear_x_Pa"], 2), blocks(t["pressure_Pa"], 2)
    ny, nx = tt.shape
    tx = st.shear_x_Pa[:ny, :nx]
    inside = pt > 0
    cell = float(st.x_m[1] - st.x_m[0])
    lf = st.info["lens_frame"]
    law, grad = lf["shear_pressure_law"], lf["sliding_gradient"]
    outer = st.info.get("large_strain") or {}
    return {"L2": float(np.linalg.norm((tx - tt)[inside]) / np.linalg.norm(tt[inside])),
            "force_error": float(st.shear_x_Pa[st.support_mask].sum() * cell**2 / F - 1),
            "tau0_kPa": law["tau0_Pa"] / 1e3, "alpha": law["slope"],
            "alpha_sd": law["slope_sd"], "z_alpha": law["z_uniform"],
            "g": grad["gradient"], "g_sd": grad["gradient_sd"], "solve_s": solve_s,
            "outer_steps": outer.get("outer_steps"), "converged": outer.get("converged"),
            "warnings": st.info["warnings"]}


def main() -> None:
    normal = "--normal" in sys.argv[1:]
    scene = seed_scene(normal)
    t = dense_truth(scene)
    print(json.dumps({k: t[k] for k in ("synth_s", "large_strain", "lens_frame_loads")},
                     default=float), flush=True)
    rows = []
    for kind in ("linear", "large strain", "large strain, p at X"):
        r = {"inversion": kind, **invert(scene, t, kind)}
        rows.append(r)
        print(json.dumps(r), flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"large_strain_lens_frame{'_normal' if normal else ''}.json").write_text(json.dumps(
        {"machine": platform.platform(), "python": platform.python_version(),
         "effects": list(scene.effects), "synth_s": t["synth_s"],
         "material_centre_m": list(map(float, t["centre_m"])),
         "synth_large_strain": t["large_strain"], "rows": rows}, indent=2, default=float)
        + "\n")
    print(f"\nsynthesis {t['synth_s']:.0f} s, the material contact "
          f"{1e3 * t['centre_m'][0]:.3f} mm downstream\n\n| inversion | L2 (contact) | force | "
          "α ± sd (z) | g ± sd | outer steps | time |\n| --- | --- | --- | --- | --- | --- | "
          "--- |")
    for r in rows:
        print(f"| {r['inversion']} | {r['L2']:.3f} | {100 * r['force_error']:+.2f} % | "
              f"{r['alpha']:+.4f} ± {r['alpha_sd']:.4f} ({r['z_alpha']:+.1f}) | "
              f"{r['g']:+.4f} ± {r['g_sd']:.4f} | {r['outer_steps']} | {r['solve_s']:.0f} s |")


if __name__ == "__main__":
    main()
