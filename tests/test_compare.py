"""Model versus experiment: τ_a from the smooth run, τ_v at each rough run's measured pressure."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.compare import compare
from pipeline.report.comparison import comparison_warnings
from pipeline.run import run_scene
from tests.conftest import SAMPLES, as_experiment
from tests.report_checks import chromium_loads, open_report


def test_compare_smooth_and_rough_runs(tmp_path, capsys):
    # the comparison reads τ̄ = F_T/A and the load, not the maps: the draft inversion will do
    for name in ("smooth_uniform", "rough_gradient"):
        run_scene(as_experiment(name, tmp_path, "draft"), tmp_path / name, report=False)
    for f in ("contact_asperities.toml", "pdms_default_prony.csv"):
        shutil.copy(SAMPLES / f, tmp_path / f)
    (tmp_path / "c.toml").write_text(
        '[compare]\nsmooth = "smooth_uniform"\nrough = ["rough_gradient"]\n'
        'densities_per_m2 = [29.5e12]\ncontact = "contact_asperities.toml"\n'
        'placements = 2\n')
    s = compare(tmp_path / "c.toml", tmp_path / "out")
    smooth, rough = s["rows"]
    assert s["tau_a_Pa"] == smooth["tau_measured_Pa"] == pytest.approx(0.4e6, rel=0.05)
    assert rough["tau_measured_Pa"] == pytest.approx(0.6e6, rel=0.05)  # the sample's τ0
    # the model: τ_a + τ_v, τ_v averaged over the Hertz distribution of the pressure
    # measured in that run; a convex τ_v(p) (∝ p^1.4) averages above its value at the mean
    # (Jensen), here by ~7 %
    assert rough["tau_model_Pa"] == pytest.approx(s["tau_a_Pa"] + rough["tau_v_Pa"])
    assert rough["mean_pressure_Pa"] == pytest.approx(1.4 / (3.1416 * 1.456e-3**2), rel=0.03)
    nodes = rough["hertz_nodes_Pa"]
    assert len(nodes) == 4 and max(nodes) < 1.5 * rough["mean_pressure_Pa"]
    assert 1.0 < rough["tau_v_Pa"] / rough["tau_v_at_mean_pressure_Pa"] < 1.3
    assert rough["tau_v_at_mean_pressure_Pa"] > 0
    # at 0.1-0.3 MPa the rubber sinks 20-40 nm through the base plane between these caps:
    # said, not hidden (and at draft one node's friction routes disagree: contact_converged
    # is the conjunction over the nodes)
    assert rough["suspended_state_valid"] is False
    assert isinstance(rough["contact_converged"], bool)
    # the solves that are not converged are named, with their pressure, seed (the scene's 1,
    # then 1 + 1) and reason
    bad = rough["contact_unconverged"]
    assert (len(bad) == 0) == rough["contact_converged"]
    assert all(b["why"] and b["pressure_Pa"] > 0 and b["seed"] in (1, 2) for b in bad)
    assert rough["realised_density_per_m2"] == pytest.approx(30e12)
    # the model's uncertainty: two placements' spread and the grid's error, in quadrature
    assert rough["placements"] == 2 and rough["tau_v_placement_sem_Pa"] > 0
    assert rough["tau_v_error_Pa"] == pytest.approx(
        (rough["tau_v_placement_sem_Pa"] ** 2 + rough["tau_v_grid_error_Pa"] ** 2) ** 0.5)
    assert rough["delta_tau_measured_Pa"] == pytest.approx(
        rough["tau_measured_Pa"] - s["tau_a_Pa"])
    # two points: the slopes are the differences over the density
    assert s["slope_measured_N"] == pytest.approx(
        (rough["tau_measured_Pa"] - smooth["tau_measured_Pa"]) / 29.5e12, rel=1e-9)
    assert s["slope_model_N"] == pytest.approx(rough["tau_v_Pa"] / 29.5e12, rel=1e-9)
    # the runs share the sensor's calibration and the Hertz area's modulus: that common part
    # scales the slope; the runs' own errors (standard errors, 1e-4 of τ̄) barely add to it
    assert 0.03 < s["measured_common_relative_sd"] < 0.04
    assert s["slope_measured_sd_N"] == pytest.approx(
        s["measured_common_relative_sd"] * s["slope_measured_N"], rel=0.01)
    assert (tmp_path / "out" / "compare.png").is_file()
    # its report: the slopes with their sd, how far apart they are said in words, the figure
    page = open_report(tmp_path / "out" / "report.html")
    assert {"tau_a", "slope_measured", "slope_model", "verdict", "warnings"} <= set(page.summary)
    assert float(page.summary["slope_measured"][1].split(" ±")[0]) == pytest.approx(
        s["slope_measured_N"] * 1e6, rel=0.01)  # MPa·µm²
    z = (s["slope_model_N"] - s["slope_measured_N"]) / np.hypot(s["slope_measured_sd_N"],
                                                                 s["slope_model_sd_N"])
    assert ("DISAGREE" in page.summary["verdict"][1]) == (abs(z) > 2)
    assert f"{abs(z):.1f} sd" in page.summary["verdict"][1]
    assert page.summary["warnings"][1] == str(len(comparison_warnings(s)))
    assert set(page.figures) == {"compare"}
    chromium_loads(tmp_path / "out" / "report.html", tmp_path, ["slope_model", "verdict"])
    (tmp_path / "bad.toml").write_text(
        '[compare]\nsmooth = "nowhere"\nrough = []\ndensities_per_m2 = []\n'
        'contact = "contact_asperities.toml"\n')
    assert main(["compare", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "no friction/friction.json" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text((tmp_path / "c.toml").read_text().replace(
        "placements = 2", "placements = 0.5"))
    assert main(["compare", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "placements must be a whole number" in capsys.readouterr().err


def test_tau_a_follows_the_smooth_lens_speed_by_speed(tmp_path):
    """Smooth runs at 1 and 10 mm/s give τ_a(v), linear in log v: a rough run at √10 mm/s
    takes the mean of the two, flagged as inside the measured range; Δτ = τ̄ − τ_a(v)."""
    import json

    run_scene(as_experiment("smooth_uniform", tmp_path, "draft"), tmp_path / "s1",
              report=False)
    shutil.copytree(tmp_path / "s1", tmp_path / "s10")
    for name, v, tau in (("s10", 1e-2, 0.5e6), ("r", 10 ** -2.5, None)):
        if name == "r":
            shutil.copytree(tmp_path / "s1", tmp_path / "r")
        rec = json.loads((tmp_path / name / "run.json").read_text())
        rec["scene"]["sliding"]["velocity_m_s"] = v
        (tmp_path / name / "run.json").write_text(json.dumps(rec))
        if tau is not None:
            f = tmp_path / name / "friction" / "friction.json"
            fr = json.loads(f.read_text())
            fr["tau_mean_Pa"] = tau
            f.write_text(json.dumps(fr))
    for f in ("contact_asperities.toml", "pdms_default_prony.csv"):
        shutil.copy(SAMPLES / f, tmp_path / f)
    (tmp_path / "c.toml").write_text(
        '[compare]\nsmooth = ["s1", "s10"]\nrough = ["r"]\ndensities_per_m2 = [29.5e12]\n'
        'contact = "contact_asperities.toml"\nplacements = 1\n')
    s = compare(tmp_path / "c.toml", tmp_path / "out")
    s1, s10, rough = s["rows"]
    assert rough["tau_a_Pa"] == pytest.approx(0.5 * (s1["tau_measured_Pa"] + 0.5e6))
    assert rough["tau_a_extrapolated"] is False
    assert rough["delta_tau_measured_Pa"] == pytest.approx(
        rough["tau_measured_Pa"] - rough["tau_a_Pa"])
    assert rough["tau_model_Pa"] == pytest.approx(rough["tau_a_Pa"] + rough["tau_v_Pa"])
    assert (tmp_path / "out" / "compare.png").is_file()


def test_the_shipped_comparison_names_its_runs_and_its_model(capsys):
    """data_samples/compare_samples.toml: its model scene ships beside it; without the runs
    it says which run is missing and how to make it (exit 2, nothing written)."""
    import tomllib

    c = tomllib.loads((SAMPLES / "compare_samples.toml").read_text())["compare"]
    assert (SAMPLES / c["contact"]).is_file() and len(c["rough"]) == len(c["densities_per_m2"])
    if (SAMPLES / c["smooth"] / "friction" / "friction.json").is_file():
        pytest.skip("the sample runs exist here")
    assert main(["compare", str(SAMPLES / "compare_samples.toml"), "--out",
                 str(SAMPLES / "runs" / "compare-test")]) == 2
    assert "run the scene first" in capsys.readouterr().err
    assert not (SAMPLES / "runs" / "compare-test").exists()
