"""Model versus experiment: τ = τ_a + τ_v against the measured τ̄ across runs.

A comparison file lists finished runs::

    [compare]
    name = "density"
    smooth = "runs/smooth_uniform"              # τ_a: the smooth lens's τ̄ (or a list of
                                                #   runs at several speeds: τ_a(v))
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
as in the seed's figures.  The measured line weighs each run by its own error
(``tau_mean_independent_sd_Pa``); the error common to the runs — the sensor's calibration and
the modulus behind a Hertz area — scales the slope and is added to its sd afterwards.  Paths
are relative to the comparison file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io import AtomicDir, dumps_json, read_toml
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


def _unconverged(solved: list[dict]) -> list[dict]:
    """The contact solves of one row that are not converged: pressure (Pa), seed, why."""
    from pipeline.contact.model import RESOLVED_POINTS

    out = []
    for r in solved:
        if r["converged"]:
            continue
        why = [w for w, bad in (("solver", not r["solver_converged"]),
                                ("friction routes disagree",
                                 not r["error_estimate"]["friction_routes_agree"]),
                                ("contact not resolved", r["contact_points"] < RESOLVED_POINTS))
               if bad]
        out.append({"pressure_Pa": r["mean_pressure_Pa"], "seed": r["placement_seed"],
                    "why": ", ".join(why)})
    return out


def compare(path: str | Path, out_dir: str | Path) -> dict:
    """Run the comparison described in ``path`` into ``out_dir``: compare.json, compare.csv,
    compare.png and the report (report.html, report.md, :mod:`pipeline.report.comparison`)."""
    from pipeline.contact.model import hertz_average, run_contact
    from pipeline.friction import series_errors
    from pipeline.scene import scene_from_dict

    path = Path(path)
    c = read_toml(path, "comparison file").get("compare")
    need = ("smooth", "rough", "densities_per_m2", "contact")
    if not isinstance(c, dict) or any(k not in c for k in need):
        raise InputError(f"{path}: needs [compare] with {', '.join(need)}")
    if not isinstance(c["rough"], list) or not all(isinstance(r, str) for r in c["rough"]):
        raise InputError(f"{path}: [compare] rough must be a list of run folders, e.g. "
                         '["runs/rough_a"]')
    if not isinstance(c["smooth"], str | list):
        raise InputError(f"{path}: [compare] smooth must be a run folder or a list of them")
    dens = c["densities_per_m2"]
    if not isinstance(dens, list) or not all(
            isinstance(d, int | float) and not isinstance(d, bool) and d > 0 for d in dens):
        raise InputError(f"{path}: [compare] densities_per_m2 must be a list of positive "
                         "numbers (particles per m², e.g. 29.5e12)")
    if len(c["rough"]) != len(c["densities_per_m2"]):
        raise InputError(f"{path}: {len(c['rough'])} rough runs but "
                         f"{len(c['densities_per_m2'])} densities")
    placements = c.get("placements", 3)
    if not isinstance(placements, int) or isinstance(placements, bool) or placements < 1:
        raise InputError(f"{path}: [compare] placements must be a whole number ≥ 1, got "
                         f"{placements!r}")
    root = path.parent
    contact_path = (root / c["contact"]).resolve()
    base = read_toml(contact_path, "[compare] contact scene")
    if base.get("surface", {}).get("kind") != "asperities" or "contact" not in base:
        raise InputError(f"{path}: [compare] contact must be a contact-model scene of "
                         f"asperities ([surface] kind = \"asperities\", [contact]); "
                         f"{contact_path.name} is not")
    # τ_a(v): the smooth lens's τ̄ at each of its speeds (one run: the same at every speed)
    smooth_runs = [c["smooth"]] if isinstance(c["smooth"], str) else list(c["smooth"])
    rows, records = [], []  # records: each row's friction.json, for the series' errors
    for run in smooth_runs:
        sm = _friction(root / run)
        records.append(sm)
        v_s = RunLayout(root / run).read_record()["scene"]["sliding"]["velocity_m_s"]
        rows.append({"run": str(run), "density_per_m2": 0.0, "velocity_m_s": float(v_s),
                     "tau_measured_Pa": sm["tau_mean_Pa"], "delta_tau_measured_Pa": 0.0,
                     "tau_measured_sd_Pa": sm["tau_mean_sd_Pa"],
                     "mean_pressure_Pa": sm["normal_force_N"] / sm["area_m2"],
                     "tau_v_Pa": 0.0, "tau_v_error_Pa": 0.0,
                     "tau_model_Pa": sm["tau_mean_Pa"]})
    if len({r["velocity_m_s"] for r in rows}) != len(rows):
        raise InputError(f"{path}: two smooth runs at the same speed; give one per speed")
    tau_a, tau_a_sd = rows[0]["tau_measured_Pa"], rows[0]["tau_measured_sd_Pa"]

    def tau_a_at(v: float) -> tuple[float, bool]:
        """τ_a at speed v: linear in log v between the smooth runs, held beyond them (then
        flagged as extrapolated)."""
        vs = np.array([r["velocity_m_s"] for r in rows[:len(smooth_runs)]])
        ts = np.array([r["tau_measured_Pa"] for r in rows[:len(smooth_runs)]])
        order = np.argsort(vs)
        inside = bool(vs.min() <= v <= vs.max())
        if vs.size == 1:
            return float(ts[0]), v != vs[0]
        return float(np.interp(np.log(v), np.log(vs[order]), ts[order])), not inside

    for run, phi in zip(c["rough"], c["densities_per_m2"], strict=True):
        fr = _friction(root / run)
        records.append(fr)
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
                seed = int(base["scene"].get("seed", 0)) + k
                data.setdefault("scene", {})["seed"] = seed
                rec = run_contact(scene_from_dict(data, contact_path)).record
                solved.append({**rec, "placement_seed": seed})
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
                     "tau_a_Pa": tau_a_at(v)[0], "tau_a_extrapolated": tau_a_at(v)[1],
                     "delta_tau_measured_Pa": fr["tau_mean_Pa"] - tau_a_at(v)[0],
                     "tau_v_Pa": tv, "tau_v_error_Pa": err,
                     "tau_v_placement_sem_Pa": sem, "tau_v_grid_error_Pa": grid,
                     "placements": placements,
                     "tau_v_at_mean_pressure_Pa": at_mean,
                     "hertz_nodes_Pa": [p for p, _ in points],
                     "realised_density_per_m2": solved[-1]["surface"]["density_per_m2"],
                     "suspended_state_valid": all(r.get("suspended_state_valid") is not False
                                                  for r in solved),
                     "tau_model_Pa": tau_a_at(v)[0] + tv,
                     "contact_converged": all(r["converged"] for r in solved),
                     "contact_unconverged": _unconverged(solved)})
    # the density slope is taken over runs at the smooth run's speed when speeds differ
    same = [i for i, r in enumerate(rows) if r["velocity_m_s"] == rows[0]["velocity_m_s"]]
    if len(same) < 2:
        same = list(range(len(rows)))
    rows_s = [rows[i] for i in same]
    phi = [r["density_per_m2"] for r in rows_s]
    # weighed by each run's own error; the part common to the runs (calibration, modulus)
    # scales the slope as a whole and is added after (pipeline.friction.series_errors)
    tau_e, common = series_errors([records[i] for i in same])
    s_exp, s_fit_sd = _slope(phi, tau_e[:, 0], tau_e[:, 2])
    s_exp_sd = float(np.hypot(s_fit_sd, common * s_exp))
    s_mod, s_mod_sd = _slope(phi, [r["tau_model_Pa"] for r in rows_s],
                             [max(r["tau_v_error_Pa"], 1e-6 * abs(r["tau_model_Pa"]))
                              for r in rows_s])
    summary = {"name": c.get("name", path.stem), "tau_a_Pa": tau_a, "tau_a_sd_Pa": tau_a_sd,
               "slope_measured_N": s_exp, "slope_measured_sd_N": s_exp_sd,
               "measured_common_relative_sd": common,
               "slope_model_N": s_mod, "slope_model_sd_N": s_mod_sd,
               "ratio_model_to_measured": s_mod / s_exp if s_exp else None, "rows": rows}
    import pandas as pd

    from pipeline.report.comparison import write_comparison_report

    with AtomicDir(out_dir) as tmp:
        pd.DataFrame(rows).to_csv(tmp.path("compare.csv"), index=False)
        tmp.path("compare.json").write_text(dumps_json(summary), encoding="utf-8")
        write_comparison_report(summary, len(smooth_runs), tmp.path, str(path))
    return summary


__all__ = ["compare"]
