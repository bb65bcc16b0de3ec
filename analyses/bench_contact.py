"""The contact solver against tamaas 2.9 (optional: ``pip install tamaas``) on the same
elastic problems: Hertz at 256²–1024² and one rough surface (an asperity field), tolerance
1e-10; time (median of 3, 1 at 1024²), iterations, error against Hertz in the contact interior
and the largest pressure difference to tamaas (relative to the peak).  Then the viscoelastic
solver's time against the elastic one on the same grid (median of 3, timed just before each
case), at twelve speeds from vτ/a = 1e-4 to 1e4 (every decade, and half-decades where the
loss peak of E∞/E0 = 1000 sits), on 256² and on 128², and on 512² for E∞/E0 = 1000 at the
four speeds around its loss peak.  Last, the hard rough case: caps on a plane (contact on the
caps only, and the rubber reaching the plane) on the SLS with E∞/E0 = 1000 at 0.1 µm/s … 1 mm/s.

Run:  OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=2 python3 analyses/bench_contact.py [--parts ...]
(``--parts elastic viscoelastic rough``, all by default; ``--grids``, ``--speeds`` pick the
viscoelastic runs, ``--repeat K`` alternates each with its elastic solve K times and reports
the median ratio: ``--parts viscoelastic --speeds 3e-4 1e-3 --repeat 7``).
Writes analyses/out/bench_contact.json (the parts run) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.contact.solver import solve_contact
from pipeline.contact.surfaces import asperities, sphere
from pipeline.materials import Prony, elastic
from pipeline.mechanics.hertz import hertz_sphere

OUT = Path(__file__).resolve().parent.parent / "analyses" / "out"
E, NU = 3e6, 0.5


def timed(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, statistics.median(ts)


def against_elastic(label, surface, material, pbar, velocity, E_relaxed, repeat=1):
    """One viscoelastic solve (tol 1e-8) and the elastic one with the relaxed modulus on the
    same surface, timed just before it (median of 3: the shared machine's load drifts).  With
    ``repeat`` > 1 the two alternate that many times; the ratio is the median of the pairs'."""
    def el():
        return solve_contact(surface, elastic(E_relaxed, 0.5), pbar, tol=1e-8)

    def ve():
        return solve_contact(surface, material, pbar, velocity, tol=1e-8)

    if repeat <= 1:
        _, t_el = timed(el, 3)
        sol, t = timed(ve, 1)
        ratio = t / t_el
    else:
        pairs = []
        for _ in range(repeat):
            _, te = timed(el, 1)
            sol, tv = timed(ve, 1)
            pairs.append((te, tv, tv / te))
        t_el, t, ratio = (statistics.median(c) for c in zip(*pairs, strict=True))
    print(f"{label}  {t:6.2f} s = {ratio:5.1f}× elastic  converged {sol.converged}  "
          f"({sol.outer_iterations} set updates, {sol.iterations} GMRES; {sol.solver})",
          flush=True)
    return {"time_s": t, "elastic_time_s": t_el, "ratio": ratio, "repeat": repeat,
            "converged": sol.converged,
            "iterations": sol.iterations, "updates": sol.outer_iterations,
            "solver": sol.solver, "contact_fraction": sol.contact_fraction,
            "warnings": sol.warnings}


def tamaas_solve(surface, pbar, tol):
    import tamaas as tm

    n = surface.x_m.size
    L = surface.window_m
    model = tm.ModelFactory.createModel(tm.model_type.basic_2d, [L, L], [n, n])
    model.E, model.nu = E, NU
    h = np.ascontiguousarray(surface.height_m - surface.height_m.max())
    solver = tm.PolonskyKeerRey(model, h, tol)
    solver.solve(pbar)
    return np.array(model.traction).reshape(n, n).copy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parts", nargs="+", choices=("elastic", "viscoelastic", "rough"),
                        default=["elastic", "viscoelastic", "rough"])
    parser.add_argument("--grids", nargs="+", type=int, default=[256, 128, 512],
                        help="the viscoelastic part's grids")
    parser.add_argument("--speeds", nargs="+", type=float, default=None,
                        help="the viscoelastic part's vτ/a (default: all of each grid's)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="alternate the elastic and viscoelastic solves this many times and "
                             "report the median ratio")
    args = parser.parse_args()
    parts = args.parts
    try:
        import tamaas  # noqa: F401
        have = True
        tm_version = tamaas.__version__
    except ImportError:
        have, tm_version = False, None
        print("tamaas not installed: its columns are skipped", file=sys.stderr)
    rows = []
    L, R = 1e-3, 10e-3
    a = L / 6
    W = 4 * E / (1 - NU**2) * a**3 / (3 * R)
    pbar = W / L**2
    hz = hertz_sphere(W, R, E, NU)
    cases = [(f"Hertz {n}²", sphere(L, n, R), pbar) for n in (256, 512, 1024)]
    cases.append(("asperities 512²", asperities(1e-6, 512, 20e12, 40e-9, 30e-9, 5e-9, seed=1,
                                                caps_only=False), 0.3e6))
    for name, surf, pb in cases if "elastic" in parts else []:
        reps = 1 if surf.x_m.size >= 1024 else 3
        row = {"case": name}
        for method in ("auto", "polonsky-keer"):
            sol, t = timed(lambda m=method, s=surf, p=pb: solve_contact(
                s, elastic(E, NU), p, tol=1e-10, method=m), reps)
            row[method] = {"time_s": t, "iterations": sol.iterations,
                           "solver": sol.solver, "converged": sol.converged}
            if name.startswith("Hertz"):
                X, Y = np.meshgrid(surf.x_m, surf.y_m)
                r = np.hypot(X, Y)
                inner = r < 0.8 * hz.radius_m
                row[method]["hertz_error"] = float(
                    np.max(np.abs(sol.pressure_Pa - hz.pressure(r))[inner]) / hz.peak_pressure_Pa)
            row[method]["pressure"] = sol.pressure_Pa
        if have:
            pt, t = timed(lambda s=surf, p=pb: tamaas_solve(s, p, 1e-10), reps)
            row["tamaas"] = {"time_s": t}
            for method in ("auto", "polonsky-keer"):
                row[method]["max_diff_to_tamaas"] = float(
                    np.max(np.abs(row[method]["pressure"] - pt)) / pt.max())
        for method in ("auto", "polonsky-keer"):
            row[method].pop("pressure")
        rows.append(row)
        line = f"{name:16s} auto {row['auto']['time_s']:6.2f} s ({row['auto']['iterations']} it)"
        line += f"  PK {row['polonsky-keer']['time_s']:6.2f} s"
        line += f" ({row['polonsky-keer']['iterations']} it)"
        if have:
            line += (f"  tamaas {row['tamaas']['time_s']:6.2f} s  speed-up "
                     f"{row['tamaas']['time_s'] / row['auto']['time_s']:.1f}×  "
                     f"|Δp|/p_max {row['auto']['max_diff_to_tamaas']:.1e}")
        if "hertz_error" in row["auto"]:
            line += f"  vs Hertz {row['auto']['hertz_error']:.1e}"
        print(line, flush=True)
    # viscoelastic against elastic on the same sphere (standard linear solid): every speed on
    # 256² and 128², the four around E∞/E0 = 1000's loss peak on 512²
    visco = []
    G0, tau = 1e6, 1e-3
    pb = 4 * 4 * G0 * a**3 / (3 * R) / L**2
    speeds = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 1.0, 10.0, 1e2, 1e3, 1e4)
    grids = [(256, (10, 1000), speeds), (128, (10, 1000), speeds), (512, (1000,), speeds[:4])]
    for n, ratios, vrs in grids if "viscoelastic" in parts else []:
        if n not in args.grids:
            continue
        s = sphere(L, n, R)
        for ratio in ratios:
            m = Prony(G0, (G0 * (ratio - 1),), (tau,))
            for vr in vrs:
                if args.speeds is not None and not any(np.isclose(vr, args.speeds)):
                    continue
                visco.append({"grid": n, "ratio": ratio, "v_tau_over_a": vr,
                              **against_elastic(f"{n}² SLS E∞/E0 = {ratio:4d}  vτ/a = {vr:7.0e}",
                                                s, m, pb, vr * a / tau, 3 * G0, args.repeat)})
    # the hard rough case: silica-like caps on a plane, the stiff SLS, slow to fast sliding
    rough = []
    m = Prony(G0, (G0 * 999,), (tau,))
    for caps_only in (True, False) if "rough" in parts else ():
        s = asperities(1e-6, 256, 30e12, 40e-9, 30e-9, 5e-9, seed=1, caps_only=caps_only)
        for v in (1e-7, 1e-6, 1e-5, 1e-3):
            rough.append({"caps_only": caps_only, "velocity_m_s": v, **against_elastic(
                f"asperities 256² caps_only={caps_only!s:5} SLS 1000  v = {v:5.0e} m/s",
                s, m, 0.3e6, v, 3 * G0)})
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "bench_contact.json").write_text(json.dumps(
        {"machine": platform.platform(), "tamaas": tm_version, "elastic": rows,
         "viscoelastic": visco, "viscoelastic_rough": rough}, indent=2))


if __name__ == "__main__":
    main()
