"""The lab-notebook report: results first, the figures a reader trusts, and (with Chromium)
every kind of run's report rendered with its images loaded."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.report import figures as F
from pipeline.report.notebook import sections_for
from pipeline.run import run_scene
from pipeline.scene import load_scene
from tests.conftest import SAMPLES
from tests.report_checks import chromium_loads, open_report


def _number(text: str) -> float:
    """The first number of a formatted value ("0.400 ± 0.013 MPa" → 0.4)."""
    return float(re.search(r"[−-]?\d+(\.\d+)?(e[−-]?\d+)?", text).group().replace("−", "-"))


@pytest.fixture
def report(smooth_experiment_run):
    return smooth_experiment_run[0] / "report"


@pytest.mark.xdist_group("smooth_experiment_run")
def test_the_report_opens_with_its_results_then_its_figures(report, tmp_path):
    run = report.parent
    page = open_report(report / "report.html")
    fr = json.loads((run / "friction" / "friction.json").read_text())
    law = json.loads((run / "invert" / "inversion.json").read_text())["shear_pressure_law"]
    s = page.summary
    for key in ("tau_mean", "normal_force", "local_law", "gradient", "contact_radius",
                "contact_center", "warnings"):
        assert key in s, key
    # the headline numbers are the stages' own, to the digits shown
    assert _number(s["tau_mean"][1]) == pytest.approx(fr["tau_mean_Pa"] / 1e6, abs=6e-4)
    assert "± 0.013 MPa" in s["tau_mean"][1] and "Hertz" in s["tau_mean"][2]
    assert _number(s["local_law"][1].split("τ0 = ")[1]) == pytest.approx(
        law["tau0_Pa"] / 1e6, abs=1e-4)
    assert s["warnings"][1] == "0"
    assert set(page.figures) >= {"forces", "stress", "profiles", "tau_p", "stretch",
                                 "displacement", "detection"}
    md = (report / "report.md").read_text(encoding="utf-8")
    titles = re.findall(r"^## (.+)$", md, flags=re.M)
    assert titles == sections_for(["detect", "displacement", "invert", "friction"])
    assert titles[0] == "Summary" and titles[-1].startswith("Appendix")
    assert "sha256" in md.split("## Appendix B")[1]  # provenance only in the appendix
    assert not re.search(r"\bnan\b", md, flags=re.I)  # nothing printed as NaN
    assert "friction-pipeline compare" in md  # the model comparison says where it lives
    chromium_loads(report / "report.html", tmp_path, ["tau_mean", "local_law"])


def test_a_contact_scene_reports_the_model_and_nothing_else(tmp_path):
    run_scene(load_scene(SAMPLES / "contact_asperities.toml"), tmp_path / "c")
    html_path = tmp_path / "c" / "report" / "report.html"
    page = open_report(html_path)
    c = json.loads((tmp_path / "c" / "contact" / "contact.json").read_text())
    assert _number(page.summary["tau_v"][1]) == pytest.approx(c["tau_v_Pa"] / 1e6, rel=1e-3)
    assert page.summary["warnings"][1] == str(len(c["warnings"])) != "0"
    assert set(page.figures) == {"contact"}
    md = (html_path.with_suffix(".md")).read_text(encoding="utf-8")
    assert "## Detection" not in md and "## Stress maps" not in md
    assert md.count("**Warning:**") == len(c["warnings"])
    chromium_loads(html_path, tmp_path, ["tau_v", "warnings"])


def test_maps_are_centred_on_zero_and_grey_where_nothing_is_estimated():
    x = y = np.linspace(-1e-3, 1e-3, 41)
    X, Y = np.meshgrid(x, y)
    support = np.hypot(X, Y) < 0.6e-3
    contact = np.hypot(X, Y) < 0.5e-3
    shear = np.where(support, -4e5 + 3e5 * (X > 0), 0.0)  # all negative, unequal extremes
    fig = F.stress_maps(x, y, shear, np.where(contact, 3e5, 0.0), np.full_like(X, 1e4),
                        support, (x, y, contact), "lens model")
    im = fig.axes[0].images[0]
    lo, hi = im.get_clim()
    assert lo == pytest.approx(-hi) and hi == pytest.approx(0.4)  # ±max|τ| in MPa
    data = np.ma.getdata(im.get_array())
    assert np.isnan(data[~support]).all() and np.isfinite(data[support]).all()
    assert len(fig.axes[0].collections) >= 1  # the contact outline drawn
    assert "lens model" in fig.axes[1].get_title()  # the pressure says what it is
    d = F.displacement_maps(x, y, np.where(support, -3e-4, np.nan), np.where(support, 1e-5,
                                                                             np.nan),
                            np.full_like(X, 3e-7), (x, y, contact))
    lo, hi = d.axes[0].images[0].get_clim()
    assert lo == pytest.approx(-hi) and hi == pytest.approx(300)  # µm, not centred on the mean


def test_the_truth_s_profile_is_drawn_in_the_maps_frame():
    """The truth lies in the field's frame; the maps are centred on the located contact (the
    material contact, 0.35 mm downstream under lens_frame_loads): the truth's profile is
    drawn shifted by the maps' origin, its step where the maps' is."""
    x = y = np.linspace(-1e-3, 1e-3, 41)
    X, Y = np.meshgrid(x, y)
    o = 0.3e-3  # the maps' origin in the field's frame
    support = np.hypot(X, Y) < 0.6e-3
    shear = np.where(np.hypot(X, Y) < 0.5e-3, -4e5, 0.0)
    truth = {"x_m": x, "y_m": y, "shear_x_Pa": np.where(np.hypot(X - o, Y) < 0.5e-3, -4e5, 0.0),
             "pressure_Pa": np.zeros_like(X)}
    fig = F.stress_profiles(x, y, shear, np.full_like(X, 1e4), np.zeros_like(X), support,
                            truth, (o, 0.0))
    line = [ln for ln in fig.axes[0].lines if ln.get_label() == "τ, truth"][0]
    xs, ts = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    inside = xs[ts > 0.2]  # mm, where the truth's τ is 0.4 MPa
    assert inside.min() == pytest.approx(-0.5, abs=0.06) and inside.max() == pytest.approx(
        0.5, abs=0.06)


def test_the_friction_law_band_spans_the_fitted_pressures_only():
    p = np.linspace(0.2e6, 0.3e6, 50)
    tau = -(4e5 + 0.05 * p)
    law = {"tau0_Pa": 4e5, "tau0_sd_Pa": 2e3, "slope": 0.05, "slope_sd": 0.01,
           "correlation": -0.99}
    fig = F.shear_pressure_scatter(tau, p, np.ones_like(p, bool), law)
    line = [ln for ln in fig.axes[0].lines if ln.get_linestyle() == "-"][0]
    xs = line.get_xdata()
    assert xs.min() == pytest.approx(0.2) and xs.max() == pytest.approx(0.3)  # no p = 0
    band = fig.axes[0].collections[-1].get_paths()[0].vertices
    assert band[:, 0].min() >= 0.2 - 1e-9 and band[:, 0].max() <= 0.3 + 1e-9


@pytest.mark.xdist_group("smooth_experiment_run")
def test_report_command(report, tmp_path, capsys):
    assert main(["report", str(report.parent)]) == 0
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "run folder not found" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "no run.json" in capsys.readouterr().err


def test_the_stretch_figure_draws_the_fitted_law():
    """The line of τ against J_s is the fit's: τ1 at J_s = 1, slope β (MPa)."""
    x = (np.arange(40) - 19.5) * 40e-6
    X, Y = np.meshgrid(x, x)
    inside = np.hypot(X, Y) < 0.6e-3
    js = 1 + 0.1 * X / 0.6e-3
    law = {"tau1_Pa": 0.4e6, "tau1_sd_Pa": 1e3, "slope_Pa": 0.3e6, "slope_sd_Pa": 2e4,
           "region_radius_m": 0.5e-3}
    fig = F.stretch_law(x, x, js, -(0.4e6 + 0.3e6 * (js - 1)), inside, law)
    ax = next(a for a in fig.axes if a.get_xlabel() == "local area stretch J_s")
    jj, tau = ax.lines[1].get_xydata().T
    np.testing.assert_allclose(tau, 0.4 + 0.3 * (jj - 1), rtol=1e-12)
    dots = ax.lines[0].get_xydata()
    np.testing.assert_allclose(dots[:, 1], 0.4 + 0.3 * (dots[:, 0] - 1), rtol=1e-12)
