"""The seed paper's model figures, one command: ``friction-pipeline seed-figures``.

Nguyen et al.'s §4 computes the viscoelastic friction τ_v of silica caps on PDMS; this module
recomputes each of its model figures with this project's solver and sets the paper's numbers
beside the project's (docs/physics.md §6):

1. the suspended state (contact on the caps only) at φ = 10, 30, 60 µm⁻²: τ_v against the mean
   pressure with power-law fits and their 95 % intervals over the *valid* points (a point
   whose rubber sinks through the base plane is not the suspended state: drawn hollow, left
   out), the scaling's 4/3 drawn, and a contact map of one point as an inset;
2. partial contact (the rubber may reach the plane): τ_v against φ, its slope against the
   paper's 5e-8 N and the scaling's G″(v/R)R²;
3. τ_v/φ against the caps' height at a fixed R and against h/R at the paper's fixed base
   diameter (38.5 nm), in partial contact.

Each figure states its preset, placements and wall time.  The experimental figures (the
paper's Figs. 3-5 from series of synthetic experiments through the image pipeline) are drawn by
:mod:`pipeline.seed_experiments` into the same folder and table; with both, the
partial-contact figure carries the experiment's τ̄(φ) − τ̄(0) beside the model, as the paper's
Fig. 8 does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.contact.dissipation import friction, power_law
from pipeline.contact.model import contact_areas
from pipeline.contact.operators import Kernel
from pipeline.contact.solver import solve_contact
from pipeline.contact.surfaces import asperities, cap_radius
from pipeline.materials import Prony, default_pdms
from pipeline.presets import PRESETS

#: The seed's caps as its text gives them, and the project's shipped scene.
GEOMETRIES = {"paper": (38.5e-9, 55e-9, 10e-9), "shipped": (38.5e-9, 30e-9, 5e-9)}
#: What the seed reports (docs/physics.md §6).
PAPER = {"exponent_p": 1.43, "exponent_phi": -0.4, "partial_slope_N": 5e-8,
         "scaling_slope_N": 4e-9, "scaling_exponent_p": 4 / 3, "scaling_exponent_phi": -1 / 3}


@dataclass(frozen=True)
class Study:
    """The model the figures are computed with.

    Attributes
    ----------
    material
        The rubber.
    cap_radius_m, height_m, height_sd_m
        The caps (R, mean height above the plane and its sd).
    preset
        Grid and tolerance (:data:`pipeline.presets.PRESETS`).
    placements
        Random placements of the caps a point (their mean is the point, their standard error
        its error bar).
    velocity_m_s, window_m
        Sliding speed and the periodic window's side.
    """

    material: Prony = field(default_factory=default_pdms)
    cap_radius_m: float = 38.5e-9
    height_m: float = 55e-9
    height_sd_m: float = 10e-9
    preset: str = "standard"
    placements: int = 3
    velocity_m_s: float = 1e-3
    window_m: float = 1e-6

    @property
    def grid(self) -> tuple[int, float]:
        p = PRESETS[self.preset]
        return p.contact_grid, p.contact_tol

    def point(self, density: float, pressure: float, caps_only: bool = True,
              height: float | None = None, base: float | None = None,
              keep_map: bool = False) -> dict[str, Any]:
        """τ_v over the placements at one (φ, p): mean, standard error, whether every
        placement converged and kept the state asked for, and (``keep_map``) the first
        placement's pressure map."""
        n, tol = self.grid
        h = self.height_m if height is None else height
        sd = self.height_sd_m if height is None else 0.0
        taus, ok, valid, first = [], True, True, None
        for seed in range(1, self.placements + 1):
            s = asperities(self.window_m, n, density, None if base else self.cap_radius_m, h,
                           sd, seed=seed, caps_only=caps_only, base_radius_m=base)
            sol = solve_contact(s, self.material, pressure, self.velocity_m_s, tol)
            taus.append(friction(sol, s, Kernel(s, self.material, self.velocity_m_s)).tau_v_Pa)
            sink = contact_areas(s, sol).get("max_base_penetration_m", 0.0)
            ok &= sol.converged
            valid &= sink <= 10 * tol * float(np.ptp(s.height_m))
            if keep_map and first is None:
                first = (s.x_m, sol.pressure_Pa)
        t = np.array(taus)
        return {"tau_v_Pa": float(t.mean()),
                "sem_Pa": float(t.std(ddof=1) / math.sqrt(t.size)) if t.size > 1 else 0.0,
                "converged": bool(ok), "valid": bool(valid), "map": first}


