"""``report.html`` (self-contained, figures embedded) and ``report.md`` of a run folder.

The report reads what the stages wrote (run.json, each stage's JSON, npz and CSV) and never
recomputes a result: it is a view.  It opens with its results — a summary block of the
headline numbers, each with its uncertainty and how it was measured, and every warning —
then the figures that tell the story (forces and the steady window, the stress maps and their
profiles, the local friction law, the displacement field, the detection, the contact model),
the cost and error of each number, and the provenance as appendices.  Figures are also saved as
PNG and SVG beside the report in ``RUN_DIR/report/``.  Its sections are :data:`SECTIONS`,
(title, function, the stages it needs): a new section is one function and one entry.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.io import AtomicDir
from pipeline.layout import RunLayout
from pipeline.report.document import Document
from pipeline.report.units import number, pm, value


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def _kv(d: dict, skip=()) -> list[list]:
    return [[k, v] for k, v in d.items() if k not in skip and not isinstance(v, dict)]


def _mm(x_m: float) -> str:
    return f"{number(1e3 * x_m)} mm"


@dataclass(frozen=True)
class _Run:
    """What every section reads: the run folder's layout, run.json and its stages by name;
    the stages' files loaded once, on first use."""

    layout: RunLayout
    record: dict[str, Any]
    stages: dict[str, dict[str, Any]]
    _cache: dict[str, Any] = field(default_factory=dict)

    @property
    def scene(self) -> dict[str, Any]:
        return self.record["scene"]

    def summary(self, name: str) -> Any:
        """The typed summary of stage ``name`` (a :class:`~pipeline.records.StageSummary`)."""
        from pipeline.run import stage_named

        return stage_named(name).summary(self.stages[name]["summary"],
                                         str(self.layout.record))

    def raw(self, name: str) -> dict[str, Any]:
        """Stage ``name``'s summary as run.json holds it (empty when it did not run)."""
        return self.stages.get(name, {}).get("summary", {})

    def _once(self, key: str, load: Callable[[], Any]) -> Any:
        if key not in self._cache:
            self._cache[key] = load()
        return self._cache[key]

    def stress(self):
        """The invert stage's :class:`~pipeline.inversion.StressMap`, or None."""
        if "invert" not in self.stages:
            return None
        from pipeline.inversion import StressMap

        return self._once("stress", lambda: StressMap.load(
            self.layout.file("invert", "stress.npz")))

    def field(self):
        """The displacement stage's :class:`~pipeline.displacement.DisplacementField`."""
        if "displacement" not in self.stages:
            return None
        from pipeline.displacement import DisplacementField

        return self._once("field", lambda: DisplacementField.load(
            self.layout.file("displacement", "displacement.npz")))

    def truth(self) -> dict[str, Any] | None:
        """A synthetic scene's ground truth (``synth/truth.npz``), or None."""
        path = self.layout.file("synth", "truth.npz") if "synth" in self.stages else None
        if path is None or not path.is_file():
            return None

        def load():
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in ("x_m", "y_m", "shear_x_Pa", "pressure_Pa",
                                          "contact_radius_m", "friction_force_N",
                                          "normal_force_N")}
        return self._once("truth", load)

    def outline(self):
        """The contact's outline for the maps: the stress map's contact cells (None when
        the inversion did not run)."""
        st = self.stress()
        if st is not None:
            return (st.x_m, st.y_m, st.contact_mask)
        return None


# --- the summary block ----------------------------------------------------------------------

def _noise_only(law: dict) -> str:
    """The law's noise-only sds, where computed: the error bars' lower bound."""
    if law.get("slope_noise_sd") is None:
        return ""
    return (f" (over the noise alone, without the prior's allowance for bias: "
            f"sd(α) = {number(law['slope_noise_sd'], 2)}, sd(τ0) = "
            f"{number(law['tau0_noise_sd_Pa'] / 1e6, 2)} MPa)")


