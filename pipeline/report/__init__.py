"""Lab-notebook reports of a run folder: figures (PNG and SVG) and report.html / report.md."""
