"""Sweeps on Dask: every point, a failing point isolated, resume after an interruption."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.sweep import load_sweep, run_sweep
from tests.conftest import write_toml
from tests.report_checks import chromium_loads, open_report

BASE = {
    "scene": {"name": "sinus", "seed": 0, "effects": ["viscoelastic"], "preset": "draft"},
    "sliding": {"velocity_m_s": 1.0},
    "substrate": {"youngs_modulus_Pa": 3e6, "poisson_ratio": 0.5},
    "material": {"equilibrium_shear_modulus_Pa": 1e6, "shear_moduli_Pa": [9e6],
                 "relaxation_times_s": [1e-3]},
    "surface": {"kind": "sinusoid", "amplitude_m": 2e-6, "wavelength_m": 1e-3, "dimension": 1},
    "contact": {"mean_pressure_Pa": 2e6, "window_m": 1e-3, "grid": 64},
}


def _sweep(tmp_path, speeds, amplitudes=(2e-6,)):
    write_toml(tmp_path / "base.toml", BASE)
    (tmp_path / "s.toml").write_text(
        '[sweep]\nname = "speed"\nbase = "base.toml"\noutputs = ["tau_v_Pa", "converged"]\n'
        f'[sweep.grid]\n"sliding.velocity_m_s" = {list(speeds)}\n'
        f'"surface.amplitude_m" = {list(amplitudes)}\n')
    return tmp_path / "s.toml"


def _exact(v, delta=2e-6):
    k = 2 * np.pi / 1e-3
    w = k * v
    G = 1e6 + 9e6 * 1j * w * 1e-3 / (1 + 1j * w * 1e-3)
    return 0.25 * delta**2 * k**2 * (4 * G).imag


def _sweep_axes(out):
    """The axis labels of the sweep figure, redrawn from its table."""
    from pipeline.report.parameter_sweep import sweep_figure

    t = pd.read_csv(out / "results.csv")
    fig = sweep_figure(t, ["sliding.velocity_m_s", "surface.amplitude_m"], ["tau_v_Pa"], "s")
    return {a.get_xlabel() for a in fig.axes} | {a.get_ylabel() for a in fig.axes}


def test_sweep_runs_every_point_and_resumes(tmp_path):
    path = _sweep(tmp_path, [0.1, 1.0])
    rows = run_sweep(path, tmp_path / "out", workers=1, processes=False)
    assert [r["status"] for r in rows] == ["ok", "ok"] and not any(r["cached"] for r in rows)
    table = pd.read_csv(tmp_path / "out" / "results.csv")
    for _, r in table.iterrows():
        assert r["tau_v_Pa"] == pytest.approx(_exact(r["sliding.velocity_m_s"]), rel=1e-6)
    assert (tmp_path / "out" / "sweep.png").is_file()
    page = open_report(tmp_path / "out" / "report.html")
    assert page.summary["points"][1] == "2 of 2 ok"
    assert page.summary["param:sliding.velocity_m_s"][:2] == ["swept: sliding speed",
                                                              "0.1 to 1 m/s"]
    assert page.summary["output:tau_v_Pa"][0] == "viscoelastic shear τ_v"
    assert set(page.figures) == {"sweep"}
    ax = _sweep_axes(tmp_path / "out")
    assert ax == {"sliding speed (m/s)", "viscoelastic shear τ_v (MPa)"}
    chromium_loads(tmp_path / "out" / "report.html", tmp_path, ["points", "output:tau_v_Pa"])
    # "interrupted" after those two: a larger sweep reruns only the new point
    rows = run_sweep(_sweep(tmp_path, [0.1, 1.0, 10.0]), tmp_path / "out", workers=1,
                     processes=False)
    assert [r["cached"] for r in rows] == [True, True, False]
    assert len(pd.read_csv(tmp_path / "out" / "results.csv")) == 3


def _grid_sweep(tmp_path, grids):
    write_toml(tmp_path / "base.toml", BASE)
    (tmp_path / "g.toml").write_text(
        '[sweep]\nname = "grid"\nbase = "base.toml"\noutputs = ["tau_v_Pa"]\n'
        f'[sweep.grid]\n"contact.grid" = {list(grids)}\n')
    return tmp_path / "g.toml"


# a contact solve is estimated at 600 B a point plus 200 MB of Krylov bases: this budget
# admits the 1-D profiles of 64 and 256 points and refuses that of 8192
BUDGET_BELOW_8192 = str(200e6 + 600 * 1024)


def test_a_failing_point_is_recorded_and_the_rest_go_on(tmp_path, monkeypatch):
    """A point that fails for real (over this machine's memory budget) is a row with its
    error; the other points run."""
    monkeypatch.setenv("FRICTION_PIPELINE_MAX_MEMORY", BUDGET_BELOW_8192)
    rows = run_sweep(_grid_sweep(tmp_path, [64, 8192, 256]), tmp_path / "out", workers=1,
                     processes=False)
    status = {r["contact.grid"]: r for r in rows}
    assert status[8192]["status"] == "failed"
    assert "over the memory budget" in status[8192]["error"]
    assert status[64]["status"] == status[256]["status"] == "ok"
    rec = json.loads(next((tmp_path / "out" / "points").glob("*/point.json")).read_text())
    assert "status" in rec


def test_bad_sweeps_are_input_errors(tmp_path, capsys):
    path = _sweep(tmp_path, [0.1])
    path.write_text(path.read_text().replace('"surface.amplitude_m"', '"amplitude_m"'))
    with pytest.raises(InputError, match="TABLE.KEY"):
        load_sweep(path)
    # a point that is not a valid scene is refused before anything runs
    path = _sweep(tmp_path, [0.1], amplitudes=[-1.0])
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "is not a valid scene" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_zip_varies_together_and_set_applies_to_every_point(tmp_path):
    """[sweep.zip] is one axis (not a product), crossed with the grid; [sweep.set] and the
    caller's overrides reach every point's scene and its key, not its id."""
    write_toml(tmp_path / "base.toml", BASE)
    path = tmp_path / "z.toml"
    path.write_text(
        '[sweep]\nbase = "base.toml"\n'
        '[sweep.grid]\n"surface.amplitude_m" = [1e-6, 2e-6]\n'
        '[sweep.zip]\n"sliding.velocity_m_s" = [0.1, 1.0, 10.0]\n"scene.seed" = [1, 2, 3]\n'
        '[sweep.set]\n"contact.grid" = 32\n')
    _, points, _ = load_sweep(path)
    assert len(points) == 6
    pairs = {(p.values["sliding.velocity_m_s"], p.values["scene.seed"]) for p in points}
    assert pairs == {(0.1, 1), (1.0, 2), (10.0, 3)}
    assert all(p.data["contact"]["grid"] == 32 and "contact.grid" not in p.values
               for p in points)
    _, over, _ = load_sweep(path, {"scene.preset": "standard"})
    assert [p.id for p in over] == [p.id for p in points]
    assert all(a.key != b.key for a, b in zip(points, over, strict=True))
    rows = run_sweep(path, tmp_path / "out", workers=1, processes=False)
    for r in rows:
        assert r["tau_v_Pa"] == pytest.approx(
            _exact(r["sliding.velocity_m_s"], r["surface.amplitude_m"]), rel=1e-6)


@pytest.mark.parametrize("extra, match", [
    ('[sweep.zip]\n"scene.seed" = [1, 2]\n"contact.grid" = [32]\n', "need one length"),
    ('[sweep.set]\n"sliding.velocity_m_s" = 2.0\n', "both swept and set"),
    ('[sweep.set]\nseed = 2\n', "TABLE.KEY"),
])
def test_bad_zip_and_set_are_input_errors(tmp_path, extra, match):
    path = _sweep(tmp_path, [0.1])
    path.write_text(path.read_text() + extra)
    with pytest.raises(InputError, match=match):
        load_sweep(path)


def test_a_set_that_is_not_a_table_and_a_command_override_of_a_swept_key(tmp_path):
    path = _sweep(tmp_path, [0.1])
    path.write_text(path.read_text().replace("[sweep.grid]", 'set = [1, 2]\n[sweep.grid]'))
    with pytest.raises(InputError, match="must be tables"):
        load_sweep(path)
    with pytest.raises(InputError, match="which the command sets"):
        load_sweep(_sweep(tmp_path, [0.1]), {"sliding.velocity_m_s": 1.0})


def test_the_shipped_sweep_is_valid_and_names_physical_quantities():
    """data_samples/sweep_density.toml: six valid points over the density and the placement."""
    from pipeline.report.units import axis_label
    from tests.conftest import SAMPLES

    name, points, outputs = load_sweep(SAMPLES / "sweep_density.toml")
    assert name == "density" and len(points) == 6
    assert {p.values["surface.density_per_m2"] for p in points} == {10e12, 20e12, 29.5e12}
    assert all("base_plane_contact" in p.data["scene"]["effects"] for p in points)
    assert [axis_label(k)[0] for k in points[0].values] == ["particle density (µm⁻²)", "seed"]
    assert outputs == ("tau_v_Pa", "contact_fraction", "converged")


def test_the_sweep_report_reads_text_parameters_failures_and_warnings(tmp_path):
    """A preset swept by name, a failed point and a point's warning: all in the report."""
    from pipeline.report.parameter_sweep import write_sweep_report
    from tests.report_checks import open_report

    t = pd.DataFrame({"id": list("abcd"), "scene.preset": ["draft", "standard"] * 2,
                      "surface.density_per_m2": [1e13, 1e13, 2e13, 2e13],
                      "tau_v_Pa": [1e4, 1.1e4, 2e4, np.nan],
                      "status": ["ok", "ok", "ok", "failed"], "error": ["", "", "", "boom"],
                      "wall_time_s": [1.0, 2.0, 3.0, 4.0], "cached": [False] * 4,
                      "warnings": ["", "contact: too coarse", "", ""]})
    write_sweep_report(t, ["scene.preset", "surface.density_per_m2"], ["tau_v_Pa"], "mix",
                       lambda n: tmp_path / n)
    page = open_report(tmp_path / "report.html")
    assert page.summary["points"][1] == "3 of 4 ok"
    assert page.summary["param:scene.preset"][1] == "draft, standard"
    assert page.summary["param:surface.density_per_m2"][1] == "10 to 20 µm⁻²"
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "point d failed: boom" in md and "1 of 3 points: contact: too coarse" in md
    assert set(page.figures) == {"sweep"}
    # a seed of 0 and 1 is a parameter, not a flag (0 == False in Python)
    from pipeline.report.parameter_sweep import _range

    assert _range("scene.seed", pd.Series([0, 1, 0])) == "0 to 1"
    assert _range("converged", pd.Series([True, False, True])) == "true at 2 of 3 points"