def _summary_rows(run: _Run) -> list[tuple[str, str, str, str]]:
    rows = []
    fr, inv, con = run.raw("friction"), run.raw("invert"), run.raw("contact")
    if fr:
        w = fr.get("window_s") or [None, None]
        rows.append(("tau_mean", "average shear τ̄ = F_T/A",
                     pm(fr["tau_mean_Pa"], fr["tau_mean_sd_Pa"], "MPa", 1e-6),
                     f"F_T = {pm(fr['tangential_force_N'], fr['tangential_force_sd_N'], 'N')} "
                     f"over the steady window {number(w[0])}–{number(w[1])} s; A = "
                     f"{pm(fr['area_m2'], fr.get('area_sd_m2'), 'mm²', 1e6)} from "
                     f"{fr['area_source']}"))
        rows.append(("normal_force", "normal force F_N", f"{number(fr['normal_force_N'])} N",
                     "force log, mean over the steady window"))
    law = inv.get("shear_pressure_law")
    if law:
        rows.append(("local_law", "local law τ = τ0 + α p",
                     f"τ0 = {pm(law['tau0_Pa'], law['tau0_sd_Pa'], 'MPa', 1e-6)}, "
                     f"α = {pm(law['slope'], law['slope_sd'])}",
                     f"α is {number(law['z_uniform'], 2)} sd from a pressure-independent "
                     f"shear and τ0 {number(law['z_amontons'], 3)} sd from Amontons' τ ∝ p; "
                     f"{law['n_cells']} cells within r < {_mm(law['region_radius_m'])}, sd "
                     f"from the {law.get('covariance_source', 'posterior')}"
                     + _noise_only(law)))
    sl = inv.get("shear_stretch_law")
    if sl:
        rows.append(("stretch_law", "against the surface stretch, τ = τ1 + β (J_s − 1)",
                     f"β = {pm(sl['slope_Pa'], sl['slope_sd_Pa'], 'MPa', 1e-6)}",
                     f"{number(sl['z_slope'], 2)} sd from a stretch-independent shear; J_s "
                     f"{number(sl['stretch_min'])}–{number(sl['stretch_max'])} over the same "
                     "cells, from the fitted field"))
    loc = inv.get("contact_location") or {}
    grad = inv.get("sliding_gradient")
    if grad:
        edge = "" if loc.get("gradient") is None else (
            f"; the edge fit of the contact's location reads {number(loc['gradient'], 3)}")
        rows.append(("gradient", "gradient along sliding g (τ ∝ 1 + g x/a)",
                     pm(grad["gradient"], grad["gradient_sd"]),
                     f"least squares over r < {_mm(grad['region_radius_m'])}, sd from the "
                     f"{grad['covariance_source']}{edge}"))
    elif loc.get("gradient") is not None:
        rows.append(("gradient", "gradient along sliding g (τ ∝ 1 + g x/a)",
                     f"{loc['gradient']:.3f}".replace("-", "−"),
                     "fitted to the shear map with the contact's centre and edge"))
    if inv.get("contact_radius_m") is not None:
        sd = loc.get("radius_sd_m") if loc.get("radius_determined") else None
        rows.append(("contact_radius", "contact radius a",
                     pm(inv["contact_radius_m"], sd, "mm", 1e3),
                     str(inv.get("contact_radius_source", ""))))
    if inv.get("contact_center_m") is not None:
        (x0, y0) = inv["contact_center_m"]
        (sx, sy) = inv.get("contact_center_sd_m") or (None, None)
        rows.append(("contact_center", "apex (x0, y0) in the field's frame"
                     + (" (where the rubber is)" if inv.get("lens_frame") else ""),
                     f"({pm(x0, sx, '', 1e6)}, {pm(y0, sy, '', 1e6)}) µm",
                     str(inv.get("contact_center_source", ""))))
    if con:
        err = con.get("error_estimate") or {}
        rows.append(("tau_v", "viscoelastic shear τ_v (contact model)",
                     pm(con["tau_v_Pa"], err.get("tau_v_Pa"), "MPa", 1e-6),
                     f"{err.get('method', '')}; contact fraction "
                     f"{number(con['contact_fraction'])}; "
                     + ("converged" if con["converged"] else "NOT converged")))
    truth = run.truth()
    if truth is not None:
        a = float(truth["contact_radius_m"])
        tau = float(truth["friction_force_N"]) / (np.pi * a * a)
        rows.append(("truth", "truth (synthetic scene)",
                     f"τ̄ = {number(tau * 1e-6)} MPa, a = {_mm(a)}",
                     "the simulation's own friction force over its contact area "
                     "(synth/truth.npz)"))
    warnings = _warnings(run)
    rows.append(("warnings", "warnings", str(len(warnings)),
                 "listed below the table" if warnings else "none"))
    return rows


def _warnings(run: _Run) -> list[str]:
    out = []
    for name, st in run.stages.items():
        out += [f"{name}: {w}" for w in st["summary"].get("warnings", [])]
    return out