def suspended(study: Study, pressures=(0.05e6, 0.1e6, 0.2e6, 0.3e6, 0.5e6),
              densities=(10e12, 30e12, 60e12)) -> dict[str, Any]:
    """Figure 1's numbers: τ_v(p) at each φ, fits over the valid points, φ-exponents."""
    t0 = time.perf_counter()
    table, inset = {}, None
    for phi in densities:
        pts = [study.point(phi, p, keep_map=(phi == densities[1] and i == 0))
               for i, p in enumerate(pressures)]
        if inset is None and pts[0]["map"] is not None:
            inset = pts[0]["map"]
        ok = np.array([q["valid"] for q in pts])
        taus = np.array([q["tau_v_Pa"] for q in pts])
        fit = power_law(np.array(pressures)[ok], taus[ok]) if ok.sum() >= 3 else None
        table[f"{phi / 1e12:g}"] = {
            "tau_v_Pa": taus.tolist(), "sem_Pa": [q["sem_Pa"] for q in pts],
            "valid": ok.tolist(), "converged": all(q["converged"] for q in pts),
            "exponent_p": fit.exponent if fit else None,
            "exponent_p_ci95": list(fit.exponent_ci95) if fit else None}
    ex_phi = []
    for i in range(len(pressures)):
        col = [table[f"{d / 1e12:g}"] for d in densities]
        if all(c["valid"][i] for c in col):
            f = power_law(np.array(densities), np.array([c["tau_v_Pa"][i] for c in col]))
            ex_phi.append({"pressure_Pa": pressures[i], "exponent": f.exponent,
                           "ci95": list(f.exponent_ci95)})
    return {"pressures_Pa": list(pressures), "densities_per_m2": list(densities),
            "table": table, "exponent_phi": ex_phi, "inset": inset,
            "wall_time_s": time.perf_counter() - t0}


def partial(study: Study, densities=(5e12, 10e12, 20e12, 30e12),
            pressure: float = 0.3e6) -> dict[str, Any]:
    """Figure 2's numbers: τ_v(φ) in partial contact, its slope, the scaling's."""
    t0 = time.perf_counter()
    pts = [study.point(phi, pressure, caps_only=False) for phi in densities]
    taus = np.array([q["tau_v_Pa"] for q in pts])
    slope, intercept = np.polyfit(np.array(densities), taus, 1)
    R = study.cap_radius_m
    loss = float(study.material.shear_modulus(study.velocity_m_s / R).imag)
    return {"densities_per_m2": list(densities), "pressure_Pa": pressure,
            "tau_v_Pa": taus.tolist(), "sem_Pa": [q["sem_Pa"] for q in pts],
            "slope_N": float(slope), "intercept_Pa": float(intercept),
            "scaling_slope_N": loss * R * R, "loss_modulus_at_v_over_R_Pa": loss,
            "wall_time_s": time.perf_counter() - t0}


def heights(study: Study, density: float = 30e12, pressure: float = 0.3e6,
            fixed_R=(15e-9, 20e-9, 30e-9, 38.5e-9),
            base_diameter_m: float = 38.5e-9,
            fixed_base=(4e-9, 8e-9, 12e-9, 16e-9, 19.25e-9)) -> dict[str, Any]:
    """Figure 3's numbers, in partial contact: τ_v/φ against h at a fixed R, and against h/R
    at a fixed base diameter (R from h)."""
    t0 = time.perf_counter()
    per_R = [study.point(density, pressure, caps_only=False, height=h)["tau_v_Pa"] / density
             for h in fixed_R]
    b = base_diameter_m / 2
    per_b = [study.point(density, pressure, caps_only=False, height=h, base=b)["tau_v_Pa"]
             / density for h in fixed_base]
    return {"density_per_m2": density, "pressure_Pa": pressure,
            "fixed_R": {"height_m": list(fixed_R),
                        "h_over_R": [h / study.cap_radius_m for h in fixed_R],
                        "tau_v_per_density_N": per_R},
            "fixed_base": {"base_diameter_m": base_diameter_m, "height_m": list(fixed_base),
                           "h_over_R": [float(h / cap_radius(b, h)) for h in fixed_base],
                           "tau_v_per_density_N": per_b},
            "wall_time_s": time.perf_counter() - t0}


