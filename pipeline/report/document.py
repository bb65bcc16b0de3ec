"""A report as Markdown and self-contained HTML side by side, with its figures (PNG + SVG).

The three reports (a run's, a comparison's, a sweep's) are written through one
:class:`Document`, so they share their look and their structure: a title, a **summary block**
(``<table id="summary">``, one row a headline number, each row's ``data-key`` naming it for
scripts and tests), sections, figures (``<figure id="figure-NAME">``) and tables.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable
from pathlib import Path


def cell(v) -> str:
    """A table cell for people (appendix tables of raw keys and values)."""
    from pipeline.report.units import number

    if isinstance(v, bool) or v is None:
        return "—" if v is None else str(v).lower()
    if isinstance(v, float):
        return number(v, 6)
    if isinstance(v, list | tuple) and len(v) > 8:
        return f"[{', '.join(cell(x) for x in v[:4])}, …, {cell(v[-1])}] ({len(v)} values)"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(cell(x) for x in v) + "]"
    return str(v)


STYLE = ("body{font-family:sans-serif;max-width:1150px;margin:auto;padding:1em;color:#222}"
         "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;"
         "padding:2px 6px;font-size:0.85em;text-align:left;vertical-align:top}"
         "img{max-width:100%}figcaption{font-size:0.85em;color:#444}"
         "#summary th{background:#f0f4f8}#summary td:nth-child(2){font-weight:bold;"
         "white-space:nowrap}.warning{color:#8a1c00;font-weight:bold}"
         "h2.appendix{color:#666}")


class Document:
    """Builds one report's Markdown and HTML together."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.md = [f"# {title}", ""]
        self.html = [f"<h1>{html.escape(title)}</h1>"]
        self.figures: dict[str, tuple[bytes, bytes]] = {}

    def section(self, name: str, appendix: bool = False) -> None:
        self.md += [f"## {name}", ""]
        cls = ' class="appendix"' if appendix else ""
        self.html.append(f'<h2 id="{name.lower().replace(" ", "-")}"{cls}>'
                         f"{html.escape(name)}</h2>")

    def text(self, s: str) -> None:
        self.md += [s, ""]
        self.html.append(f"<p>{html.escape(s)}</p>")

    def warning(self, s: str) -> None:
        self.md += [f"**Warning:** {s}", ""]
        self.html.append(f'<p class="warning">Warning: {html.escape(s)}</p>')

    def summary(self, rows: list[tuple[str, str, str, str]]) -> None:
        """The summary block: ``(key, quantity, value, how it was measured)`` rows."""
        self.md.append("| quantity | value | how it was measured |")
        self.md.append("| --- | --- | --- |")
        for _, name, value, how in rows:
            self.md.append(f"| {name} | **{value}** | {how.replace('|', '/')} |")
        self.md.append("")
        body = "".join(f'<tr data-key="{html.escape(k)}"><th>{html.escape(name)}</th>'
                       f"<td>{html.escape(value)}</td><td>{html.escape(how)}</td></tr>"
                       for k, name, value, how in rows)
        self.html.append('<table id="summary"><tr><th>quantity</th><th>value</th>'
                         f"<th>how it was measured</th></tr>{body}</table>")

    def table(self, header: list[str], rows: list[list]) -> None:
        self.md.append("| " + " | ".join(header) + " |")
        self.md.append("| " + " | ".join("---" for _ in header) + " |")
        for r in rows:
            self.md.append("| " + " | ".join(cell(c).replace("|", "\\|") for c in r) + " |")
        self.md.append("")
        h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(cell(c))}</td>" for c in r) + "</tr>"
                       for r in rows)
        self.html.append(f"<table><tr>{h}</tr>{body}</table>")

    def figure(self, name: str, fig, caption: str) -> None:
        import matplotlib.pyplot as plt

        png, svg = io.BytesIO(), io.BytesIO()
        fig.savefig(png, format="png", dpi=110)
        # the layout found for the PNG holds for the SVG: solving it again costs as much as
        # drawing the figure
        fig.set_layout_engine("none")
        fig.savefig(svg, format="svg")
        plt.close(fig)
        self.figures[name] = (png.getvalue(), svg.getvalue())
        self.md += [f"![{caption}](figure_{name}.png)", "", f"*{caption}*", ""]
        b64 = base64.b64encode(png.getvalue()).decode()
        self.html.append(f'<figure id="figure-{name}"><img alt="{html.escape(caption)}" '
                         f'src="data:image/png;base64,{b64}"><figcaption>'
                         f"{html.escape(caption)}</figcaption></figure>")

    def page(self) -> str:
        return ("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>"
                f"{html.escape(self.title)}</title><style>{STYLE}</style></head><body>"
                + "\n".join(self.html) + "</body></html>")

    def write(self, path: Callable[[str], Path], stem: str = "report") -> None:
        """Write ``STEM.html``, ``STEM.md`` and ``figure_NAME.png/.svg`` where ``path(name)``
        says (an :class:`~pipeline.io.AtomicDir`'s ``path``, so all appear together)."""
        for name, (png, svg) in self.figures.items():
            path(f"figure_{name}.png").write_bytes(png)
            path(f"figure_{name}.svg").write_bytes(svg)
        path(f"{stem}.html").write_text(self.page(), encoding="utf-8")
        path(f"{stem}.md").write_text("\n".join(self.md) + "\n", encoding="utf-8")


__all__ = ["Document", "cell"]
