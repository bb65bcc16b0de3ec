"""Opening a report as a reader would: its summary block by key, its figures by name, and —
where Chromium is installed — the page rendered headless with every image loaded."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.image as mpimg


class _Page(HTMLParser):
    """The summary rows (data-key → [quantity, value, how]) and the figures (id → png)."""

    def __init__(self) -> None:
        super().__init__()
        self.summary: dict[str, list[str]] = {}
        self.figures: dict[str, bytes] = {}
        self._row: str | None = None
        self._cell: list[str] | None = None
        self._figure: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr" and "data-key" in a:
            self._row = a["data-key"]
            self.summary[self._row] = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "figure":
            self._figure = a.get("id", "").removeprefix("figure-")
        elif tag == "img" and self._figure is not None:
            src = a.get("src", "")
            assert src.startswith("data:image/png;base64,"), "figures are embedded PNG"
            self.figures[self._figure] = base64.b64decode(src.split(",", 1)[1])

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self.summary[self._row].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr":
            self._row = None
        elif tag == "figure":
            self._figure = None


def open_report(html_path: Path) -> _Page:
    """Parse a report: its summary block and its figures, each decoded as an image."""
    page = _Page()
    text = Path(html_path).read_text(encoding="utf-8")
    page.feed(text)
    assert text.index('id="summary"') < text.index("<h2", text.index("<h2") + 1), \
        "the summary block comes first"
    for name, png in page.figures.items():
        arr = mpimg.imread(io.BytesIO(png), format="png")
        assert arr.shape[0] > 100 and arr.shape[1] > 100, name
    md = Path(html_path).with_suffix(".md")
    for ref in re.findall(r"\]\((figure_[a-z_]+\.png)\)", md.read_text(encoding="utf-8")):
        assert (md.parent / ref).is_file() and (md.parent / ref.replace(".png", ".svg")).is_file()
    return page


def chromium_loads(html_path: Path, tmp_path: Path, summary_keys: list[str]) -> bool | None:
    """Render the page in headless Chromium: every image loaded and the summary rows there.
    None where Chromium is not installed (Debian: apt-get install chromium)."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        return None
    page = Path(html_path).read_text(encoding="utf-8")
    probe = ("<script>window.addEventListener('load',()=>{const i=[...document.images];"
             "const k=[...document.querySelectorAll('#summary tr[data-key]')]"
             ".map(r=>r.dataset.key).join(',');"
             "document.body.setAttribute('data-loaded',i.filter(x=>x.complete&&x.naturalWidth>0)"
             ".length+'/'+i.length);document.body.setAttribute('data-keys',k)});</script>")
    probe_file = tmp_path / f"probe_{Path(html_path).parent.name}.html"
    probe_file.write_text(page.replace("</body>", probe + "</body>"), encoding="utf-8")
    dom = subprocess.run([exe, "--headless", "--disable-gpu", "--no-sandbox",
                          "--virtual-time-budget=5000", "--dump-dom", probe_file.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    loaded = re.search(r'data-loaded="(\d+)/(\d+)"', dom)
    keys = re.search(r'data-keys="([^"]*)"', dom)
    assert loaded and loaded.group(1) == loaded.group(2) and int(loaded.group(2)) >= 1, \
        "every image of the page loads in Chromium"
    assert keys and set(summary_keys) <= set(keys.group(1).split(","))
    return True
