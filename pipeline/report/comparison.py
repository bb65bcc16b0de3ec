"""The report of a model-versus-experiment comparison (``friction-pipeline compare``).

``OUT/report.html`` and ``OUT/report.md`` beside ``compare.json``: a summary block (τ_a, the
slopes dτ/dφ of measurement and model with their sd, how far apart they are, in words and in
sd), the figure with error bars on both, and a table of every run with units.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.report.document import Document
from pipeline.report.units import number, pm

# a slope dτ/dφ in Pa·m² (N) reads in MPa·µm² (MPa per particle per µm²)
_SLOPE = ("MPa·µm²", 1e6)


def verdict(measured: float, measured_sd: float, model: float, model_sd: float) -> str:
    """The disagreement of two slopes in words: their ratio and the difference in sd."""
    z = (model - measured) / max(float(np.hypot(measured_sd, model_sd)), 1e-300)
    if abs(z) <= 2:
        return f"model and measurement agree: they differ by {abs(z):.1f} sd"
    ratio = model / measured if measured else float("inf")
    size = (f"{ratio:.2g}× the measured" if ratio >= 1 else
            f"{1 / ratio:.2g}× smaller than the measured" if ratio > 0 else
            "of the opposite sign to the measured")
    return (f"model and measurement DISAGREE: the model's slope is {size}, "
            f"{abs(z):.1f} sd apart")


def comparison_figure(summary: dict, n_smooth: int):
    """τ against particle density (measured τ̄ ± 2 sd, model τ_a + τ_v ± 2 errors) and,
    when the runs span speeds, against speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    rough_rows, smooth_rows = rows[n_smooth:], rows[:n_smooth]
    v0 = rows[0]["velocity_m_s"]
    rows_s = [r for r in rows if r["velocity_m_s"] == v0]
    if len(rows_s) < 2:
        rows_s = rows
    by_speed = len({r["velocity_m_s"] for r in rough_rows}) > 1 or n_smooth > 1
    fig, axes = plt.subplots(1, 2 if by_speed else 1, figsize=(11 if by_speed else 5.8, 4.2),
                             constrained_layout=True, squeeze=False)
    ax = axes[0][0]
    x = np.array([r["density_per_m2"] for r in rows_s]) / 1e12
    unit, f = _SLOPE
    ax.errorbar(x, [r["tau_measured_Pa"] / 1e6 for r in rows_s],
                yerr=[2 * r["tau_measured_sd_Pa"] / 1e6 for r in rows_s], fmt="o", capsize=3,
                label=f"measured τ̄ ± 2 sd (slope {number(summary['slope_measured_N'] * f, 3)}"
                      f" ± {number(summary['slope_measured_sd_N'] * f, 2)} {unit})")
    ax.errorbar(x, [r["tau_model_Pa"] / 1e6 for r in rows_s],
                yerr=[2 * r["tau_v_error_Pa"] / 1e6 for r in rows_s], fmt="s--", capsize=3,
                mfc="none",
                label=f"model τ_a + τ_v ± 2 errors (slope "
                      f"{number(summary['slope_model_N'] * f, 3)} {unit})")
    ax.set_xlabel("particle density φ (µm⁻²)")
    ax.set_ylabel("shear stress (MPa)")
    ax.set_title(f"at {number(v0)} m/s", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if by_speed:  # against speed: τ_a(v) of the smooth lens, Δτ(v) measured and τ_v(v)
        b = axes[0][1]
        b.errorbar([r["velocity_m_s"] for r in smooth_rows],
                   [r["tau_measured_Pa"] / 1e6 for r in smooth_rows],
                   yerr=[2 * r["tau_measured_sd_Pa"] / 1e6 for r in smooth_rows], fmt="^",
                   capsize=3, label="τ_a(v), smooth lens")
        for phi_k in sorted({r["density_per_m2"] for r in rough_rows}):
            rr = [r for r in rough_rows if r["density_per_m2"] == phi_k]
            v_k = [r["velocity_m_s"] for r in rr]
            line = b.errorbar(v_k, [r["delta_tau_measured_Pa"] / 1e6 for r in rr],
                              yerr=[2 * r["tau_measured_sd_Pa"] / 1e6 for r in rr], fmt="o",
                              capsize=3,
                              label=f"Δτ = τ̄ − τ_a(v), measured, {phi_k / 1e12:g} µm⁻²")
            b.errorbar(v_k, [r["tau_v_Pa"] / 1e6 for r in rr],
                       yerr=[2 * r["tau_v_error_Pa"] / 1e6 for r in rr], fmt="s",
                       mfc="none", color=line[0].get_color(), capsize=3,
                       label=f"τ_v, model, {phi_k / 1e12:g} µm⁻²")
        b.set_xscale("log")
        b.set_xlabel("sliding speed v (m/s)")
        b.set_ylabel("shear stress (MPa)")
        b.grid(alpha=0.3)
        b.legend(fontsize=7)
    return fig


def comparison_warnings(summary: dict) -> list[str]:
    """What a reader of the comparison must know: unconverged solves, a suspended state that
    does not hold, τ_a extrapolated beyond the smooth runs' speeds."""
    out = []
    for r in summary["rows"]:
        if r.get("contact_converged") is False:
            bad = "; ".join(f"{number(u['pressure_Pa'] / 1e6, 3)} MPa, seed {u['seed']}: "
                            f"{u['why']}" for u in r.get("contact_unconverged", []))
            out.append(f"{r['run']}: the contact model did not converge at every Hertz node "
                       f"({bad}; refine [contact] grid)")
        if r.get("suspended_state_valid") is False:
            out.append(f"{r['run']}: the rubber sinks through the base plane between the caps "
                       "— the suspended state the model was asked for does not hold (add "
                       "the base_plane_contact effect to the contact scene)")
        if r.get("tau_a_extrapolated"):
            out.append(f"{r['run']}: its speed lies outside the smooth runs': τ_a is held "
                       "constant beyond them")
    return out


def write_comparison_report(summary: dict, n_smooth: int, path: Callable[[str], Path],
                            source: str = "") -> None:
    """Write ``report.html``, ``report.md`` and ``compare.png`` (+ the figure's PNG/SVG)
    where ``path(name)`` says."""
    unit, f = _SLOPE
    s = summary
    doc = Document(f"Model versus experiment — {s['name']}")
    doc.section("Summary")
    rough = s["rows"][n_smooth:]
    rows = [("tau_a", "τ_a, the smooth lens's τ̄", pm(s["tau_a_Pa"], s["tau_a_sd_Pa"], "MPa",
                                                       1e-6),
             f"measured on {s['rows'][0]['run']} (F_T/A)"),
            ("slope_measured", "dτ/dφ measured",
             pm(s["slope_measured_N"], s["slope_measured_sd_N"], unit, f),
             "weighted line through the runs at one speed; the sd holds the error common to "
             f"the runs ({100 * s['measured_common_relative_sd']:.1f} %: calibration, modulus)"),
            ("slope_model", "dτ/dφ model (τ_a + τ_v)",
             pm(s["slope_model_N"], s["slope_model_sd_N"], unit, f),
             "the contact model at each run's density, speed and Hertz pressures"),
            ("verdict", "model against measurement",
             verdict(s["slope_measured_N"], s["slope_measured_sd_N"], s["slope_model_N"],
                     s["slope_model_sd_N"]),
             f"ratio model/measured {number(s['ratio_model_to_measured'], 3)}")]
    for r in rough:
        delta = pm(r["delta_tau_measured_Pa"], r["tau_measured_sd_Pa"], "MPa", 1e-6)
        rows.append((f"tau_v:{r['run']}", f"τ_v at {number(r['density_per_m2'] / 1e12)} µm⁻²"
                     f" ({r['run']})", pm(r["tau_v_Pa"], r["tau_v_error_Pa"], "MPa", 1e-6),
                     f"the model's viscoelastic part, beside Δτ = τ̄ − τ_a measured = {delta}"))
    warnings = comparison_warnings(s)
    rows.append(("warnings", "warnings", str(len(warnings)),
                 "listed below the table" if warnings else "none"))
    doc.summary(rows)
    for w in warnings:
        doc.warning(w)
    if source:
        doc.text(f"Comparison file {source}.")
    doc.section("Shear stress against particle density")
    fig = comparison_figure(s, n_smooth)
    fig.savefig(path("compare.png"), dpi=110)
    doc.figure("compare", fig,
               "Measured τ̄ (± 2 sd) and the model's τ_a + τ_v (± 2 errors: the placements' "
               "spread and the grid's error) against the particle density; with several "
               "speeds, the viscoelastic parts Δτ and τ_v against speed.")
    doc.section("Runs")
    doc.table(["run", "φ (µm⁻²)", "v (m/s)", "mean p (MPa)", "τ̄ measured (MPa)",
               "Δτ measured (MPa)", "τ_v model (MPa)", "τ_a + τ_v (MPa)", "converged"],
              [[r["run"], number(r["density_per_m2"] / 1e12), number(r["velocity_m_s"]),
                number(r["mean_pressure_Pa"] / 1e6),
                pm(r["tau_measured_Pa"], r["tau_measured_sd_Pa"], "", 1e-6),
                pm(r["delta_tau_measured_Pa"], r["tau_measured_sd_Pa"], "", 1e-6),
                pm(r["tau_v_Pa"], r["tau_v_error_Pa"], "", 1e-6),
                number(r["tau_model_Pa"] / 1e6),
                "—" if r["density_per_m2"] == 0 else str(r.get("contact_converged")).lower()]
               for r in s["rows"]])
    doc.write(path)


__all__ = ["comparison_figure", "comparison_warnings", "verdict", "write_comparison_report"]
