"""What the lens's geometry does to the friction law: a uniform friction read with and without
``lens_frame_loads`` and ``lens_normal_pressure``.

At the seed's contact (R = 9.4 mm, F_N = 1.4 N, E = 2.4 MPa, ν = 0.5, a = 1.46 mm) a friction
of 0.4 MPa, uniform and independent of the pressure in the lens frame, is synthesised with
each combination of the two effects (a dense 30 µm field over a 5.1 × 3.8 mm camera, 1 µm
noise, seed 2), centred on its material contact, and inverted at ``standard``'s Krylov path
(smooth prior, ℓ = 100 µm, the force given) twice: told nothing (the linear, loads-at-X
reading every inversion made before these effects) and told the effects the data carry.  For
each it reports the gradient along sliding g and the τ–p slope with their sds, in the
material frame (per reference area, what the maps hold) and, where the inversion was told
``lens_frame_loads``, in the lens frame.

With ``--loads`` the contact with both effects is read at each normal load (the seed's
1.4, 3.4 and 5.3 N), the camera widened with the contact (its half-width 1.75 a).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/lens_effects.py [--loads 1.4 3.4 5.3]
Writes analyses/out/lens_effects[_loads].json and prints the table (Markdown).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import RectBivariateSpline

from pipeline.inversion.lens_frame import FittedMotion
from pipeline.inversion.maps import invert_displacement
from pipeline.scene import scene_from_dict
from pipeline.synth import simulate_field

OUT = Path(__file__).resolve().parent / "out"
LENS = {"lens_radius_m": 9.4e-3, "normal_force_N": 1.4, "youngs_modulus_Pa": 2.4e6,
        "poisson_ratio": 0.5}


def field_of(effects: tuple[str, ...], load_N: float = 1.4,
             camera_px: tuple[int, int] = (512, 384)):
    """The dense noisy field of the scene with ``effects`` at ``load_N``, its truth and its
    material contact's centre."""
    scene = scene_from_dict({
        "scene": {"name": "lens_effects", "seed": 1, "effects": list(effects)},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": load_N},
        "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": camera_px[0], "height_px": camera_px[1],
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "grid_m": 30e-6, "truth_grid_m": 30e-6,
                  "shear_model": "uniform", "shear_stress_Pa": 0.4e6}})
    tr, field, cam, _ = simulate_field(scene)
    u = np.stack(field.total()[:2])
    a = tr.contact.radius_m
    centre = (FittedMotion(field.x_m, field.y_m, u).edge((0.0, 0.0), a).mean(axis=1)
              if "lens_frame_loads" in effects else np.zeros(2))
    sx, sy = (RectBivariateSpline(field.y_m, field.x_m, c) for c in u)
    x0, x1, y0, y1 = cam.field_m()
    x, y = np.arange(x0 + 15e-6, x1, 30e-6), np.arange(y0 + 15e-6, y1, 30e-6)
    rng = np.random.default_rng(2)
    ux, uy = (s(y, x) + rng.normal(0, 1e-6, (y.size, x.size)) for s in (sx, sy))
    return tr, (x, y, ux, uy), centre


def read(tr, data, centre, told: tuple[str, ...], load_N: float = 1.4) -> dict:
    x, y, ux, uy = data
    lf = "lens_frame_loads" in told
    t0 = time.perf_counter()
    st = invert_displacement(x - centre[0], y - centre[1], ux, uy, np.full(ux.shape, 1e-6),
                             **{**LENS, "normal_force_N": load_N},
                             contact_radius_m=tr.contact.radius_m,
                             friction_force_N=(-tr.friction_force_N, None),
                             friction_force_sd_N=0.003, prior="smooth",
                             correlation_length_m=100e-6, lens_frame_loads=lf,
                             lens_frame_apex_m=(-centre[0], -centre[1]) if lf else None,
                             lens_normal_pressure="lens_normal_pressure" in told)
    out = {"wall_time_s": time.perf_counter() - t0,
           "chi2_per_datum": st.info["chi2_per_datum"]}
    frames = [("material", st.info)] + ([("lens", st.info["lens_frame"])] if lf else [])
    for name, rec in frames:
        g, law = rec["sliding_gradient"], rec["shear_pressure_law"]
        out[name] = {"g": g["gradient"], "g_sd": g["gradient_sd"], "tau0_Pa": g["tau0_Pa"],
                     "slope": law["slope"], "slope_sd": law["slope_sd"],
                     "z_uniform": law["z_uniform"]}
    return out


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--loads", type=float, nargs="+", help="normal loads, N (both effects)")
    args = ap.parse_args(argv)
    rows = []
    both = ("lens_frame_loads", "lens_normal_pressure")
    if args.loads:
        for load in args.loads:
            a = (3 * load * 9.4e-3 / (4 * 2.4e6 / 0.75)) ** (1 / 3)  # Hertz, ν = 0.5
            px = int(np.ceil(3.5 * a / 10e-6 / 16)) * 16
            tr, data, centre = field_of(both, load, (px, px))
            for told in ((), both):
                rows.append({"load_N": load, "contact_radius_m": a, "data": list(both),
                             "told": list(told), **read(tr, data, centre, told, load)})
    else:
        for effects in ((), ("lens_frame_loads",), ("lens_normal_pressure",), both):
            tr, data, centre = field_of(effects)
            for told in sorted({(), effects}):
                rows.append({"data": list(effects), "told": list(told),
                             **read(tr, data, centre, told)})
    out = {"rows": rows,
           "machine": {"machine": platform.machine(), "cpus": os.cpu_count(),
                       "python": platform.python_version(), "date": time.strftime("%Y-%m-%d"),
                       "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}}
    OUT.mkdir(exist_ok=True)
    tag = "_loads" if args.loads else ""
    (OUT / f"lens_effects{tag}.json").write_text(json.dumps(out, indent=1))

    def cell(r: dict | None, key: str) -> str:
        if r is None:
            return "—"
        v, sd = (r["g"], r["g_sd"]) if key == "g" else (r["slope"], r["slope_sd"])
        z = "" if key == "g" else f" (z {r['z_uniform']:.1f})"
        return f"{v:+.4f} ± {sd:.4f}{z}".replace("-", "−")

    load = "| F_N " if args.loads else ""
    print(f"{load}| the data carry | the inversion told | g, per reference area | τ–p slope, "
          "per reference area | g, lens frame | τ–p slope, lens frame |")
    print("| --- " * (6 + bool(args.loads)) + "|")
    for r in rows:
        first = f"| {r['load_N']:g} N " if args.loads else ""
        print(f"{first}| {', '.join(r['data']) or 'neither'} | "
              f"{', '.join(r['told']) or 'nothing'} | "
              f"{cell(r['material'], 'g')} | {cell(r['material'], 'slope')} | "
              f"{cell(r.get('lens'), 'g')} | {cell(r.get('lens'), 'slope')} |")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
