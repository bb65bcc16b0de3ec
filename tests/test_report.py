"""The lab-notebook report: every section, every figure decodes, and (with Chromium) loads."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess

import matplotlib.image as mpimg
import pytest

from pipeline.cli import main
from pipeline.report.notebook import SECTIONS
from pipeline.run import run_scene
from pipeline.scene import load_scene
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    run_scene(load_scene(SAMPLES / "experiment_smooth_uniform.toml"), out / "r")
    return out / "r" / "report"


def test_every_section_and_figure(report):
    page = (report / "report.html").read_text(encoding="utf-8")
    md = (report / "report.md").read_text(encoding="utf-8")
    for name, _ in SECTIONS:
        assert f"## {name}" in md and f">{name}</h2>" in page
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(imgs) >= 5  # detection, displacement, stress, profiles, τ–p
    for b64 in imgs:
        arr = mpimg.imread(io.BytesIO(base64.b64decode(b64)), format="png")
        assert arr.shape[0] > 100 and arr.shape[1] > 100
    for ref in re.findall(r"\]\((figure_[a-z_]+\.png)\)", md):
        assert (report / ref).is_file() and (report / ref.replace(".png", ".svg")).is_file()
    assert "τ̄ = F_T/A" in md and "sha256" in md
    assert "friction-pipeline compare" in md  # the model comparison says where it lives
    # where the contact was found, with its sd
    assert "Contact located from the shear map's edge: apex at (" in md


def test_report_renders_in_chromium(report, tmp_path):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium not installed (Debian: apt-get install chromium): the report's "
                    "images were checked by decoding them instead")
    page = (report / "report.html").read_text(encoding="utf-8")
    probe = ("<script>window.addEventListener('load',()=>{const i=[...document.images];"
             "document.body.setAttribute('data-loaded',i.filter(x=>x.complete&&x.naturalWidth>0)"
             ".length+'/'+i.length)});</script>")
    (tmp_path / "r.html").write_text(page.replace("</body>", probe + "</body>"))
    dom = subprocess.run([exe, "--headless", "--disable-gpu", "--no-sandbox",
                          "--virtual-time-budget=5000", "--dump-dom",
                          (tmp_path / "r.html").as_uri()], capture_output=True, text=True,
                         timeout=120).stdout
    loaded = re.search(r'data-loaded="(\d+)/(\d+)"', dom)
    assert loaded and loaded.group(1) == loaded.group(2) and int(loaded.group(2)) >= 5


def test_report_command(report, tmp_path, capsys):
    assert main(["report", str(report.parent)]) == 0
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "run folder not found" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "no run.json" in capsys.readouterr().err
