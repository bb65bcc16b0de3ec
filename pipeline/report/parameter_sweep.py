"""The report of a parameter sweep (``friction-pipeline sweep``).

``OUT/report.html`` and ``OUT/report.md`` beside ``results.csv``: a summary block (points
run, failed and reused; each swept parameter's range and each output's, in physical units;
every failure), the outputs against each swept parameter with each point's own error bar
where its stage reports one, and the table of points.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.report.document import Document
from pipeline.report.units import axis_label, number, quantity


def sd_column(output: str, columns) -> str | None:
    """The column holding ``output``'s own standard deviation or error, if a point's
    summary reports one: ``tau_mean_Pa`` → ``tau_mean_sd_Pa``, ``tau_v_Pa`` →
    ``error_estimate.tau_v_Pa``."""
    stem, _, unit = output.rpartition("_")
    for c in (f"{stem}_sd_{unit}" if stem else "", f"error_estimate.{output}"):
        if c and c in columns:
            return c
    return None


def _scaled(v: pd.Series, factor: float) -> pd.Series:
    """A numeric column in display units; any other (a preset's name) as text, plotted as
    categories."""
    if pd.api.types.is_numeric_dtype(v) and not pd.api.types.is_bool_dtype(v):
        return v * factor
    return v.astype(str)


def _range(key: str, v: pd.Series) -> str:
    # a flag (True/False, NaN for failed points), not a parameter valued 0 and 1 (0 == False)
    if pd.api.types.is_bool_dtype(v) or (len(v.dropna()) and all(
            isinstance(x, bool | np.bool_) for x in v.dropna())):
        n = int(v.fillna(False).astype(bool).sum())
        return f"true at {n} of {len(v)} points"
    if not pd.api.types.is_numeric_dtype(v):
        return ", ".join(str(x) for x in dict.fromkeys(v.dropna()))
    v = pd.to_numeric(v, errors="coerce").dropna()
    if v.empty:
        return "—"
    _, unit, f = quantity(key, v)
    lo, hi = float(v.min()) * f, float(v.max()) * f
    text = number(lo) if lo == hi else f"{number(lo)} to {number(hi)}"
    return f"{text} {unit}".strip()


def sweep_figure(table: pd.DataFrame, params: list[str], outputs: list[str], name: str):
    """Each output against each swept parameter: one line per value of the other parameter
    when two are swept, each point with its own error bar (2 sd) where it has one; with more
    than two, the mean ± sd over the others.  None when nothing numeric was swept."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = table[table["status"] == "ok"]
    numeric = [o for o in outputs if o in ok and pd.api.types.is_numeric_dtype(ok[o])
               and not pd.api.types.is_bool_dtype(ok[o]) and ok[o].notna().any()]
    swept = [p for p in params if table[p].nunique() > 1]
    if ok.empty or not numeric or not swept:
        return None
    fig, axes = plt.subplots(len(numeric), len(swept), squeeze=False,
                             figsize=(4.6 * len(swept), 3.4 * len(numeric)),
                             constrained_layout=True)
    for i, o in enumerate(numeric):
        ylab, fy = axis_label(o, ok[o])
        sd = sd_column(o, ok.columns)
        for j, p in enumerate(swept):
            ax = axes[i][j]
            xlab, fx = axis_label(p, pd.to_numeric(ok[p], errors="coerce"))
            others = [q for q in swept if q != p]
            if len(others) == 1:
                q = others[0]
                qname, qunit, fq = quantity(q, pd.to_numeric(ok[q], errors="coerce"))
                for qv, g in ok.groupby(q):
                    g = g.sort_values(p)
                    qtext = (number(float(qv) * fq) if isinstance(qv, int | float | np.number)
                             else str(qv))
                    ax.errorbar(_scaled(g[p], fx), g[o] * fy, marker="o", capsize=3,
                                yerr=None if sd is None else 2 * g[sd] * fy,
                                label=f"{qname} = {qtext} {qunit}".strip())
                ax.legend(fontsize=7)
            elif not others:
                g = ok.sort_values(p)
                ax.errorbar(_scaled(g[p], fx), g[o] * fy, marker="o", capsize=3,
                            yerr=None if sd is None else 2 * g[sd] * fy)
            else:
                g = ok.groupby(p)[o]
                m, s = g.mean(), g.std()
                ax.errorbar(_scaled(pd.Series(m.index), fx), m.values * fy,
                            yerr=s.fillna(0).values * fy, marker="o", capsize=3)
                ax.set_title("mean ± sd over the other parameters", fontsize=8)
            ax.set_xlabel(xlab)
            ax.set_ylabel(ylab)
            ax.grid(alpha=0.3)
    fig.suptitle(f"sweep {name}" + ("; error bars: ± 2 sd of each point" if any(
        sd_column(o, ok.columns) for o in numeric) else ""), fontsize=9)
    return fig


def write_sweep_report(table: pd.DataFrame, params: list[str], outputs: list[str],
                       name: str, path: Callable[[str], Path], source: str = "") -> None:
    """Write ``sweep.png``, ``report.html`` and ``report.md`` where ``path(name)`` says."""
    ok = table[table["status"] == "ok"]
    failed = table[table["status"] != "ok"]
    doc = Document(f"Parameter sweep — {name}")
    doc.section("Summary")
    cached = int(table["cached"].sum()) if "cached" in table else 0
    rows = [("points", "points", f"{len(ok)} of {len(table)} ok",
             f"{len(failed)} failed, {cached} reused from an earlier run (their key unchanged)")]
    for p in params:
        rows.append((f"param:{p}", f"swept: {quantity(p)[0]}", _range(p, table[p]), p))
    for o in outputs:
        if o in ok:
            sd = sd_column(o, ok.columns)
            rows.append((f"output:{o}", quantity(o, pd.to_numeric(ok[o], errors="coerce"))[0],
                         _range(o, ok[o]), o + (f" (its sd: {sd})" if sd else "")))
    rows.append(("warnings", "failed points", str(len(failed)),
                 "listed below the table, with the points' own warnings" if len(failed)
                 else "none; the points' own warnings below the table"))
    doc.summary(rows)
    for _, r in failed.iterrows():
        doc.warning(f"point {r['id']} failed: {r['error']}")
    if "warnings" in table:  # the points' own warnings, each once with the points it hit
        hit: dict[str, list[str]] = {}
        for _, r in ok.iterrows():
            for w in str(r["warnings"] or "").split(" | "):
                if w and w != "nan":
                    hit.setdefault(w, []).append(str(r["id"]))
        for w, ids in hit.items():
            doc.warning(f"{len(ids)} of {len(ok)} points: {w}")
    if source:
        doc.text(f"Sweep file {source}.")
    fig = sweep_figure(table, params, outputs, name)
    if fig is not None:
        doc.section("Outputs against the swept parameters")
        fig.savefig(path("sweep.png"), dpi=110)
        doc.figure("sweep", fig, "Each output against each swept parameter, in physical "
                                 "units; error bars where the point's stage reports its "
                                 "own sd or error.")
    doc.section("Points")
    cols = ["id", *params, *[o for o in outputs if o in table], "status", "wall_time_s"]
    header = []
    for c in cols:
        if c in params or c in outputs:
            header.append(axis_label(c, pd.to_numeric(table[c], errors="coerce"))[0])
        else:
            header.append({"wall_time_s": "wall time (s)"}.get(c, c))
    body = []
    for _, r in table.iterrows():
        line = []
        for c in cols:
            v = r[c]
            if (c in params or c in outputs) and isinstance(v, int | float | np.number) \
                    and not isinstance(v, bool | np.bool_):
                f = axis_label(c, pd.to_numeric(table[c], errors="coerce"))[1]
                line.append(number(float(v) * f))
            else:
                line.append(number(float(v), 3) if c == "wall_time_s" else v)
        body.append(line)
    doc.table(header, body)
    doc.write(path)


__all__ = ["sd_column", "sweep_figure", "write_sweep_report"]
