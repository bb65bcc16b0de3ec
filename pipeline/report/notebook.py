"""``report.html`` (self-contained, figures embedded) and ``report.md`` of a run folder.

The report reads what the stages wrote (run.json, each stage's JSON, npz and CSV) and never
recomputes a result: it is a view.  Figures are also saved as PNG and SVG beside the report in
``RUN_DIR/report/``.  Its sections are :data:`SECTIONS`, a list of (title, function): a new
section is one function and one entry.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.io import AtomicDir
from pipeline.layout import RunLayout


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple) and len(v) > 8:
        return f"[{', '.join(_fmt(x) for x in v[:4])}, …, {_fmt(v[-1])}] ({len(v)} values)"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


class _Doc:
    """Builds the Markdown and the HTML side by side."""

    def __init__(self, title: str) -> None:
        self.md = [f"# {title}", ""]
        self.html = [f"<h1>{html.escape(title)}</h1>"]
        self.figures: dict[str, tuple[bytes, bytes]] = {}

    def section(self, name: str) -> None:
        self.md += [f"## {name}", ""]
        self.html.append(f'<h2 id="{name.lower().replace(" ", "-")}">{html.escape(name)}</h2>')

    def text(self, s: str) -> None:
        self.md += [s, ""]
        self.html.append(f"<p>{html.escape(s)}</p>")

    def table(self, header: list[str], rows: list[list]) -> None:
        self.md.append("| " + " | ".join(header) + " |")
        self.md.append("| " + " | ".join("---" for _ in header) + " |")
        for r in rows:
            self.md.append("| " + " | ".join(_fmt(c).replace("|", "\\|") for c in r) + " |")
        self.md.append("")
        h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>"
                       for r in rows)
        self.html.append(f"<table><tr>{h}</tr>{body}</table>")

    def figure(self, name: str, fig, caption: str) -> None:
        import matplotlib.pyplot as plt

        png, svg = io.BytesIO(), io.BytesIO()
        fig.savefig(png, format="png", dpi=110)
        fig.savefig(svg, format="svg")
        plt.close(fig)
        self.figures[name] = (png.getvalue(), svg.getvalue())
        self.md += [f"![{caption}](figure_{name}.png)", "", f"*{caption}*", ""]
        b64 = base64.b64encode(png.getvalue()).decode()
        self.html.append(f'<figure><img alt="{html.escape(caption)}" '
                         f'src="data:image/png;base64,{b64}"><figcaption>'
                         f"{html.escape(caption)}</figcaption></figure>")


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def _kv(d: dict, skip=()) -> list[list]:
    return [[k, v] for k, v in d.items() if k not in skip and not isinstance(v, dict)]


@dataclass(frozen=True)
class _Run:
    """What every section reads: the run folder's layout, run.json and its stages by name."""

    layout: RunLayout
    record: dict[str, Any]
    stages: dict[str, dict[str, Any]]

    @property
    def scene(self) -> dict[str, Any]:
        return self.record["scene"]

    def summary(self, name: str) -> Any:
        """The typed summary of stage ``name`` (a :class:`~pipeline.records.StageSummary`)."""
        from pipeline.run import stage_named

        return stage_named(name).summary(self.stages[name]["summary"],
                                         str(self.layout.record))


def _scene_and_effects(doc: _Doc, run: _Run) -> None:
    for name, sect in run.scene.items():
        if name == "material" and "contact" not in run.stages:
            continue  # only the contact model reads [material]
        if isinstance(sect, dict) and _kv(sect):
            doc.text(f"[{name}]")
            doc.table(["key", "value"], _kv(sect))
    doc.table(["effect", "kind", "parameters"],
              [[e["name"], e["kind"], json.dumps(e["params"])] for e in run.record["effects"]]
              or [["(none)", "", ""]])


def _inputs_and_provenance(doc: _Doc, run: _Run) -> None:
    doc.table(["input", "sha256"], [[k, v] for k, v in run.record["inputs"].items()])
    rows = []
    for st in run.record["stages"]:
        rec = _json(run.layout.stage_record(st["stage"])) or {}
        for f, h in rec.get("files", {}).items():
            rows.append([f"{st['stage']}/{f}", h])
    doc.table(["output", "sha256"], rows)


def _detection(doc: _Doc, run: _Run) -> None:
    if "detect" not in run.stages:
        doc.text("Not run (no images in this scene).")
        return

    from pipeline.imaging.markers import read_markers
    from pipeline.imaging.stack import open_stack
    from pipeline.report import figures as F

    doc.table(["quantity", "value"], _kv(run.summary("detect").to_dict()))
    stack = run.layout.recorded_inputs(run.record).get("stack")
    m = read_markers(run.layout.file("detect", "markers.csv"))
    m0 = m[m["frame"] == 0]
    if stack is not None and stack.exists():
        doc.figure("detection", F.detection_overlay(open_stack(stack).first(),
                                                    m0["x_px"].to_numpy(),
                                                    m0["y_px"].to_numpy(),
                                                    m["sigma_px"].to_numpy()),
                   "Frame 0 with its detected dots; localisation sd of every dot.")


