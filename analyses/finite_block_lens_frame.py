"""The free sides (``finite_block``) with the lens's loads where the rubber is.

The seed's loads (R = 9.4 mm, F_N = 1.4 N, E = 2.4 MPa, ν = 0.5, uniform 0.4 MPa) on an
8 × 8 × 2 mm block (``finite_thickness``, ``finite_block``, the synthesis's mesh 1.25× finer
than the inversion's), with and without ``lens_frame_loads``.  The dense field (30 µm nodes,
1 µm of white noise, seed 0), centred on the material contact (its edge's centre) when the
loads act where the rubber is, is inverted by the bonded layer alone and with
``finite_block`` in the outer loop (smooth prior ℓ = 100 µm, the friction force known).
Scores: χ²/n, the force within a + 100 µm, and the law τ = τ0 + α p and the gradient g
(in the lens frame where the loads act there; truth τ0 = 0.4 MPa, α = g = 0).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/finite_block_lens_frame.py
Prints a table (about 4 minutes on this 2-core machine).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import RectBivariateSpline

from pipeline.inversion import invert_displacement
from pipeline.inversion.finite_block import FiniteBlockModel
from pipeline.mechanics.layer import Block
from pipeline.scene import scene_from_dict
from pipeline.synth import Deformation, simulate_field

LENS = {"lens_radius_m": 9.4e-3, "normal_force_N": 1.4, "youngs_modulus_Pa": 2.4e6,
        "poisson_ratio": 0.5}


def run(lens: bool) -> list[dict]:
    effects = ["finite_thickness", "finite_block"] + (["lens_frame_loads"] if lens else [])
    scene = scene_from_dict({
        "scene": {"name": "fb_lens_frame", "seed": 1, "effects": effects},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5, "thickness_m": 2e-3,
                      "length_m": 8e-3, "width_m": 8e-3},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 512, "height_px": 512,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": 0.4e6},
        "effect": {"finite_block": {"synth_refinement": 1.25}}})
    t0 = time.perf_counter()
    tr, field, cam, _ = simulate_field(scene)
    synth_s = time.perf_counter() - t0
    a, u = tr.contact.radius_m, field.total()[:2]
    o = np.zeros(2)
    if lens:  # the material contact's centre, as the located stage centres the maps
        th = np.linspace(0, 2 * np.pi, 72, endpoint=False)
        edge = Deformation.of(field.x_m, field.y_m, u).material_points(a * np.cos(th),
                                                                       a * np.sin(th))
        o = np.mean(edge, axis=1)
    x0, x1, y0, y1 = cam.field_m()
    x, y = np.arange(x0 + 15e-6, x1, 30e-6), np.arange(y0 + 15e-6, y1, 30e-6)
    rng = np.random.default_rng(0)
    ux, uy = (RectBivariateSpline(field.y_m, field.x_m, c)(y, x)
              + rng.normal(0, 1e-6, (y.size, x.size)) for c in u)
    F = -tr.friction_force_N
    rows = []
    for use in (False, True):
        model = FiniteBlockModel(Block.of_substrate(scene.substrate),
                                 scene.params("finite_block").mesh(a, "invert"),
                                 x - o[0], y - o[1]) if use else None
        t1 = time.perf_counter()
        st = invert_displacement(
            x - o[0], y - o[1], ux, uy, np.full(ux.shape, 1e-6), **LENS, thickness_m=2e-3,
            contact_radius_m=a, friction_force_N=(F, None), friction_force_sd_N=0.003,
            prior="smooth", correlation_length_m=100e-6, finite_block=model,
            lens_frame_loads=lens)
        src = st.info["lens_frame"] if lens else st.info
        law, grad = src["shear_pressure_law"], src["sliding_gradient"]
        cell = float(st.x_m[1] - st.x_m[0])
        X, Y = np.meshgrid(st.x_m, st.y_m)
        inside = np.hypot(X, Y) <= a + 100e-6
        rows.append({"loads": "where the rubber is" if lens else "at X",
                     "inversion": "with finite_block" if use else "the layer alone",
                     "chi2_per_datum": st.info["chi2_per_datum"],
                     "force_error": float(st.shear_x_Pa[inside].sum() * cell**2 / F - 1),
                     "tau0_kPa": law["tau0_Pa"] / 1e3, "z_alpha": law["z_uniform"],
                     "g": grad["gradient"], "g_sd": grad["gradient_sd"],
                     "synth_s": synth_s, "solve_s": time.perf_counter() - t1})
    return rows


def main() -> None:
    rows = run(False) + run(True)
    print("| loads | inversion | χ²/n | force | τ0 | z(α) | g ± sd | synthesis | inversion |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['loads']} | {r['inversion']} | {r['chi2_per_datum']:.2f} | "
              f"{100 * r['force_error']:+.2f} % | {r['tau0_kPa']:.1f} kPa | "
              f"{r['z_alpha']:+.1f} | {r['g']:+.4f} ± {r['g_sd']:.4f} | {r['synth_s']:.0f} s | "
              f"{r['solve_s']:.0f} s |")


if __name__ == "__main__":
    main()