def _summary(doc: Document, run: _Run) -> None:
    doc.summary(_summary_rows(run))
    for w in _warnings(run):
        doc.warning(w)
    sc = run.scene["scene"]
    doc.text(f"Scene {sc['name']} ({run.scene['path']}); preset {sc.get('preset')}; seed "
             f"{sc['seed']}; run folder {run.layout.root.resolve()}; "
             f"{number(run.record['total_wall_time_s'], 3)} s in all.")


# --- the sections -----------------------------------------------------------------------------

#: What the friction stage's cross-checks are (friction.json ``checks``).
CHECKS = {"hertz_m2": "Hertz contact area at the measured load",
          "hertz_radius_m": "Hertz contact radius",
          "images_contrast": "contact zone's contrast in the images",
          "images_m2": "contact area seen in the images",
          "pressure_map_m2": "contact area of the pressure map",
          "shear_map_tau_Pa": "mean shear of the shear map over its contact"}


def _forces(doc: Document, run: _Run) -> None:
    from pipeline.forcelog import read_force_log
    from pipeline.report import figures as F

    fr = run.raw("friction")
    path = run.layout.recorded_inputs(run.record).get("force_log")
    if path is None:
        doc.text("No force log in this scene: no steady window from the forces.")
    else:
        try:
            log = read_force_log(path)
        except InputError as exc:
            doc.warning(f"the force log is not readable any more ({exc}); its figure is left "
                        "out")
        else:
            w = fr.get("window_s")
            doc.figure("forces", F.force_log(log.time_s, log.normal_force_N,
                                             log.tangential_force_N, w and tuple(w),
                                             fr.get("tangential_force_N")),
                       "Friction force F_T(t) and normal force F_N(t) from the force log; "
                       "shaded: the steady-sliding window the averages are taken over.")
    if fr:
        doc.text(f"τ̄ = F_T/A = {pm(fr['tau_mean_Pa'], fr['tau_mean_sd_Pa'], 'MPa', 1e-6)}; "
                 f"F_T = {pm(fr['tangential_force_N'], fr['tangential_force_sd_N'], 'N')} "
                 f"(spread over the window {number(fr['tangential_force_spread_N'], 2)} N); "
                 f"A = {pm(fr['area_m2'], fr.get('area_sd_m2'), 'mm²', 1e6)} from "
                 f"{fr['area_source']}.")
        doc.table(["cross-check", "value"],
                  [[CHECKS.get(k, k.replace("_", " ")), value(k, v)]
                   for k, v in fr["checks"].items()])


def _bias_sentence(bias: dict | None) -> str:
    """What the location's bias correction took off (:mod:`pipeline.inversion.locate`)."""
    if not bias:
        return ""
    if "failed" in bias:
        return f"NOT corrected for the estimator's bias: {bias['failed']}.  "
    (bx, by), (fx, fy) = bias["center_m"], bias["fitted_center_m"]
    return (f"The estimator's own bias on these tracks, measured on the fitted disc's "
            f"noise-free field, ({number(1e6 * bx, 2)}, {number(1e6 * by, 2)}) µm in the apex "
            f"and {number(1e6 * bias['radius_m'], 2)} µm in the radius, is taken off (the fit "
            f"read ({number(1e6 * fx, 2)}, {number(1e6 * fy, 2)}) µm); what of it is not known "
            "is in the sd.  ")


def _material_sentence(lens: dict | None) -> str:
    """Where a contact located where the rubber is (``lens_frame_loads``) lies in material
    coordinates."""
    if not lens:
        return ""
    (mx, my), (r0, r1) = lens["material_center_m"], lens["material_edge_radius_m"]
    return (f"The disc was fitted where the rubber is (lens_frame_loads); in material "
            f"coordinates its edge lies {_mm(r0)}–{_mm(r1)} from its centre "
            f"({number(1e6 * mx, 4)}, {number(1e6 * my, 3)}) µm, the maps' origin.  ")


