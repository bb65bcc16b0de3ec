"""The seed paper's experimental figures from series of synthetic experiments.

Nguyen et al. measure the average shear stress τ̄ = F_T/A against the particle density
(their Fig. 3), the shear and pressure profiles at three loads (Fig. 4), and τ̄(v) of a smooth
and a rough lens with their difference (Fig. 5).  This module makes the same figures from
series of synthetic experiments run through the whole image pipeline (synthesis, detection,
displacement, inversion, friction).  The series are shipped sweep files (by default
``data_samples/seed_series/``: ``density.toml``, ``load.toml``, ``velocity.toml``); each
point's true shear stress is *set from the trends the paper reports* and is labelled so in
every figure: what the figures show is what the pipeline recovers of such trends, with its
error bars, not a measurement of PDMS.

A series runs with :func:`pipeline.sweep.run_sweep` at the preset asked for (its points are
cached by content: a rerun redraws at once).  Each figure states its preset and the time its
points took.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError

#: The series a figure set needs, by name (a sweep file ``<name>.toml`` each).
SERIES = ("density", "load", "velocity")
TRUTH_LABEL = "synthetic: truth set from the paper's trends"


def default_series_dir() -> Path:
    """The shipped series (``data_samples/seed_series`` beside the package)."""
    return Path(__file__).resolve().parent.parent / "data_samples" / "seed_series"


@dataclass(frozen=True)
class Line:
    """A weighted straight-line fit y = intercept + slope x with its 1-sd errors."""

    slope: float
    intercept: float
    slope_sd: float
    intercept_sd: float
    chi2_per_dof: float


def fit_line(x, y, sd) -> Line:
    """Weighted least squares of y on x, weights 1/sd²; errors from the given sd (the points'
    own error bars), not rescaled by the scatter, which is reported as χ²/dof beside them.
    Where a point has no error (sd = 0: a noiseless synthetic log), the points weigh equally
    and the errors come from the residual scatter instead (zero with two points)."""
    x, y, sd = (np.asarray(a, float) for a in (x, y, sd))
    if x.size < 2 or not np.all(np.isfinite(np.r_[x, y, sd])) or np.ptp(x) == 0:
        raise ValueError("a line needs ≥ 2 finite points at distinct x")
    weighted = bool(np.all(sd > 0))
    w = sd if weighted else np.ones_like(x)
    A = np.c_[np.ones_like(x), x] / w[:, None]
    cov = np.linalg.inv(A.T @ A)
    c = cov @ (A.T @ (y / w))
    dof = max(x.size - 2, 1)
    chi2 = float(np.sum(((y - c[0] - c[1] * x) / w) ** 2)) / dof
    if not weighted:
        cov = cov * (chi2 if x.size > 2 else 0.0)
        chi2 = float("nan")
    return Line(float(c[1]), float(c[0]), float(math.sqrt(cov[1, 1])),
                float(math.sqrt(cov[0, 0])), chi2)


def run_series(series_dir: str | Path, runs_dir: str | Path, preset: str,
               workers: int = 2, names: tuple[str, ...] = SERIES) -> dict[str, dict]:
    """Run (or reuse) each series at ``preset``; per series its points and times.

    Returns
    -------
    dict
        ``{name: {"points": [{"values", "data", "folder", "status", "error", "summary",
        "wall_time_s"}], "wall_time_s": this call's time, "points_time_s": the sum of the
        points' own times (what the series costs from scratch on one worker)}}``.

    Raises
    ------
    InputError
        A series file is missing.
    """
    from pipeline.sweep import load_sweep, run_sweep

    series_dir, runs_dir = Path(series_dir), Path(runs_dir)
    out = {}
    for name in names:
        path = series_dir / f"{name}.toml"
        if not path.is_file():
            raise InputError(f"{path}: the {name} series' sweep file is missing (a series "
                             f"folder holds {', '.join(n + '.toml' for n in names)})")
        over = {"scene.preset": preset}
        _, points, _ = load_sweep(path, over)
        t0 = time.perf_counter()
        rows = {r["id"]: r for r in run_sweep(path, runs_dir / name, workers=workers,
                                               overrides=over)}
        pts = []
        for p in points:
            r = rows[p.id]
            pts.append({"values": p.values, "data": p.data,
                        "folder": str(runs_dir / name / "points" / p.id),
                        "status": r["status"], "error": r.get("error", ""),
                        "summary": _summary(runs_dir / name / "points" / p.id)
                        if r["status"] == "ok" else {},
                        "wall_time_s": float(r.get("wall_time_s", 0.0))})
        out[name] = {"points": pts, "wall_time_s": time.perf_counter() - t0,
                     "points_time_s": sum(q["wall_time_s"] for q in pts)}
    return out


def _summary(folder: Path) -> dict[str, Any]:
    """The friction and inversion summaries of a finished point's run."""
    import json

    rec = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    return {st["stage"]: st["summary"] for st in rec["stages"]}


#: What a series' points must state (TABLE, KEY), in their scene data.
NEEDS = (("lens", "particle_density_per_m2"), ("lens", "normal_force_N"),
         ("sliding", "velocity_m_s"), ("synth", "shear_stress_Pa"))


def _ok(series: dict, name: str = "series") -> list[dict]:
    """The finished points, each checked to state what the studies read."""
    pts = [p for p in series["points"] if p["status"] == "ok"]
    for p in pts:
        for table, key in NEEDS:
            if p["data"].get(table, {}).get(key) is None:
                raise InputError(f"the {name} series' point {p['values']} does not state "
                                 f"[{table}] {key} (a synthetic series sets its lens, load, "
                                 "speed and true shear in every point)")
    return pts


def _taus(pts: list[dict]) -> tuple[np.ndarray, float]:
    """(τ̄, sd, independent sd) of each point and their common relative sd
    (:func:`pipeline.friction.series_errors`)."""
    from pipeline.friction import series_errors

    return series_errors([p["summary"]["friction"] for p in pts])


def _fit(name: str, x, y, sd) -> Line:
    try:
        return fit_line(x, y, sd)
    except ValueError as exc:
        raise InputError(f"the {name} series: {exc}") from None


def _truth(p: dict) -> float:
    return float(p["data"]["synth"]["shear_stress_Pa"])


def density_study(series: dict) -> dict[str, Any]:
    """τ̄(φ): the measured points, their weighted line and the truth's, and τ̄(φ)/τ̄(0)."""
    pts = sorted(_ok(series, "density"),
                 key=lambda p: p["data"]["lens"]["particle_density_per_m2"])
    if len(pts) < 2:
        raise InputError("the density series needs ≥ 2 finished points")
    phi = np.array([p["data"]["lens"]["particle_density_per_m2"] for p in pts])
    tau, common = _taus(pts)
    truth = np.array([_truth(p) for p in pts])
    # the fit weighs the points by their independent errors; the common part scales the
    # series as a whole and is added to the slope's error after
    fit = _fit("density", phi, tau[:, 0], tau[:, 2])
    true_slope = float(np.polyfit(phi, truth, 1)[0])
    slope_sd = float(np.hypot(fit.slope_sd, common * fit.slope))
    res = {"densities_per_m2": phi.tolist(), "tau_mean_Pa": tau[:, 0].tolist(),
           "tau_mean_sd_Pa": tau[:, 1].tolist(), "tau_mean_independent_sd_Pa": tau[:, 2].tolist(),
           "common_relative_sd": common, "truth_Pa": truth.tolist(),
           "slope_N": fit.slope, "slope_sd_N": slope_sd,
           "slope_ci95_N": [fit.slope - 1.96 * slope_sd, fit.slope + 1.96 * slope_sd],
           "intercept_Pa": fit.intercept, "chi2_per_dof": fit.chi2_per_dof,
           "truth_slope_N": true_slope,
           "velocity_m_s": sorted({float(p["data"]["sliding"]["velocity_m_s"]) for p in pts}),
           "normal_force_N": sorted({float(p["data"]["lens"]["normal_force_N"]) for p in pts})}
    if phi[0] == 0.0:
        # one rubber, one load: the common part cancels in the ratio (the smooth lens's
        # own entry is exact: 1 and 0)
        r = tau[:, 0] / tau[0, 0]
        rel = np.hypot(tau[:, 2] / tau[:, 0], tau[0, 2] / tau[0, 0])
        d = tau[:, 0] - tau[0, 0]
        r_sd, d_sd = r * rel, np.hypot(np.hypot(tau[:, 2], tau[0, 2]), common * d)
        r_sd[0] = d_sd[0] = 0.0
        res.update({"ratio_to_smooth": r.tolist(), "ratio_sd": r_sd.tolist(),
                    "delta_tau_Pa": d.tolist(), "delta_tau_sd_Pa": d_sd.tolist()})
    return res


def gradient_along_sliding(stress, radius_m: float, inner: float = 0.8) -> tuple[float, float]:
    """g and τ0 of τ = τ0 (1 + g x/a), least squares over the cells within ``inner`` × a
    (the regularised map rolls off at the rim): :func:`pipeline.friction.sliding_gradient`
    on a stored map, without its sd (the invert stage's own fit carries it)."""
    from pipeline.friction import sliding_gradient

    fit = sliding_gradient(stress.x_m, stress.y_m, stress.shear_x_Pa, radius_m, region=inner,
                           shear_sd_Pa=np.ones_like(stress.shear_x_Pa))
    return fit.gradient, fit.tau0_Pa


def load_study(series: dict) -> dict[str, Any]:
    """Profiles along sliding at each load: τ and p through the centre with ±2 sd, the
    truth's, the local law τ = τ0 + α p of the inversion and the gradient along sliding."""
    from pipeline.inversion import StressMap

    pts = sorted(_ok(series, "load"), key=lambda p: p["data"]["lens"]["normal_force_N"])
    if not pts:
        raise InputError("the load series has no finished point")
    rows = []
    for p in pts:
        st = StressMap.load(Path(p["folder"]) / "invert" / "stress.npz")
        inv = p["summary"]["invert"]
        a = float(inv["contact_radius_m"])
        iy = int(np.argmin(np.abs(st.y_m)))
        g, tau0 = gradient_along_sliding(st, a)
        syn = p["data"]["synth"]
        law = inv.get("shear_pressure_law") or {}
        f = p["summary"]["friction"]
        t, s = float(f["tau_mean_Pa"]), float(f["tau_mean_sd_Pa"])
        rows.append({"normal_force_N": float(p["data"]["lens"]["normal_force_N"]),
                     "density_per_m2": float(p["data"]["lens"]["particle_density_per_m2"]),
                     "contact_radius_m": a, "x_m": st.x_m.tolist(),
                     "tau_Pa": (-st.shear_x_Pa[iy]).tolist(),
                     "tau_sd_Pa": st.shear_x_sd_Pa[iy].tolist(),
                     "pressure_Pa": st.pressure_Pa[iy].tolist(),
                     "truth_tau0_Pa": float(syn["shear_stress_Pa"]),
                     "truth_gradient": float(syn.get("shear_gradient", 0.0))
                     if syn.get("shear_model") == "gradient" else 0.0,
                     "gradient": g, "tau0_fit_Pa": tau0,
                     # its sd from the maps' posterior (the invert stage's own fit)
                     "gradient_sd": (inv.get("sliding_gradient") or {}).get("gradient_sd"),
                     "local_slope": law.get("slope"), "local_slope_sd": law.get("slope_sd"),
                     "tau_mean_Pa": t, "tau_mean_sd_Pa": s})
    return {"loads": rows}


def velocity_study(series: dict) -> dict[str, Any]:
    """τ̄(v) of the smooth and the rough lens, Δτ(v), and their slopes in ln v."""
    by = {}
    for p in _ok(series, "velocity"):
        by.setdefault(float(p["data"]["lens"]["particle_density_per_m2"]), []).append(p)
    if 0.0 not in by or len(by) != 2:
        raise InputError("the velocity series needs a smooth lens (density 0) and one rough "
                         f"lens; it has densities {sorted(by)}")
    rough_phi = max(by)
    res: dict[str, Any] = {"rough_density_per_m2": rough_phi, "normal_force_N": sorted(
        {float(p["data"]["lens"]["normal_force_N"]) for q in by.values() for p in q})}
    for key, phi in (("smooth", 0.0), ("rough", rough_phi)):
        pts = sorted(by[phi], key=lambda p: p["data"]["sliding"]["velocity_m_s"])
        v = np.array([p["data"]["sliding"]["velocity_m_s"] for p in pts])
        tau, common = _taus(pts)
        fit = _fit("velocity", np.log(v), tau[:, 0], tau[:, 2]) if v.size >= 2 else None
        res[key] = {"velocity_m_s": v.tolist(), "tau_mean_Pa": tau[:, 0].tolist(),
                    "tau_mean_sd_Pa": tau[:, 1].tolist(),
                    "tau_mean_independent_sd_Pa": tau[:, 2].tolist(),
                    "common_relative_sd": common, "truth_Pa": [_truth(p) for p in pts],
                    "per_ln_v_Pa": fit.slope if fit else None,
                    "per_ln_v_sd_Pa": float(np.hypot(fit.slope_sd, common * fit.slope))
                    if fit else None}
    vs, vr = res["smooth"]["velocity_m_s"], res["rough"]["velocity_m_s"]
    common = sorted(set(vs) & set(vr))
    if len(common) >= 2:
        i = [vs.index(v) for v in common]
        j = [vr.index(v) for v in common]
        d = np.array(res["rough"]["tau_mean_Pa"])[j] - np.array(res["smooth"]["tau_mean_Pa"])[i]
        ind = np.hypot(np.array(res["rough"]["tau_mean_independent_sd_Pa"])[j],
                       np.array(res["smooth"]["tau_mean_independent_sd_Pa"])[i])
        c = max(res["rough"]["common_relative_sd"], res["smooth"]["common_relative_sd"])
        dt = np.array(res["rough"]["truth_Pa"])[j] - np.array(res["smooth"]["truth_Pa"])[i]
        fit = _fit("velocity", np.log(common), d, ind)
        res["difference"] = {"velocity_m_s": common, "delta_tau_Pa": d.tolist(),
                             "delta_tau_sd_Pa": np.hypot(ind, c * d).tolist(),
                             "truth_Pa": dt.tolist(), "per_ln_v_Pa": fit.slope,
                             "per_ln_v_sd_Pa": float(np.hypot(fit.slope_sd, c * fit.slope))}
    return res


def verdicts(den: dict, load: dict, vel: dict, model_slope_N: float | None) -> list[dict]:
    """The paper's experimental statements beside what the pipeline recovered from the
    synthetic series (whose truths follow those statements)."""
    rows = []
    if "ratio_to_smooth" in den:
        r, s = den["ratio_to_smooth"][-1], den["ratio_sd"][-1]
        rt = den["truth_Pa"][-1] / den["truth_Pa"][0]
        rows.append({"quantity": f"experiment: τ̄({den['densities_per_m2'][-1] / 1e12:g} µm⁻²)"
                                 " / τ̄(smooth)",
                     "paper": "≈ 2 at 30 µm⁻²", "project": f"{r:.4f} ± {s:.2g} (truth {rt:.4f})",
                     "verdict": _recovered(r, s, rt)})
    rows.append({"quantity": "experiment: dτ̄/dφ (N)", "paper": "linear",
                 "project": f"{den['slope_N']:.3g} ± {den['slope_sd_N']:.2g} (truth "
                            f"{den['truth_slope_N']:.3g}; χ²/dof {den['chi2_per_dof']:.2f})",
                 "verdict": _recovered(den["slope_N"], den["slope_sd_N"],
                                       den["truth_slope_N"])})
    for L in load["loads"]:
        rows.append({"quantity": f"experiment: local dτ/dp at {L['normal_force_N']:g} N",
                     "paper": "≈ 0 (τ independent of p)",
                     "project": (f"{L['local_slope']:.3f} ± {L['local_slope_sd']:.3f}"
                                 if L["local_slope"] is not None else "not fitted"),
                     "verdict": (_recovered(L["local_slope"], L["local_slope_sd"], 0.0)
                                 if L["local_slope"] is not None else "not fitted")})
        rows.append({"quantity": f"experiment: gradient g of τ0(1 + g x/a) at "
                                 f"{L['normal_force_N']:g} N",
                     "paper": "present, uncorrelated with p",
                     "project": (f"{L['gradient']:.3f}"
                                 + ("" if L.get("gradient_sd") is None
                                    else f" ± {L['gradient_sd']:.3f}")
                                 + f" (truth {L['truth_gradient']:g})"),
                     "verdict": ("recovered to 0.05" if abs(L["gradient"] - L["truth_gradient"])
                                 < 0.05 else "off by more than 0.05")})
    if "difference" in vel:
        d = vel["difference"]
        t = np.polyfit(np.log(d["velocity_m_s"]), d["truth_Pa"], 1)[0]
        rows.append({"quantity": "experiment: dΔτ/d ln v (Pa)", "paper": "> 0 (grows with v)",
                     "project": f"{d['per_ln_v_Pa']:.3g} ± {d['per_ln_v_sd_Pa']:.2g} "
                                f"(truth {t:.3g})",
                     "verdict": _recovered(d["per_ln_v_Pa"], d["per_ln_v_sd_Pa"], t)})
    if model_slope_N is not None and den["slope_N"] > 0:
        rows.append({"quantity": "model dτ_v/dφ over the experiment's dτ̄/dφ", "paper": 3.0,
                     "project": f"{model_slope_N / den['slope_N']:.3g}",
                     "verdict": "the model is weaker than the (synthetic) experiment"
                                if model_slope_N < den["slope_N"] else "the model is stronger"})
    return rows


def _recovered(value: float, sd: float, truth: float) -> str:
    if not sd > 0:
        return "equal to the truth (no error estimate)" if value == truth else \
            "no error estimate to judge by"
    z = (value - truth) / sd
    return (f"recovered: {z:+.1f} sd from the truth" if abs(z) <= 2 else
            f"not recovered: {z:+.1f} sd from the truth")


def _list(values, scale: float = 1.0) -> str:
    return ", ".join(f"{v * scale:g}" for v in values)


def draw(out: Path, den: dict, load: dict, vel: dict, series: dict, preset: str,
         model: dict | None = None) -> list[str]:
    """Write ``seed_exp_density.png``, ``seed_exp_profiles.png`` and
    ``seed_exp_velocity.png`` into ``out``; returns their names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def title(name: str, what: str) -> str:
        s = series[name]
        return (f"{what}\n{TRUTH_LABEL}\npreset {preset}, {len(_ok(s))} runs through the image "
                f"pipeline, {s['points_time_s']:.0f} s of runs")

    fig, ax = plt.subplots(figsize=(5.2, 4.2), constrained_layout=True)
    phi = np.array(den["densities_per_m2"]) / 1e12
    ax.errorbar(phi, np.array(den["tau_mean_Pa"]) / 1e6,
                yerr=2 * np.array(den["tau_mean_sd_Pa"]) / 1e6, fmt="o", capsize=3,
                label="measured τ̄ = F_T/A (±2 sd)")
    xs = np.linspace(0, phi.max(), 20)
    ax.plot(xs, (den["intercept_Pa"] + den["slope_N"] * xs * 1e12) / 1e6, "-",
            label=f"fit: slope {den['slope_N']:.3g} ± {1.96 * den['slope_sd_N']:.2g} N (95 %)")
    ax.plot(phi, np.array(den["truth_Pa"]) / 1e6, "k:", label="truth")
    if model is not None:
        ax.plot(xs, (den["intercept_Pa"] + model["slope_N"] * xs * 1e12) / 1e6, "--",
                label=f"τ_a + model τ_v (partial contact): {model['slope_N']:.2g} N")
    ax.set_xlabel("particle density φ (µm⁻²)")
    ax.set_ylabel("τ̄ (MPa)")
    ax.set_title(title("density", f"τ̄ against φ, v = {_list(den['velocity_m_s'], 1e3)} mm/s, "
                                  f"F_N = {_list(den['normal_force_N'])} N"), fontsize=7)
    ax.legend(fontsize=6)
    fig.savefig(out / "seed_exp_density.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), constrained_layout=True)
    for L in load["loads"]:
        x = np.array(L["x_m"])
        a = L["contact_radius_m"]
        tau, sd = np.array(L["tau_Pa"]), np.array(L["tau_sd_Pa"])
        line = axes[0].plot(x / a, tau / 1e6, label=f"{L['normal_force_N']:g} N: g = "
                                                    f"{L['gradient']:.2f}")[0]
        axes[0].fill_between(x / a, (tau - 2 * sd) / 1e6, (tau + 2 * sd) / 1e6,
                             color=line.get_color(), alpha=0.2)
        inside = np.abs(x) < a
        axes[0].plot(x[inside] / a, L["truth_tau0_Pa"] * (1 + L["truth_gradient"] * x[inside]
                                                          / a) / 1e6, ":",
                     color=line.get_color())
        axes[1].plot(x / a, np.array(L["pressure_Pa"]) / 1e6, color=line.get_color(),
                     label=f"{L['normal_force_N']:g} N")
    for ax in axes:
        ax.set_xlim(-1.5, 1.5)
    axes[0].set_xlabel("x / a (along sliding)")
    axes[0].set_ylabel("τ (MPa), ±2 sd; dotted: truth")
    axes[0].legend(fontsize=6)
    axes[1].set_xlabel("x / a (along sliding)")
    axes[1].set_ylabel("p (MPa)")
    axes[1].legend(fontsize=6)
    lenses = sorted({L["density_per_m2"] for L in load["loads"]})
    fig.suptitle(title("load", f"profiles through the centre, lens "
                               f"{_list(lenses, 1e-12)} µm⁻²"), fontsize=7)
    fig.savefig(out / "seed_exp_profiles.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.2, 4.2), constrained_layout=True)
    parts = [("smooth", "o", "smooth lens"),
             ("rough", "s", f"rough, {vel['rough_density_per_m2'] / 1e12:g} µm⁻²")]
    for key, m, lab in parts:
        d = vel[key]
        v = np.array(d["velocity_m_s"]) * 1e3
        ax.errorbar(v, np.array(d["tau_mean_Pa"]) / 1e6,
                    yerr=2 * np.array(d["tau_mean_sd_Pa"]) / 1e6, fmt=m, capsize=3, label=lab)
        ax.plot(v, np.array(d["truth_Pa"]) / 1e6, "k:", lw=0.8)
    if "difference" in vel:
        d = vel["difference"]
        ax.errorbar(np.array(d["velocity_m_s"]) * 1e3, np.array(d["delta_tau_Pa"]) / 1e6,
                    yerr=2 * np.array(d["delta_tau_sd_Pa"]) / 1e6, fmt="ks", mfc="k",
                    capsize=3, label=f"Δτ: {d['per_ln_v_Pa'] / 1e3:.2g} ± "
                                     f"{d['per_ln_v_sd_Pa'] / 1e3:.2g} kPa per e-fold")
        ax.plot(np.array(d["velocity_m_s"]) * 1e3, np.array(d["truth_Pa"]) / 1e6, "k:", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("v (mm/s)")
    ax.set_ylabel("τ̄ (MPa), ±2 sd; dotted: truth")
    ax.set_title(title("velocity", f"τ̄(v), F_N = {_list(vel['normal_force_N'])} N"),
                 fontsize=7)
    ax.legend(fontsize=6)
    fig.savefig(out / "seed_exp_velocity.png", dpi=120)
    plt.close(fig)
    return ["seed_exp_density.png", "seed_exp_profiles.png", "seed_exp_velocity.png"]


def _lens(p: dict) -> float:
    return float(p["data"]["lens"]["particle_density_per_m2"])


def _speed(p: dict) -> float:
    return float(p["data"]["sliding"]["velocity_m_s"])


def comparison_runs(experiments: dict[str, dict]) -> tuple[list[dict], list[dict]]:
    """The smooth and rough points a comparison takes from the series.

    τ_a: the density series' smooth run first (:func:`pipeline.compare.compare` takes the
    density slope at the first smooth run's speed), then the velocity series' smooth runs at
    the other speeds; rough: the density series' lenses, then the velocity series'.

    Raises
    ------
    InputError
        The density series has no smooth lens (φ = 0).
    """
    den = _ok(experiments["density"], "density")
    vel = _ok(experiments["velocity"], "velocity")
    first = [p for p in den if _lens(p) == 0.0]
    if not first:
        raise InputError("the comparison needs the density series' smooth lens (φ = 0)")
    smooth = first[:1] + sorted((p for p in vel if _lens(p) == 0.0
                                 and _speed(p) != _speed(first[0])), key=_speed)
    rough = [p for p in den if _lens(p) > 0] + [p for p in vel if _lens(p) > 0]
    return smooth, rough


def compare_with_model(experiments: dict[str, dict], study, folder: str | Path) -> dict:
    """The paper's comparison on the series: :func:`pipeline.compare.compare` of the smooth
    runs (τ_a(v): the density series' smooth run first, so that the density slope is taken at
    its speed, then the velocity series' at the other speeds)
    against the rough runs of the density and velocity series, with the ``study``'s caps,
    material, preset and placements in *partial contact* (the state the paper compares in).

    Writes ``contact.toml``, ``material.csv`` and ``compare.toml`` (absolute run paths) and
    the comparison's outputs (``compare.json``, ``compare.csv``, ``compare.png``) into
    ``folder``; returns the comparison's summary with its wall time.
    """
    import json

    from pipeline.compare import compare

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    study.material.save_csv(folder / "material.csv")
    nu = float(study.material.poisson_ratio)
    smooth, rough = comparison_runs(experiments)
    # the series' own modulus: where the model's relaxed one differs, compare says so
    E = float(smooth[0]["data"]["substrate"]["youngs_modulus_Pa"])
    (folder / "contact.toml").write_text(
        "# The asperity model of the comparison: the seed-figures study's caps, material and\n"
        "# preset, in partial contact (the rubber may touch the base plane), as the paper\n"
        "# compares.\n"
        f'[scene]\nname = "seed_partial_contact"\nseed = 1\npreset = "{study.preset}"\n'
        'effects = ["viscoelastic", "asperity_interaction", "base_plane_contact"]\n\n'
        f"[sliding]\nvelocity_m_s = {float(study.velocity_m_s)!r}\n\n"
        f"[substrate]\nyoungs_modulus_Pa = {E!r}\npoisson_ratio = {nu!r}\n\n"
        '[material]\nfile = "material.csv"\n\n'
        f'[surface]\nkind = "asperities"\ndensity_per_m2 = 30e12\n'
        f"cap_radius_m = {float(study.cap_radius_m)!r}\nheight_m = {float(study.height_m)!r}\n"
        f"height_sd_m = {float(study.height_sd_m)!r}\n\n"
        f"[contact]\nmean_pressure_Pa = 0.3e6\nwindow_m = {float(study.window_m)!r}\n",
        encoding="utf-8")

    (folder / "compare.toml").write_text(
        '[compare]\nname = "seed_series"\n'
        f"smooth = {json.dumps([p['folder'] for p in smooth])}\n"
        f"rough = {json.dumps([p['folder'] for p in rough])}\n"
        f"densities_per_m2 = {json.dumps([_lens(p) for p in rough])}\n"
        f'contact = "contact.toml"\nplacements = {study.placements}\n', encoding="utf-8")
    t0 = time.perf_counter()
    res = compare(folder / "compare.toml", folder)
    res["wall_time_s"] = time.perf_counter() - t0
    return res


def comparison_verdicts(cmp: dict) -> list[dict]:
    """The comparison's model-to-experiment numbers, as the paper states them."""
    rows = [{"quantity": "compare (partial contact, Hertz-averaged): model dτ/dφ over the "
                         "measured",
             "paper": "≈ 3", "project": f"{cmp['ratio_model_to_measured']:.3g} (model "
                                        f"{cmp['slope_model_N']:.3g} N, measured "
                                        f"{cmp['slope_measured_N']:.3g} N)",
             "verdict": "the model is weaker than the (synthetic) experiment"
                        if cmp["ratio_model_to_measured"] < 1 else "the model is stronger"}]
    rough = [r for r in cmp["rows"] if r["density_per_m2"] > 0]
    bad = [r for r in rough if r.get("suspended_state_valid") is False
           or r.get("contact_converged") is False]
    if bad:
        rows.append({"quantity": "compare: rough runs whose model did not converge or keep "
                                 "its state at every Hertz node",
                     "paper": "—", "project": f"{len(bad)} of {len(rough)}",
                     "verdict": "read those τ_v with care"})
    return rows


def failures(series: dict[str, dict]) -> list[str]:
    """One line for each point of the series that failed."""
    return [f"{name} point {p['values']}: {p['error']} ({p['folder']}/point.json)"
            for name, s in series.items() for p in s["points"] if p["status"] != "ok"]


def studies(series: dict[str, dict]) -> tuple[dict, dict, dict]:
    """The three studies' numbers from finished series."""
    return density_study(series["density"]), load_study(series["load"]), \
        velocity_study(series["velocity"])


__all__ = ["SERIES", "TRUTH_LABEL", "Line", "compare_with_model", "comparison_runs",
           "comparison_verdicts",
           "default_series_dir", "density_study",
           "draw", "failures", "fit_line", "gradient_along_sliding", "load_study",
           "run_series", "studies", "velocity_study", "verdicts"]
