"""Which part of the large-strain inversion's error is its mesh's (the seed's uniform contact).

The large-strain field of analyses/large_strain_linear_inversion.py (synthesis mesh a/3) is
inverted by the linear model twice: less the synthesis's own correction Δ (the oracle: it
must give back the linear field's inversion exactly), and less Δ of the *true* loads on the
inversion's mesh (a/2).  What the second loses against the first is what the inversion's
mesh costs, with no outer iteration, map or load representation involved.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/large_strain_mesh_error.py   (~15 min)
Prints the largest |Δ(a/3) − Δ(a/2)| on the field and both inversions' scores.
"""

from __future__ import annotations

import json

import large_strain_linear_inversion as lsi
import numpy as np
from scipy import interpolate

from pipeline.mechanics.hyperelastic import LargeStrainBlock
from pipeline.mechanics.layer import Block
from pipeline.synth import shear_magnitude, simulate_field, traction_field


def main() -> None:
    scene = lsi.scene_for("uniform", True, None, 2.0)
    tr, field, cam, _ = simulate_field(scene)
    truth = traction_field(scene, scene.synth.truth_grid_m, cam.field_m())
    X, Y = truth.x_m, truth.y_m

    def on_truth(u):
        return [interpolate.RectBivariateSpline(field.y_m, field.x_m, u[c])(Y, X)
                for c in range(2)]

    u, d_synth = on_truth(field.total()), on_truth(field.from_large_strain)
    hz, a = tr.contact, tr.contact.radius_m
    model = LargeStrainBlock(Block.of_substrate(scene.substrate),
                             **scene.params("large_strain").mesh(a, "invert"))
    d_inv, _ = model.correction_on_grid(
        X, Y, shear_x=lambda X, Y: -shear_magnitude(scene, X, hz.pressure(np.hypot(X, Y)), a),
        pressure=lambda X, Y: hz.pressure(np.hypot(X, Y)))
    print("largest |Δ(synthesis mesh) − Δ(inversion mesh)|: "
          f"{1e6 * np.abs(d_synth[0] - d_inv[0]).max():.2f} µm in x, "
          f"{1e6 * np.abs(d_synth[1] - d_inv[1]).max():.2f} µm in y", flush=True)
    base = {"x_m": X, "y_m": Y, "shear_x_Pa": truth.shear_x_Pa,
            "pressure_Pa": truth.pressure_Pa, "a_m": a, "friction_force_N": tr.friction_force_N}
    for name, d in (("less the synthesis's own Δ (oracle)", d_synth),
                    ("less Δ of the true loads on the inversion's mesh", d_inv[:2])):
        r = lsi.invert(scene, base | {"ux_m": u[0] - d[0], "uy_m": u[1] - d[1]}, False)
        print(name, json.dumps({k: r[k] for k in ("L2", "force_error", "alpha", "alpha_sd",
                                                  "z_alpha", "lambda_rule")}), flush=True)


if __name__ == "__main__":
    main()