def _stress_maps(doc: Document, run: _Run) -> None:
    from pipeline.report import figures as F

    st, inv = run.stress(), run.raw("invert")
    loc = inv.get("contact_location")
    if loc:
        (x0, y0), (sx, sy) = loc["center_m"], loc["center_sd_m"]
        radius = (f"radius {pm(loc['radius_m'], loc['radius_sd_m'], 'mm', 1e3)}"
                  if loc["radius_determined"] else
                  "the radius not determined by the field (edge "
                  f"{number(1e6 * loc['edge_width_m'], 2)} µm wide: a shear that falls with "
                  "the pressure), Hertz's kept")
        doc.text(f"Contact located from the shear map's edge: apex at ({pm(x0, sx, '', 1e6)}, "
                 f"{pm(y0, sy, '', 1e6)}) µm in the field's frame, {radius}; gradient along "
                 f"sliding {number(loc['gradient'], 3)}, edge χ² per cell "
                 f"{number(loc['chi2_per_cell'], 3)}, {number(loc['wall_time_s'], 2)} s.  "
                 + _material_sentence(loc.get("lens_frame"))
                 + _bias_sentence(loc.get("estimator_bias"))
                 + "The sd's noise part assumes white displacement errors.")
    f = run.field()
    cells = None
    if f is not None:
        X, Y = np.meshgrid(f.x_m, f.y_m)
        cells = (X[f.count > 0], Y[f.count > 0])
    source = ("from the lens shape and the measured F_N = "
              f"{number(inv.get('normal_force_N'))} N ({inv.get('load_source', '')}): a model, "
              "not a measurement")
    doc.figure("stress", F.stress_maps(st.x_m, st.y_m, st.shear_x_Pa, st.pressure_Pa,
                                       st.shear_x_sd_Pa, st.support_mask, run.outline(),
                                       "lens model", cells),
               f"Shear of the lens on the rubber (negative: against sliding towards +x), the "
               f"pressure {source}, and the shear's posterior sd; grey: not estimated "
               "(outside the contact and its margin); the contact outlined.")
    truth = run.truth()
    origin = inv.get("maps_origin_m") or inv.get("contact_center_m") or (0.0, 0.0)
    doc.figure("profiles", F.stress_profiles(st.x_m, st.y_m, st.shear_x_Pa, st.shear_x_sd_Pa,
                                             st.pressure_Pa, st.support_mask, truth, origin),
               "Profiles through the contact centre with ±2 posterior sd"
               + ("; dashed: the synthetic scene's truth." if truth is not None else "."))
    rows = [["shear maps: χ² per datum", number(inv.get("chi2_per_datum"), 4)],
            ["λ and its rule", f"{number(inv.get('lambda'), 3)} ({inv.get('lambda_rule')})"],
            ["prior", f"{inv.get('prior')}"
             + (f", correlation length {number(1e6 * inv['correlation_length_m'], 3)} µm"
                if inv.get("correlation_length_m") else "")],
            ["method, operator", f"{inv.get('method')}, {inv.get('operator')}"],
            ["iterations, converged", f"{inv.get('iterations')}, {inv.get('converged')}"]]
    te = inv.get("track_errors")
    if te and te.get("markers"):
        rows.append(["errors shared along marker tracks",
                     f"{te['markers']} markers carry one through every frame (median "
                     f"{number(1e6 * te['median_shared_sd_m'], 3)} µm: their measured reference "
                     f"positions'); {te['model']}"
                     + (f" ({te['groups']} groups of linked cells, the largest "
                        f"{te['largest_group_cells']} cells)" if "groups" in te else "")])
    lf = inv.get("lens_frame")
    if lf:
        g, law = lf["sliding_gradient"], lf["shear_pressure_law"]
        rows.append(["in the lens frame (lens_frame_loads)",
                     f"g = {number(g['gradient'], 3)} ± {number(g['gradient_sd'], 2)}, "
                     f"τ0 = {number(1e-6 * g['tau0_Pa'], 4)} MPa, the τ–p slope "
                     f"{number(law['slope'], 3)} ± {number(law['slope_sd'], 2)} "
                     f"(z {number(law['z_uniform'], 2)}): τ / J_s where the rubber is now; "
                     f"the apex is over the material point at "
                     f"x = {number(1e6 * lf['apex_material_position_m'][0], 3)} µm of the "
                     "located contact's centre (the maps and the rows above: per reference "
                     "area, at the material points)"])
    ln = inv.get("lens_normal_pressure")
    if ln:
        rows.append(["the lens's pressure along its normal (lens_normal_pressure)",
                     f"its lateral part p ξ/R, up to "
                     f"{number(1e-3 * ln['max_lateral_traction_Pa'], 3)} kPa radially outward "
                     f"(R = {_mm(ln['lens_radius_m'])}), placed {ln['placed']}, taken off as "
                     "a known load: the shear maps are the friction, tangential to the lens"])
    ls = inv.get("large_strain")
    if ls:
        moved = ", ".join(number(c, 2) for c in ls["changes_in_sd"])
        solve_s = sum(c["nonlinear_time_s"] + c["linear_time_s"] for c in ls["solves"])
        rows.append(["finite strain (large_strain)",
                     f"{ls['outer_steps']} outer steps, the maps moving by {moved} sd "
                     f"(tolerance {number(ls['tolerance_in_sd'], 2)}"
                     + (f"; Δ under-relaxed down to θ = {number(min(ls['relaxation']), 2)}"
                        if min(ls.get("relaxation") or [1.0]) < 1 else "")
                     + "); converged "
                     f"{ls['converged']}" + (f" — {ls['failed']}" if ls.get("failed") else "")
                     + f"; neo-Hookean block of {ls['dofs']} unknowns, fine cell "
                     f"{number(1e6 * ls['fine_cell_m'], 3)} µm"
                     + (f", halved {ls['edge_halvings']}× about the contact's edge"
                        if ls.get("edge_halvings") else "")
                     + f", {number(solve_s, 3)} s"])
    fb = inv.get("finite_block")
    if fb:
        moved = ", then ".join(number(c, 2) for c in fb["changes_in_sd"])
        fe_s = fb["build_s"] + sum(c["solve_s"] for c in fb["solves"])
        last = fb["solves"][-1] if fb["solves"] else {}
        size = (f"Δ up to {number(1e6 * last['max_abs_delta_m'], 3)} µm "
                f"({number(100 * last['max_abs_delta_m'] / last['max_abs_block_m'], 2)} % of "
                f"the block's lateral displacement; {number(1e6 * last['max_abs_varying_m'], 3)}"
                " µm beyond the rigid shift, which the free offset takes); " if last else "")
        rows.append(["the block's free sides (finite_block)",
                     f"{fb['outer_steps']} outer steps, the maps changing by {moved} of their "
                     f"posterior sd between steps; converged: "
                     f"{'yes' if fb['converged'] else 'no'}; " + size
                     + f"linear blocks of {fb['dofs_block']} and {fb['dofs_reference']} "
                     f"unknowns (the reference {number(fb['padding_thicknesses'], 2)} "
                     f"thicknesses wider), fine cell {number(1e6 * fb['fine_cell_m'], 3)} µm; "
                     f"finite elements {number(fe_s, 3)} s"])
    ff, fm = inv.get("friction_force_N"), inv.get("measured_friction_force_N")
    if ff and fm is not None:
        rows.append(["friction force: map vs force log",
                     f"{number(ff[0])} N vs "
                     f"{pm(fm, inv.get('measured_friction_force_sd_N'), 'N')}"])
    doc.table(["inversion", "value"], rows)