def verdicts(sus: dict, par: dict, hei: dict) -> list[dict[str, Any]]:
    """The paper's numbers beside the project's, with a verdict for each."""
    rows = []
    fits = [(k, v["exponent_p"], v["exponent_p_ci95"]) for k, v in sus["table"].items()
            if v["exponent_p"] is not None]
    n_valid = sum(sum(v["valid"]) for v in sus["table"].values())
    n_all = len(sus["pressures_Pa"]) * len(sus["densities_per_m2"])
    if fits:
        txt = "; ".join(f"{e:.2f} [{c[0]:.2f}, {c[1]:.2f}] at {k} µm⁻²" for k, e, c in fits)
        inside = any(c[0] <= PAPER["exponent_p"] <= c[1] for _, _, c in fits)
        rows.append({"quantity": "suspended: exponent of τ_v in p", "paper": 1.43,
                     "project": txt, "verdict": ("agrees within the 95 % interval" if inside
                                                 else "differs beyond the 95 % interval")})
    else:
        rows.append({"quantity": "suspended: exponent of τ_v in p", "paper": 1.43,
                     "project": f"not fittable: {n_valid} of {n_all} points valid",
                     "verdict": "the suspended state does not hold at the paper's pressures"})
    if sus["exponent_phi"]:
        e = sus["exponent_phi"][0]
        rows.append({"quantity": "suspended: exponent of τ_v in φ", "paper": -0.4,
                     "project": f"{e['exponent']:.2f} [{e['ci95'][0]:.2f}, {e['ci95'][1]:.2f}] "
                                f"at {e['pressure_Pa'] / 1e6:g} MPa",
                     "verdict": ("agrees within the 95 % interval"
                                 if e["ci95"][0] <= -0.4 <= e["ci95"][1] else
                                 "differs beyond the 95 % interval")})
    ratio = PAPER["partial_slope_N"] / par["slope_N"] if par["slope_N"] > 0 else math.inf
    rows.append({"quantity": "partial contact: dτ_v/dφ (N)", "paper": 5e-8,
                 "project": f"{par['slope_N']:.3g}",
                 "verdict": f"the paper's is {ratio:.0f}× larger" if ratio > 2 else "agrees"})
    rows.append({"quantity": "scaling G″(v/R)R² (N)", "paper": 4e-9,
                 "project": f"{par['scaling_slope_N']:.3g} (G″(v/R) = "
                            f"{par['loss_modulus_at_v_over_R_Pa']:.3g} Pa)",
                 "verdict": f"the paper's G″(v/R) = 2.7 MPa is "
                            f"{2.7e6 / par['loss_modulus_at_v_over_R_Pa']:.0f}× this rubber's"})
    fb = hei["fixed_base"]["tau_v_per_density_N"]
    rising = all(b > a for a, b in zip(fb, fb[1:], strict=False))
    rows.append({"quantity": "τ_v/φ against h/R at a fixed base", "paper": "rises",
                 "project": " → ".join(f"{v:.2g}" for v in fb) + " N",
                 "verdict": "agrees: rises to the hemisphere" if rising else
                            "differs: not monotonic"})
    return rows