def _displacement_field(doc: _Doc, run: _Run) -> None:
    if "displacement" not in run.stages:
        doc.text("Not run.")
        return
    from pipeline.displacement import DisplacementField
    from pipeline.report import figures as F

    d = DisplacementField.load(run.layout.file("displacement", "displacement.npz"))
    doc.table(["quantity", "value"], _kv(run.summary("displacement").to_dict(),
                                         skip=("effects",)))
    doc.figure("displacement", F.displacement_maps(d.x_m, d.y_m, d.ux_m, d.uy_m, d.sigma_m),
               f"Steady lateral displacement and its standard error; "
               f"{100 * d.coverage:.1f} % of the cells hold data.")


def _stress_maps(doc: _Doc, run: _Run) -> None:
    if "invert" not in run.stages:
        doc.text("Not run.")
        return
    from pipeline.inversion import StressMap
    from pipeline.report import figures as F

    st = StressMap.load(run.layout.file("invert", "stress.npz"))
    info = run.summary("invert")
    doc.table(["quantity", "value"], _kv(info.to_dict(), skip=(
        "effects", "shear_pressure_law", "shear_stretch_law")))
    loc = info.details.get("contact_location")
    if loc:
        (x0, y0), (sx, sy) = loc["center_m"], loc["center_sd_m"]
        radius = (f"radius {1e3 * loc['radius_m']:.4f} mm ± {1e6 * loc['radius_sd_m']:.2g} µm"
                  if loc["radius_determined"] else
                  f"the radius not determined by the field (edge {1e6 * loc['edge_width_m']:.0f}"
                  " µm wide: a shear that falls with the pressure), Hertz's kept")
        doc.text(f"Contact located from the shear map's edge: apex at ({1e6 * x0:.1f} ± "
                 f"{1e6 * sx:.1f}, {1e6 * y0:.1f} ± {1e6 * sy:.1f}) µm in the field's frame, "
                 f"{radius}; gradient along sliding {loc['gradient']:.3f}, edge χ²/cell "
                 f"{loc['chi2_per_cell']:.2f}, {loc['wall_time_s']:.1f} s.  The sd assumes white "
                 "displacement errors.")
    for w in info.warnings:
        doc.text(f"Warning: {w}")
    doc.figure("stress", F.stress_maps(st.x_m, st.y_m, st.shear_x_Pa, st.pressure_Pa,
                                       st.shear_x_sd_Pa, st.contact_mask),
               "Shear on the rubber, pressure, and the shear's posterior sd; the contact "
               "outlined.")
    doc.figure("profiles", F.stress_profiles(st.x_m, st.y_m, st.shear_x_Pa, st.shear_x_sd_Pa,
                                             st.pressure_Pa),
               "Profiles through the contact centre with ±2 posterior sd.")


def _local_friction_law(doc: _Doc, run: _Run) -> None:
    law = run.summary("invert").shear_pressure_law if "invert" in run.stages else None
    if not law:
        doc.text("Not computed.")
        return
    from pipeline.inversion import StressMap
    from pipeline.report import figures as F

    st = StressMap.load(run.layout.file("invert", "stress.npz"))
    doc.table(["quantity", "value"], _kv(law))
    X, Y = np.meshgrid(st.x_m, st.y_m)
    mask = (np.hypot(X, Y) <= law["region_radius_m"]) & (st.pressure_Pa > 0)
    doc.figure("tau_p", F.shear_pressure_scatter(st.shear_x_Pa, st.pressure_Pa, mask, law),
               f"Local shear against local pressure over r < {law['region_radius_m']:.3g} m; "
               f"{law['z_uniform']:.1f} sd from a pressure-independent shear, "
               f"{law['z_amontons']:.1f} sd from Amontons' law.")
    stretch = run.summary("invert").shear_stretch_law
    if stretch:
        doc.text("Against the surface's area stretch J_s = det(I + ∂u/∂X) of the fitted field "
                 f"(J_s from {stretch['stretch_min']:.3f} to {stretch['stretch_max']:.3f} over "
                 "the same cells): τ = τ1 + β (J_s − 1) with τ1 = "
                 f"{stretch['tau1_Pa'] / 1e6:.4g} ± {stretch['tau1_sd_Pa'] / 1e6:.2g} MPa, β = "
                 f"{stretch['slope_Pa'] / 1e6:.4g} ± {stretch['slope_sd_Pa'] / 1e6:.2g} MPa "
                 f"({stretch['z_slope']:.1f} sd from a stretch-independent shear).  Where the "
                 "stretch runs along x with the shear's gradient the two laws are not told "
                 "apart by one contact.")