def _local_friction_law(doc: Document, run: _Run) -> None:
    from pipeline.report import figures as F

    law = run.raw("invert").get("shear_pressure_law")
    if not law:
        doc.text("Not computed (the draft Fourier maps are not read for the local law).")
        return
    st = run.stress()
    X, Y = np.meshgrid(st.x_m, st.y_m)
    mask = (np.hypot(X, Y) <= law["region_radius_m"]) & (st.pressure_Pa > 0)
    doc.figure("tau_p", F.shear_pressure_scatter(st.shear_x_Pa, st.pressure_Pa, mask, law),
               f"Local shear against local pressure over r < {_mm(law['region_radius_m'])}; "
               f"the line's slope is {number(law['z_uniform'], 2)} sd from a "
               f"pressure-independent shear, τ0 {number(law['z_amontons'], 3)} sd from "
               "Amontons' law; the band over the fitted pressures only.")
    stretch = run.raw("invert").get("shear_stretch_law")
    if stretch:
        doc.text("Against the surface's area stretch J_s = det(I + ∂u/∂X) of the fitted field "
                 f"(J_s from {number(stretch['stretch_min'])} to "
                 f"{number(stretch['stretch_max'])} over the same cells): τ = τ1 + β (J_s − 1) "
                 f"with τ1 = {pm(stretch['tau1_Pa'], stretch['tau1_sd_Pa'], 'MPa', 1e-6)}, β = "
                 f"{pm(stretch['slope_Pa'], stretch['slope_sd_Pa'], 'MPa', 1e-6)} "
                 f"({number(stretch['z_slope'], 2)} sd from a stretch-independent shear).  "
                 "Where the stretch runs along x with the shear's gradient the two laws are "
                 "not told apart by one contact.")
        if st.surface_stretch is not None:
            doc.figure("stretch", F.stretch_law(st.x_m, st.y_m, st.surface_stretch,
                                                st.shear_x_Pa, st.contact_mask, stretch,
                                                run.outline()),
                       "The rubber surface's area stretch over the contact (above 1: "
                       "stretched, at x > 0 where rubber sliding towards +x leaves the "
                       "contact), and the "
                       f"shear against it over r < {_mm(stretch['region_radius_m'])} with the "
                       "fitted line.")


