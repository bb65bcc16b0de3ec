"""``report.html`` (self-contained, figures embedded) and ``report.md`` of a run folder.

The report reads what the stages wrote (run.json, each stage's JSON, npz and CSV) and never
recomputes a result: it is a view.  Figures are also saved as PNG and SVG beside the report in
``RUN_DIR/report/``.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io import AtomicDir, load_npz

SECTIONS = ("Scene and effects", "Inputs and provenance", "Detection", "Displacement field",
            "Stress maps", "Local friction law", "Friction", "Contact model",
            "Model versus experiment", "Cost and error of each number", "Software")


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


def write_report(run_dir: str | Path) -> tuple[Path, Path]:
    """Write ``report.html``, ``report.md`` and the figures into ``RUN_DIR/report/``.

    Raises
    ------
    InputError
        ``run_dir`` holds no run.json.
    """
    from pipeline.report import figures as F

    run_dir = Path(run_dir)
    record = _json(run_dir / "run.json")
    if record is None:
        raise InputError(f"{run_dir}: no run.json: not a run folder (run `friction-pipeline "
                         "run SCENE --out DIR` first)")
    stages = {s["stage"]: s for s in record["stages"]}
    scene = record["scene"]
    doc = _Doc(f"Run report — {scene['scene']['name']}")
    doc.text(f"Run folder {run_dir.resolve()}; total {record['total_wall_time_s']:.2f} s; "
             f"preset {scene['scene'].get('preset')}; seed {scene['scene']['seed']}.")

    doc.section(SECTIONS[0])
    for name, sect in scene.items():
        if name == "material" and "contact" not in stages:
            continue  # only the contact model reads [material]
        if isinstance(sect, dict) and _kv(sect):
            doc.text(f"[{name}]")
            doc.table(["key", "value"], _kv(sect))
    doc.table(["effect", "kind", "parameters"],
              [[e["name"], e["kind"], json.dumps(e["params"])] for e in record["effects"]]
              or [["(none)", "", ""]])

    doc.section(SECTIONS[1])
    doc.table(["input", "sha256"], [[k, v] for k, v in record["inputs"].items()])
    rows = []
    for st in record["stages"]:
        rec = _json(run_dir / st["stage"] / "stage.json") or {}
        for f, h in rec.get("files", {}).items():
            rows.append([f"{st['stage']}/{f}", h])
    doc.table(["output", "sha256"], rows)

    doc.section(SECTIONS[2])
    if "detect" in stages:
        import pandas as pd

        from pipeline.imaging.stack import open_stack

        s = stages["detect"]["summary"]
        doc.table(["quantity", "value"], _kv(s))
        stack = run_dir / "synth" / "stack.tif"
        if not stack.is_file() and scene.get("inputs"):
            stack = Path(scene["path"]).parent / scene["inputs"]["stack"]
        m = pd.read_csv(run_dir / "detect" / "markers.csv")
        m0 = m[m["frame"] == 0]
        if stack.exists():
            doc.figure("detection", F.detection_overlay(open_stack(stack).first(),
                                                        m0["x_px"].to_numpy(),
                                                        m0["y_px"].to_numpy(),
                                                        m["sigma_px"].to_numpy()),
                       "Frame 0 with its detected dots; localisation sd of every dot.")
    else:
        doc.text("Not run (no images in this scene).")

    doc.section(SECTIONS[3])
    if "displacement" in stages:
        d = load_npz(run_dir / "displacement" / "displacement.npz")
        info = stages["displacement"]["summary"]
        doc.table(["quantity", "value"], _kv(info, skip=("effects",)))
        doc.figure("displacement", F.displacement_maps(d["x_m"], d["y_m"], d["ux_m"],
                                                       d["uy_m"], d["sigma_m"]),
                   f"Steady lateral displacement and its standard error; "
                   f"{100 * float(np.mean(d['count'] > 0)):.1f} % of the cells hold data.")
    else:
        doc.text("Not run.")

    doc.section(SECTIONS[4])
    law = None
    if "invert" in stages:
        st = load_npz(run_dir / "invert" / "stress.npz")
        info = stages["invert"]["summary"]
        law = info.get("shear_pressure_law")
        doc.table(["quantity", "value"], _kv(info, skip=("effects", "shear_pressure_law")))
        for w in info.get("warnings", []):
            doc.text(f"Warning: {w}")
        doc.figure("stress", F.stress_maps(st["x_m"], st["y_m"], st["shear_x_Pa"],
                                           st["pressure_Pa"], st["shear_x_sd_Pa"],
                                           st["contact_mask"]),
                   "Shear on the rubber, pressure, and the shear's posterior sd; the contact "
                   "outlined.")
        doc.figure("profiles", F.stress_profiles(st["x_m"], st["y_m"], st["shear_x_Pa"],
                                                 st["shear_x_sd_Pa"], st["pressure_Pa"]),
                   "Profiles through the contact centre with ±2 posterior sd.")
    else:
        doc.text("Not run.")

    doc.section(SECTIONS[5])
    if law:
        doc.table(["quantity", "value"], _kv(law))
        X, Y = np.meshgrid(st["x_m"], st["y_m"])
        mask = (np.hypot(X, Y) <= law["region_radius_m"]) & (st["pressure_Pa"] > 0)
        doc.figure("tau_p", F.shear_pressure_scatter(st["shear_x_Pa"], st["pressure_Pa"], mask,
                                                     law),
                   f"Local shear against local pressure over r < {law['region_radius_m']:.3g} m; "
                   f"{law['z_uniform']:.1f} sd from a pressure-independent shear, "
                   f"{law['z_amontons']:.1f} sd from Amontons' law.")
    else:
        doc.text("Not computed.")

    doc.section(SECTIONS[6])
    if "friction" in stages:
        fr = stages["friction"]["summary"]
        doc.text(f"τ̄ = F_T/A = {fr['tau_mean_Pa'] / 1e6:.4f} ± {fr['tau_mean_sd_Pa'] / 1e6:.4f} "
                 f"MPa; F_T = {fr['tangential_force_N']:.4f} ± {fr['tangential_force_sd_N']:.2g}"
                 f" N over {fr['window_s'][0]:.3g}–{fr['window_s'][1]:.3g} s; A = "
                 f"{fr['area_m2'] * 1e6:.4f} mm² from {fr['area_source']}.")
        doc.table(["check", "value"], [[k, v] for k, v in fr["checks"].items()])
        for w in fr.get("warnings", []):
            doc.text(f"Warning: {w}")
    else:
        doc.text("Not run.")

    doc.section(SECTIONS[7])
    if "contact" in stages:
        c = stages["contact"]["summary"]
        state = "converged" if c["converged"] else "NOT converged"
        doc.text(f"τ_v = {c['tau_v_Pa']:.4g} Pa ± {c['error_estimate']['tau_v_Pa']:.2g} "
                 f"({c['error_estimate']['method']}); contact fraction "
                 f"{c['contact_fraction']:.4g}; {state} in {c['iterations']} iterations, "
                 f"{c['wall_time_s']:.2f} s.")
        doc.table(["quantity", "value"], _kv(c, skip=("material", "surface")))
        z = load_npz(run_dir / "contact" / "contact.npz")
        doc.figure("contact", F.contact_maps(z["x_m"], z["y_m"], z["height_m"],
                                             z["pressure_Pa"]),
                   "The rigid surface and the contact pressure.")
        for w in c.get("warnings", []):
            doc.text(f"Warning: {w}")
    else:
        doc.text("Not run (no [contact] in this scene).")

    doc.section(SECTIONS[8])
    doc.text("A comparison spans runs (a smooth lens and lenses with particles), so it is not "
             "part of one run: `friction-pipeline compare COMPARISON.toml --out DIR` sets "
             "τ = τ_a + τ_v from the contact model beside the runs' τ̄ and their slopes dτ/dφ.")

    doc.section(SECTIONS[9])
    rows = []
    for s in record["stages"]:
        summ = s["summary"]
        err = summ.get("error_estimate") or summ.get("chi2_per_datum") or \
            summ.get("tau_mean_sd_Pa") or ""
        rows.append([s["stage"], "cached" if s["cached"] else "computed", s["wall_time_s"],
                     json.dumps(err) if isinstance(err, dict) else err])
    doc.table(["stage", "state", "wall time (s)", "error estimate"], rows)

    doc.section(SECTIONS[10])
    doc.table(["package", "version"], [[k, v] for k, v in record["versions"].items()])
    doc.table(["platform", "value"], [[k, v] for k, v in record["platform"].items()])

    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;"
             "padding:2px 6px;font-size:0.85em;text-align:left}img{max-width:100%}"
             "figcaption{font-size:0.85em;color:#444}")
    page = ("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>"
            f"{html.escape(scene['scene']['name'])}</title><style>{style}</style></head><body>"
            + "\n".join(doc.html) + "</body></html>")
    out = run_dir / "report"
    with AtomicDir(out) as tmp:
        for name, (png, svg) in doc.figures.items():
            tmp.path(f"figure_{name}.png").write_bytes(png)
            tmp.path(f"figure_{name}.svg").write_bytes(svg)
        tmp.path("report.html").write_text(page, encoding="utf-8")
        tmp.path("report.md").write_text("\n".join(doc.md) + "\n", encoding="utf-8")
    return out / "report.html", out / "report.md"


__all__ = ["SECTIONS", "write_report"]
