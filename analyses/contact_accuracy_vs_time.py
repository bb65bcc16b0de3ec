"""What accuracy costs in the contact model: error against wall time over grid sizes.

- Hertz (elastic sphere, a = L/6): max pressure error in the interior against Hertz;
- viscoelastic sphere (standard linear solid, E∞/E0 = 10, vτ/a = 1, at the loss peak):
  τ_v against the finest grid;
- asperity field (default PDMS, 30 µm⁻², v = 1 mm/s, suspended): τ_v against the finest grid.

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/contact_accuracy_vs_time.py
Writes analyses/out/contact_accuracy_vs_time.{png,json}.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline.contact.dissipation import friction  # noqa: E402
from pipeline.contact.solver import Kernel, solve_contact  # noqa: E402
from pipeline.contact.surfaces import asperities, sphere  # noqa: E402
from pipeline.materials import Prony, default_pdms, elastic  # noqa: E402
from pipeline.mechanics.hertz import hertz_sphere  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "analyses" / "out"


def run(make, material, pbar, v, grids, tol=1e-10):
    rows = []
    for n in grids:
        s = make(n)
        t0 = time.perf_counter()
        sol = solve_contact(s, material, pbar, v, tol)
        t = time.perf_counter() - t0
        rows.append({"grid": n, "time_s": t, "converged": sol.converged,
                     "tau_v_Pa": friction(sol, s, Kernel(s, material, v)).tau_v_Pa,
                     "solution": sol, "surface": s})
    return rows


def main() -> None:
    out = {}
    L, R = 1e-3, 10e-3
    a = L / 6
    E = 3e6
    W = 4 * E / 0.75 * a**3 / (3 * R)
    hz = hertz_sphere(W, R, E, 0.5)
    rows = run(lambda n: sphere(L, n, R), elastic(E, 0.5), W / L**2, 0.0,
               (64, 128, 256, 512, 1024))
    for r in rows:
        X, Y = np.meshgrid(r["surface"].x_m, r["surface"].y_m)
        rr = np.hypot(X, Y)
        inner = rr < 0.8 * hz.radius_m
        r["error"] = float(np.max(np.abs(r["solution"].pressure_Pa - hz.pressure(rr))[inner])
                           / hz.peak_pressure_Pa)
    out["hertz"] = rows
    G0, tau = 1e6, 1e-3
    pb = 4 * 4 * G0 * a**3 / (3 * R) / L**2
    rows = run(lambda n: sphere(L, n, R), Prony(G0, (9 * G0,), (tau,)), pb, a / tau,
               (64, 128, 256, 512))
    for r in rows:
        r["error"] = abs(r["tau_v_Pa"] / rows[-1]["tau_v_Pa"] - 1)
    out["viscoelastic sphere"] = rows[:-1]
    rows = run(lambda n: asperities(1e-6, n, 30e12, 38.5e-9, 30e-9, 5e-9, seed=1),
               default_pdms(), 0.3e6, 1e-3, (64, 128, 256, 512))
    for r in rows:
        r["error"] = abs(r["tau_v_Pa"] / rows[-1]["tau_v_Pa"] - 1)
    out["asperity field"] = rows[:-1]
    fig, ax = plt.subplots(figsize=(5.5, 4), constrained_layout=True)
    for name, rs in out.items():
        ax.loglog([r["time_s"] for r in rs], [max(r["error"], 1e-16) for r in rs], "o-",
                  label=name)
        for r in rs:
            ax.annotate(f"{r['grid']}²", (r["time_s"], max(r["error"], 1e-16)), fontsize=6)
        print(name + ": " + ", ".join(f"{r['grid']}² {r['error']:.2g} in {r['time_s']:.2f} s"
                                      for r in rs), flush=True)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("error (Hertz: max |Δp|/p0; others: τ_v against the finest grid)")
    ax.legend(fontsize=7)
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / "contact_accuracy_vs_time.png", dpi=120)
    (OUT / "contact_accuracy_vs_time.json").write_text(json.dumps(
        {k: [{kk: vv for kk, vv in r.items() if kk not in ("solution", "surface")} for r in rs]
         for k, rs in out.items()}, indent=2))


if __name__ == "__main__":
    main()