def _displacement_field(doc: Document, run: _Run) -> None:
    import pandas as pd

    from pipeline.report import figures as F

    d, s = run.field(), run.raw("displacement")
    tracks = None
    samples = run.layout.file("displacement", "samples.csv")
    if samples.is_file():
        t = pd.read_csv(samples)
        if "used" in t:
            t = t[t["used"].astype(bool)]
        g = t.groupby(["i", "j"])[["x_m", "y_m", "ux_m", "uy_m"]].mean()
        tracks = tuple(g[c].to_numpy() for c in ("x_m", "y_m", "ux_m", "uy_m"))
    doc.figure("displacement", F.displacement_maps(d.x_m, d.y_m, d.ux_m, d.uy_m, d.sigma_m,
                                                   run.outline(), tracks),
               f"Steady lateral displacement of the rubber's surface, the marker tracks' mean "
               f"displacement, and the standard error of a cell; {100 * d.coverage:.1f} % of "
               "the cells hold data (grey: none); the contact outlined.")
    out = s.get("outliers") or {}
    lat = s.get("lattice") or {}
    w = s.get("steady_window_s") or [None, None]
    rows = [["cells with data", f"{s.get('cells_with_data')} of {s.get('cells')} "
             f"({100 * s.get('coverage', 0):.1f} %)"],
            ["samples (steady marker positions)", s.get("samples")],
            ["steady frames", f"{s.get('steady_frames')}, {number(w[0])}–{number(w[1])} s "
             f"(from the {str(s.get('steady_source', '')).replace('_', ' ')})"],
            ["median standard error of a cell", value("median_sigma_m", s.get("median_sigma_m"))],
            ["outliers removed", f"{out.get('samples_dropped', 0)} samples, "
             f"{out.get('tracks_dropped', 0)} of {out.get('tracks_tested', 0)} tracks tested"],
            ["lattice", f"pitch {number(lat.get('pitch_px'))} px, angle "
             f"{number(np.degrees(lat.get('angle_rad', 0.0)), 3)}°, residual "
             f"{number(lat.get('residual_px'), 2)} px"]]
    doc.table(["displacement field", "value"], rows)


def _detection(doc: Document, run: _Run) -> None:
    from pipeline.imaging.markers import read_markers
    from pipeline.imaging.stack import open_stack
    from pipeline.report import figures as F

    s = run.raw("detect")
    px = run.scene.get("camera", {}).get("pixel_size_m")
    rej = s.get("rejected", {})
    rows = [["dots", f"{s.get('dots')} in {s.get('frames')} frames (median "
             f"{number(s.get('dots_per_frame_median'))} a frame); {s.get('reference_dots')} "
             "in the reference"],
            ["median localisation sd", f"{number(s.get('median_sigma_px'), 3)} px"
             + (f" = {number(1e9 * s['median_sigma_px'] * px, 3)} nm" if px else "")],
            ["median dot width σ", f"{number(s.get('median_width_px'), 3)} px"],
            ["candidates rejected", ", ".join(f"{k.replace('_', ' ')} {v}"
                                              for k, v in rej.items()) or "none"]]
    doc.table(["detection", "value"], rows)
    stack = run.layout.recorded_inputs(run.record).get("stack")
    m = read_markers(run.layout.file("detect", "markers.csv"))
    m0 = m[m["frame"] == 0]
    if stack is not None and stack.exists():
        doc.figure("detection", F.detection_overlay(open_stack(stack).first(),
                                                    m0["x_px"].to_numpy(),
                                                    m0["y_px"].to_numpy(),
                                                    m["sigma_px"].to_numpy(), px),
                   "Frame 0 with its detected dots; the localisation sd of every dot.")


