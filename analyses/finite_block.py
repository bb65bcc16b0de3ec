"""The block's free sides (``finite_block``): how large, how converged, what they cost, and
what they do to the inversion.

Three tables, all at the seed's contact (R = 9.4 mm, F_N = 1.4 N, E = 2.4 MPa, ν = 0.5:
a = 1.456 mm), a uniform shear of 0.4 MPa and the Hertz pressure:

1. **Size**: the correction Δ = u_block − u_layer (the bonded layer of the block's thickness,
   what ``finite_thickness`` models) over the camera's field (|x|, |y| ≤ 1.9 mm) for blocks
   from the seed's 60 × 30 × 15 mm down to 6 × 6 × 2 mm: its largest value and, after the
   free offset the inversion leaves to the rigid motion, its varying part, against the
   field's largest lateral displacement; the meshes' unknowns and time.
2. **Convergence** (the 8 × 8 × 2 mm block): the varying part over mesh levels (fine cell
   a/1.5 … a/4) and reference paddings (2 … 8 thicknesses).
3. **Inversion**: the dense field (30 µm nodes, 1 µm noise) of a synthesis with the free
   sides on a mesh 1.25× finer than the inversion's, inverted with the bonded layer alone
   and with ``finite_block``'s outer loop: L2 in the contact, the force's error, χ²/n, the
   τ–p slope's z (truth 0), time.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/finite_block.py [--no-inversion]
Writes analyses/out/finite_block.json and prints the tables (about 10 minutes).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.mechanics.finite_block import FiniteBlockCorrection
from pipeline.mechanics.hertz import hertz_sphere
from pipeline.mechanics.layer import Block, analytic_response, disc, hertz

OUT = Path(__file__).resolve().parent / "out"
E, NU = 2.4e6, 0.5
HZ = hertz_sphere(1.4, 9.4e-3, E, NU)
A = HZ.radius_m
TAU = 0.4e6
BLOCKS_MM = ((60, 30, 15), (20, 20, 5), (10, 10, 3), (8, 8, 2), (6, 6, 2))


def _varying(d: np.ndarray) -> np.ndarray:
    return d - d.mean()


def size_table() -> list[dict]:
    g = np.linspace(-1.9e-3, 1.9e-3, 39)
    X, Y = np.meshgrid(g, g)
    rows = []
    for L, W, H in BLOCKS_MM:
        blk = Block(L * 1e-3, W * 1e-3, H * 1e-3, E, NU)
        t0 = time.perf_counter()
        m = FiniteBlockCorrection(blk, A / 2, 2 * A, 1.5)
        r = m.correction(X, Y, shear_x=disc(TAU, A), pressure=hertz(HZ.peak_pressure_Pa, A))
        fe_s = time.perf_counter() - t0
        layer = sum(analytic_response(X, Y, blk, extent_m=A, cell_m=A / 30, **load)
                    for load in ({"shear_x": disc(TAU, A)},
                                 {"pressure": hertz(HZ.peak_pressure_Pa, A)}))
        u = float(np.hypot(layer[0], layer[1]).max())
        d = r.delta_m
        rows.append({
            "block_mm": [L, W, H], "dofs": list(m.dofs), "time_s": fe_s,
            "max_lateral_um": 1e6 * u,
            "max_delta_x_over_u": float(np.abs(d[0]).max() / u),
            "varying_x_max_over_u": float(np.abs(_varying(d[0])).max() / u),
            "varying_x_rms_um": float(1e6 * np.sqrt(np.mean(_varying(d[0]) ** 2))),
            "varying_y_rms_um": float(1e6 * np.sqrt(np.mean(_varying(d[1]) ** 2)))})
        print(_row(rows[-1]), flush=True)
    return rows


def _row(r: dict) -> str:
    L, W, H = r["block_mm"]
    return (f"| {L} × {W} × {H} | {r['max_lateral_um']:.0f} | "
            f"{100 * r['max_delta_x_over_u']:.2f} % | {100 * r['varying_x_max_over_u']:.3f} % | "
            f"{r['varying_x_rms_um']:.3f} | {r['varying_y_rms_um']:.3f} | "
            f"{r['dofs'][0]} + {r['dofs'][1]} | {r['time_s']:.1f} |")


def convergence_table() -> list[dict]:
    blk = Block(8e-3, 8e-3, 2e-3, E, NU)
    g = np.linspace(-1.9e-3, 1.9e-3, 39)
    X, Y = np.meshgrid(g, g)
    rows = []
    for cell, pad in ((A / 1.5, 5.0), (A / 2, 5.0), (A / 3, 5.0), (A / 4, 5.0),
                      (A / 2, 2.0), (A / 2, 3.0), (A / 2, 8.0)):
        t0 = time.perf_counter()
        m = FiniteBlockCorrection(blk, cell, 2 * A, 1.5, pad)
        d = m.correction(X, Y, shear_x=disc(TAU, A)).delta_m
        rows.append({"fine_cell_over_a": A / cell, "padding": pad, "dofs": list(m.dofs),
                     "time_s": time.perf_counter() - t0,
                     "varying_x_rms_um": float(1e6 * np.sqrt(np.mean(_varying(d[0]) ** 2))),
                     "mean_x_um": float(1e6 * d[0].mean()), "delta_x": d[0]})
    finest = rows[3]["delta_x"]
    for r in rows:
        r["change_from_a4_rms_um"] = float(1e6 * np.sqrt(np.mean(
            _varying(r.pop("delta_x") - finest) ** 2)))
        print(f"| a/{r['fine_cell_over_a']:.1f} | {r['padding']:g} | "
              f"{r['varying_x_rms_um']:.4f} | {r['mean_x_um']:.3f} | "
              f"{r['change_from_a4_rms_um']:.4f} | {r['dofs'][0]} + {r['dofs'][1]} | "
              f"{r['time_s']:.1f} |", flush=True)
    return rows


def inversion_table() -> list[dict]:
    from scipy.interpolate import RectBivariateSpline

    from pipeline.inversion.finite_block import FiniteBlockModel
    from pipeline.inversion.maps import invert_displacement
    from pipeline.scene import scene_from_dict
    from pipeline.synth import simulate_field, traction_field

    rows = []
    for L, W, H in ((6, 6, 2), (8, 8, 2), (60, 30, 15)):
        scene = scene_from_dict({
            "scene": {"name": "fb", "seed": 1, "effects": ["finite_thickness", "finite_block"]},
            "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4},
            "sliding": {"velocity_m_s": 1e-3},
            "substrate": {"youngs_modulus_Pa": E, "poisson_ratio": NU, "thickness_m": H * 1e-3,
                          "length_m": L * 1e-3, "width_m": W * 1e-3},
            "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
            "camera": {"pixel_size_m": 10e-6, "width_px": 384, "height_px": 384,
                       "frame_rate_Hz": 10.0, "bit_depth": 8},
            "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": TAU},
            "effect": {"finite_block": {"synth_refinement": 1.25}}})
        t0 = time.perf_counter()
        tr, field, cam, _ = simulate_field(scene)
        synth_s = time.perf_counter() - t0
        truth = traction_field(scene, scene.synth.truth_grid_m, cam.field_m())
        x, y = truth.x_m[::3], truth.y_m[::3]
        rng = np.random.default_rng(0)
        ux, uy = (RectBivariateSpline(field.y_m, field.x_m, u)(y, x)
                  + rng.normal(0, 1e-6, (y.size, x.size)) for u in field.total()[:2])
        a, F = tr.contact.radius_m, -tr.friction_force_N
        t_true = truth.shear_x_Pa[::3, ::3]
        for use in (False, True):
            t0 = time.perf_counter()
            model = FiniteBlockModel(Block.of_substrate(scene.substrate),
                                     scene.params("finite_block").mesh(a, "invert"), x, y) \
                if use else None
            st = invert_displacement(
                x, y, ux, uy, np.full(ux.shape, 1e-6), lens_radius_m=9.4e-3,
                normal_force_N=1.4, youngs_modulus_Pa=E, poisson_ratio=NU,
                thickness_m=H * 1e-3, contact_radius_m=a, friction_force_N=(F, None),
                friction_force_sd_N=0.003, prior="smooth", correlation_length_m=100e-6,
                finite_block=model)
            dt = time.perf_counter() - t0
            xc, yc = np.meshgrid(st.x_m, st.y_m)
            cell = float(st.x_m[1] - st.x_m[0])
            inside = np.hypot(xc, yc) <= a + 100e-6
            force = float(st.shear_x_Pa[inside].sum() * cell**2)
            truth_c = t_true.reshape(st.shear_x_Pa.shape[0], 2, -1, 2).mean(axis=(1, 3)) \
                if t_true.shape[0] == 2 * st.shear_x_Pa.shape[0] else None
            contact = np.hypot(xc, yc) < a
            if truth_c is None:  # the data's nodes are the traction grid's half cells
                truth_c = RectBivariateSpline(y, x, t_true)(st.y_m, st.x_m)
            l2 = float(np.linalg.norm((st.shear_x_Pa - truth_c)[contact])
                       / np.linalg.norm(truth_c[contact]))
            rec = st.info.get("finite_block") or {}
            rows.append({"block_mm": [L, W, H], "finite_block": use, "l2": l2,
                         "force_error": force / F - 1,
                         "chi2_per_datum": st.info["chi2_per_datum"],
                         "z_slope": st.info["shear_pressure_law"]["z_uniform"],
                         "outer_steps": rec.get("outer_steps"), "time_s": dt,
                         "synth_s": synth_s,
                         "synth_max_delta_um": 1e6 * field.finite_block[
                             "max_abs_delta_from_shear_m"]})
            r = rows[-1]
            print(f"| {L} × {W} × {H} | {'finite_block' if use else 'layer alone'} | "
                  f"{r['l2']:.4f} | {100 * r['force_error']:+.2f} % | "
                  f"{r['chi2_per_datum']:.2f} | {r['z_slope']:+.2f} | "
                  f"{r['outer_steps'] or '–'} | {dt:.0f} |", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-inversion", action="store_true", help="tables 1 and 2 only")
    args = ap.parse_args()
    print("| block (mm) | max lateral (µm) | max Δ_x / u | varying Δ_x max / u | varying Δ_x "
          "rms (µm) | varying Δ_y rms (µm) | unknowns (block + reference) | time (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    out = {"machine": platform.platform(), "python": sys.version.split()[0],
           "contact_radius_m": A, "size": size_table()}
    print("\n| fine cell | padding (h) | varying Δ_x rms (µm) | mean Δ_x (µm) | change from "
          "a/4 (µm rms) | unknowns | time (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    out["convergence"] = convergence_table()
    if not args.no_inversion:
        print("\n| block (mm) | model | shear L2 | force error | χ²/n | τ–p slope z | outer "
              "steps | invert (s) |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        out["inversion"] = inversion_table()
    OUT.mkdir(exist_ok=True)
    (OUT / "finite_block.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
