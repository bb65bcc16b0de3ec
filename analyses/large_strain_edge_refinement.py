"""Does refining the mesh about the contact's edge take the τ–p slope's bias off? (issue 17)

At the seed's uniform contact (analyses/large_strain_linear_inversion.py's scene) the
large-strain inversion's slope α came out 12.6 sd from zero, and that bias was traced to the
inversion mesh's error in Δ near the contact's edge (this script with SYNTH_HALVINGS = 0:
both meshes unrefined about the edge).
Here the synthesis meshes a/3 with its cells halved ``SYNTH_HALVINGS`` times about the edge
(:func:`pipeline.mechanics.hyperelastic.refine_at_edge`), and the field less Δ of the *true*
loads on the inversion's mesh — a/2, halved 0, 1, … times about the edge — is inverted by the
linear model: what each inversion mesh loses against the synthesis's own Δ (the oracle, which
gives back the linear field's numbers) is that mesh's error, with no outer iteration involved.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/large_strain_edge_refinement.py [SYNTH_HALVINGS]
      (default 2: ~45 min on a 2-core machine, the synthesis ~25 of them)
Writes analyses/out/large_strain_edge_refinement.json and prints a table.
"""

from __future__ import annotations

import json
import platform
import sys
import time

import large_strain_linear_inversion as lsi
import numpy as np
from bench_inversion import OUT
from scipy import interpolate

from pipeline.effects import LargeStrain
from pipeline.mechanics.hyperelastic import LargeStrainBlock
from pipeline.mechanics.layer import Block
from pipeline.scene import scene_from_dict
from pipeline.synth import shear_magnitude, simulate_field, traction_field


def with_halvings(scene, n: int):
    """The scene with ``[effect.large_strain] edge_halvings = n``."""
    d = scene.to_dict()
    d.pop("path", None)
    d["effect"]["large_strain"]["edge_halvings"] = n
    return scene_from_dict(d)


def main() -> None:
    synth_halvings = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    inversion_halvings = range(synth_halvings + 1)
    scene = with_halvings(lsi.scene_for("uniform", True, None, 2.0), synth_halvings)
    t0 = time.perf_counter()
    tr, field, cam, _ = simulate_field(scene)
    synth_s = time.perf_counter() - t0
    print(f"synthesis: {json.dumps(field.large_strain)} in {synth_s:.0f} s", flush=True)
    truth = traction_field(scene, scene.synth.truth_grid_m, cam.field_m())
    X, Y = truth.x_m, truth.y_m

    def on_truth(u):
        return [interpolate.RectBivariateSpline(field.y_m, field.x_m, u[c])(Y, X)
                for c in range(2)]

    u, d_synth = on_truth(field.total()), on_truth(field.from_large_strain)
    hz, a = tr.contact, tr.contact.radius_m
    base = {"x_m": X, "y_m": Y, "shear_x_Pa": truth.shear_x_Pa,
            "pressure_Pa": truth.pressure_Pa, "a_m": a, "friction_force_N": tr.friction_force_N}
    XX, YY = np.meshgrid(X, Y)
    edge = np.abs(np.hypot(XX, YY) - a) < 0.5 * a
    keys = ("L2", "force_error", "alpha", "alpha_sd", "z_alpha", "lambda_rule")
    rows = [{"inversion_mesh": "the synthesis's own Δ (oracle)"}
            | {k: lsi.invert(scene, base | {"ux_m": u[0] - d_synth[0],
                                            "uy_m": u[1] - d_synth[1]}, False)[k]
               for k in keys}]
    print(json.dumps(rows[-1]), flush=True)
    for n in inversion_halvings:
        mesh = LargeStrain(edge_halvings=n).mesh(a, "invert")
        t1 = time.perf_counter()
        model = LargeStrainBlock(Block.of_substrate(scene.substrate), **mesh)
        d_inv, _ = model.correction_on_grid(
            X, Y, shear_x=lambda X, Y: -shear_magnitude(scene, X, hz.pressure(np.hypot(X, Y)),
                                                        a),
            pressure=lambda X, Y: hz.pressure(np.hypot(X, Y)))
        fe_s = time.perf_counter() - t1
        diff = d_synth[0] - d_inv[0]
        r = lsi.invert(scene, base | {"ux_m": u[0] - d_inv[0], "uy_m": u[1] - d_inv[1]}, False)
        rows.append({"inversion_mesh": f"a/2, halved {n}× at the edge", "dofs": model.dofs,
                     "fe_s": fe_s, "max_diff_edge_um": 1e6 * float(np.abs(diff[edge]).max()),
                     "rms_diff_edge_um": 1e6 * float(np.sqrt(np.mean(diff[edge] ** 2)))}
                    | {k: r[k] for k in keys})
        print(json.dumps(rows[-1]), flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "large_strain_edge_refinement.json").write_text(json.dumps(
        {"machine": platform.platform(), "synth_halvings": synth_halvings,
         "synthesis": field.large_strain, "synth_s": synth_s, "rows": rows}, indent=2) + "\n")
    print("\n| Δ taken off | unknowns | FE time | max / rms |Δ − Δ_synth| within a/2 of the edge "
          "| L2 | force | α ± sd | z(α) | λ rule |\n" + "| --- " * 9 + "|")
    for r in rows:
        fe = (f"{r['dofs']} | {r['fe_s']:.0f} s | {r['max_diff_edge_um']:.2f} / "
              f"{r['rms_diff_edge_um']:.2f} µm" if "dofs" in r else "— | — | 0")
        print(f"| {r['inversion_mesh']} | {fe} | {r['L2']:.3f} | "
              f"{100 * r['force_error']:+.2f} % | {r['alpha']:.4f} ± {r['alpha_sd']:.4f} | "
              f"{r['z_alpha']:+.1f} | {r['lambda_rule']} |")


if __name__ == "__main__":
    main()