def _contact_model(doc: Document, run: _Run) -> None:
    from pipeline.contact.model import ContactMaps
    from pipeline.report import figures as F

    c = run.raw("contact")
    err = c.get("error_estimate") or {}
    doc.text(f"τ_v = {pm(c['tau_v_Pa'], err.get('tau_v_Pa'), 'MPa', 1e-6)} "
             f"({err.get('method', '')}); contact fraction {number(c['contact_fraction'])} "
             f"(true, curved: {number(c['true_contact_fraction'])}); "
             + ("converged" if c["converged"] else "NOT converged")
             + f" in {c['iterations']} iterations, {number(c['wall_time_s'], 3)} s.")
    z = ContactMaps.load(run.layout.file("contact", "contact.npz"))
    doc.figure("contact", F.contact_maps(z.x_m, z.y_m, z.height_m, z.pressure_Pa),
               "The rigid surface and the contact pressure on the rubber.")
    doc.table(["contact model", "value"],
              [[k.replace("_", " "), value(k, v) if isinstance(v, float) else v]
               for k, v in _kv(c, skip=("material", "surface", "warnings"))])


def _model_versus_experiment(doc: Document, run: _Run) -> None:
    doc.text("A comparison spans runs (a smooth lens and lenses with particles), so it is not "
             "part of one run: `friction-pipeline compare COMPARISON.toml --out DIR` sets "
             "τ = τ_a + τ_v from the contact model beside the runs' τ̄ and their slopes dτ/dφ, "
             "in a report of its own (data_samples/compare_samples.toml is an example).")


def _pair(v: float, sd: float | None, unit: str, factor: float) -> tuple[str, str]:
    """A value and its uncertainty as two cells, to the same decimals ("0.400 MPa",
    "0.013 MPa")."""
    text = pm(v, sd, unit, factor)
    if " ± " not in text:
        return text, "—"
    value_, rest = text.split(" ± ")
    return f"{value_} {unit}".strip(), rest


def _cost_rows(run: _Run) -> list[list]:
    """(stage, state, wall time, number, value, uncertainty, how it is estimated) rows."""
    rows = []
    px = run.scene.get("camera", {}).get("pixel_size_m")
    for st in run.record["stages"]:
        name, s = st["stage"], st["summary"]
        state = "cached" if st["cached"] else "computed"
        t = number(st["wall_time_s"], 3)

        def row(what, val, unc, how, name=name, state=state, t=t):
            rows.append([name, state, t, what, val, unc, how])
        if name == "synth":
            row("frames simulated", str(s.get("n_frames")), "—", "exact (a simulation)")
        elif name == "detect":
            sig = s.get("median_sigma_px")
            row("dots detected", str(s.get("dots")), "—", "counted")
            row("localisation sd of a dot (median)", "—",
                f"{number(sig, 3)} px" + (f" ({number(1e9 * sig * px, 3)} nm)" if px else ""),
                "each dot's fit covariance (its Cramér–Rao bound)")
        elif name == "displacement":
            row("standard error of a field cell (median)", "—",
                value("median_sigma_m", s.get("median_sigma_m")),
                "the samples' sd, calibrated on their scatter between frames")
        elif name == "invert":
            row("shear maps' misfit χ² per datum", number(s.get("chi2_per_datum"), 4), "—",
                "1 when the σ are right (discrepancy principle)")
            law = s.get("shear_pressure_law")
            if law:
                row("τ0 of the local law", *_pair(law["tau0_Pa"], law["tau0_sd_Pa"], "MPa",
                                                  1e-6),
                    f"the {law.get('covariance_source', 'posterior')} covariance of the maps")
        elif name == "friction":
            row("τ̄ = F_T/A", *_pair(s["tau_mean_Pa"], s["tau_mean_sd_Pa"], "MPa", 1e-6),
                "the force's spread and calibration and the area's error, combined")
        elif name == "contact":
            err = s.get("error_estimate") or {}
            row("τ_v", *_pair(s["tau_v_Pa"], err.get("tau_v_Pa"), "MPa", 1e-6),
                str(err.get("method", "")))
    return rows


def _cost_and_error(doc: Document, run: _Run) -> None:
    doc.table(["stage", "state", "wall time (s)", "number", "value", "uncertainty",
               "how the uncertainty is estimated"], _cost_rows(run))


