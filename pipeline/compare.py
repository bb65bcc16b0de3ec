"""Model versus experiment: τ = τ_a + τ_v against the measured τ̄ across runs.

A comparison file lists finished runs::

    [compare]
    name = "density"
    smooth = "runs/smooth_uniform"              # τ_a: the smooth lens's τ̄
    rough = ["runs/rough_a", "runs/rough_b"]     # lenses with particles
    densities_per_m2 = [7.3e12, 29.5e12]         # their particle densities
    contact = "contact_asperities.toml"          # the asperity model (caps, material, window)
    placements = 3                               # random cap placements a point (optional)

For every rough run the contact model is solved at that run's particle density and its
sliding speed, at the pressures of a Hertz distribution whose mean is the one measured in it
(F_N / A from its friction stage; :func:`~pipeline.contact.model.hertz_average`, 4 solves),
giving τ_v averaged over the lens contact — with τ_v at the mean pressure beside it, the
realised density and whether the suspended state held.  Each point is solved for
``placements`` random placements of the caps (seeds ``seed``, ``seed`` + 1, …): τ_v is their
mean, and its uncertainty combines their standard error with the grid's error estimate.  The
model's τ = τ_a + τ_v is set beside the run's τ̄ = F_T/A, and Δτ = τ̄ − τ_a (the measured
viscoelastic part) beside τ_v, and the slopes dτ/dφ of experiment
and model (straight lines through the smooth lens at φ = 0 and the rough runs) are compared,
as in the seed's figures.  Paths are relative to the comparison file.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io import AtomicDir, dumps_json
from pipeline.layout import RunLayout


def _friction(run: Path) -> dict:
    f = RunLayout(run).file("friction", "friction.json")
    if not f.is_file():
        raise InputError(f"{run}: no friction/friction.json: run the scene first "
                         "(`friction-pipeline run SCENE --out RUN`)")
    return json.loads(f.read_text(encoding="utf-8"))


def _slope(phi, tau, sd):
    """Weighted straight line τ = τ_a + s φ; returns (s, sd(s))."""
    phi, tau, sd = (np.asarray(v, float) for v in (phi, tau, sd))
    w = 1.0 / np.maximum(sd, 1e-300) ** 2
    A = np.column_stack([np.ones_like(phi), phi])
    cov = np.linalg.inv(A.T @ (w[:, None] * A))
    coef = cov @ (A.T @ (w * tau))
    return float(coef[1]), float(np.sqrt(cov[1, 1]))


def compare(path: str | Path, out_dir: str | Path) -> dict:
    """Run the comparison described in ``path`` into ``out_dir`` (compare.json, compare.csv,
    compare.png)."""
    from pipeline.contact.model import hertz_average, run_contact
    from pipeline.scene import scene_from_dict

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: comparison file not found")
    c = tomllib.loads(path.read_text(encoding="utf-8")).get("compare")
    need = ("smooth", "rough", "densities_per_m2", "contact")
    if not isinstance(c, dict) or any(k not in c for k in need):
        raise InputError(f"{path}: needs [compare] with {', '.join(need)}")
    if len(c["rough"]) != len(c["densities_per_m2"]):
        raise InputError(f"{path}: {len(c['rough'])} rough runs but "
                         f"{len(c['densities_per_m2'])} densities")
    placements = c.get("placements", 3)
    if not isinstance(placements, int) or isinstance(placements, bool) or placements < 1:
        raise InputError(f"{path}: [compare] placements must be a whole number ≥ 1, got "
                         f"{placements!r}")
    root = path.parent
    smooth = _friction(root / c["smooth"])
    tau_a, tau_a_sd = smooth["tau_mean_Pa"], smooth["tau_mean_sd_Pa"]
    contact_path = (root / c["contact"]).resolve()
    base = tomllib.loads(contact_path.read_text(encoding="utf-8"))
    v_smooth = RunLayout(root / c["smooth"]).read_record()["scene"]["sliding"]["velocity_m_s"]
    rows = [{"run": str(c["smooth"]), "density_per_m2": 0.0, "velocity_m_s": float(v_smooth),
             "tau_measured_Pa": tau_a, "delta_tau_measured_Pa": 0.0,
             "tau_measured_sd_Pa": tau_a_sd, "mean_pressure_Pa": smooth["normal_force_N"]
             / smooth["area_m2"], "tau_v_Pa": 0.0, "tau_v_error_Pa": 0.0,
             "tau_model_Pa": tau_a}]
    for run, phi in zip(c["rough"], c["densities_per_m2"], strict=True):
        fr = _friction(root / run)
        p_mean = fr["normal_force_N"] / fr["area_m2"]
        v = RunLayout(root / run).read_record()["scene"]["sliding"]["velocity_m_s"]
        solved: list[dict] = []

        def tau_v(p, phi=phi, v=v, solved=solved):
            """τ_v at pressure p, the mean over the placements; their records kept."""
            taus = []
            for k in range(placements):
                data = json.loads(json.dumps(base))
                data["surface"]["density_per_m2"] = float(phi)
                data["contact"]["mean_pressure_Pa"] = float(p)
                data["sliding"]["velocity_m_s"] = float(v)  # the run's own speed
                data.setdefault("scene", {})["seed"] = int(base["scene"].get("seed", 0)) + k
                rec = run_contact(scene_from_dict(data, contact_path)).record
                solved.append(rec)
                taus.append(rec["tau_v_Pa"])
            return float(np.mean(taus))

        # the lens presses with a Hertz distribution, not its mean: τ_v is averaged over it
        tv, points = hertz_average(tau_v, p_mean)
        nodes = [solved[i * placements:(i + 1) * placements] for i in range(len(points))]
        at_mean = tau_v(p_mean)
        # the placements' spread (standard error of their mean) and the grid's error, each
        # weighted as the nodes are, added in quadrature
        per_node = [[r["tau_v_Pa"] for r in recs] for recs in nodes]
        sem = sum(w * (float(np.std(t, ddof=1)) / np.sqrt(len(t)) if len(t) > 1 else 0.0)
                  for (_, w), t in zip(points, per_node, strict=True))
        grid = sum(w * float(np.mean([r["error_estimate"]["tau_v_Pa"] for r in recs]))
                   for (_, w), recs in zip(points, nodes, strict=True))
        err = float(np.hypot(sem, grid))
        rows.append({"run": str(run), "density_per_m2": float(phi), "velocity_m_s": float(v),
                     "tau_measured_Pa": fr["tau_mean_Pa"],
                     "tau_measured_sd_Pa": fr["tau_mean_sd_Pa"], "mean_pressure_Pa": p_mean,
                     "delta_tau_measured_Pa": fr["tau_mean_Pa"] - tau_a,
                     "tau_v_Pa": tv, "tau_v_error_Pa": err,
                     "tau_v_placement_sem_Pa": sem, "tau_v_grid_error_Pa": grid,
                     "placements": placements,
                     "tau_v_at_mean_pressure_Pa": at_mean,
                     "hertz_nodes_Pa": [p for p, _ in points],
                     "realised_density_per_m2": solved[-1]["surface"]["density_per_m2"],
                     "suspended_state_valid": all(r.get("suspended_state_valid") is not False
                                                  for r in solved),
                     "tau_model_Pa": tau_a + tv,
                     "contact_converged": all(r["converged"] for r in solved)})
    # the density slope is taken over runs at the smooth run's speed when speeds differ
    same = [i for i, r in enumerate(rows) if r["velocity_m_s"] == rows[0]["velocity_m_s"]]
    if len(same) < 2:
        same = list(range(len(rows)))
    rows_s = [rows[i] for i in same]
    phi = [r["density_per_m2"] for r in rows_s]
    s_exp, s_exp_sd = _slope(phi, [r["tau_measured_Pa"] for r in rows_s],
                             [r["tau_measured_sd_Pa"] for r in rows_s])
    s_mod, s_mod_sd = _slope(phi, [r["tau_model_Pa"] for r in rows_s],
                             [max(r["tau_v_error_Pa"], 1e-6 * abs(r["tau_model_Pa"]))
                              for r in rows_s])
    summary = {"name": c.get("name", path.stem), "tau_a_Pa": tau_a, "tau_a_sd_Pa": tau_a_sd,
               "slope_measured_N": s_exp, "slope_measured_sd_N": s_exp_sd,
               "slope_model_N": s_mod, "slope_model_sd_N": s_mod_sd,
               "ratio_model_to_measured": s_mod / s_exp if s_exp else None, "rows": rows}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    speeds = [r["velocity_m_s"] for r in rows]
    by_speed = len(set(speeds[1:])) > 1
    fig, axes = plt.subplots(1, 2 if by_speed else 1, figsize=(11 if by_speed else 5.5, 4),
                             constrained_layout=True, squeeze=False)
    ax = axes[0][0]
    x = np.array(phi) / 1e12
    ax.errorbar(x, [r["tau_measured_Pa"] / 1e6 for r in rows_s],
                yerr=[2 * r["tau_measured_sd_Pa"] / 1e6 for r in rows_s], fmt="o",
                label=f"measured τ̄ (slope {s_exp:.3g} ± {s_exp_sd:.2g} N)")
    ax.plot(x, [r["tau_model_Pa"] / 1e6 for r in rows_s], "s--",
            label=f"τ_a + τ_v model (slope {s_mod:.3g} N)")
    ax.set_xlabel("particle density (µm⁻²)")
    ax.set_ylabel("shear stress (MPa)")
    ax.legend(fontsize=7)
    if by_speed:  # rough runs at several speeds: τ̄(v) and the model's τ(v)
        b = axes[0][1]
        rr = rows[1:]
        b.errorbar(speeds[1:], [r["tau_measured_Pa"] / 1e6 for r in rr],
                   yerr=[2 * r["tau_measured_sd_Pa"] / 1e6 for r in rr], fmt="o",
                   label="measured τ̄")
        b.plot(speeds[1:], [r["tau_model_Pa"] / 1e6 for r in rr], "s--", label="τ_a + τ_v")
        b.set_xscale("log")
        b.set_xlabel("sliding speed (m/s)")
        b.set_ylabel("shear stress (MPa)")
        b.legend(fontsize=7)
    with AtomicDir(out_dir) as tmp:
        fig.savefig(tmp.path("compare.png"), dpi=110)
        pd.DataFrame(rows).to_csv(tmp.path("compare.csv"), index=False)
        tmp.path("compare.json").write_text(dumps_json(summary), encoding="utf-8")
    plt.close(fig)
    return summary


__all__ = ["compare"]