def _friction(doc: _Doc, run: _Run) -> None:
    if "friction" not in run.stages:
        doc.text("Not run.")
        return
    fr = run.summary("friction")
    doc.text(f"τ̄ = F_T/A = {fr.tau_mean_Pa / 1e6:.4f} ± {fr.tau_mean_sd_Pa / 1e6:.4f} "
             f"MPa; F_T = {fr.tangential_force_N:.4f} ± {fr.tangential_force_sd_N:.2g}"
             f" N over {fr.window_s[0]:.3g}–{fr.window_s[1]:.3g} s; A = "
             f"{fr.area_m2 * 1e6:.4f} mm² from {fr.area_source}.")
    doc.table(["check", "value"], [[k, v] for k, v in fr.checks.items()])
    for w in fr.warnings:
        doc.text(f"Warning: {w}")


def _contact_model(doc: _Doc, run: _Run) -> None:
    if "contact" not in run.stages:
        doc.text("Not run (no [contact] in this scene).")
        return
    from pipeline.report import figures as F

    c = run.summary("contact")
    state = "converged" if c.converged else "NOT converged"
    doc.text(f"τ_v = {c.tau_v_Pa:.4g} Pa ± {c.error_estimate['tau_v_Pa']:.2g} "
             f"({c.error_estimate['method']}); contact fraction {c.contact_fraction:.4g} "
             f"(true, curved: {c.true_contact_fraction:.4g}); {state} in {c.iterations} "
             f"iterations, {c.wall_time_s:.2f} s.")
    doc.table(["quantity", "value"], _kv(c.to_dict(), skip=("material", "surface")))
    from pipeline.contact.model import ContactMaps

    z = ContactMaps.load(run.layout.file("contact", "contact.npz"))
    doc.figure("contact", F.contact_maps(z.x_m, z.y_m, z.height_m, z.pressure_Pa),
               "The rigid surface and the contact pressure.")
    for w in c.warnings:
        doc.text(f"Warning: {w}")


def _model_versus_experiment(doc: _Doc, run: _Run) -> None:
    doc.text("A comparison spans runs (a smooth lens and lenses with particles), so it is not "
             "part of one run: `friction-pipeline compare COMPARISON.toml --out DIR` sets "
             "τ = τ_a + τ_v from the contact model beside the runs' τ̄ and their slopes dτ/dφ.")


def _cost_and_error(doc: _Doc, run: _Run) -> None:
    rows = []
    for s in run.record["stages"]:
        err = run.summary(s["stage"]).error
        rows.append([s["stage"], "cached" if s["cached"] else "computed", s["wall_time_s"],
                     json.dumps(err) if isinstance(err, dict) else err])
    doc.table(["stage", "state", "wall time (s)", "error estimate"], rows)


def _software(doc: _Doc, run: _Run) -> None:
    doc.table(["package", "version"], [[k, v] for k, v in run.record["versions"].items()])
    doc.table(["platform", "value"], [[k, v] for k, v in run.record["platform"].items()])


SECTIONS: tuple[tuple[str, Callable[[_Doc, _Run], None]], ...] = (
    ("Scene and effects", _scene_and_effects),
    ("Inputs and provenance", _inputs_and_provenance),
    ("Detection", _detection),
    ("Displacement field", _displacement_field),
    ("Stress maps", _stress_maps),
    ("Local friction law", _local_friction_law),
    ("Friction", _friction),
    ("Contact model", _contact_model),
    ("Model versus experiment", _model_versus_experiment),
    ("Cost and error of each number", _cost_and_error),
    ("Software", _software),
)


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
    scene = run.scene
    doc = _Doc(f"Run report — {scene['scene']['name']}")
    doc.text(f"Run folder {layout.root.resolve()}; total {record['total_wall_time_s']:.2f} s; "
             f"preset {scene['scene'].get('preset')}; seed {scene['scene']['seed']}.")
    for title, write in SECTIONS:
        doc.section(title)
        write(doc, run)

    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;"
             "padding:2px 6px;font-size:0.85em;text-align:left}img{max-width:100%}"
             "figcaption{font-size:0.85em;color:#444}")
    page = ("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>"
            f"{html.escape(scene['scene']['name'])}</title><style>{style}</style></head><body>"
            + "\n".join(doc.html) + "</body></html>")
    with AtomicDir(layout.report_dir) as tmp:
        for name, (png, svg) in doc.figures.items():
            tmp.path(f"figure_{name}.png").write_bytes(png)
            tmp.path(f"figure_{name}.svg").write_bytes(svg)
        tmp.path(layout.report_html.name).write_text(page, encoding="utf-8")
        tmp.path(layout.report_md.name).write_text("\n".join(doc.md) + "\n", encoding="utf-8")
    return layout.report_html, layout.report_md


__all__ = ["SECTIONS", "write_report"]