def write_seed_figures(out_dir: str | Path, study: Study | None,
                       experiments: dict[str, dict] | None = None) -> dict[str, Any]:
    """Compute the model studies (``study``) and draw the experimental series (``experiments``,
    from :func:`pipeline.seed_experiments.run_series`), either or both, and write their
    figures, ``seed.json`` and ``seed.md`` (the paper → project → verdict table) into
    ``out_dir``, atomically.

    Model figures: ``seed_suspended.png``, ``seed_partial.png`` (with the series' Δτ(φ) where
    both are drawn), ``seed_height.png``; experimental ones: ``seed_exp_density.png``,
    ``seed_exp_profiles.png``, ``seed_exp_velocity.png``.  With both, the series are
    compared with the model in partial contact (:func:`pipeline.seed_experiments.
    compare_with_model`, into ``out_dir/compare``).
    """
    from pipeline import seed_experiments as sx
    from pipeline.io import AtomicDir, dumps_json

    if study is None and experiments is None:
        raise ValueError("nothing to draw: give a study, experiments or both")
    t0 = time.perf_counter()
    result: dict[str, Any] = {"verdicts": []}
    md_head, times = [], []
    exp = sx.studies(experiments) if experiments is not None else None
    with AtomicDir(out_dir) as tmp:
        if study is not None:
            sus, par, hei = suspended(study), partial(study), heights(study)
            label = _draw_model(Path(tmp.path("")), study, sus, par, hei,
                                exp[0] if exp else None)
            n, tol = study.grid
            result.update({"study": {"preset": study.preset, "grid": n, "tolerance": tol,
                                     "placements": study.placements,
                                     "cap_radius_m": study.cap_radius_m,
                                     "height_m": study.height_m,
                                     "height_sd_m": study.height_sd_m,
                                     "material": study.material.to_dict()},
                           "suspended": {k: v for k, v in sus.items() if k != "inset"},
                           "partial": par, "height": hei})
            result["verdicts"] += verdicts(sus, par, hei)
            md_head.append(label.replace("\n", " "))
            times.append(f"suspended {sus['wall_time_s']:.0f} s, partial "
                         f"{par['wall_time_s']:.0f} s, heights {hei['wall_time_s']:.0f} s")
        if exp is not None:
            den, load, vel = exp
            preset = next(iter(experiments.values()))["points"][0]["data"]["scene"]["preset"]
            sx.draw(Path(tmp.path("")), den, load, vel, experiments, preset,
                    result.get("partial"))
            slope = result["partial"]["slope_N"] if "partial" in result else None
            result["verdicts"] += sx.verdicts(den, load, vel, slope)
            if study is not None:
                cmp = sx.compare_with_model(experiments, study, Path(out_dir) / "compare")
                result["comparison"] = {k: v for k, v in cmp.items() if k != "rows"}
                result["verdicts"] += sx.comparison_verdicts(cmp)
                times.append(f"comparison {cmp['wall_time_s']:.0f} s")
            result["experiments"] = {
                "preset": preset, "label": sx.TRUTH_LABEL, "density": den, "load": load,
                "velocity": vel,
                "series_time_s": {k: v["points_time_s"] for k, v in experiments.items()}}
            md_head.append(f"Experimental series at preset {preset} ({sx.TRUTH_LABEL}).")
            times.append(", ".join(f"{k} series {v['points_time_s']:.0f} s of runs"
                                   for k, v in experiments.items()))
        result["wall_time_s"] = time.perf_counter() - t0
        tmp.path("seed.json").write_text(dumps_json(result), encoding="utf-8")
        md = ["# The seed's figures with this project's solver and pipeline", ""]
        for h in md_head:
            md += [h, ""]
        md += ["| quantity | paper | this project | verdict |", "| --- | --- | --- | --- |"]
        md += [f"| {r['quantity']} | {r['paper']} | {r['project']} | {r['verdict']} |"
               for r in result["verdicts"]]
        md += ["", "Wall time: " + "; ".join(times) + ".", ""]
        tmp.path("seed.md").write_text("\n".join(md), encoding="utf-8")
    return result