def _scene_and_effects(doc: Document, run: _Run) -> None:
    for name, sect in run.scene.items():
        if name == "material" and "contact" not in run.stages:
            continue  # only the contact model reads [material]
        if isinstance(sect, dict) and _kv(sect):
            doc.text(f"[{name}]")
            doc.table(["key", "value"], _kv(sect))
    doc.table(["effect", "kind", "parameters"],
              [[e["name"], e["kind"], ", ".join(f"{k} = {v}" for k, v in e["params"].items())]
               for e in run.record["effects"]] or [["(none)", "", ""]])


def _inputs_and_provenance(doc: Document, run: _Run) -> None:
    doc.table(["input", "sha256"], [[k, v] for k, v in run.record["inputs"].items()])
    rows = []
    for st in run.record["stages"]:
        rec = _json(run.layout.stage_record(st["stage"])) or {}
        for f, h in rec.get("files", {}).items():
            rows.append([f"{st['stage']}/{f}", h])
    doc.table(["output", "sha256"], rows)


def _software(doc: Document, run: _Run) -> None:
    doc.table(["package", "version"], [[k, v] for k, v in run.record["versions"].items()])
    doc.table(["platform", "value"], [[k, v] for k, v in run.record["platform"].items()])


#: The report's sections in order: (title, function, the stages it needs — any of them).
SECTIONS: tuple[tuple[str, Callable[[Document, _Run], None], tuple[str, ...]], ...] = (
    ("Summary", _summary, ()),
    ("Forces and steady sliding", _forces, ("friction",)),
    ("Stress maps", _stress_maps, ("invert",)),
    ("Local friction law", _local_friction_law, ("invert",)),
    ("Displacement field", _displacement_field, ("displacement",)),
    ("Detection", _detection, ("detect",)),
    ("Contact model", _contact_model, ("contact",)),
    ("Model versus experiment", _model_versus_experiment, ("friction", "contact")),
    ("Cost and error of each number", _cost_and_error, ()),
    ("Appendix A: scene and effects", _scene_and_effects, ()),
    ("Appendix B: inputs and provenance", _inputs_and_provenance, ()),
    ("Appendix C: software", _software, ()),
)


def sections_for(stages) -> list[str]:
    """The titles of the sections a run of these stages gets."""
    return [t for t, _, need in SECTIONS if not need or any(n in stages for n in need)]


def _check_record(record: Any, path: Path) -> None:
    """A run.json the report can read: InputError naming what is missing (an edited file,
    or another version's)."""
    from pipeline.errors import InputError
    from pipeline.run import stage_named

    def bad(what: str) -> InputError:
        return InputError(f"{path}: {what}; not a run record this version can report "
                          "(rerun the scene with `friction-pipeline run SCENE --out DIR`)")

    if not isinstance(record, dict):
        raise bad("the file is not a table")
    for key in ("scene", "stages", "versions", "platform", "total_wall_time_s"):
        if key not in record:
            raise bad(f"it lacks {key!r}")
    if not isinstance(record["stages"], list) or not all(
            isinstance(st, dict) and {"stage", "summary", "cached", "wall_time_s"} <= set(st)
            for st in record["stages"]):
        raise bad("its stages are not a list of stage records (stage, summary, cached, "
                  "wall_time_s)")
    for st in record["stages"]:
        try:
            stage_named(st["stage"])
        except KeyError:
            raise bad(f"it names an unknown stage {st['stage']!r}") from None
    if not isinstance(record["scene"], dict) or "scene" not in record["scene"]:
        raise bad("its scene is not a resolved scene")


def write_report(run_dir: str | Path) -> tuple[Path, Path]:
    """Write ``report.html``, ``report.md`` and the figures into ``RUN_DIR/report/``.

    Raises
    ------
    InputError
        ``run_dir`` holds no run.json.
    """
    layout = RunLayout(Path(run_dir))
    record = layout.read_record()
    _check_record(record, layout.record)
    run = _Run(layout, record, {s["stage"]: s for s in record["stages"]})
    doc = Document(f"Run report — {run.scene['scene']['name']}")
    for title, write, need in SECTIONS:
        if need and not any(n in run.stages for n in need):
            continue  # a section about a stage this scene has not run
        doc.section(title, appendix=title.startswith("Appendix"))
        write(doc, run)
    with AtomicDir(layout.report_dir) as tmp:
        doc.write(tmp.path)
    return layout.report_html, layout.report_md


__all__ = ["SECTIONS", "sections_for", "write_report"]