def _draw_model(out: Path, study: Study, sus: dict, par: dict, hei: dict,
                den: dict | None) -> str:
    """The three model figures; ``den`` (the density series) adds the measured Δτ(φ) to the
    partial-contact figure.  Returns the figures' common label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, tol = study.grid
    label = (f"preset {study.preset} ({n}², tol {tol:g}), {study.placements} placements a "
             f"point,\ncaps R = {study.cap_radius_m * 1e9:.1f} nm, h = "
             f"{study.height_m * 1e9:.0f} ± {study.height_sd_m * 1e9:.0f} nm")
    fig, ax = plt.subplots(figsize=(5.5, 4.2), constrained_layout=True)
    p = np.array(sus["pressures_Pa"])
    for k, v in sus["table"].items():
        ok = np.array(v["valid"])
        taus = np.array(v["tau_v_Pa"])
        fit = (f"p^{v['exponent_p']:.2f} [{v['exponent_p_ci95'][0]:.2f}, "
               f"{v['exponent_p_ci95'][1]:.2f}]" if v["exponent_p"] is not None
               else "< 3 valid points")
        line = ax.errorbar(p[ok] / 1e6, taus[ok] / 1e3, yerr=np.array(v["sem_Pa"])[ok] / 1e3,
                           marker="o", label=f"φ = {k} µm⁻²: {fit}")
        ax.plot(p[~ok] / 1e6, taus[~ok] / 1e3, "o", mfc="none", color=line[0].get_color())
    ref = sus["table"][next(iter(sus["table"]))]["tau_v_Pa"][0]
    ax.plot(p / 1e6, ref * (p / p[0]) ** (4 / 3) / 1e3, "k:", label="scaling p^{4/3}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("mean pressure (MPa)")
    ax.set_ylabel("τ_v (kPa)")
    ax.set_title(f"suspended state (hollow: rubber through the base plane)\n{label}, "
                 f"{sus['wall_time_s']:.0f} s", fontsize=7)
    ax.legend(fontsize=6, loc="lower right")
    if sus["inset"] is not None:
        x, pmap = sus["inset"]
        ins = ax.inset_axes([0.04, 0.6, 0.35, 0.35])
        ins.imshow(pmap > 0, cmap="gray_r", extent=[x[0] * 1e6, x[-1] * 1e6] * 2,
                   origin="lower")
        ins.set_title(f"contact, {study.window_m * 1e6:g} µm window", fontsize=5)
        ins.tick_params(labelsize=4)
    fig.savefig(out / "seed_suspended.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    d = np.array(par["densities_per_m2"])
    ax.errorbar(d / 1e12, np.array(par["tau_v_Pa"]) / 1e3,
                yerr=np.array(par["sem_Pa"]) / 1e3, marker="o", label="this model")
    ax.plot(d / 1e12, (par["slope_N"] * d + par["intercept_Pa"]) / 1e3, "--",
            label=f"slope {par['slope_N']:.2g} N (paper 5e-8 N)")
    ax.plot(d / 1e12, par["scaling_slope_N"] * d / 1e3, ":",
            label=f"scaling G″R²φ: {par['scaling_slope_N']:.2g} N")
    if den is not None and "delta_tau_Pa" in den:
        # the paper's Fig. 8: the model's τ_v beside the experiment's τ̄(φ) − τ̄(0)
        e = np.array(den["densities_per_m2"]) > 0
        ax.errorbar(np.array(den["densities_per_m2"])[e] / 1e12,
                    np.array(den["delta_tau_Pa"])[e] / 1e3,
                    yerr=2 * np.array(den["delta_tau_sd_Pa"])[e] / 1e3, fmt="ks", capsize=3,
                    label="experiment τ̄ − τ̄(smooth), ±2 sd (synthetic: truth from the "
                          "paper's trends)")
        ax.set_yscale("log")
    ax.set_xlabel("density (µm⁻²)")
    ax.set_ylabel("τ_v (kPa)")
    ax.set_title(f"partial contact, p = {par['pressure_Pa'] / 1e6:g} MPa\n{label}, "
                 f"{par['wall_time_s']:.0f} s", fontsize=7)
    ax.legend(fontsize=6)
    fig.savefig(out / "seed_partial.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    fr, fb = hei["fixed_R"], hei["fixed_base"]
    ax.plot(fr["h_over_R"], fr["tau_v_per_density_N"], "o-",
            label=f"fixed R = {study.cap_radius_m * 1e9:.1f} nm")
    ax.plot(fb["h_over_R"], fb["tau_v_per_density_N"], "s-",
            label=f"fixed base diameter {fb['base_diameter_m'] * 1e9:.1f} nm (the paper's)")
    ax.set_xlabel("h / R")
    ax.set_ylabel("τ_v / φ (N)")
    ax.set_title(f"φ = {hei['density_per_m2'] / 1e12:g} µm⁻², partial contact\n{label}, "
                 f"{hei['wall_time_s']:.0f} s", fontsize=7)
    ax.legend(fontsize=6)
    fig.savefig(out / "seed_height.png", dpi=120)
    plt.close(fig)
    return label


__all__ = ["GEOMETRIES", "PAPER", "Study", "heights", "partial", "suspended", "verdicts",
           "write_seed_figures"]
